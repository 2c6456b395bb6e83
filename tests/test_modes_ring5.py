"""Predicted against simulated small-signal rates on the paper's 5-bus system (Case 1).

    DG1 <-> DG2 <-> DG3 <-> DG4        pins: DG3 | DG1, DG3 | DG2, DG4
     \\                      |           variants: c_p = 200, ts = 0.4 ms
      `------> DG5 <--------'

From the islanded steady state every load steps up 1%; ``simulate``'s voltage and frequency
rates (the decay of the response's envelope from 1% to 0.1% of its peak, the plant's integrator
at rtol 1e-6) are within 10% of what the sampled loop's modes predict.
"""

from __future__ import annotations

import dataclasses

import pytest

from gridswarm.analysis.loop_modes import analyse, step_rates
from gridswarm.experiment.scenario import load_scenario

CASES = {
    "pin3": ("scenarios/ring5_pin3.toml", {}),
    "pin13": ("scenarios/ring5_pin13.toml", {}),
    "pin24": ("scenarios/ring5_pin13.toml", {"pins": (2, 4)}),
    "pin13_cp200": ("scenarios/ring5_pin13.toml", {"c_p": 200.0}),
    "pin3_ts0.4ms": ("scenarios/ring5_pin3.toml", {"ts": 4e-4}),
}


def variant(path: str, changes: dict):
    """The scenario with pins, a gain or ts changed."""
    exp = load_scenario(path)
    changes = dict(changes)
    if "pins" in changes:
        exp = dataclasses.replace(exp, pins=changes.pop("pins"))
    return dataclasses.replace(exp, gains=dataclasses.replace(exp.gains, **changes))


def check(exp) -> None:
    ana = analyse(exp)
    assert ana.stable
    rate_v, rate_f = step_rates(exp, ts=exp.gains.ts)
    assert ana.rate_v == pytest.approx(rate_v, rel=0.10)
    assert ana.rate_f == pytest.approx(rate_f, rel=0.10)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CASES))
def test_predicted_rates_match_simulate(name):
    check(variant(*CASES[name]))
