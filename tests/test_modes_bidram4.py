"""Predicted against simulated small-signal rates on the 4-bus system of Bidram et al. (Case 3).

    DG1 <-> DG2 --> DG3 --> DG4        pins: DG1 | DG2 | DG1 with c_v = 100

From the islanded steady state every load steps up 1%; ``simulate``'s voltage and frequency
rates (envelope from 1% to 0.1% of the response's peak) are within 10% of the modes' prediction.
"""

from __future__ import annotations

import pytest

from gridswarm.analysis.loop_modes import analyse, step_rates
from gridswarm.experiment.scenario import load_scenario


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["scenarios/bidram4_pin1.toml", "scenarios/bidram4_pin2.toml",
                                      "scenarios/bidram4_pin1_cv100.toml"])
def test_predicted_rates_match_simulate(scenario):
    exp = load_scenario(scenario)
    ana = analyse(exp)
    assert ana.stable
    rate_v, rate_f = step_rates(exp)
    assert ana.rate_v == pytest.approx(rate_v, rel=0.10)
    assert ana.rate_f == pytest.approx(rate_f, rel=0.10)
