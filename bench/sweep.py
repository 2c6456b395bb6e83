"""Sweep benchmark: runs per minute of a 20-point loss study, on Dask against one process.

The study is Bernoulli loss on every consensus link of ``ring5`` (DG3 pinned, the paper's Case 1,
1.5 s after a 1 s warm-up), 20 values from 0 to 95%, one seed each. Every ratio compares the same
machine at the same moment; the machine is shared and its speed drifts, so the cases are
interleaved in rounds (``--rounds``, default 3), a baseline between any two cases::

    baseline, ceiling, baseline, design 1, baseline, design 2, ..., baseline, ceiling, ...

and each figure is the median over the rounds of its ratio to the mean of the two baselines
just before and after it:

- **baseline**: the 20 runs one after another in this process (the sweep's own task function,
  :func:`gridswarm.sweep.dask_runner.run_one`, so the work per run is the same);
- **ceiling**: the same number of chunks of pure-Python CPU work (each as long as a median run),
  one after another and then in a warm pool of one process per core: the speed-up this machine
  allows at that moment, with no Dask and no simulation in it;
- **Dask designs** (``--designs``): the 20 runs on a ``LocalCluster`` started and warmed before
  the clock starts (the steady rate of a long study), one design change at a time against
  ``tasks`` (what ``gridswarm sweep`` does: one worker process per core, one thread each, one
  task per run, the workers' profiler off). Each task times itself, so the table also says how
  busy the workers were (the sum of the tasks' times over workers x wall time) and how much
  longer a run took inside a worker than alone (``stretch``); and the CPU time of this process,
  which holds the client and the scheduler, per second of the case;
- **command**: the whole ``gridswarm sweep`` command of the study in a child process (Python,
  imports, the study read, the cluster or not, the journal, the tables; no plots, which are
  ``--plots``), what a user waits for; with ``--before TREE`` also the command of another
  checkout of the project (e.g. ``/work/main``: its ``gridswarm`` on its own ``PYTHONPATH``), in
  the same rounds, so that before and after are measured at the same moments;
- then once, not interleaved: ``--engine swarm`` on the first few points (``--swarm-points``,
  default 3): each run a full ``gridswarm run`` over Zenoh, the price of the real bus.

Usage: ``.venv/bin/python bench/sweep.py [--json] [--rounds R] [--designs a,b] [--swarm-points N]
[--before TREE]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # threaded BLAS on tiny matrices only thrashes

import argparse
import contextlib
import json
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

# this file is named like the package: keep its folder off the import path
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

ROOT = Path(__file__).resolve().parent.parent
BASE = ROOT / "scenarios" / "ring5_pin3.toml"
LOSSES = [round(0.05 * k, 2) for k in range(20)]


@dataclass(frozen=True)
class Design:
    """One way of putting the 20 runs on Dask; ``tasks`` is what ``gridswarm sweep`` does."""

    name: str
    text: str
    workers: int = 0  # 0: one per core
    threads: int = 1
    batch: int = 1  # runs per task
    small: bool = False  # a task returns its metrics only, not the whole report
    longest_first: bool = False  # submit the runs that took longest in the baseline first
    pin: bool = False  # each worker on a core of its own
    config: dict = field(default_factory=dict)  # dask config on top of the profiler off


DESIGNS = {d.name: d for d in (
    Design("tasks", "one task per run, 2 workers x 1 thread (`gridswarm sweep`)"),
    Design("batch5", "5 runs per task (4 tasks)", batch=5),
    Design("batch10", "10 runs per task (one task per worker)", batch=10),
    Design("small", "a task returns 2 metrics, not the report (~5 kB)", small=True),
    Design("queued", "every task sent to the workers at once (worker-saturation inf)",
           config={"distributed.scheduler.worker-saturation": float("inf")}),
    Design("longest", "the runs that took longest in the baseline first", longest_first=True),
    Design("pinned", "each worker pinned to a core of its own", pin=True),
    Design("3workers", "3 workers x 1 thread (one more than the cores)", workers=3),
    Design("threads", "1 worker x 2 threads (the GIL)", workers=1, threads=2),
)}
DEFAULT_DESIGNS = ("tasks", "batch5", "queued", "small", "longest", "pinned", "3workers",
                   "batch10")


def study_text(losses: list[float]) -> str:
    return (f'name = "bench-loss"\nbase = "{BASE}"\nmetrics = ["rate_v"]\n[grid]\n'
            f'"link.*.loss" = {json.dumps(losses)}\n')


# ---------------------------------------------------------------------- work of one task


def _task(texts: list[str], small: bool) -> tuple[list, float, float]:
    """Run the given scenarios (in a worker); return (reports or metrics, wall s, CPU s)."""
    from gridswarm.sweep.dask_runner import run_one

    t0, c0 = time.perf_counter(), time.thread_time()
    out = []
    for text in texts:
        report = run_one("simulate", text, "/nonexistent/bench")
        out.append([report.get("rate_v"), report.get("rate_f")] if small else report)
    return out, time.perf_counter() - t0, time.thread_time() - c0


def _spin(n: int) -> int:
    """Pure-Python CPU work: the ceiling's unit."""
    acc = 0
    for k in range(n):
        acc = (acc + k * k) % 1_000_003
    return acc


