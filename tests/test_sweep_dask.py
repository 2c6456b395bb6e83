"""``gridswarm sweep`` here and on real Dask clusters: rows equal their runs' reports whichever
ran them, resume, a scheduler.

    study (2 pin sets x 2 gains x 2 seeds = 8 runs)
        |                       this process (small study, --jobs 1)  \\
        +--> gridswarm sweep -> LocalCluster (forked warm workers)    -> runs/<run>/report.json
                                or `dask scheduler` + `dask worker`   /  results.jsonl, .parquet,
                                                                         .csv, plots/*.png
    Ctrl-C (SIGINT) mid-sweep -> finished rows kept -> --resume runs only the missing ones
"""

import csv
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from gridswarm.sweep import dask_runner
from gridswarm.sweep.results import flatten_report

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "scenarios" / "ring5_pin3.toml"
# wall-clock figures differ from run to run; everything else must match
_WALL = {"wall_s", "rtf", "folder", "engine"}

GRID = f"""
base = "{BASE}"
repeat = 2
metrics = ["rate_v", "dg.DG5.final.v_od"]
[grid]
"control.pins" = [[3], [1, 3]]
"control.c_p" = [400.0, 200.0]
"run.duration" = [0.05]
"run.warmup" = [0.1]
"""

pytestmark = pytest.mark.processes


def _sweep(*args: str, timeout: float = 300) -> dict:
    return _sweep_said(*args, timeout=timeout)[0]


def _sweep_said(*args: str, timeout: float = 300) -> tuple[dict, str]:
    """(the summary, stderr) of a sweep that must succeed."""
    proc = subprocess.run(
        [sys.executable, "-m", "gridswarm.cli", "sweep", *args, "--json", "--no-progress"],
        capture_output=True, text=True, cwd=ROOT, timeout=timeout, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout), proc.stderr


def _without_wall(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in _WALL} for r in rows]


def _rows(out: Path) -> list[dict]:
    return pq.read_table(out / "results.parquet").to_pylist()


def _check_rows_are_their_reports(out: Path, n: int) -> list[dict]:
    rows = _rows(out)
    assert len(rows) == n
    with open(out / "results.csv", newline="") as fh:
        csv_rows = list(csv.DictReader(fh))
    assert [r["folder"] for r in csv_rows] == [r["folder"] for r in rows]
    for row in rows:
        assert row["error"] is None
        folder = Path(row["folder"])
        report = json.loads((folder / "report.json").read_text())
        flat = flatten_report(report)
        assert flat, folder
        for name, value in flat.items():
            assert row[name] == value, (folder, name)
        scenario = (folder / "scenario.toml").read_text()
        assert json.loads(row["control.pins"]) == report["pins"]
        assert f"c_p = {row['control.c_p']}" in scenario
        assert f"seed = {row['seed']}" in scenario
    return rows


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """The 8-run study, swept once as by default, with plots: (study file, out folder)."""
    tmp = tmp_path_factory.mktemp("grid")
    study = tmp / "grid.toml"
    study.write_text(GRID)
    out = tmp / "local"
    summary, said = _sweep_said(str(study), "--out", str(out), "--plots")
    assert summary["runs"] == summary["ran"] == 8
    # where the runs went, in one line (here, unless this machine is slow enough for a cluster)
    assert re.search(r"^gridswarm sweep: 8 runs: (in process|on \d+ local Dask workers) \(",
                     said, re.MULTILINE), said
    return study, out


def test_grid_gives_one_row_per_run_equal_to_its_report(grid):
    _, out = grid
    rows = _check_rows_are_their_reports(out, 8)
    points = {(r["control.pins"], r["control.c_p"]) for r in rows}
    assert len(points) == 4 and sorted(r["seed"] for r in rows) == [0, 0, 0, 0, 1, 1, 1, 1]
    # the varied values reach the runs: the pin sets settle differently
    by_pins = {r["control.pins"]: r["dg.DG1.final.v_od"] for r in rows}
    assert by_pins["[3]"] != by_pins["[1, 3]"]
    plots = sorted(p.name for p in (out / "plots").iterdir())
    assert "rate_v_vs_control_pins.png" in plots and "dg_DG5_final_v_od_vs_control_c_p.png" in plots


def test_without_plots_asked_none_is_drawn(grid, tmp_path):
    study, _ = grid
    out = tmp_path / "no-plots"
    summary, said = _sweep_said(str(study), "--out", str(out), "--jobs", "1")
    assert summary["ran"] == 8 and not (out / "plots").exists()
    assert "runs:" not in said  # where they went is said only when the sweep chose it
    _check_rows_are_their_reports(out, 8)


def test_forked_local_workers_give_the_rows_of_this_process(grid, tmp_path):
    study, local = grid
    out = tmp_path / "cluster"
    summary = _sweep(str(study), "--out", str(out), "--jobs", "2", "--force")
    assert summary["ran"] == 8 and summary["failed"] == 0
    rows = _check_rows_are_their_reports(out, 8)
    assert _without_wall(rows) == _without_wall(_rows(local))


