"""A run outside the stable control period diverges, and both engines end it the same way.

::

    ring5, DG3 pinned, the paper's gains (c = 400), ts = 5 ms (ts_max is about 1 ms)
      |
      +-- gridswarm simulate --> exit 3, one line "diverged at t = ... s: DGi ...",
      |                          report.json "diverged": {t, dg, quantity, value}
      +-- gridswarm run (lockstep swarm) --> exit 3, the same line and the same record,
                                             every process ended

    Simulator.advance from a wild state --> DivergedError after a bounded number of substeps

The check lives in the plant model (:meth:`plant.model.Simulator.advance`), which both engines
call tick by tick, so the record is the same bit for bit. The bounds "ends within 10 s" of the
issue are generous timeouts here that fail the test, not timed assertions.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plant import _rosenbrock
from plant.exceptions import DivergedError, StepLimitError
from plant.model import ENVELOPE_V_PU, HOLD_S, Simulator
from plant.systems import ring5

ROOT = Path(__file__).resolve().parents[1]

UNSTABLE = """\
[run]
system = "ring5"
duration = 1.5
warmup = 0.0
initial = "steady"
ts = 5e-3
seed = 0

[control]
secondary = true
pins = [3]
g = 0.2
c_v = 400.0
c_w = 400.0
c_p = 400.0
"""
"""The paper's ring with its gains at a control period five times too long: the discrete loop
is unstable and the plant leaves its envelope within a few tens of milliseconds."""

TIMEOUT_S = 60.0
"""Wall seconds a diverging command gets to end (the issue asks for 10 s; a loaded machine)."""


@pytest.fixture
def unstable(tmp_path: Path) -> Path:
    path = tmp_path / "unstable.toml"
    path.write_text(UNSTABLE)
    return path


def _simulate(scenario: Path, out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gridswarm.cli", "simulate", str(scenario), "--out", str(out),
         "--json"], capture_output=True, text=True, cwd=ROOT, timeout=TIMEOUT_S,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip


def _diverged_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("diverged at t = ")]


@pytest.mark.slow
def test_simulate_of_an_unstable_period_ends_with_exit_3_and_the_record(unstable, tmp_path):
    done = _simulate(unstable, tmp_path / "sim")
    assert done.returncode == 3, done.stderr
    assert "Traceback" not in done.stderr
    report = json.loads((tmp_path / "sim" / "report.json").read_text())
    rec = report["diverged"]
    assert set(rec) == {"t", "dg", "quantity", "value"}
    assert 0.0 < rec["t"] < 1.5 and rec["dg"] in {f"DG{i}" for i in range(1, 6)}
    assert rec["quantity"] in ("v_od", "omega", "step", "state")
    [line] = _diverged_lines(done.stderr)
    assert line.startswith(f"diverged at t = {rec['t']:.3f}".rstrip("0")) and rec["dg"] in line
    assert report["t_end"] < rec["t"]  # the trajectory ends at the last tick measured
    assert json.loads(done.stdout.splitlines()[-1])["diverged"] == rec


@pytest.mark.slow
@pytest.mark.processes
def test_lockstep_run_diverges_like_simulate_and_leaves_nothing_running(
    unstable, tmp_path, run_swarm, run_processes
):
    sim = _simulate(unstable, tmp_path / "sim")
    assert sim.returncode == 3, sim.stderr
    want = json.loads((tmp_path / "sim" / "report.json").read_text())
    out = tmp_path / "run"
    done = run_swarm(unstable, out, timeout=TIMEOUT_S)
    assert done.returncode == 3, done.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["diverged"] == want["diverged"]
    assert _diverged_lines(done.stderr) == _diverged_lines(sim.stderr)
    assert not report.get("partial")
    # every state measured up to then is in the recording, the same as simulate's
    assert report["t_end"] == want["t_end"] and report["dg"] == want["dg"]
    assert run_processes.of(report["run"]) == [] and run_processes.of(str(out)) == []
    assert not (out / "router.json").exists()


def test_a_stable_run_reports_no_divergence(tmp_path):
    from gridswarm.experiment.engine import sim_report, simulate
    from gridswarm.experiment.events import exit_code
    from gridswarm.experiment.scenario import load_scenario

    path = tmp_path / "stable.toml"
    path.write_text(UNSTABLE.replace("ts = 5e-3", "ts = 5e-4").replace("1.5", "0.05"))
    exp = load_scenario(path)
    result = simulate(exp)
    report = sim_report(exp, result, run="r", scenario=str(path))
    assert result.diverged is None and report["diverged"] is None and exit_code(report) == 0


def _substeps(sim: Simulator) -> int:
    ros = sim._engine.ros
    return ros.n_steps + ros.n_rejected


def _advance_bounded(sim: Simulator, ts: float, n: int) -> None:
    """``n`` periods, each within the integrator's budget of substeps (or until one raises)."""
    for _ in range(n):
        before = _substeps(sim)
        try:
            sim.advance(ts)
        finally:
            assert _substeps(sim) - before <= _rosenbrock.MAX_SUBSTEPS


def test_a_wild_state_costs_a_bounded_number_of_substeps_and_a_brief_one_is_no_divergence():
    """Every state 40 times its size (output voltages near 15 kV): the droop-controlled plant
    returns inside its envelope sooner than the hold time, so it has not diverged; each period
    stays within the integrator's budget."""
    sim = Simulator(ring5())
    sim.initialise("steady", warmup=0.0)
    sim._engine.yf = sim._engine.yf * 40.0
    assert np.max(np.abs(sim.measure().v_od)) > 3 * 380.0
    _advance_bounded(sim, 5e-4, 100)
    assert sim.diverged is None and np.max(np.abs(sim.measure().v_od)) < 1.1 * 380.0


def test_set_points_far_outside_diverge_within_the_hold_time_at_a_bounded_cost():
    """A wild state held there by set points 30 times nominal: declared diverged once it has
    stayed out for the hold time (or sooner, when the integrator cannot follow it), each
    period within the integrator's budget."""
    sim = Simulator(ring5())
    sim.initialise("steady", warmup=0.0)
    sim._engine.yf = sim._engine.yf * 40.0
    omega_n, v_n = sim.nominal_setpoints()
    sim.set_setpoints(omega_n, 30.0 * v_n)
    ts = 5e-4
    with pytest.raises(DivergedError) as caught:
        _advance_bounded(sim, ts, 100)
    div = caught.value.divergence
    assert div == sim.diverged and 0.0 < div.t <= HOLD_S + 3 * ts
    if div.quantity == "v_od":  # out for the hold time, or the integrator gave up first
        assert div.t >= HOLD_S and abs(div.value) > ENVELOPE_V_PU * 380.0
    else:
        assert div.quantity == "step" and div.value < ts
    assert str(caught.value).startswith(f"diverged at t = {div.t:.3f}".rstrip("0"))
    with pytest.raises(DivergedError):  # and it stays diverged
        sim.advance(ts)


def test_the_integrator_spends_its_budget_and_says_so():
    """``y' = y^2`` from 1 blows up at t = 1: a step of 2 s cannot be followed."""
    ros = _rosenbrock.Ros2(lambda y: y * y, lambda y: np.diag(2.0 * y), rtol=1e-6,
                           atol=1e-9, chunk=2.0, max_substeps=300)  # fmt: skip
    with pytest.raises(StepLimitError) as caught:
        ros.advance(np.array([1.0]), 2.0)
    assert ros.n_steps + ros.n_rejected <= 300
    assert 0.0 < caught.value.h < 1e-3
