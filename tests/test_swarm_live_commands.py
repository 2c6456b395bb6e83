"""Live link commands during a run: aimed by folder or ``--dir``, confirmed, recorded, reported.

::

    gridswarm link OUT --cut 2-3 ------> control/link --> agent/dg3 applies it at tick k1
                                                          `--> ack/agent/dg3 (k1) --> link: exit 0
    gridswarm link --dir OUT --restore 2-3 ----------------> ... tick k2 ...         --> exit 0
    recorder: both commands and both acks  =>  report.json events: cut 2->3 at k1, restore at k2

    gridswarm link RUN --cut 3-4   (DG4's agent never joined)      --> exit 1: agent/dg4 not alive
    gridswarm link RUN --cut 2-3   (the run waits for DG4: no tick) --> exit 1: agent/dg3 no answer
    gridswarm link RUN --cut 2-9   (a run of 5 DGs)                 --> exit 1: no such agent

Real router, real processes: a realtime ``gridswarm run`` of the quick 5-bus ring, stopped with
SIGINT once both commands are confirmed (the report of a stopped run is written all the same).
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from bus import keys
from bus.liveliness import wait_alive
from bus.session import open_session
from gridswarm.recording.mcap.reader import iter_messages
from gridswarm.run.link_cmd import CONFIRM_S

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[1]
APPLIED = re.compile(r"^(\w+) 2->3: applied by agent/dg3 at tick (\d+) ")


def _link(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gridswarm.cli", "link", *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=timeout)  # fmt: skip


@pytest.fixture
def realtime_run(tmp_path, launch, fast_ring5, run_processes, wait_for_line):
    """A long realtime run, every process alive; yields (process, out folder)."""
    scenario = fast_ring5(tmp_path / "live.toml", duration=120.0, warmup=0.05)
    out = tmp_path / "run"
    try:
        # --force: the commands are under test here, not whether this machine holds the period
        with launch(scenario, out, "--mode", "realtime", "--force", flags=("-v",),
                    text=False) as proc:  # fmt: skip
            wait_for_line(proc, b"every process is alive", timeout=120)
            yield proc, out
    finally:
        run_processes.end_leftovers(out)


def test_live_cut_and_restore_are_confirmed_and_reported_with_their_ticks(realtime_run):
    proc, out = realtime_run
    cut = _link(str(out), "--cut", "2-3")  # aimed by the run's folder
    assert cut.returncode == 0, cut.stderr
    restore = _link("--dir", str(out), "--restore", "2-3")  # by --dir alone
    assert restore.returncode == 0, restore.stderr
    applied = [APPLIED.match(line) for line in (cut.stdout + restore.stdout).splitlines()]
    assert [m[1] for m in applied if m] == ["cut", "restore"], cut.stdout + restore.stdout
    ticks = {m[1]: int(m[2]) for m in applied if m}
    assert ticks["cut"] < ticks["restore"]
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=180)
    assert proc.returncode == 130
    report = json.loads((out / "report.json").read_text())
    live = {e["kind"]: e for e in report["events"] if "confirmed" in e}
    assert set(live) == {"cut", "restore"}, report["events"]
    for kind, tick in ticks.items():
        ev = live[kind]
        assert ev["link"] == "2->3" and ev["links"] == ["2->3"]
        assert ev["confirmed"] == {"agent/dg3": tick} and ev["tick"] == tick
        assert ev["sent_tick"] > 0  # the plant's tick when it was sent (a lagging agent's
        # own tick may be behind it: realtime)
    recorded = {rec.key.split("/", 2)[-1] for rec in iter_messages(out / "run.mcap",
                                                                   kinds=["control/link", "ack"])}
    assert recorded == {"control/link", "ack/agent/dg3"}


@pytest.fixture
def waiting_run(tmp_path, launch, fast_ring5, run_processes, wait_for_line):
    """A run whose DG4 agent is external and never joins: the others are alive, but no tick
    comes. Yields (run id, locator)."""
    scenario = fast_ring5(tmp_path / "wait.toml", duration=1.0, warmup=0.05)
    out = tmp_path / "run"
    try:
        with launch(scenario, out, "--external", "4", "--start-timeout", "600",
                    flags=("-v",), text=False) as proc:  # fmt: skip
            wait_for_line(proc, b"waiting for DG4's agent", timeout=120)
            info = json.loads((out / "router.json").read_text())
            run = info["run"]
            others = [keys.alive(run, "agent", keys.agent_id(i)) for i in (1, 2, 3, 5)]
            with open_session(info["locator"], mode="client") as session:
                wait_alive(session, keys.alive_all(run), others, timeout=120)
            yield run, out
    finally:
        run_processes.end_leftovers(out)


def test_commands_nobody_confirms_exit_1_naming_who(waiting_run):
    run, out = waiting_run
    gone = _link(run, "--dir", str(out), "--cut", "3-4")
    assert gone.returncode == 1, gone.stderr
    assert f"not confirmed within {CONFIRM_S:g} s by agent/dg4 (not alive)" in gone.stderr
    idle = _link(run, "--dir", str(out), "--cut", "2-3")
    assert idle.returncode == 1, idle.stderr
    assert "by agent/dg3 (alive, no answer in time)" in idle.stderr
    absent = _link(str(out), "--cut", "2-9")
    assert absent.returncode == 1, absent.stderr
    assert f"agent/dg9 (no such agent in run {run}; not sent)" in absent.stderr
    assert "Traceback" not in gone.stderr + idle.stderr + absent.stderr
