"""The live garbage test: a flood of hostile messages on every key of a running lockstep swarm.

::

    attacker (client) --11,000+ messages--> router --> plant, agents, launcher, recorder
        malformed, out of range (e_v = 1e300), wrong run, wrong sender, future tick, 1 MB,
        forged DG, on every key of the run, one random payload on control/stop among them

The same with the five agents hosted in one process (``--agents-per-process 5``: one session,
one thread stepping them): a bad message on one hosted agent's key stalls none of the others.

No process dies or stops, the recording holds every tick of the run, report.json exists, the
recorder counts every hostile message under the owner of the key it came on (the report, from
the file alone, counts the same), and the genuine trajectories equal ``gridswarm simulate`` of
the same scenario (which a clean lockstep run equals to the last digit), unless the flood made
a tick miss its deadline (counted; none here with a 10 s deadline).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from msgspec.structs import replace

from bus import keys
from bus import messages as bm
from bus.session import open_session, publisher
from gridswarm.experiment.engine import simulate
from gridswarm.experiment.scenario import load_scenario
from gridswarm.recording.mcap.reader import iter_messages, read_summary
from gridswarm.recording.readback import read_trajectory

pytestmark = [pytest.mark.processes, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]

SCENARIO = """
[run]
system = "ring5"
duration = 2.0
warmup = 0.05
initial = "steady"
ts = 1e-3
seed = 5