def _set_affinity(cores: list[int]) -> None:
    os.sched_setaffinity(0, cores)


# ---------------------------------------------------------------------- the cases


def serial(texts: list[str]) -> tuple[float, list[float]]:
    """(wall s, per-run s) of the runs one after another in this process."""
    from gridswarm.sweep.dask_runner import run_one

    per_run = []
    t0 = time.perf_counter()
    for text in texts:
        t1 = time.perf_counter()
        run_one("simulate", text, "/nonexistent/bench")
        per_run.append(time.perf_counter() - t1)
    return time.perf_counter() - t0, per_run


def calibrate(seconds: float) -> int:
    """Iterations of :func:`_spin` that take about ``seconds`` here."""
    n = 200_000
    while True:
        t0 = time.perf_counter()
        _spin(n)
        dt = time.perf_counter() - t0
        if dt > 0.05:
            return max(1, int(n * seconds / dt))
        n *= 4


def ceiling(chunks: int, n: int, workers: int) -> tuple[float, float]:
    """(serial s, parallel s) of ``chunks`` x ``_spin(n)``: one process, then a warm pool."""
    t0 = time.perf_counter()
    for _ in range(chunks):
        _spin(n)
    t_serial = time.perf_counter() - t0
    with ProcessPoolExecutor(workers) as pool:
        list(pool.map(_spin, [1000] * workers * 4))  # every process up and warm
        t0 = time.perf_counter()
        list(pool.map(_spin, [n] * chunks))
        t_par = time.perf_counter() - t0
    return t_serial, t_par


@contextlib.contextmanager
def cluster(design: Design, cores: int, warm_text: str) -> Iterator:
    """A started, warmed ``LocalCluster`` client for ``design``."""
    import dask
    from dask.distributed import Client, LocalCluster

    from gridswarm.sweep.cluster import WORKER_CONFIG

    # as `gridswarm sweep` starts its local cluster: quiet event loops, workers forked warm
    config = {**WORKER_CONFIG, "distributed.worker.multiprocessing-method": "fork",
              **design.config}
    workers = design.workers or cores
    with dask.config.set(config), LocalCluster(
        n_workers=workers, threads_per_worker=design.threads, processes=True,
        host="127.0.0.1", dashboard_address=":0", silence_logs=40,
    ) as lc, Client(lc) as client:
        if design.pin:
            for k, addr in enumerate(sorted(client.scheduler_info()["workers"])):
                client.run(_set_affinity, [k % cores], workers=[addr])
        client.run(_task, [warm_text], True)  # imports and first-run caches in every worker
        yield client


def dask_case(client, design: Design, texts: list[str], order: list[int]) -> dict:
    """Submit the runs as ``design`` says; wall time, busy share and the tasks' own times."""
    from dask.distributed import wait

    ordered = [texts[k] for k in order]
    batches = [ordered[k:k + design.batch] for k in range(0, len(ordered), design.batch)]
    c0 = time.process_time()
    t0 = time.perf_counter()
    futures = [client.submit(_task, b, design.small, pure=False) for b in batches]
    wait(futures)
    results = [f.result() for f in futures]
    wall = time.perf_counter() - t0
    here_cpu = time.process_time() - c0
    slots = (design.workers or os.cpu_count() or 1) * design.threads
    return {"wall": wall, "task_wall": sum(r[1] for r in results),
            "task_cpu": sum(r[2] for r in results), "client_cpu": here_cpu, "slots": slots}


