"""Killed infrastructure: the recorder or the router SIGKILLed in the middle of a run.

::

    recorder --SIGKILL--> its standby (started ahead) records on into run.1.mcap; at the end
                          run.mcap + run.1.mcap (run.mcap kept as run.0.mcap) are joined into
                          a finished run.mcap with a "lost" event for the gap
    router   --SIGKILL--> supervisor starts it again on the same port; the peers' direct links
                          carried the data meanwhile => the run is complete, exit 0
    agent    --SIGKILL--> (no --restart) the plant holds its set point to the end; then exit 2
                          and one line naming it; report.json marked partial

The recorder's death was not noticed (the run went on unrecorded, recover saved 11% of it); the
router's made the launcher exit 2 ("the plant exited with code 0 before the end") although the
data was complete.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from gridswarm.recording.mcap.reader import iter_messages, read_summary
from gridswarm.recording.synthetic import run_pids, wait_for_tick

pytestmark = [pytest.mark.processes, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = """
[run]
system = "ring5"
duration = 3.0
warmup = 0.05
initial = "steady"
ts = 1e-3
[control]
pins = [3]
c_v = 40.0
c_w = 40.0
c_p = 40.0
"""
N_TICKS = 3000


@pytest.fixture
def run(tmp_path, wait_for_line):
    """Start ``gridswarm -v run``; yields (process, out folder, run id, router locator)."""
    scenario = tmp_path / "killed.toml"
    scenario.write_text(SCENARIO)
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "gridswarm.cli", "-v", "run", str(scenario), "--out", str(out),
            "--json", "--no-progress"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        wait_for_line(proc, "router at", timeout=60)
        info = json.loads((out / "router.json").read_text())
        yield proc, out, info["run"], info["locator"]
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=60)


def test_a_killed_recorder_is_replaced_and_the_segments_joined(run, wait_for_line) -> None:
    proc, out, run_id, locator = run
    wait_for_tick(locator, run_id, 1500)  # past its first flushes: run.0.mcap holds data
    os.kill(run_pids(run_id)["recorder"], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr[-3000:]
    assert "recording on into run.1.mcap (its standby takes over)" in stderr
    report = json.loads((out / "report.json").read_text())
    assert report["recording"]["segments"] == ["run.0.mcap", "run.1.mcap"]
    assert "partial" not in report
    summary = read_summary(out / "run.mcap")
    assert summary.finished
    states = [r for r in iter_messages(out / "run.mcap", kinds=["state"]) if r.msg is not None]
    ticks = sorted({r.msg.tick for r in states})
    assert ticks[0] == 0 and ticks[-1] == N_TICKS
    lost = [k for k in range(N_TICKS + 1) if k not in set(ticks)]
    events = [r.msg for r in iter_messages(out / "run.mcap", kinds=["event"])
              if r.msg is not None and r.msg.kind == "lost"]  # fmt: skip
    assert len(events) == 1 and "run.1.mcap" in events[0].text
    # the gap in wall time: the last state the dead recorder flushed to the first of the next
    gap_s = _gap_s(states)
    print(f"\nrecorder killed: {len(lost)} of {N_TICKS + 1} ticks not recorded "
          f"({gap_s:.2f} s of wall time)")
    assert lost == list(range(lost[0], lost[-1] + 1))  # one gap, and nothing else missing
    assert gap_s < 4.0  # up to flush_s (0.25 s) unflushed + detection and the standby's start


def test_a_killed_router_is_restarted_and_the_run_is_complete(run, wait_for_line) -> None:
    proc, out, run_id, locator = run
    wait_for_tick(locator, run_id, 500)
    info = json.loads((out / "router.json").read_text())
    os.kill(info["pid"], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr[-3000:]
    assert "starting it again" in stderr
    report = json.loads((out / "report.json").read_text())
    assert "partial" not in report and report["t_end"] == pytest.approx(N_TICKS * 1e-3)
    ticks = {r.msg.tick for r in iter_messages(out / "run.mcap", kinds=["state"])
             if r.msg is not None}  # fmt: skip
    assert ticks == set(range(N_TICKS + 1))  # the peers' direct links carried everything
    assert not (out / "router.json").exists()


def test_an_agent_that_dies_without_restart_fails_the_run_naming_it(run) -> None:
    proc, out, run_id, locator = run
    wait_for_tick(locator, run_id, 500)
    os.kill(run_pids(run_id)["agent-dg2"], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 2, stderr[-3000:]
    last = stderr.strip().splitlines()[-1]
    assert "agent-dg2 exited with code -9" in last and "--restart" in last
    report = json.loads((out / "report.json").read_text())
    assert report["partial"] is True  # what was recorded is reported, marked partial


def _gap_s(states) -> float:
    """The longest wall-clock gap between consecutive recorded states."""
    times = sorted(r.log_time for r in states)
    return max(b - a for a, b in itertools.pairwise(times)) / 1e9
