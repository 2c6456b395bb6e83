"""Our model against the figures printed in the paper (Talebi et al., Section V).

::

    scenarios/ring5_pin3, ring5_pin13 (Case 1), bidram4_pin1, bidram4_pin2 (Case 3)
        --simulate--> report --(model - paper) / paper--> within the tolerance it meets today

This is a comparison, not a specification: the model's own numbers are pinned exactly by
``tests/test_simulate_golden.py``; here each of the paper's figures is listed with the relative
deviation our averaged dq plant shows from it, and the test holds each deviation to the band
it meets today (the measured deviation rounded up to the next 1%), so a change of the model
that moves away from the paper is noticed even when it is intended.

Where they agree: Case 1 with DG3 pinned, both rates within 7%; Case 3's frequency settling
with DG1 pinned within 4%. Where they do not: the paper's Case 1 frequency rate with two pins
(26 1/s) is twice ours (13.0 1/s: a second pin speeds our frequency up only from 11.8 1/s,
while the voltage rate doubles), and its Case 3 voltage settling times (0.51 s, 0.43 s) are about
three times ours (0.146 s, 0.144 s). The paper's system data for Case 3 is that of Bidram et
al. and its plots are read off a figure; what the two agree on in every case is the order:
pinning DG2 settles Case 3 faster than pinning DG1, and two pins settle Case 1's voltage faster
than one (see docs/architecture.md, "Time and the reference run").
"""

from __future__ import annotations

from pathlib import Path

import pytest

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"

PAPER = [
    # scenario, report key, the paper's figure, deviation met today (|model - paper| / paper)
    ("ring5_pin3", "rate_v", 14.37, 0.07),  # measured 15.25, +6.1%
    ("ring5_pin3", "rate_f", 11.5, 0.03),  # 11.82, +2.8%
    ("ring5_pin13", "rate_v", 26.7, 0.15),  # 30.60, +14.6%
    ("ring5_pin13", "rate_f", 26.0, 0.50),  # 13.05, -49.8%
    ("bidram4_pin1", "t_settle_v", 0.51, 0.72),  # 0.1465, -71.3%
    ("bidram4_pin1", "t_settle_f", 0.36, 0.04),  # 0.346, -3.9%
    ("bidram4_pin2", "t_settle_v", 0.43, 0.67),  # 0.144, -66.5%
    ("bidram4_pin2", "t_settle_f", 0.25, 0.35),  # 0.335, +34.0%
]
"""The paper's Section V figures that a shipped scenario reproduces, with the band each meets."""


@pytest.fixture(scope="module")
def reports() -> dict[str, dict]:
    from gridswarm.experiment.engine import simulate
    from gridswarm.experiment.metrics import build_report
    from gridswarm.experiment.scenario import load_scenario

    found = {}
    for name in sorted({row[0] for row in PAPER}):
        exp = load_scenario(SCENARIOS / f"{name}.toml")
        result = simulate(exp)
        found[name] = build_report(result.traj, run=name, scenario=name, pins=exp.pins,
                                   wall_s=result.wall_s)  # fmt: skip
    return found


@pytest.mark.parametrize(("name", "key", "paper", "band"), PAPER,
                         ids=[f"{r[0]}-{r[1]}" for r in PAPER])  # fmt: skip
def test_deviation_from_the_paper_stays_in_its_band(reports, name, key, paper, band) -> None:
    model = reports[name][key]
    assert model is not None, f"{name}: {key} did not settle"
    assert abs(model - paper) / paper <= band, f"{name} {key}: model {model:.4g}, paper {paper}"


def test_the_order_of_the_pinning_choices_is_the_papers(reports) -> None:
    one, two = reports["ring5_pin3"], reports["ring5_pin13"]
    assert two["rate_v"] > one["rate_v"]  # paper: 26.7 > 14.37
    pin1, pin2 = reports["bidram4_pin1"], reports["bidram4_pin2"]
    assert pin2["t_settle_v"] < pin1["t_settle_v"]  # paper: 0.43 < 0.51
    assert pin2["t_settle_f"] < pin1["t_settle_f"]  # paper: 0.25 < 0.36
    assert all(r["relay_violations"] == [] for r in reports.values())
