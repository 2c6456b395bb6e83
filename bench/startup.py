"""Start-up benchmark: how long people wait for a short command, against bare Python, in one run.

1. The baseline: ``python -c "import numpy, zenoh"`` (a fresh interpreter and the two imports
   that every process of the swarm pays), measured beside the commands, in the same rounds.
2. ``gridswarm simulate`` of the paper's case (``scenarios/ring5_pin3.toml``), command to prompt
   less its own simulation time (``wall_s`` of its ``report.json``): the fixed cost of the command
   (imports, loading the scenario, writing the report and ``run.rrd``). Target: at most 4x the
   baseline.
3. ``gridswarm run`` of a 0.01 s scenario (10 ticks), command to prompt: the fixed cost of a
   swarm run (eight processes that each start Python and Zenoh, the wait until all are alive,
   the end, the recording's files). Target: at most 8x the baseline.

Each round times every command once, in turn, for every tree (``--tree PATH`` adds another
checkout of the project, timed with its own code: e.g. the commit a change started from), so a
loaded machine slows them alike; the figures are medians over the rounds and the ratios are
medians divided by the baseline's median of the same run. Every tree's bytecode is cached
first (``compileall``), so that none is timed compiling its sources.

Run ``.venv/bin/python bench/startup.py [--rounds N] [--tree PATH] [--json]``.

::

    round k:  python -c "import numpy, zenoh"
              gridswarm simulate ring5_pin3 --json     gridswarm run (10 ticks) --json
              (and the same two commands for every --tree)
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

__all__ = ["TARGETS", "main", "measure", "print_table"]

ROOT = Path(__file__).resolve().parents[1]

TARGETS = {"simulate": 4.0, "run": 8.0}
"""Each command's target: at most this many times the baseline (issue 19)."""

TINY = """
[run]
system = "ring5"
duration = 0.01
warmup = 0.0
initial = "steady"
ts = 1e-3

[control]
pins = [3]
c_v = 40.0
c_w = 40.0
c_p = 40.0
"""
"""A swarm run of 10 ticks: what is left is the command's fixed cost."""

_TIMEOUT_S = 600.0  # one command, on a machine loaded to its limits


