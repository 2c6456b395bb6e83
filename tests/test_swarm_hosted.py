"""Twenty agents hosted five to a process compute and record what twenty processes do.

::

    ring:20, small-world control graph (k = 4, p = 0.2, seed 1, both ways), pins 1 and 11

    --agents-per-process 5:   [agents-dg1-5] [agents-dg6-10] [agents-dg11-15] [agents-dg16-20]
    --agents-per-process 1:   [agent-dg1] [agent-dg2] ... [agent-dg20]
                                  each agent: own session, token, publishers, subscribers
    plant --state k--> agent i --setpoint k--> plant;  agent j --consensus k--> agent i

Lockstep: the hosted run's trajectory equals ``gridswarm simulate`` to the last digit, and its
recording holds the same messages (contents, run id aside) as the run of one agent per process.
A K that is not 1 to N is refused in one line with exit code 2, before anything starts. A host
process that is killed takes its agents with it: the run fails naming the process and its DGs.

::

    ring5, --agents-per-process 2:  [agents-dg1-2] [agents-dg3-4 --SIGKILL at tick 200] [agent-dg5]
    => exit 2, "agents-dg3-4 (the agents of DGs 3, 4) exited with code -9 ...", report partial
    the same with --restart: agents-dg3-4 started again with --rejoin, DGs 3 and 4 rejoin, exit 0
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gridswarm.experiment.engine import simulate
from gridswarm.experiment.scenario import load_scenario
from gridswarm.recording.readback import read_trajectory
from gridswarm.recording.synthetic import run_pids, wait_for_tick

ROOT = Path(__file__).resolve().parents[1]

SCENARIO = """\
[run]
system = "ring:20"
duration = 0.008
warmup = 0.0
initial = "steady"
ts = 1e-3

[control]
pins = [1, 11]
graph = { kind = "small-world", k = 4, p = 0.2, seed = 1 }
c_v = 40.0
c_w = 40.0
c_p = 40.0
"""

# a loaded CI machine must not make a neighbour late: a late one changes what is computed
_DEADLINE = ("--deadline", "30")


@pytest.fixture(scope="module")
def scenario(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("hosted") / "ring20.toml"
    path.write_text(SCENARIO)
    return path


@pytest.fixture(scope="module")
def runs(scenario, tmp_path_factory, run_swarm):
    """The same scenario with 5 agents per process and with 1; yields {k: finished run}."""
    root = tmp_path_factory.mktemp("hosted-runs")
    done = {k: run_swarm(scenario, root / f"k{k}", "--agents-per-process", str(k), *_DEADLINE,
                         timeout=400.0) for k in (5, 1)}  # fmt: skip
    yield done


@pytest.mark.processes
def test_five_per_process_equals_simulate_to_the_last_digit(runs, scenario):
    done = runs[5]
    assert done.returncode == 0, done.stderr
    hosts = sorted(p.name for p in (done.out / "logs").glob("agent*.log"))
    assert hosts == [f"agents-dg{a}-{a + 4}.log" for a in (1, 11, 16, 6)]
    reference = simulate(load_scenario(scenario)).traj
    recorded = read_trajectory(done.out / "run.mcap")
    assert recorded.v_od.shape == reference.v_od.shape and reference.v_od.shape[1] == 20
    for name in ("t", "v_od", "omega", "p", "q"):
        assert np.array_equal(getattr(recorded, name), getattr(reference, name)), name
    assert set(done.report["dg"]) == {f"DG{i}" for i in range(1, 21)}
    assert done.report["recording"]["messages_lost"] == 0


@pytest.mark.processes
def test_five_per_process_records_what_one_per_process_records(runs, recorded_contents):
    hosted, alone = (recorded_contents(runs[k].out, runs[k].report) for k in (5, 1))
    per_agent = {k for k, _ in hosted if k.endswith("/consensus") or "/stats/agent/" in k}
    assert len(per_agent) == 40  # every agent's own consensus key and final counters
    assert hosted == alone


@pytest.mark.parametrize("k", ["0", "-3", "21"])
def test_a_k_outside_one_to_n_is_one_line_and_exit_2(scenario, tmp_path, k):
    done = subprocess.run(
        [sys.executable, "-m", "gridswarm.cli", "run", str(scenario), "--out",
         str(tmp_path / "run"), "--agents-per-process", k], cwd=ROOT, capture_output=True,
        text=True, timeout=120, check=False)  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines()[-1] == (
        f"gridswarm run: error: --agents-per-process {k}: expected 1 to 20 (the agents this "
        "run starts)")
    assert not (tmp_path / "run").exists()


def _kill_hosts_of_dg3_and_4(scenario: Path, out: Path, wait_for_line, *extra: str
                             ) -> tuple[str, str, int, set[str]]:  # fmt: skip
    """Run ``scenario`` with two agents a process, SIGKILL the host of DGs 3 and 4 at tick 200,
    and let the run end: its stdout, stderr, exit code and the names its agent processes had."""
    argv = [sys.executable, "-m", "gridswarm.cli", "-v", "run", str(scenario), "--out", str(out),
            "--json", "--no-progress", "--agents-per-process", "2", *extra]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"})  # fmt: skip
    try:
        wait_for_line(proc, "router at", timeout=60)
        info = json.loads((out / "router.json").read_text())
        wait_for_tick(info["locator"], info["run"], 200)
        pids = run_pids(info["run"])
        os.kill(pids["agent-dg3,4"], signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=60)
    return stdout, stderr, proc.returncode, set(pids)


@pytest.mark.processes
@pytest.mark.slow
def test_a_killed_host_process_fails_the_run_naming_its_dgs(tmp_path, fast_ring5,
                                                            wait_for_line):  # fmt: skip
    scenario = fast_ring5(tmp_path / "ring5.toml", duration=1.0)
    out = tmp_path / "run"
    _, stderr, code, names = _kill_hosts_of_dg3_and_4(scenario, out, wait_for_line)
    assert {"agent-dg1,2", "agent-dg3,4", "agent-dg5"} <= names
    assert code == 2, stderr[-3000:]
    last = stderr.strip().splitlines()[-1]
    assert "agents-dg3-4 (the agents of DGs 3, 4) exited with code -9" in last, last
    assert json.loads((out / "report.json").read_text())["partial"] is True


@pytest.mark.processes
@pytest.mark.slow
def test_a_killed_host_process_is_restarted_and_its_agents_rejoin(tmp_path, fast_ring5,
                                                                  wait_for_line):  # fmt: skip
    """ring5, --agents-per-process 2 --restart: agents-dg3-4 SIGKILLed at tick 200 is started
    again with --rejoin; both its agents rejoin from the plant's tick and the run completes."""
    scenario = fast_ring5(tmp_path / "ring5.toml", duration=6.0)
    out = tmp_path / "run"
    stdout, stderr, code, _ = _kill_hosts_of_dg3_and_4(scenario, out, wait_for_line, "--restart")
    assert code == 0, stderr[-3000:]
    assert "restarting it" in stderr
    report = json.loads(stdout.splitlines()[-1])
    assert report["t_end"] == pytest.approx(6.0) and "partial" not in report
    assert report["messages"]["missed"]["plant/main"] > 0  # held while DGs 3 and 4 were away
    log = (out / "logs" / "agents-dg3-4.log").read_text()
    assert "agent 3 rejoins at tick" in log and "agent 4 rejoins at tick" in log
