"""``--force`` writes over a run, and only over a run, for ``simulate`` and ``run`` alike.

::

    --out F, F holds a run       --(no --force)--> one line "already holds a run ... --force"
                                 --(--force)-----> the old run's files removed, the new run in F
    --out F, F holds a run and   --(--force)-----> one line "holds study.toml besides a run's
          anything else                             files", nothing removed
    --out F, a live run in F     --(--force)-----> one line "a run is still writing into it"

``run --force`` runs a real lockstep swarm (router, plant, agents, recorder) over a folder that
a ``simulate`` of the same scenario wrote.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from gridswarm.cli import main
from gridswarm.run_folders import run_dir

SIM_FILES = ["active_power.png", "frequency.png", "reactive_power.png", "report.json", "run.rrd",
             "voltage.png"]  # fmt: skip


@pytest.fixture
def simulated(tmp_path, fast_ring5) -> tuple[Path, Path]:
    scenario = fast_ring5(tmp_path / "fast.toml", duration=0.05)
    out = tmp_path / "out"
    assert main(["simulate", str(scenario), "--out", str(out), "--json", "--plots"]) == 0
    assert sorted(p.name for p in out.iterdir()) == SIM_FILES
    return scenario, out


@pytest.mark.parametrize("command", ["simulate", "run"])
def test_without_force_a_run_is_refused_naming_force(simulated, capsys, command):
    scenario, out = simulated
    capsys.readouterr()
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert main([command, str(scenario), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "already holds a run" in err and "--force" in err, err
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before


@pytest.mark.parametrize("command", ["simulate", "run"])
def test_force_never_writes_over_a_folder_holding_more_than_a_run(simulated, capsys, command):
    scenario, out = simulated
    (out / "study.toml").write_text("name = 'mine'\n")
    capsys.readouterr()
    assert main([command, str(scenario), "--out", str(out), "--force"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "study.toml" in err and "not written over" in err, err
    assert sorted(p.name for p in out.iterdir()) == sorted([*SIM_FILES, "study.toml"])


def test_simulate_force_replaces_the_run(simulated, capsys):
    scenario, out = simulated
    old = json.loads((out / "report.json").read_text())["run"]
    (out / "run.2.mcap").write_bytes(b"a segment of an earlier swarm run")
    assert main(["simulate", str(scenario), "--out", str(out), "--force", "--seed", "9",
                 "--json"]) == 0  # fmt: skip
    # the old run's plots and the segment are gone; this run drew none (no --plots)
    assert sorted(p.name for p in out.iterdir()) == ["report.json", "run.rrd"]
    new = json.loads((out / "report.json").read_text())
    assert new["seed"] == 9 and new["run"] != old


def test_force_refuses_a_folder_a_live_run_writes_into(tmp_path):
    (tmp_path / "run.mcap").write_bytes(b"")
    (tmp_path / "router.json").write_text(json.dumps({"run": "r", "launcher_pid": os.getppid()}))
    with pytest.raises(FileExistsError, match="still writing into it"):
        run_dir("r", tmp_path, force=True)
    assert (tmp_path / "run.mcap").exists()


@pytest.mark.processes
@pytest.mark.slow
def test_run_force_replaces_a_simulate_run(simulated, run_swarm):
    scenario, out = simulated
    done = run_swarm(scenario, out, "--force")
    assert done.returncode == 0, done.stderr
    names = {p.name for p in out.iterdir()}
    assert {"run.mcap", "report.json", "logs"} <= names
    assert not names & {"voltage.png", "frequency.png"}  # nothing of the simulate run is left
    assert json.loads((out / "report.json").read_text())["mode"] == "lockstep"
