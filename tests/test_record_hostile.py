"""The recorder under hostile messages: it records them as evidence, obeys none, counts them.

    publisher (client) -- genuine run ---------\\
    attacker  (client) -- garbage on every key --> router --> recorder --> run.mcap, run.rrd
                          random bytes and a forged stop on control/stop

A random payload on ``control/stop`` once ended the recording while the run went on; now only
a stop that passes the decoder (the launcher's, of this run) does. Every hostile message is in
the file and counted under the owner of the key it came on, not under what it claims to be.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from bus import keys
from bus import messages as bm
from bus.router import RouterProcess
from bus.session import open_session, publisher
from gridswarm.recording.mcap.reader import iter_messages, read_summary
from gridswarm.recording.report_cmd import report_from_mcap
from gridswarm.recording.synthetic import RecorderProcess, publish_all, synthetic_messages

pytestmark = pytest.mark.processes

RUN = "hostile1"
META = {"n_dg": 3, "ts": 1e-3, "duration": 0.3, "mp": [9.4e-5] * 3, "pins": [1]}
ARGS = ["--config-timeout-s", "0", "--linger-s", "2", "--meta-json", json.dumps(META)]


@pytest.fixture
def bus():
    with RouterProcess() as router, open_session(router.locator, mode="client") as session:
        yield router.locator, session


def _put(session, key: str, data: bytes) -> None:
    with publisher(session, key) as pub:
        pub.put(data)


def _garbage(run: str) -> list[tuple[str, bytes]]:
    """What an attacker on an open run sends; each is rejected by every decoder."""
    good = bm.State(run=run, tick=100, t=0.1, sender="plant/main", dg=1, v_od=380.0, v_oq=0.0,
                    omega=314.0, p=1e3, q=1e2, i_od=1.0, i_oq=0.1)  # fmt: skip
    state = keys.state(run, 1)
    sp = bm.Setpoint(run=run, tick=100, t=0.1, sender="agent/dg2", dg=2, omega_n=314.0,
                     v_n=380.0)  # fmt: skip
    stop = bm.Control(run=run, tick=0, t=0.0, sender="launcher/main", action="stop")
    return [
        (keys.stop(run), os.urandom(16)),
        (keys.stop(run), bm.encode(bm.Control(run=run, tick=0, t=0.0, sender="agent/dg1",
                                              action="stop"))),
        (keys.stop(run), bm.encode(bm.Control(run="other", tick=0, t=0.0,
                                              sender="launcher/main", action="stop"))),
        (keys.start(run), bm.encode(stop)),  # a stop on the start key: not a stop
        (state, bm.encode(bm.State(**{**_fields(good), "dg": 9}))),
        (keys.state(run, 9), bm.encode(bm.State(**{**_fields(good), "dg": 9}))),
        (state, bm.encode(bm.State(**{**_fields(good), "sender": "agent/dg1"}))),
        (state, bm.encode(bm.State(**{**_fields(good), "tick": 10**9, "t": 1e6}))),
        (state, b"x" * (1 << 20)),
        (keys.setpoint(run, 2), bm.encode(sp).replace(b'"v_n":380.0', b'"v_n":1e300')),
        (keys.setpoint(run, 2), bm.encode(bm.Setpoint(**{**_fields(sp), "sender": "agent/dg3"}))),
        (f"gs/{run}/nothing/of/ours", b"{}"),
    ]


def _fields(msg: bm.Message) -> dict:
    return {f: getattr(msg, f) for f in msg.__struct_fields__}


def test_garbage_is_recorded_counted_and_obeyed_by_nobody(bus, tmp_path: Path) -> None:
    locator, session = bus
    msgs = list(synthetic_messages(RUN, n_dg=3, n_ticks=300))
    garbage = _garbage(RUN)
    with RecorderProcess(session, RUN, locator, tmp_path, ARGS) as rec:
        sent = publish_all(session, msgs[: len(msgs) // 2])
        for key, data in garbage:
            _put(session, key, data)
        sent += publish_all(session, msgs[len(msgs) // 2 :])
        with publisher(session, keys.stop(RUN)) as pub:
            pub.put(bm.encode(bm.Control(run=RUN, tick=300, t=0.3, sender="launcher/main",
                                         action="stop", text="test")))  # fmt: skip
        code, out, err = rec.wait()
    assert code == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["stopped_by"] == "stop command"
    assert result["gaps"] == {}  # a forged tick 10**9 made no gap of 10**9 ticks
    assert result["rejected"] == {"launcher/main": 4, "plant/main": 5, "agent/dg2": 2,
                                  "unknown key": 1}  # fmt: skip
    assert len(err) < 20_000  # the 1 MB payload is not in the log
    recorded = [(r.key, r.data) for r in iter_messages(tmp_path / "run.mcap")]
    genuine = [(k, bm.encode(m)) for k, m in msgs]
    assert [r for r in recorded if r in genuine] == genuine and sent == len(msgs)
    for item in garbage:  # the evidence is kept
        assert item in recorded
    summary = read_summary(tmp_path / "run.mcap")
    assert json.loads(summary.recorder["rejected"]) == result["rejected"]
    # the report, from the file alone, leaves out (and counts) the same messages: a State of
    # DG 9 once crashed it
    report = report_from_mcap(tmp_path / "run.mcap")
    assert report["recording"]["rejected"] == result["rejected"]
    assert report["t_end"] == pytest.approx(0.3)
