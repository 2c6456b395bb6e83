"""Realtime runs: a period the machine cannot hold is refused; a run that ends returns promptly.

::

    gridswarm run (realtime, ts 10 us)    --> calibration: a tick costs far more --> exit 2,
                                              one line with the period it could hold
    gridswarm run ... --force             --> router, recorder, plant, agents (real processes)
                                              --> report.json "deadlines": missed share, p50/p99
    gridswarm run (realtime, 2 s, 5 ms)   --> plant's Clock "end" (recorded at t_end)
                                              --> agents' Stats, recorder, report --> exit
                                              within 3 s of t_end

The bound on the end is measured from the moment the recorder received the plant's Clock
``end`` (its log time in ``run.mcap``) to the exit of the command, so a machine that is slow to
start the run or whose recorder lags during it does not make it fail: only the end is timed.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from gridswarm.recording.mcap.reader import iter_messages

pytestmark = pytest.mark.processes


def _realtime(fast_ring5, path: Path, *, ts: float, duration: float) -> Path:
    fast_ring5(path, duration=duration)
    text = path.read_text().replace("ts = 1e-3", f'ts = {ts!r}\nmode = "realtime"')
    path.write_text(text)
    return path


def test_unholdable_period_is_refused_and_forced(tmp_path, fast_ring5, run_swarm):
    """ts = 10 us: refused (exit 2, one line naming the period it could hold, nothing written);
    with --force it runs and report.json gives the share of set points missed."""
    scenario = _realtime(fast_ring5, tmp_path / "rt10us.toml", ts=1e-5, duration=0.005)
    refused = run_swarm(scenario, tmp_path / "refused")
    assert refused.returncode == 2, refused.stderr
    lines = [ln for ln in refused.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "cannot hold ts = 0.01 ms" in lines[0], refused.stderr
    assert "could hold ts = " in lines[0] and "--force" in lines[0]
    assert not (tmp_path / "refused").exists()

    forced = run_swarm(scenario, tmp_path / "forced", "--force")
    assert forced.returncode == 0, forced.stderr
    written = json.loads((tmp_path / "forced" / "report.json").read_text())
    dl = written["deadlines"]
    assert set(dl) == {"missed", "total", "missed_pct", "late_p50_ms", "late_p99_ms"}
    assert dl["total"] == 5 * 500  # every agent's set point of every tick was due
    assert 0 < dl["missed"] <= dl["total"]
    assert dl["missed_pct"] == pytest.approx(100 * dl["missed"] / dl["total"], rel=1e-3)
    assert dl["missed_pct"] > 1  # nothing here holds 100 kHz
    assert 0 <= dl["late_p50_ms"] <= dl["late_p99_ms"]
    assert forced.report["deadlines"] == dl


def test_realtime_run_returns_within_3_s_of_its_end(tmp_path, fast_ring5, launch,
                                                    run_processes):
    """A 2 s realtime run at 5 ms: the command exits within 3 s of the plant's end, and every
    process's final Stats is in the recording."""
    scenario = _realtime(fast_ring5, tmp_path / "rt2s.toml", ts=5e-3, duration=2.0)
    out = tmp_path / "run"
    try:
        with launch(scenario, out) as proc:
            stdout, stderr = proc.communicate(timeout=240)
            exited = time.time()
        assert proc.returncode == 0, stderr
        report = json.loads(stdout.splitlines()[-1])
        end = [r for r in iter_messages(out / "run.mcap", kinds=("clock",))
               if r.msg is not None and r.msg.phase == "end"]
        assert len(end) == 1
        stats = {str(r.msg.sender) for r in iter_messages(out / "run.mcap", kinds=("stats",))
                 if r.msg is not None}
        assert stats == {"plant/main", *(f"agent/dg{i}" for i in range(1, 6))}
        assert report["recording"]["stats_missing"] == []
        took = exited - end[0].log_time / 1e9
        assert took < 3.0, f"the command returned {took:.2f} s after the plant's end"
    finally:
        run_processes.end_leftovers(out)
