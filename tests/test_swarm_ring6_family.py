"""A lockstep swarm run of a family system (``ring:6``, a one-way small-world graph) computes
what ``gridswarm simulate`` computes, to the last digit.

::

    bus1 - bus2 - bus3 - bus4 - bus5 - bus6 - bus1      (ring:6, the plant)
    plant --state k--> agent i --setpoint k--> plant     (six agent processes)
    agent j --consensus k--> agent i                     (small-world, k = 2, one way, seed 4)

The plant server builds nothing from the name: the launcher sends it the resolved system, and
the agents, keys and messages need nothing of N = 4 or 5.
"""

from __future__ import annotations

import numpy as np
import pytest

from gridswarm.experiment.engine import simulate
from gridswarm.experiment.scenario import load_scenario
from gridswarm.recording.readback import read_trajectory

pytestmark = pytest.mark.processes

SCENARIO = """\
[run]
system = "ring:6"
duration = 0.06
warmup = 0.0
initial = "steady"
ts = 1e-3

[control]
pins = [1, 4]
graph = { kind = "small-world", k = 4, p = 0.3, seed = 4, directed = true }
c_v = 40.0
c_w = 40.0
c_p = 40.0
"""


@pytest.fixture(scope="module")
def ring6_run(tmp_path_factory, run_swarm):
    """One lockstep run of the ring:6 swarm; yields (scenario path, finished run)."""
    root = tmp_path_factory.mktemp("ring6")
    scenario = root / "ring6.toml"
    scenario.write_text(SCENARIO)
    done = run_swarm(scenario, root / "run")
    yield scenario, done


def test_ring6_swarm_equals_simulate_to_the_last_digit(ring6_run):
    scenario, done = ring6_run
    assert done.returncode == 0, done.stderr
    reference = simulate(load_scenario(scenario)).traj
    recorded = read_trajectory(done.out / "run.mcap")
    assert recorded.v_od.shape == reference.v_od.shape and reference.v_od.shape[1] == 6
    for name in ("t", "v_od", "omega", "p", "q"):
        assert np.array_equal(getattr(recorded, name), getattr(reference, name)), name
    assert set(done.report["dg"]) == {f"DG{i}" for i in range(1, 7)}
