"""``gridswarm modes`` at the edges: the smallest control periods, an unstable loop.

    scenario (ts = 1e-4 | 1e-5 | 1e-6 s, or c = 1e9) --modes--> rates, limits, notes
                                                        |
       the response followed for a time in seconds -----+  (bounded in ticks, a note if cut)
       limit searches bounded in evaluations and size --+  (each says why it stopped)
       an unstable loop -------------------------------- no rate, the growing mode named

The rates are the loop's, not the sampling's: the same at 1e-4, 1e-5 and 1e-6 s within 5% (the
sampled loop itself moves a little with ts: rate_v 20.5 1/s at 1e-4 s, 21.2 at 1e-6 s). The
full limit search at 1e-6 s, which took more than 120 s and 1 GB before, runs as a child under
a generous timeout.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gridswarm.analysis.limits as stability
from gridswarm.analysis.loop_modes import analyse, horizon
from gridswarm.analysis.sampled_loop import operating_point
from gridswarm.cli import main as gridswarm
from gridswarm.experiment.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
BASE = (ROOT / "scenarios" / "bidram4_pin1.toml").read_text()


def _scenario(tmp_path: Path, ts: float | None = None, control: str = "") -> Path:
    text = BASE.replace("warmup = 1.0", "warmup = 1.0" + (f"\nts = {ts!r}" if ts else ""))
    text = text.replace("pins = [1]", "pins = [1]" + control)
    path = tmp_path / f"b_{ts}_{len(control)}.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def rates_at_1e4(tmp_path_factory):
    ana = analyse(load_scenario(_scenario(tmp_path_factory.mktemp("ref"), 1e-4)))
    assert ana.stable and ana.rate_v and ana.rate_f
    return ana.rate_v, ana.rate_f


@pytest.mark.parametrize("ts", [1e-5, 1e-6])
def test_rates_do_not_depend_on_the_period(tmp_path, rates_at_1e4, ts):
    """At 1e-5 s the fixed 40 000-tick horizon gave rate_f 41 (10 at 1e-4); at 1e-6 no rate."""
    ana = analyse(load_scenario(_scenario(tmp_path, ts)))
    assert ana.stable and ana.notes == ()
    assert ana.rate_v == pytest.approx(rates_at_1e4[0], rel=0.05)
    assert ana.rate_f == pytest.approx(rates_at_1e4[1], rel=0.05)


def test_horizon_is_a_time_and_says_when_its_bound_binds():
    slow = np.array([np.exp(-10.0 * 1e-6)])  # a 10 1/s mode at 1 us
    ticks, note = horizon(slow, 1e-6)
    assert note == "" and ticks * 1e-6 == pytest.approx(1.3 * np.log(1e5) / 10.0, rel=1e-4)
    assert horizon(np.array([np.exp(-10.0 * 1e-4)]), 1e-4)[0] * 1e-4 == pytest.approx(
        ticks * 1e-6, rel=1e-3)  # the same time at 100 us
    ticks, note = horizon(slow, 1e-6, max_ticks=100_000)
    assert ticks == 100_000 and "tick bound" in note and "rate 10 1/s" in note
    ticks, note = horizon(slow, 1e-6, max_s=0.5)
    assert ticks == 500_000 and "time bound" in note


def test_unstable_loop_has_no_rate(tmp_path, capsys):
    """c = 1e9: "stable: NO (radius 1.1e6)" came with a frequency rate of 10.02."""
    path = _scenario(tmp_path, control="\nc_v = 1e9\nc_w = 1e9")
    assert gridswarm(["modes", str(path), "--no-limits", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["stable"] is False and d["radius"] > 1.0
    assert d["rate_v"] is None and d["rate_f"] is None
    assert any("unstable" in n and "no rate" in n for n in d["notes"])
    assert gridswarm(["modes", str(path), "--no-limits"]) == 0
    out = capsys.readouterr().out
    assert "stable: NO" in out and "no rate" in out and "predicted rate" not in out


def test_unstable_loop_limits_say_why_none(tmp_path):
    exp = load_scenario(_scenario(tmp_path, control="\nc_v = 1e9\nc_w = 1e9"))
    lim = stability.limits(exp, operating_point(exp))
    assert lim.ts_max is None and lim.delay_max is None and set(lim.gain_max.values()) == {None}
    assert set(lim.notes) == {"ts", "delay", "delay_plant", "c_v", "c_w", "c_p"}
    assert "unstable at every period" in lim.notes["ts"]


def test_delay_search_stops_at_the_size_bound_and_says_so(tmp_path, monkeypatch):
    """At 1e-5 s, control.stale_after is 4999 ticks: a loop of 60 000 states if searched."""
    monkeypatch.setattr(stability, "MAX_STATES", 300)
    exp = load_scenario(_scenario(tmp_path, 1e-5))
    sizes = []
    real = stability.closed_loop

    def spy(plant, spec):
        f, names = real(plant, spec)
        sizes.append(f.shape[0])
        return f, names

    monkeypatch.setattr(stability, "closed_loop", spy)
    lim = stability.limits(exp, operating_point(exp))
    assert max(sizes) <= 300
    assert lim.delay_max is None and lim.delay_max_plant is None
    for key in ("delay", "delay_plant"):
        assert "300 states" in lim.notes[key] and "search stopped" in lim.notes[key]
        assert lim.searched[key] < exp.scenario.control.stale_after
    assert lim.ts_max is not None and lim.ts_max > exp.gains.ts  # the rest is still found


def test_bisection_is_bounded_in_evaluations():
    calls = []

    def ok(x: float) -> bool:  # a limit bisection can never pin down to rel 1e-30
        calls.append(x)
        return x < 3.0

    assert stability._bisect(ok, 1.0, 1e3, rel=1e-30) == pytest.approx(3.0)
    assert len(calls) <= stability.MAX_EVALS


@pytest.mark.slow
def test_modes_at_the_smallest_period_ends_and_says_why(tmp_path, rates_at_1e4):
    """ts = 1e-6 s (the allowed minimum), limits included: it ran past 120 s and 1 GB."""
    path = _scenario(tmp_path, 1e-6)
    proc = subprocess.run([sys.executable, "-m", "gridswarm.cli", "modes", str(path), "--json"],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    assert d["rate_f"] == pytest.approx(rates_at_1e4[1], rel=0.05)
    assert d["ts_max"] is not None and d["ts_max"] > 1e3 * d["ts"]  # searched past 1000 ts
    assert "states" in d["limit_notes"]["delay"]


def test_modes_plot_on_a_read_only_disk(tmp_path, readonly_disk):
    proc = subprocess.run([sys.executable, "-m", "gridswarm.cli", "modes",
                           str(ROOT / "scenarios" / "bidram4_pin1.toml"), "--no-limits",
                           "--plot", str(readonly_disk / "run")],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "read-only file system (EROFS)" in proc.stderr
    assert str(readonly_disk / "run") in proc.stderr


def test_modes_plot_on_a_full_disk_leaves_no_image(tmp_path, small_disk, capsys):
    _fill(small_disk)
    code = gridswarm(["modes", str(ROOT / "scenarios" / "bidram4_pin1.toml"), "--no-limits",
                      "--plot", str(small_disk)])
    err = capsys.readouterr().err
    assert code == 2 and "modes.png: no space left on device (ENOSPC)" in err
    assert sorted(p.name for p in small_disk.iterdir()) == ["fill"]


def _fill(disk: Path) -> None:
    """Leave 8 kB free on the small disk."""
    st = os.statvfs(disk)
    (disk / "fill").write_bytes(b"\0" * (st.f_bavail * st.f_frsize - 8192))