def _timed(argv: Sequence[str], tree: Path) -> tuple[float, subprocess.CompletedProcess]:
    """Wall seconds of one command run with ``tree``'s code (its folder first on the path)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t0 = time.perf_counter()
    done = subprocess.run(list(argv), cwd=tree, env=env, capture_output=True, text=True,
                          timeout=_TIMEOUT_S, check=False)  # fmt: skip
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} (in {tree}) failed with code {done.returncode}: "
                           f"{done.stderr.strip()[-400:]}")
    return wall, done


def _compile(tree: Path) -> None:
    """Cache the bytecode of ``tree``'s packages (``compileall``), so that no tree is timed
    compiling its sources (``PYTHONDONTWRITEBYTECODE`` would make every process do it)."""
    packages = [str(tree / p) for p in ("bus", "selector", "plant", "agents", "gridswarm")]
    subprocess.run([sys.executable, "-m", "compileall", "-q", *packages], cwd=tree,
                   capture_output=True, timeout=_TIMEOUT_S, check=False)  # fmt: skip


def _simulate(tree: Path, out: Path) -> tuple[float, float]:
    """Command to prompt of ``gridswarm simulate`` of the paper's case, and its simulation's
    own time (``wall_s`` of its report)."""
    argv = [sys.executable, "-m", "gridswarm.cli", "simulate", "scenarios/ring5_pin3.toml",
            "--out", str(out), "--json"]  # fmt: skip
    wall, _ = _timed(argv, tree)
    return wall, float(json.loads((out / "report.json").read_text())["wall_s"])


def _run(tree: Path, scenario: Path, out: Path) -> float:
    """Command to prompt of ``gridswarm run`` of :data:`TINY`."""
    argv = [sys.executable, "-m", "gridswarm.cli", "run", str(scenario), "--out", str(out),
            "--json", "--no-progress"]  # fmt: skip
    wall, done = _timed(argv, tree)
    report = json.loads(done.stdout.splitlines()[-1])
    if report.get("partial"):
        raise RuntimeError(f"gridswarm run (in {tree}) reported a partial run")
    return wall


def measure(trees: dict[str, Path], rounds: int) -> dict:
    """Time the baseline and both commands ``rounds`` times for every tree; return the medians.

    Returns ``{"python_s", "rounds", "trees": {label: {"simulate_s", "run_s", "simulate_x",
    "run_x", "simulate_min_s", ..., "samples": {...}}}}`` (``*_x``: the command's median over
    the baseline's; ``simulate`` is command to prompt less the simulation, whose own times are
    ``samples["simulation"]``, and the whole command's ``samples["simulate_command"]``).
    """
    python: list[float] = []
    samples: dict[str, dict[str, list[float]]] = {
        k: {"simulate": [], "run": [], "simulation": [], "simulate_command": []} for k in trees}
    with tempfile.TemporaryDirectory(prefix="gs-startup-") as tmp:
        scenario = Path(tmp) / "tiny.toml"
        scenario.write_text(TINY)
        for k in range(rounds):
            python.append(_timed([sys.executable, "-c", "import numpy, zenoh"], ROOT)[0])
            for label, tree in trees.items():
                out = Path(tmp) / f"{label}-{k}"
                wall, sim = _simulate(tree, out / "sim")
                samples[label]["simulate"].append(wall - sim)
                samples[label]["simulation"].append(sim)
                samples[label]["simulate_command"].append(wall)
                samples[label]["run"].append(_run(tree, scenario, out / "run"))
            print(f"round {k + 1}/{rounds} done", file=sys.stderr)
    base = statistics.median(python)
    found: dict = {"python_s": base, "rounds": rounds, "python_samples": python, "trees": {}}
    for label, got in samples.items():
        row: dict = {"tree": str(trees[label]), "samples": got}
        for cmd, xs in got.items():
            row[f"{cmd}_s"] = statistics.median(xs)
            row[f"{cmd}_min_s"], row[f"{cmd}_max_s"] = min(xs), max(xs)
            if cmd in TARGETS:
                row[f"{cmd}_x"] = statistics.median(xs) / base
        for cmd, bound in TARGETS.items():
            row[f"{cmd}_ok"] = row[f"{cmd}_x"] <= bound
        found["trees"][label] = row
    found["python_min_s"], found["python_max_s"] = min(python), max(python)
    return found


def print_table(found: dict) -> None:
    """One row per tree and command: median, min, max seconds and the ratio to the baseline."""
    print(f"baseline python -c 'import numpy, zenoh': {found['python_s']:.3f} s "
          f"(median of {found['rounds']}); load average {found['load_avg']} (1, 5, 15 min at "
          "the start; 1 min at the end)")  # fmt: skip
    print(f"{'tree':<10}{'command':<34}{'median s':>10}{'min s':>8}{'max s':>8}{'x python':>10}"
          f"{'target':>8}")  # fmt: skip
    what = {"simulate": "simulate ring5_pin3 less its sim", "run": "run, 10 ticks"}
    for label, row in found["trees"].items():
        for cmd, text in what.items():
            xs = row["samples"][cmd]
            print(f"{label:<10}{text:<34}{row[cmd + '_s']:>10.3f}{min(xs):>8.3f}{max(xs):>8.3f}"
                  f"{row[cmd + '_x']:>10.2f}{'<= ' + format(TARGETS[cmd], 'g'):>8}")
        print(f"{label:<10}{'(the simulation itself)':<34}{row['simulation_s']:>10.3f}"
              f"{row['simulation_min_s']:>8.3f}{row['simulation_max_s']:>8.3f}")
    print("(x python: the command's median over the baseline's median in this run)")


def main(argv: Sequence[str] | None = None) -> int:
    """Measure; print the table, or with ``--json`` one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="rounds (each command once)")
    parser.add_argument("--tree", action="append", default=[], metavar="[LABEL=]PATH",
                        help="also time the checkout at PATH (e.g. the commit before a change); "
                             "repeatable")  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error(f"--rounds must be at least 1, got {args.rounds}")
    trees = {"this": ROOT}
    for k, spec in enumerate(args.tree):
        label, _, path = spec.rpartition("=")
        tree = Path(path).resolve()
        if not (tree / "gridswarm" / "cli.py").is_file():
            parser.error(f"--tree {spec}: no checkout of the project there (no gridswarm/cli.py)")
        trees[label or f"tree{k + 1}"] = tree
    for tree in trees.values():  # a tree without cached bytecode would compile in every process
        _compile(tree)
    load0 = os.getloadavg()
    found = measure(trees, args.rounds)
    found["load_avg"] = [round(x, 2) for x in (*load0, *os.getloadavg()[:1])]
    this = found["trees"]["this"]
    found.update({k: this[k] for k in ("simulate_s", "run_s", "simulate_x", "run_x",
                                       "simulation_s", "simulate_command_s", "simulate_ok",
                                       "run_ok")}, targets=TARGETS)  # fmt: skip
    if args.json:
        print(json.dumps(found))
    else:
        print_table(found)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