def test_a_study_worth_a_cluster_goes_on_one_started_while_it_runs_here(grid, tmp_path,
                                                                        monkeypatch, capfd):
    """The default's other branch: the first run here, timed; the rest on a local cluster."""
    study, local = grid
    on_dask: list[int] = []
    real_on_dask = dask_runner._on_dask

    def counted(client, cfg, todo, finish):
        on_dask.append(len(todo))
        real_on_dask(client, cfg, todo, finish)

    monkeypatch.setattr(dask_runner, "worth_a_cluster", lambda rest_s, workers: True)
    monkeypatch.setattr(dask_runner, "_on_dask", counted)
    # wait for the cluster instead of running here meanwhile: every run but the first on it
    monkeypatch.setattr(dask_runner.BackgroundCluster, "ready",
                        lambda self: self._done.wait(120) or True)
    out = tmp_path / "auto"
    summary = dask_runner.main(dask_runner.SweepOptions(study=study, out=out, as_json=True,
                                                        progress=False))
    assert summary["ran"] == 8 and summary["failed"] == 0
    assert on_dask == [7]
    assert re.search(r"8 runs: on \d+ local Dask workers", capfd.readouterr().err)
    assert _without_wall(_check_rows_are_their_reports(out, 8)) == _without_wall(_rows(local))


@pytest.mark.slow
def test_swarm_engine_rows_equal_reports_and_simulate(grid, tmp_path):
    study, local = grid
    out = tmp_path / "swarm"
    summary = _sweep(str(study), "--engine", "swarm", "--out", str(out), timeout=900)
    assert summary["ran"] == 8 and summary["failed"] == 0
    rows = _check_rows_are_their_reports(out, 8)
    for row in rows:
        assert (Path(row["folder"]) / "run.mcap").stat().st_size > 0
    # a lockstep swarm run equals simulate of the same scenario, to the last digit
    sim = {r["key"]: r for r in _rows(local)}
    for row in rows:
        twin = sim[row["key"]]
        for name in ("dg.DG1.final.v_od", "dg.DG5.final.omega", "sharing_error"):
            assert row[name] == twin[name], name


@pytest.mark.parametrize("jobs", [["--jobs", "1"], ["--jobs", "2", "--force"]],
                         ids=["in-process", "local-cluster"])
def test_resume_after_ctrl_c_runs_only_the_missing(tmp_path, wait_for_line, jobs):
    study = tmp_path / "many.toml"
    study.write_text(f'base = "{BASE}"\nrepeat = 16\n[grid]\n"run.duration" = [0.4]\n')
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "gridswarm.cli", "-v", "sweep", str(study), "--out", str(out),
            *jobs, "--no-progress"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        wait_for_line(proc, "2/16 runs done", timeout=240)
        journal = out / "results.jsonl"
        assert len(journal.read_text().splitlines()) >= 2
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130
    done = [json.loads(line) for line in journal.read_text().splitlines()]
    assert 2 <= len(done) < 16, "the sweep ended before the interrupt: make its runs longer"
    assert len(_rows(out)) == len(done)  # the tables hold every finished row
    summary = _sweep(str(study), "--out", str(out), "--resume")
    assert summary["skipped"] == len(done) and summary["ran"] == 16 - len(done)
    lines = journal.read_text().splitlines()
    assert len(lines) == 16
    assert len({json.loads(line)["key"] for line in lines}) == 16
    assert len(_rows(out)) == 16


@pytest.fixture
def dask_cluster(tmp_path, wait_for_line):
    """A real ``dask scheduler`` and ``dask worker`` on loopback; yields the address."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OPENBLAS_NUM_THREADS": "1"}
    procs: list[subprocess.Popen] = []
    try:
        sched = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
             "--port", "0", "--dashboard-address", "127.0.0.1:0"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=tmp_path, env=env,
        )
        procs.append(sched)
        line = wait_for_line(sched, "Scheduler at:", timeout=120)
        address = line.split("Scheduler at:")[1].strip()
        worker = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
             "--nthreads", "1", "--host", "127.0.0.1", "--dashboard-address", "127.0.0.1:0"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT, env=env,
        )
        procs.append(worker)
        wait_for_line(worker, "Registered to:", timeout=120)
        yield address
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.terminate()
            try:
                proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()


def test_an_existing_scheduler_gives_the_same_rows(grid, dask_cluster, tmp_path):
    study, local = grid
    out = tmp_path / "remote"
    summary = _sweep(str(study), "--scheduler", dask_cluster, "--out", str(out))
    assert summary["ran"] == 8
    remote = _check_rows_are_their_reports(out, 8)
    mine = _rows(local)
    assert _without_wall(remote) == _without_wall(mine)


def test_a_local_cluster_that_cannot_start_leaves_the_runs_here(grid, tmp_path, monkeypatch,
                                                                capfd):
    from gridswarm.sweep import cluster

    def refused(workers):
        raise OSError("no room for a worker")

    study, local = grid
    monkeypatch.setattr(dask_runner, "worth_a_cluster", lambda rest_s, workers: True)
    monkeypatch.setattr(cluster, "_start_local", refused)
    monkeypatch.setattr(dask_runner.BackgroundCluster, "ready",
                        lambda self: self._done.wait(120) or True)
    out = tmp_path / "fallback"
    summary = dask_runner.main(dask_runner.SweepOptions(study=study, out=out, as_json=True,
                                                        progress=False))
    assert summary["ran"] == 8 and summary["failed"] == 0
    err = capfd.readouterr().err
    assert ("the local Dask cluster did not start: no room for a worker; the other 7 runs in "
            "process") in err, err
    assert _without_wall(_check_rows_are_their_reports(out, 8)) == _without_wall(_rows(local))