def cli(study: Path, out: Path, *extra: str, tree: Path = ROOT) -> float:
    """Wall s of the whole ``gridswarm sweep`` command of ``tree``'s checkout, in a child."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gridswarm.cli", "sweep", str(study), "--out", str(out),
                    "--json", "--no-progress", *extra], check=True, cwd=tree,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    return time.perf_counter() - t0


# ---------------------------------------------------------------------- the rounds


def rounds(texts: list[str], designs: list[Design], n_rounds: int,
           note: Callable[[str], None], commands: dict[str, Callable[[str], float]]) -> dict:
    """Every case, each between two baselines; per case and round its figures and its ratio.

    The order is ``B ceiling B design1 B design2 B ... B`` (a baseline between any two cases),
    repeated ``n_rounds`` times, so each ratio is against the baselines just before and after
    it: on a shared machine whose load moves by several times within minutes, a baseline
    measured at the start of the benchmark says nothing about the end.
    """
    cores = os.cpu_count() or 1
    serial(texts[:1])  # imports and first-run caches, as the warm workers have them
    first = serial(texts)
    base = [first[0]]
    per_run = first[1]
    spin_n = calibrate(statistics.median(per_run))
    order = sorted(range(len(texts)), key=lambda k: -per_run[k])
    cases: dict[str, list[dict]] = {"ceiling": [], **{name: [] for name in commands},
                                    **{d.name: [] for d in designs}}
    for r in range(n_rounds):
        for name in cases:
            if name == "ceiling":
                cs, cp = ceiling(len(texts), spin_n, cores)
                m = {"serial": cs, "wall": cp, "ratio": cs / cp}
            elif name in commands:
                m = {"wall": commands[name](f"{name}-{r}")}
            else:
                d = DESIGNS[name]
                with cluster(d, cores, texts[0]) as client:
                    m = dask_case(client, d, texts,
                                  order if d.longest_first else list(range(len(texts))))
            base.append(serial(texts)[0])
            m["baseline"] = (base[-2] + base[-1]) / 2
            if name != "ceiling":
                m["ratio"] = m["baseline"] / m["wall"]
            if name not in ("ceiling", *commands):
                m["busy"] = m["task_wall"] / (m["slots"] * m["wall"])
                m["stretch"] = m["task_wall"] / m["baseline"]
            cases[name].append(m)
            note(json.dumps({"round": r + 1, "case": name, "baselines": base[-2:], **m}))
    return {"baseline_s": base, "per_run_s": per_run, "spin_n": spin_n, "cases": cases}


def _median(values: list[float]) -> float:
    return float(statistics.median(values))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (median over them)")
    ap.add_argument("--designs", default=",".join(DEFAULT_DESIGNS),
                    help=f"Dask designs to measure (or none: ''), of: {', '.join(DESIGNS)}")
    ap.add_argument("--swarm-points", type=int, default=3,
                    help="points for the swarm engine (0: skip it)")
    ap.add_argument("--before", type=Path, metavar="TREE",
                    help="also the command of another checkout (e.g. /work/main), same rounds")
    args = ap.parse_args()
    try:
        designs = [DESIGNS[name] for name in args.designs.split(",") if name]
    except KeyError as exc:
        print(f"--designs: unknown design {exc}; expected some of {', '.join(DESIGNS)}",
              file=sys.stderr)
        return 2
    if args.rounds < 1:
        print("--rounds: expected at least 1", file=sys.stderr)
        return 2
    if args.before is not None and not (args.before / "gridswarm" / "cli.py").is_file():
        print(f"--before {args.before}: not a checkout of the project (no gridswarm/cli.py)",
              file=sys.stderr)
        return 2

    from gridswarm.sweep.study import load_study

    cores = os.cpu_count() or 1
    load0 = os.getloadavg()
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        study = tmp_path / "loss.toml"
        study.write_text(study_text(LOSSES))
        texts = [run.text for run in load_study(study).runs]
        commands: dict[str, Callable[[str], float]] = {
            "command": lambda tag: cli(study, tmp_path / tag)}
        if args.before is not None:
            before = args.before.resolve()
            commands["command_before"] = lambda tag: cli(study, tmp_path / tag, tree=before)
        figures = rounds(texts, designs, args.rounds,
                         lambda s: print(s, file=sys.stderr, flush=True), commands)
        t_swarm = None
        if args.swarm_points > 0:
            swarm_study = tmp_path / "swarm.toml"
            swarm_study.write_text(study_text(LOSSES[: args.swarm_points]))
            t_swarm = cli(swarm_study, tmp_path / "swarm", "--engine", "swarm")
    load1 = os.getloadavg()
    n = len(texts)
    t_base = _median(figures["baseline_s"])
    summary = {}
    for name, ms in figures["cases"].items():
        s = {"ratio": _median([m["ratio"] for m in ms]),
             "ratio_min": min(m["ratio"] for m in ms), "ratio_max": max(m["ratio"] for m in ms),
             "wall_s": _median([m["wall"] for m in ms])}
        if "busy" in ms[0]:
            s.update(busy=_median([m["busy"] for m in ms]),
                     stretch=_median([m["stretch"] for m in ms]),
                     client_cpu=_median([m["client_cpu"] / m["wall"] for m in ms]))
        summary[name] = s
    ceil = summary["ceiling"]["ratio"]
    for name in commands:  # of the ceiling: per round, against that round's ceiling
        ratios = [c["ratio"] / k["ratio"]
                  for c, k in zip(figures["cases"][name], figures["cases"]["ceiling"], strict=True)]
        summary[name]["of_ceiling"] = _median(ratios)
    result = {
        "cores": cores, "runs": n, "rounds": args.rounds, "load_before": load0,
        "load_after": load1, "bench_s": time.perf_counter() - t_all,
        "baseline_s": figures["baseline_s"], "per_run_s": figures["per_run_s"],
        "ceiling": ceil, "command_ratio": summary["command"]["ratio"],
        "command_of_ceiling": summary["command"]["of_ceiling"],
        "command_before_ratio": summary.get("command_before", {}).get("ratio"),
        "summary": summary, "rounds_detail": figures["cases"],
        "swarm_s": t_swarm, "swarm_points": args.swarm_points,
    }
    if args.json:
        print(json.dumps(result))
        return 0
    _table(result, designs, summary, t_base, n, commands)
    return 0


def _table(result: dict, designs: list[Design], summary: dict, t_base: float, n: int,
           commands: dict) -> None:
    load0, load1, cores = result["load_before"], result["load_after"], result["cores"]
    ceil = result["ceiling"]
    print(f"{n}-point loss study (ring5, 1.5 s + 1 s warm-up per run), {cores} cores, "
          f"{result['rounds']} interleaved rounds; load average {load0[0]:.1f} before, "
          f"{load1[0]:.1f} after; baselines "
          + " / ".join(f"{t:.1f}" for t in result["baseline_s"]) + " s")
    print()
    print("| case | wall (s) | runs/min | ratio to one process (median; min-max) | "
          "of the ceiling | workers busy | stretch | client+scheduler CPU |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| one process, one run after another (baseline) | {t_base:.1f} | "
          f"{n / t_base * 60:.0f} | 1.00 | | | | |")
    c = summary["ceiling"]
    print(f"| ceiling: pure-Python CPU work, {cores} processes against one | {c['wall_s']:.1f} "
          f"| | {c['ratio']:.2f} ({c['ratio_min']:.2f}-{c['ratio_max']:.2f}) | 1.00 | | | |")
    texts = {"command": "the whole `gridswarm sweep` command (this tree)",
             "command_before": "the whole `gridswarm sweep` command (--before tree)"}
    for name in commands:
        s = summary[name]
        print(f"| {texts[name]} | {s['wall_s']:.1f} | {n / s['wall_s'] * 60:.0f} | "
              f"{s['ratio']:.2f} ({s['ratio_min']:.2f}-{s['ratio_max']:.2f}) | "
              f"{s['of_ceiling']:.2f} | | | |")
    for d in designs:
        s = summary[d.name]
        print(f"| Dask: {d.text} | {s['wall_s']:.1f} | {n / s['wall_s'] * 60:.0f} | "
              f"{s['ratio']:.2f} ({s['ratio_min']:.2f}-{s['ratio_max']:.2f}) | "
              f"{s['ratio'] / ceil:.2f} | {s['busy']:.0%} | {s['stretch']:.2f} | "
              f"{s['client_cpu']:.0%} |")
    if result["swarm_s"] is not None:
        k, t = result["swarm_points"], result["swarm_s"]
        print()
        print(f"`gridswarm sweep --engine swarm`, {k} runs, the whole command: {t:.1f} s, "
              f"{k / t * 60:.1f} runs/min, {(k / t) / (n / t_base):.2f} of one process")
    print()
    per_run = result["per_run_s"]
    print(f"one run alone: {min(per_run):.2f}-{max(per_run):.2f} s "
          f"(first baseline); bench took {result['bench_s']:.0f} s")


if __name__ == "__main__":
    raise SystemExit(main())