[control]
pins = [3]
c_v = 40.0
c_w = 40.0
c_p = 40.0
"""
N_DG = 5
ROUNDS = 60  # each round: 9 kinds of garbage on each of ~30 keys; 1 MB ones only in round 0


def hostile(run: str, rnd: int) -> list[tuple[str, bytes]]:
    """One round of garbage: ``(key, payload)`` on every key of the run, each rejected."""
    big = rnd == 0
    now = 10 + rnd
    head = dict(run=run, tick=now, t=now * 1e-3)
    plant, me = "plant/main", lambda dg: f"agent/dg{dg}"
    out: list[tuple[str, bytes]] = []

    def both(key: str, good: bm.Message, owner: str, forge: dict) -> None:
        """The usual garbage on ``key``; ``good`` is a message its owner could send."""
        data = bm.encode(good)
        out.extend([
            (key, os.urandom(16)),
            (key, b'{"type": "State", "run": '),
            (key, data.replace(f'"run":"{run}"'.encode(), b'"run":"another-run"')),
            (key, bm.encode(replace(good, sender="agent/dg9"
                                               if owner != "agent/dg9" else plant))),
            (key, bm.encode(replace(good, tick=10**7, t=10**7 * 1e-3))),
            (key, bm.encode(replace(good, t=good.t + 0.5))),  # t is not tick * ts
            *[(key, bm.encode(replace(good, **{f: v}))) for f, v in forge.items()],
        ])
        if big:
            out.append((key, b"[" + b"1," * (1 << 19) + b"1]"))  # 1 MB

    for dg in range(1, N_DG + 1):
        st = bm.State(**head, sender=plant, dg=dg, v_od=380.0, v_oq=0.0, omega=314.0, p=1e3,
                      q=1e2, i_od=1.0, i_oq=0.1)  # fmt: skip
        both(keys.state(run, dg), st, plant, {"dg": 9, "v_od": 1e300})
        c = bm.Consensus(**head, sender=me(dg), dg=dg, e_v=0.1, e_w=0.01, mp_p=0.1)
        both(keys.consensus(run, dg), c, me(dg), {"dg": 9, "e_v": 1e300})
        sp = bm.Setpoint(**head, sender=me(dg), dg=dg, omega_n=314.0, v_n=380.0)
        both(keys.setpoint(run, dg), sp, me(dg), {"dg": 9, "v_n": -1e300})
        o = bm.Output(**head, sender=me(dg), dg=dg, omega_n=314.0, v_n=380.0, e_v=0.1, e_w=0.01,
                      mp_p=0.1)  # fmt: skip
        both(keys.output(run, dg), o, me(dg), {"dg": 9, "e_v": 1e300, "e_w": None})  # a part
        ev = bm.Event(**head, sender=me(dg), kind="drop", dg=dg)
        both(keys.event(run, "agent", keys.agent_id(dg)), ev, me(dg), {"dg": 9})
        stats = bm.Stats(**head, sender=me(dg), role="agent", id=keys.agent_id(dg))
        both(keys.stats(run, "agent", keys.agent_id(dg)), stats, me(dg), {"id": "dg1" if dg > 1
                                                                         else "dg2"})
    clock = bm.Clock(**head, sender=plant, phase="tick")
    both(keys.clock(run), clock, plant, {})
    stop = bm.Control(**head, sender="launcher/main", action="stop")
    both(keys.stop(run), stop, "launcher/main", {"action": "start"})
    start = bm.Control(**head, sender="launcher/main", action="start")
    both(keys.start(run), start, "launcher/main", {"action": "stop"})
    link = bm.LinkCommand(**head, sender="link/cli", action="loss", src=2, dst=3, value=0.5)
    # control/link has no single owner (any operator): only what is wrong whoever sends it
    out.extend([
        (keys.link(run), os.urandom(16)),
        (keys.link(run), bm.encode(replace(link, value=5.0))),
        (keys.link(run), bm.encode(replace(link, src=9))),
        (keys.link(run), bm.encode(replace(link, run="another-run"))),
        (keys.link(run), bm.encode(replace(link, action="delay", value=-1.0))),
    ])
    out.append((f"gs/{run}/nothing/of/ours", b"{}"))
    ev = bm.Event(**head, sender="plant/main", kind="trip", dg=2, text="forged")
    out.append((keys.event(run, "plant", "main"), bm.encode(replace(ev, dg=9))))
    out.append((keys.event(run, "agent", "dg9"), bm.encode(replace(ev,
                                                                              sender="agent/dg9"))))
    return out


@pytest.mark.parametrize("hosting", [(), ("--agents-per-process", "5")],
                         ids=["one-per-process", "five-in-one"])
def test_a_flood_of_garbage_changes_nothing_and_is_counted(tmp_path, wait_for_line, hosting):
    """11,000+ hostile messages during a run (about 220 a round, over every key)."""
    scenario = tmp_path / "garbage.toml"
    scenario.write_text(SCENARIO)
    out = tmp_path / "run"
    sent: Counter[str] = Counter()  # per key
    argv = [sys.executable, "-m", "gridswarm.cli", "-v", "run", str(scenario), "--out", str(out),
            "--json", "--no-progress", "--deadline", "10", *hosting]
    with subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"}) as proc:
        wait_for_line(proc, "router at", timeout=60)
        info = json.loads((out / "router.json").read_text())
        run = info["run"]
        wait_for_line(proc, "started", timeout=120)
        flood = _Flood(info["locator"], run, sent)
        flood.start()
        stdout, stderr = proc.communicate(timeout=600)
        flood.join(60)
    assert flood.error is None, flood.error
    assert proc.returncode == 0, stderr[-3000:]
    assert sum(sent.values()) >= 10_000
    assert flood.during_run == ROUNDS, "the run ended before the flood did (a slow machine?)"
    by_owner: Counter[str] = Counter()
    for key, n in sent.items():
        by_owner[_owner(key)] += n
    report = json.loads((out / "report.json").read_text())
    assert json.loads(stdout.splitlines()[-1])["run"] == run == report["run"]
    assert "partial" not in report

    # every process took part to the end: its Stats are in the file
    stats = {f"{r.msg.role}/{r.msg.id}" for r in iter_messages(out / "run.mcap", kinds=["stats"])
             if r.msg is not None}  # fmt: skip
    assert stats == {"plant/main", *(f"agent/dg{i}" for i in range(1, N_DG + 1))}

    # the recording is complete: every tick of every DG's state, no gap
    summary = read_summary(out / "run.mcap")
    assert json.loads(summary.recorder["gaps"]) == {}
    ticks = Counter(r.msg.dg for r in iter_messages(out / "run.mcap", kinds=["state"])
                    if r.msg is not None)  # fmt: skip
    assert ticks == {dg: 2001 for dg in range(1, N_DG + 1)}

    # every hostile message counted, under the owner of its key (the recorder and the report)
    assert json.loads(summary.recorder["rejected"]) == dict(by_owner)
    assert report["recording"]["rejected"] == dict(by_owner)
    print(f"\n{sum(sent.values())} hostile messages; counted {dict(by_owner)}; reasons "
          f"{report['recording']['reject_reasons']}")
    # and each process counted what it read of it under the same owner, e.g. the plant the
    # agents' Outputs (their set points), agent i its state (what was still queued when a
    # process ended is not read)
    links = report["messages"]["links"]
    for dg in range(1, N_DG + 1):
        assert 0 < links[f"{dg}->plant"]["rejected"] <= sent[keys.output(run, dg)], dg
        # agent i reads the plant's states and its clock (the end of a run): both the plant's
        assert 0 < links[f"plant->{dg}"]["rejected"] <= (sent[keys.state(run, dg)]
                                                        + sent[keys.clock(run)]), dg

    # the genuine trajectories are the clean run's
    missed = sum(report["messages"]["missed"].values())
    assert missed == 0, "the flood made a tick miss its 10 s deadline"
    reference = simulate(load_scenario(scenario)).traj
    recorded = read_trajectory(out / "run.mcap")
    np.testing.assert_array_equal(recorded.t, reference.t)
    for name in ("v_od", "omega", "p", "q"):
        np.testing.assert_array_equal(getattr(recorded, name), getattr(reference, name),
                                      err_msg=name)


class _Flood(threading.Thread):
    """Publish :func:`hostile` rounds on the run's router; count per key."""

    def __init__(self, locator: str, run: str, sent: Counter) -> None:
        super().__init__(daemon=True)
        self.locator, self.run_id, self.sent = locator, run, sent
        self.error: BaseException | None = None
        self.during_run = 0

    def run(self) -> None:
        try:
            with open_session(self.locator, mode="client") as session:
                pubs: dict[str, object] = {}
                try:
                    for rnd in range(ROUNDS):
                        for key, data in hostile(self.run_id, rnd):
                            pub = pubs.get(key)
                            if pub is None:
                                pub = pubs[key] = publisher(session, key)
                            pub.put(data)
                            self.sent[key] += 1
                        if self._plant_alive(session):
                            self.during_run = rnd + 1
                finally:
                    for pub in pubs.values():
                        pub.undeclare()
        except BaseException as exc:  # reported by the test
            self.error = exc

    def _plant_alive(self, session) -> bool:
        replies = session.liveliness().get(keys.alive(self.run_id, "plant", "main"), timeout=2.0)
        return any(r.ok is not None for r in replies)


def _owner(key: str) -> str:
    try:
        who = keys.owner(key)
    except ValueError:
        return "unknown key"
    return str(who) if who is not None else keys.parse(key).kind
