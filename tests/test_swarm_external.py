"""An agent that joins from elsewhere: the launcher starts all but DG2's agent and waits for it.

::

    gridswarm run --external 2:  router, recorder, plant, agents 1, 3, 4, 5
                                 "waiting for DG2's agent to join: gridswarm agent ..."
    elsewhere:                   gridswarm agent --run RUN --dg 2 --connect ROUTER --bus-mode client
                                 -> its token is seen, the run starts

Started from the line the launcher prints, the outside agent takes part exactly as a local one
would: the trajectories equal ``gridswarm simulate`` of the same scenario to the last digit, and
its counters are in the report.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gridswarm.experiment.engine import simulate
from gridswarm.experiment.scenario import load_scenario
from gridswarm.recording.mcap.reader import read_summary
from gridswarm.recording.readback import read_trajectory

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[1]

@pytest.fixture
def scenario(tmp_path: Path, fast_ring5) -> Path:
    return fast_ring5(tmp_path / "ring5_external.toml")


def test_an_agent_started_elsewhere_joins_and_takes_part(scenario, tmp_path, launch,
                                                         wait_for_line) -> None:  # fmt: skip
    out = tmp_path / "run"
    with launch(scenario, out, "--external", "2") as proc:
        line = wait_for_line(proc, "waiting for DG2's agent", timeout=120)
        argv = shlex.split(line.split("join: ", 1)[1].strip())
        assert argv[:2] == ["gridswarm", "agent"] and "--connect" in argv
        agent = subprocess.Popen([sys.executable, "-m", "gridswarm.cli", *argv[1:]], cwd=ROOT,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            stdout, stderr = proc.communicate(timeout=240)
            _, agent_err = agent.communicate(timeout=60)
        finally:
            if agent.poll() is None:
                agent.kill()
                agent.communicate()
    assert proc.returncode == 0, stderr
    assert agent.returncode == 0, agent_err
    report = json.loads(stdout.splitlines()[-1])
    reference = simulate(load_scenario(scenario)).traj
    recorded = read_trajectory(out / "run.mcap")
    for name in ("t", "v_od", "omega", "p", "q"):
        np.testing.assert_array_equal(getattr(recorded, name), getattr(reference, name),
                                      err_msg=name)  # fmt: skip
    assert read_summary(out / "run.mcap").message_count == report["messages"]["sent_total"]
    links = report["messages"]["links"]  # DG2's consensus reached its neighbours
    assert links["2->1"]["received"] > 0 and links["2->3"]["received"] > 0
    assert not (out / "logs" / "agent-dg2.log").exists()  # not started by the launcher
