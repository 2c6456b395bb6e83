"""Sweep benchmark: runs per minute of a 20-point loss study, on Dask against one process.

The study is Bernoulli loss on every consensus link of ``ring5`` (DG3 pinned, the paper's Case 1,
1.5 s after a 1 s warm-up), 20 values from 0 to 95%, one seed each. Measured in one run, so
every ratio compares the same machine at the same moment:

1. the baseline: the 20 runs one after another in this process (the sweep's own task function,
   :func:`swarm.sweep.run_one`, so the work per run is the same), before and after case 2, and
   their mean (the load of a shared machine moves between the two);
2. the same 20 tasks on a ``LocalCluster`` with one worker process per core, the cluster
   already started and its workers warm (the steady rate of a long study);
3. the whole ``gridswarm sweep`` command in a child process: Python and cluster start, the
   tables and the plots included (what a user waits for);
4. ``gridswarm sweep --engine swarm`` on the first few points (``--swarm-points``, default 3):
   each run a full ``gridswarm run`` over Zenoh, one at a time: the price of the real bus.

The machine is shared: the load average before and after is printed with the table.

Usage: ``.venv/bin/python bench/sweep.py [--json] [--swarm-points N]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # threaded BLAS on tiny matrices only thrashes

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# this file is named like the package: keep its folder off the import path
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

ROOT = Path(__file__).resolve().parent.parent
BASE = ROOT / "scenarios" / "ring5_pin3.toml"
LOSSES = [round(0.05 * k, 2) for k in range(20)]


def study_text(losses: list[float]) -> str:
    return (f'name = "bench-loss"\nbase = "{BASE}"\nmetrics = ["rate_v"]\n[grid]\n'
            f'"link.*.loss" = {json.dumps(losses)}\n')


def serial(runs) -> float:
    from swarm.sweep import run_one

    t0 = time.perf_counter()
    for run in runs:
        run_one("simulate", run.text, f"/nonexistent/{run.folder_name}")
    return time.perf_counter() - t0


def dask_warm(runs, workers: int) -> tuple[float, float]:
    """(seconds to start the cluster and warm its workers, seconds for the runs)."""
    import dask
    from dask.distributed import Client, LocalCluster, wait

    from swarm.sweep import run_one

    t0 = time.perf_counter()
    quiet = dask.config.set({"distributed.worker.profile.enabled": False})
    with quiet, LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                             host="127.0.0.1", dashboard_address=":0") as cluster, \
            Client(cluster) as c:
        c.run(run_one, "simulate", runs[0].text, "/nonexistent/warm-up")  # warm every worker
        t_start = time.perf_counter() - t0
        t1 = time.perf_counter()
        futures = [c.submit(run_one, "simulate", r.text, f"/nonexistent/{r.folder_name}",
                            pure=False) for r in runs]
        wait(futures)
        for f in futures:
            f.result()
        return t_start, time.perf_counter() - t1


def cli(study: Path, out: Path, *extra: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "swarm.cli", "sweep", str(study), "--out", str(out),
                    "--json", "--no-progress", *extra], check=True, cwd=ROOT,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--swarm-points", type=int, default=3, help="points for the swarm engine")
    args = ap.parse_args()

    from swarm.study import load_study

    workers = os.cpu_count() or 1
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        study = tmp / "loss.toml"
        study.write_text(study_text(LOSSES))
        runs = load_study(study).runs
        serial(runs[:1])  # imports and first-run caches, as the warm workers have them
        t_serial0 = serial(runs)
        t_start, t_dask = dask_warm(runs, workers)
        t_serial1 = serial(runs)
        t_serial = (t_serial0 + t_serial1) / 2
        t_cli = cli(study, tmp / "cli")
        swarm_study = tmp / "swarm.toml"
        swarm_study.write_text(study_text(LOSSES[: args.swarm_points]))
        t_swarm = cli(swarm_study, tmp / "swarm", "--engine", "swarm")
    load1 = os.getloadavg()
    n = len(runs)
    rows = [
        ("one process, one run after another (baseline: mean of before and after)", n,
         t_serial),
        (f"Dask LocalCluster, {workers} workers, already up", n, t_dask),
        ("`gridswarm sweep` (simulate), whole command", n, t_cli),
        ("`gridswarm sweep --engine swarm`, whole command", args.swarm_points, t_swarm),
    ]
    base_rate = n / t_serial * 60
    figures = {
        "workers": workers,
        "cluster_start_s": t_start,
        "serial_before_s": t_serial0,
        "serial_after_s": t_serial1,
        "load_before": load0,
        "load_after": load1,
        "cases": [{"case": c, "runs": k, "wall_s": t, "runs_per_min": k / t * 60,
                   "ratio": (k / t * 60) / base_rate} for c, k, t in rows],
    }
    if args.json:
        print(json.dumps(figures))
        return 0
    print(f"{n}-point loss study (ring5, 1.5 s + 1 s warm-up per run), {workers} cores; "
          f"load average {load0[0]:.1f} before, {load1[0]:.1f} after")
    print()
    print("| case | runs | wall (s) | runs/min | ratio to one process |")
    print("|---|---|---|---|---|")
    for case in figures["cases"]:
        print(f"| {case['case']} | {case['runs']} | {case['wall_s']:.1f} | "
              f"{case['runs_per_min']:.0f} | {case['ratio']:.2f} |")
    print()
    print(f"starting the LocalCluster and warming its workers: {t_start:.1f} s; one process "
          f"took {t_serial0:.1f} s before the Dask case and {t_serial1:.1f} s after it")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
