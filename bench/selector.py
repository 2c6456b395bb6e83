"""Selector benchmark: quality against the exact optimum, and runtime on large graphs.

1. Quality: on seeded random digraphs (Erdos-Renyi and small-world, N from 10 to 20, m from 1
   to 3, each with a directed spanning tree) the mean and worst ratio phi_method / phi_exact.
2. Runtime: every method at N = 50, 200, 1000 with m = 5 (exact skipped), with the ratio of its
   phi to the best phi found by any method on that graph, and the runtime against the paper's
   Algorithm 1 measured in the same run.

Run: ``.venv/bin/python bench/selector.py [--graphs 40] [--sizes 50,200,1000] [--seed 1]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path and its name would shadow the
# selector package: drop the folder before importing it.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import networkx as nx  # noqa: E402
import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from selector import methods, select  # noqa: E402
from selector._engine import Spectrum  # noqa: E402
from selector.graphs import from_links, root_groups  # noqa: E402

__all__ = ["erdos_renyi", "main", "small_world"]

QUALITY_METHODS = ("paper", "degree", "leftvec", "greedy", "swap", "best")
TIMED_METHODS = ("paper", "degree", "leftvec", "greedy", "swap", "best")


def erdos_renyi(n: int, mean_degree: float, rng: np.random.Generator) -> nx.DiGraph:
    """Directed G(n, p) with ``p = mean_degree / (n - 1)``, redrawn until it has a spanning tree."""
    p = min(1.0, mean_degree / (n - 1))
    while True:
        A = rng.random((n, n)) < p
        np.fill_diagonal(A, False)
        G = from_links([(j + 1, i + 1) for j, i in zip(*np.nonzero(A), strict=True)], n)
        if len(root_groups(G)) == 1:
            G.graph["name"] = f"er{n}"
            return G


def small_world(n: int, k: int, rng: np.random.Generator, beta: float = 0.2) -> nx.DiGraph:
    """Watts-Strogatz ring (k neighbours, rewiring beta); each link two-way with probability 1/2,
    else one way in a random direction; redrawn until it has a spanning tree."""
    while True:
        U = nx.watts_strogatz_graph(n, k, beta, seed=int(rng.integers(2**31)))
        links = []
        for u, v in U.edges():
            r = rng.random()
            if r < 0.5:
                links += [(u + 1, v + 1), (v + 1, u + 1)]
            else:
                links.append((u + 1, v + 1) if r < 0.75 else (v + 1, u + 1))
        G = from_links(links, n)
        if len(root_groups(G)) == 1:
            G.graph["name"] = f"sw{n}"
            return G


def quality(count: int, seed: int) -> tuple[dict[str, list[float]], float]:
    """Ratios phi_method / phi_exact over *count* graphs of each family; total exact time."""
    rng = np.random.default_rng(seed)
    ratios: dict[str, list[float]] = {name: [] for name in QUALITY_METHODS}
    t_exact = 0.0
    for k in range(2 * count):
        n = int(rng.integers(10, 21))
        m = int(rng.integers(1, 4))
        G = erdos_renyi(n, 2.5, rng) if k % 2 == 0 else small_world(n, 4, rng)
        sp = Spectrum(G, 0.2)
        t = time.perf_counter()
        opt = sp.phi(tuple(p - 1 for p in methods.exact(G, m, spectrum=sp).pins))
        t_exact += time.perf_counter() - t
        for name in QUALITY_METHODS:
            pins = methods.METHODS[name](G, m).pins
            ratios[name].append(sp.phi(tuple(p - 1 for p in pins)) / opt)
    return ratios, t_exact


def runtime(sizes: list[int], seed: int, m: int = 5) -> list[tuple]:
    """(family, N, method, seconds, phi) for every method on one graph per family and size."""
    rng = np.random.default_rng(seed)
    rows = []
    for n in sizes:
        graphs = {
            "erdos-renyi": erdos_renyi(n, 2 * math.log(n), rng),
            "small-world": small_world(n, 6, rng),
        }
        for family, G in graphs.items():
            for name in TIMED_METHODS:
                fn = methods.METHODS[name]
                repeat = 3 if n <= 200 else 1
                best_t, pins = math.inf, ()
                for _ in range(repeat):
                    t = time.perf_counter()
                    pins = fn(G, m).pins
                    best_t = min(best_t, time.perf_counter() - t)
                t = time.perf_counter()
                sel = select(G, m=m, method="best") if name == "best" else None
                full = time.perf_counter() - t if sel is not None else None
                value = Spectrum(G, 0.2).phi(tuple(p - 1 for p in pins))
                rows.append((family, n, name, best_t, value, full))
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run both parts and print the tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--graphs", type=int, default=40, help="graphs per family for quality")
    ap.add_argument("--sizes", default="50,200,1000", help="N for the runtime part")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    console = Console(width=120)

    ratios, t_exact = quality(args.graphs, args.seed)
    t = Table(
        title=f"phi_method / phi_exact on {2 * args.graphs} random digraphs "
        "(N 10-20, m 1-3, g 0.2; baseline: exact)"
    )
    for col in ("method", "mean ratio", "worst ratio", "optimal on"):
        t.add_column(col, justify="right" if col != "method" else "left")
    for name, vals in ratios.items():
        arr = np.array(vals)
        hits = int(np.sum(arr >= 1 - 1e-9))
        t.add_row(name, f"{arr.mean():.4f}", f"{arr.min():.4f}", f"{hits}/{arr.size}")
    t.caption = f"exact search took {t_exact:.2f} s in all"
    console.print(t)

    rows = runtime([int(s) for s in args.sizes.split(",")], args.seed)
    t = Table(title="runtime at m = 5 (exact skipped); baseline: the paper's Algorithm 1")
    for col in ("graph", "N", "method", "time", "x paper", "phi / best phi", "select() total"):
        t.add_column(col, justify="left" if col in ("graph", "method") else "right")
    by_graph: dict[tuple[str, int], list[tuple]] = {}
    for row in rows:
        by_graph.setdefault(row[:2], []).append(row)
    for (family, n), group in by_graph.items():
        top = max(r[4] for r in group)
        base = next(r[3] for r in group if r[2] == "paper")
        for _, _, name, secs, value, full in group:
            total = f"{full * 1e3:.0f} ms" if full is not None else ""
            ratio = value / top if top > 0 else float("nan")
            t.add_row(
                family,
                str(n),
                name,
                f"{secs * 1e3:.1f} ms",
                f"{secs / base:.2f}",
                f"{ratio:.4f}",
                total,
            )
    console.print(t)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
