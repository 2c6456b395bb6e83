"""The recorder is two processes; either one's end, expected or not, loses nothing written.

::

    publisher --> router --> recorder (receives, stamps) ==pipe==> its writer --> run.mcap
                                  |  <== feedback: written, stop seen, Stats written ==|
    the receiving process killed (SIGKILL): the pipe ends -> the writer writes what it
        holds, finishes run.mcap (stopped_by "receiver lost") and exits
    the writer killed (SIGKILL): the receiving process says so (an error, exit code 1) and
        ends; run.mcap is recoverable and holds a prefix of what was sent, in order

The frames of the pipe themselves (split across reads, a control record among them) are read
back by the writer's side as they were written.
"""

from __future__ import annotations

import json
import os
import select
import signal
from pathlib import Path

import pytest

from bus import keys
from bus import messages as bm
from bus.liveliness import wait_recorded
from bus.session import open_session, publisher
from gridswarm.recording.mcap.reader import iter_messages, read_summary
from gridswarm.recording.receiver import HEAD, PipeQueue
from gridswarm.recording.recover import recover_mcap
from gridswarm.recording.synthetic import RecorderProcess, publish_all, synthetic_messages

ARGS = ["--no-rrd", "--config-timeout-s", "0", "--linger-s", "2"]


def _writer_pid(pid: int) -> int:
    """The recorder's writer: its one child process."""
    children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    assert len(children) == 1, children
    return int(children[0])


def _wait_gone(pid: int, timeout: float) -> bool:
    """True once ``pid`` (not our child) has exited, within ``timeout`` s (its pidfd)."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    try:
        return bool(select.select([fd], [], [], timeout)[0])
    finally:
        os.close(fd)


def _stats(run: str) -> bm.Stats:
    return bm.Stats(run=run, tick=300, t=0.3, sender="plant/main", role="plant", id="main")


@pytest.mark.processes
def test_receiver_killed_the_writer_finishes_the_file(locator, tmp_path: Path) -> None:
    run = "two-rx"
    plant = keys.Member("plant", "main")
    with open_session(locator, mode="client") as session, \
            RecorderProcess(session, run, locator, tmp_path, ARGS) as rec:  # fmt: skip
        assert rec.proc is not None
        writer = _writer_pid(rec.proc.pid)
        sent = publish_all(session, synthetic_messages(run, n_dg=5, n_ticks=300))
        with publisher(session, keys.stats(run, plant.role, plant.id)) as pub:
            pub.put(bm.encode(_stats(run)))
        assert wait_recorded(session, run, plant, timeout=120.0) == "recorded"  # all written
        rec.proc.send_signal(signal.SIGKILL)
        rec.proc.wait(30)
        assert _wait_gone(writer, 60.0), "the writer outlived its parent"
    theirs = [r for r in iter_messages(tmp_path / "run.mcap")
              if not r.key.startswith(f"gs/{run}/event/recorder/")]  # fmt: skip
    assert len(theirs) == sent + 1  # every message, and the Stats
    assert read_summary(tmp_path / "run.mcap").recorder["stopped_by"] == "receiver lost"


@pytest.mark.processes
def test_writer_killed_is_said_and_the_file_recovers(locator, tmp_path: Path) -> None:
    run = "two-wr"
    msgs = list(synthetic_messages(run, n_dg=5, n_ticks=300))
    args = [*ARGS, "--flush-s", "0.05"]
    with open_session(locator, mode="client") as session, \
            RecorderProcess(session, run, locator, tmp_path, args) as rec:  # fmt: skip
        assert rec.proc is not None
        publish_all(session, msgs[: len(msgs) // 2])
        os.kill(_writer_pid(rec.proc.pid), signal.SIGKILL)
        publish_all(session, msgs[len(msgs) // 2:])  # to a recorder without its writer
        code, out, err = rec.wait(timeout=120)
    assert code == 1, err
    assert "writer process" in err
    assert json.loads(out.strip().splitlines()[-1])["stopped_by"] == "writer lost"
    fixed = tmp_path / "fixed.mcap"
    recover_mcap(tmp_path / "run.mcap", fixed)
    got = [(r.key, r.data) for r in iter_messages(fixed)
           if not r.key.startswith(f"gs/{run}/event/recorder/")]  # fmt: skip
    assert got == [(k, bm.encode(m)) for k, m in msgs[: len(got)]]  # a prefix, in order


def test_frames_come_out_as_they_went_in() -> None:
    items = [(10 + k, f"gs/r/plant/dg{k}/state", bytes([k]) * (k * 700), 5 + k) for k in range(9)]
    blob = bytearray()
    for now, key, data, pub in items:
        kb = key.encode()
        blob += HEAD.pack(now, pub, len(kb), len(data)) + kb + data
    end = json.dumps({"stopped_by": "stop command"}).encode()
    blob += HEAD.pack(0, 0, 0, len(end)) + end
    r, w = os.pipe()
    queue = PipeQueue(r, capacity=64)
    with queue:
        for k in range(0, len(blob), 333):  # frames split across writes (and reads)
            os.write(w, blob[k:k + 333])
        os.close(w)
        got = [queue.recv(30.0) for _ in items]
        assert queue.recv(30.0) is None and queue.eof  # the pipe's end, the control record read
    os.close(r)
    assert got == items
    assert queue.end == {"stopped_by": "stop command"}
