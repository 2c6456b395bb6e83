"""Both links into DG5 of ring5 cut for the whole run: DG5 loses the reference, in both engines.

::

    DG1 --x--> DG5 <--x-- DG4        ([[link]] cut = [[0, 100]] on 1->5 and 4->5)
     ^                    ^
    ...  DG3 (pinned) ...

DG5 hears no neighbour: it keeps its own primary droop voltage while the others reach the
reference. ``reference_lost`` names exactly DG5 (the selector's reachability on the graph in
force at the end) in ``simulate`` and in a lockstep swarm run, and DG5's final voltage error is
many times every other DG's.
"""

from __future__ import annotations

import json

import pytest

from gridswarm.run.simulate import main as simulate_main

pytestmark = pytest.mark.processes

SCENARIO = """
[run]
system = "ring5"
duration = 0.6
warmup = 0.5
initial = "steady"

[control]
pins = [3]

[[link]]
from = 1
to = 5
cut = [[0.0, 100.0]]

[[link]]
from = 4
to = 5
cut = [[0.0, 100.0]]
"""


@pytest.fixture(scope="module")
def reports(tmp_path_factory, launch):
    """The report of ``simulate`` and of a lockstep ``run`` of the scenario."""
    root = tmp_path_factory.mktemp("cut5")
    scenario = root / "ring5_cut_dg5.toml"
    scenario.write_text(SCENARIO)
    sim = simulate_main(scenario, out=root / "sim")
    with launch(scenario, root / "run") as proc:
        stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    yield {"simulate": sim, "run": json.loads(stdout.splitlines()[-1])}


@pytest.mark.parametrize("engine", ["simulate", "run"])
def test_dg5_loses_the_reference(reports, engine):
    report = reports[engine]
    assert report["reference_lost"] == [5]
    err = {dg: e["v"] for dg, e in report["reference_error"].items()}
    others = max(v for dg, v in err.items() if dg != "DG5")
    assert err["DG5"] > 100 * others
    cuts = [(e["kind"], e["link"]) for e in report["events"] if e["kind"] == "cut"]
    assert sorted(cuts) == [("cut", "1->5"), ("cut", "4->5")]


def test_both_engines_agree(reports):
    sim, run = reports["simulate"], reports["run"]
    assert sim["reference_error"] == run["reference_error"]
    assert sim["events"] == run["events"]
    assert sim["messages"]["links"] == run["messages"]["links"]
    assert run["messages"]["links"]["1->5"]["dropped"] == run["messages"]["links"]["1->5"][
        "received"] > 0
