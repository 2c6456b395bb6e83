"""Modes benchmark: the small-signal analysis of the sampled loop against one simulation.

In one process, so the ratios compare runs made on the same machine at the same moment:

1. ``gridswarm modes`` on ``scenarios/ring5_pin13.toml`` (operating point, eigenvalues and
   participations; then again with the limit searches: ts_max, delays, gains) against one
   ``gridswarm simulate`` of the same scenario (1.5 s after a 1 s warm-up; the baseline).
2. The same on a 20-DG chain (``chain20``, a two-way chain graph, pins DG1 and DG11).
3. ``gridswarm select --model loop --m 2`` on ring5: every one of the 10 pin pairs.

Target: the analysis costs less than one simulation (ratio < 1).

Usage: ``.venv/bin/python bench/modes.py [--json]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # threaded BLAS on small matrices thrashes

import dataclasses
import io
import json
import sys
import tempfile
import time
from pathlib import Path

# this file is named like a module of the package: keep its folder off the import path
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

from gridswarm.analysis.limits import limits  # noqa: E402
from gridswarm.analysis.loop_modes import analyse  # noqa: E402
from gridswarm.analysis.sampled_loop import operating_point  # noqa: E402
from gridswarm.analysis.select_cmd import main_loop  # noqa: E402
from gridswarm.experiment.scenario import Experiment, load_scenario  # noqa: E402
from gridswarm.run.simulate import simulate  # noqa: E402
from plant.systems import chain  # noqa: E402
from selector.graphs import read_edgelist  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
RING5 = ROOT / "scenarios" / "ring5_pin13.toml"


def _chain20(folder: Path) -> Experiment:
    """ring5_pin13's settings on :func:`plant.systems.chain` (20 DGs), a two-way chain graph."""
    edges = "\n".join(f"{i} {i + 1}\n{i + 1} {i}" for i in range(1, 20))
    (folder / "chain20.edges").write_text(edges + "\n")
    path = folder / "chain20.toml"
    path.write_text('[run]\nsystem = "ring5"\nduration = 1.5\nwarmup = 1.0\n'
                    '[control]\npins = [1, 3]\n')
    base = load_scenario(path)
    return dataclasses.replace(base, path=folder / "chain20", system=chain(20, name="chain20"),
                               graph=read_edgelist(folder / "chain20.edges"), pins=(1, 11))


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def case(exp: Experiment) -> dict:
    """Time the analysis, the analysis with limits, and one simulation of a scenario."""
    t_sim, result = _timed(lambda: simulate(exp))
    t_ana, ana = _timed(lambda: analyse(exp))
    t_lim, lim = _timed(lambda: limits(exp, operating_point(exp)))
    return {
        "scenario": exp.path.stem, "n_states": ana.n_states, "simulate_s": t_sim,
        "simulate_plant_s": result.wall_s, "modes_s": t_ana, "limits_s": t_lim,
        "modes_with_limits_s": t_ana + t_lim, "ratio_modes": t_ana / t_sim,
        "ratio_with_limits": (t_ana + t_lim) / t_sim, "rate_v": ana.rate_v,
        "rate_f": ana.rate_f, "stable": ana.stable, "ts_max": lim.ts_max,
        "delay_max": lim.delay_max, "delay_max_plant": lim.delay_max_plant,
    }


def main() -> int:
    as_json = "--json" in sys.argv[1:]
    with tempfile.TemporaryDirectory() as tmp:
        rows = [case(load_scenario(RING5)), case(_chain20(Path(tmp)))]
    exp = load_scenario(RING5)
    t_sim, _ = _timed(lambda: simulate(exp))
    t_sel, sel = _timed(lambda: main_loop(str(RING5), 2, None, True, io.StringIO()))
    select = {"simulate_s": t_sim, "select_s": t_sel, "ratio": t_sel / t_sim,
              "pins": sel["pins"], "rate_v": sel["loop"]["rate_v"],
              "rate_f": sel["loop"]["rate_f"], "sets": len(sel["ranking"])}
    if as_json:
        print(json.dumps({"cases": rows, "select_loop_m2": select}))
        return 0
    print("| scenario | states | simulate (baseline) | modes | ratio | modes + limits | ratio |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scenario']} | {r['n_states']} | {r['simulate_s']:.2f} s | "
              f"{r['modes_s']:.2f} s | {r['ratio_modes']:.2f} | {r['modes_with_limits_s']:.2f} s"
              f" | {r['ratio_with_limits']:.2f} |")
    print()
    print("| scenario | rate v | rate f | ts_max | delay_max | delay_max_plant |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scenario']} | {_f(r['rate_v'])} | {_f(r['rate_f'])} | {_ms(r['ts_max'])} | "
              f"{_ms(r['delay_max'])} | {_ms(r['delay_max_plant'])} |")
    print()
    print("| select --model loop --m 2 (ring5, 10 sets) | simulate (baseline) | ratio | best |")
    print("|---|---|---|---|")
    pins = ", ".join(f"DG{p}" for p in select["pins"])
    print(f"| {select['select_s']:.2f} s | {select['simulate_s']:.2f} s | {select['ratio']:.2f} | "
          f"{pins}: v {_f(select['rate_v'])}, f {_f(select['rate_f'])} 1/s |")
    return 0


def _f(x) -> str:
    return "-" if x is None else f"{x:.3g}"


def _ms(x) -> str:
    return "none found" if x is None else f"{x * 1e3:.3g} ms"


if __name__ == "__main__":
    raise SystemExit(main())
