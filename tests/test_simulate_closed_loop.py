"""`gridswarm simulate` on the paper's 5-bus case: plant and control law in one process.

::

    DG1 <-> DG2 <-> DG3 <-> DG4        communication (DG j -> DG i)
     \\                      /
      `-----> DG5 <--------'           DG3 pinned (g = 0.2), c = 400

    warm-up (primary droop from rest) | t = 0 islanding, secondary on -> references restored

The closed loop must return every DG to the references, share active power in proportion to
1/mP and stay inside the relay limits. Its exact figures are pinned in
``tests/test_simulate_golden.py``; how they compare with the paper's (Section V, Case 1: 14.37 1/s
voltage, 11.5 1/s frequency pinning DG3) is ``tests/test_paper_figures.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gridswarm.cli import main as cli
from gridswarm.experiment.engine import simulate
from gridswarm.experiment.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


@pytest.fixture(scope="module")
def pin3():
    return simulate(load_scenario(SCENARIOS / "ring5_pin3.toml"))


def test_references_restored(pin3):
    traj = pin3.traj
    assert np.abs(traj.v_od[-1] - traj.v_ref).max() < 0.05
    assert np.abs(traj.omega[-1] - traj.omega_ref).max() < 1e-3
    # at islanding the droop had left every DG off the references
    assert np.abs(traj.v_od[0] - traj.v_ref).min() > 1.0
    assert np.abs(traj.omega[0] - traj.omega_ref).min() > 0.1


def test_power_shared_in_proportion_to_droop(pin3):
    traj = pin3.traj
    shares = traj.mp * traj.p[-1]
    assert np.ptp(shares) < 1e-4 * shares.mean()
    assert traj.p[-1, 2] < traj.p[-1, 0]  # Type II DG3 (larger mP) carries less than DG1


def test_inside_the_relay_limits(pin3):
    from gridswarm.experiment.metrics import build_report

    report = build_report(pin3.traj, run="r", scenario="s", pins=[3], wall_s=pin3.wall_s)
    assert report["relay_violations"] == []
    assert report["rate_v"] > 0 and report["rate_f"] > 0


def test_two_pins_settle_voltage_faster(pin3):
    two = simulate(load_scenario(SCENARIOS / "ring5_pin13.toml"))
    from gridswarm.experiment.metrics import build_report

    one = build_report(pin3.traj, run="a", scenario="s", pins=[3], wall_s=1.0)
    both = build_report(two.traj, run="b", scenario="s", pins=[1, 3], wall_s=1.0)
    assert both["t_settle_v"] < 0.7 * one["t_settle_v"]


def test_load_step_fires_at_its_time(tmp_path):
    exp = load_scenario(SCENARIOS / "ring5_case2_load.toml")
    traj = simulate(exp).traj
    k_on = int(np.searchsorted(traj.t, 0.6 - 1e-9))
    before = traj.p[k_on - 5 : k_on].sum(axis=1)
    after = traj.p[k_on + 200 : k_on + 210].sum(axis=1)
    assert after.mean() - before.mean() == pytest.approx(12000.0, rel=0.15)
    assert [(round(ev.t, 4), ev.kind) for ev in traj.events] == [(0.6, "load"), (1.2, "load")]
    # the step is not felt before it happens
    assert np.ptp(traj.p[k_on - 50 : k_on].sum(axis=1)) < 100.0


def test_trip_leaves_the_rest_running(tmp_path):
    path = tmp_path / "trip.toml"
    path.write_text(
        '[run]\nsystem = "ring5"\nduration = 0.5\n[control]\npins = [1, 3]\n'
        '[[event]]\nt = 0.2\nkind = "dg_trip"\ndg = 5\n'
    )
    traj = simulate(load_scenario(path)).traj
    assert traj.tripped is not None and traj.tripped[-1].tolist() == [False] * 4 + [True]
    alive = traj.p[-1, :4]
    assert (alive > 1000.0).all()
    assert np.abs(traj.omega[-1, :4] - traj.omega_ref).max() < 0.05


def test_cli_writes_report_and_plots(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli(["simulate", str(SCENARIOS / "bidram4_pin2.toml"), "--out", str(out), "--json",
                "--plots"]) == 0  # fmt: skip
    printed = json.loads(capsys.readouterr().out)
    stored = json.loads((out / "report.json").read_text())
    assert printed == stored
    for key in ("run", "scenario", "pins", "t_end", "wall_s", "rtf", "dg", "t_settle_v",
                "t_settle_f", "rate_v", "rate_f", "sharing_error", "relay_violations"):
        assert key in stored
    assert set(stored["dg"]) == {"DG1", "DG2", "DG3", "DG4"}
    assert stored["pins"] == [2]
    for name in ("voltage", "frequency", "active_power", "reactive_power"):
        assert (out / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "run.rrd").stat().st_size > 0
    # a second run into the same folder is refused without --force, and leaves the first alone
    assert cli(["simulate", str(SCENARIOS / "bidram4_pin1.toml"), "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert json.loads((out / "report.json").read_text()) == stored


def test_cli_draws_plots_only_when_asked(tmp_path, capsys):
    """Without ``--plots``: the report and the recording, no PNG (a command in about a second)."""
    scenario = tmp_path / "short.toml"
    scenario.write_text('[run]\nsystem = "ring5"\nduration = 0.05\ninitial = "steady"\n'
                        "[control]\npins = [3]\n")
    out = tmp_path / "run"
    assert cli(["simulate", str(scenario), "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads((out / "report.json").read_text())
    assert (out / "run.rrd").stat().st_size > 0
    assert sorted(p.name for p in out.iterdir()) == ["report.json", "run.rrd"]
