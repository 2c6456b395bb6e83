"""The predicted largest stable control period against simulate, on the paper's Case 1.

    ring5, pins DG1, DG3:   ts = 0.9 ts_max  ->  converges
                            ts = 1.1 ts_max  ->  diverges (error grows past islanding's)

                            delay = 0.9 delay_max on every consensus link -> converges
                            delay = 1.1 delay_max                         -> diverges

ts_max and delay_max come from bisection on the spectral radius of the sampled loop
(``gridswarm modes``); ``simulate`` applies the delay with the swarm's own link model.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from gridswarm.analysis.limits import limits, spectral_radius
from gridswarm.analysis.loop_modes import step_experiments
from gridswarm.analysis.sampled_loop import operating_point
from gridswarm.experiment.engine import simulate
from gridswarm.experiment.scenario import load_scenario
from plant.exceptions import IntegrationError

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "scenarios/ring5_pin13.toml"


@pytest.fixture(scope="module")
def case():
    exp = load_scenario(SCENARIO)
    point = operating_point(exp)
    return exp, limits(exp, point)


def _errors(exp, ts: float, duration: float) -> tuple[float, float]:
    """|v_od - V_ref| (V) at islanding and its largest value over the last 0.3 s of a run of
    ``duration`` (inf if the plant blew up)."""
    base, _ = step_experiments(exp, t_step=duration - 0.1, after=0.1, ts=ts)
    try:
        result = simulate(base)
    except IntegrationError:
        return np.nan, np.inf
    if result.diverged is not None:  # it left the plant's envelope before the end
        return np.nan, np.inf
    traj = result.traj
    err = np.abs(traj.v_od - traj.v_ref).max(axis=1)
    late = err[traj.t >= duration - 0.3]
    return float(err[0]), float(late.max()) if np.all(np.isfinite(late)) else np.inf


@pytest.mark.slow
def test_below_ts_max_converges_above_diverges(case):
    exp, lim = case
    assert lim.ts_max is not None and exp.gains.ts < lim.ts_max
    first, late = _errors(exp, 0.9 * lim.ts_max, 1.2)
    assert late < 1e-4 * first  # about 8 V at islanding
    first, late = _errors(exp, 1.1 * lim.ts_max, 0.35)  # short: a blow-up is slow to integrate
    assert not late < 2.0 * first


def test_limits_bracket_the_spectral_radius(case):
    exp, lim = case
    point = operating_point(exp)
    g = exp.gains

    def radius(**kw):
        gains = kw.pop("gains", g)
        return spectral_radius(exp, point, gains=gains, **kw)

    assert radius(gains=dataclasses.replace(g, ts=0.999 * lim.ts_max)) < 1.0
    assert radius(gains=dataclasses.replace(g, ts=1.001 * lim.ts_max)) > 1.0
    d = round(lim.delay_max / g.ts - 0.5)  # the largest stable number of ticks
    assert radius(delay_ticks=d) < 1.0 < radius(delay_ticks=d + 1)
    dp = round(lim.delay_max_plant / g.ts - 0.5)
    assert radius(meas_ticks=dp) < 1.0 < radius(meas_ticks=dp + 1)
    for name, c_max in lim.gain_max.items():
        assert c_max is not None and c_max > getattr(g, name)
        assert radius(gains=dataclasses.replace(g, **{name: 0.999 * c_max})) < 1.0
        assert radius(gains=dataclasses.replace(g, **{name: 1.001 * c_max})) > 1.0


def _delayed(tmp_path, delay: float, duration: float):
    """ring5_pin13 with every consensus link ``delay`` s late, run for ``duration`` s."""
    text = (ROOT / SCENARIO).read_text().replace("duration = 1.5", f"duration = {duration}")
    text += f'\n[[link]]\nfrom = "*"\nto = "*"\ndelay = {delay!r}\n'
    path = tmp_path / f"delay{delay:.6f}.toml"
    path.write_text(text)
    return load_scenario(path)


def _late_error(exp) -> tuple[float, float]:
    """|v_od - V_ref| (V) at islanding and its largest value over the last 0.2 s."""
    try:
        result = simulate(exp)
    except IntegrationError:
        return np.nan, np.inf
    if result.diverged is not None:  # it left the plant's envelope before the end
        return np.nan, np.inf
    traj = result.traj
    err = np.abs(traj.v_od - traj.v_ref).max(axis=1)
    late = err[traj.t >= traj.t[-1] - 0.2]
    return float(err[0]), float(late.max()) if np.all(np.isfinite(late)) else np.inf


@pytest.mark.slow
def test_below_delay_max_converges_above_diverges(case, tmp_path):
    """The same for a uniform delay on every consensus link, now that simulate applies it."""
    _, lim = case
    assert lim.delay_max is not None
    first, late = _late_error(_delayed(tmp_path, 0.9 * lim.delay_max, 1.5))
    assert late < 0.05 * first  # close to the limit it settles slowly: 0.08 V of 7.9 V here
    first, late = _late_error(_delayed(tmp_path, 1.1 * lim.delay_max, 0.6))
    assert not late < first
