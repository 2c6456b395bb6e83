"""``gridswarm select``: pin selection by the consensus (``--model consensus``, the default) or
by the whole sampled loop (``--model loop``).

``--model consensus`` is :mod:`selector.cli` unchanged: a communication graph, phi of
``L + gZ``. ``--model loop`` takes a scenario file and ranks every pin set of the asked size by
the voltage and frequency rates the loop's modes predict (:mod:`gridswarm.analysis.loop_modes`), the
slower of the two first; with ``--rate LAMBDA`` it takes the fewest pins whose two rates both reach
LAMBDA. When no set does, it names the mode that holds the best set back and scans the
scenario's gains one at a time for values that would reach LAMBDA.

LAMBDA must be a positive, finite number of 1/s (as for ``--model consensus``). When no pin set
tried gives a stable loop there is no answer: the command says so in one line (``"pins":
null`` with ``--json``) and exits with code 1 (:data:`NO_ANSWER`), bad input being 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING, TextIO

from gridswarm.exceptions import ScenarioError, UsageError

if TYPE_CHECKING:  # the loop model (scipy, the plant's linearisation) only for --model loop
    from gridswarm.experiment.scenario import Experiment

__all__ = ["NO_ANSWER", "LoopChoice", "main_loop", "rank_loop", "register"]

NO_ANSWER = 1
"""Exit code of ``select --model loop`` when no pin set tried makes the loop stable."""

#: gain multipliers tried when no pin set reaches the asked rate
_GAIN_GRID = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.25, 1.5, 2.0, 3.0, 4.0)
_EXACT_MAX = 2000  # pin sets analysed at most


@dataclass(frozen=True)
class LoopChoice:
    """One pin set scored by the loop."""

    pins: tuple[int, ...]
    rate_v: float | None
    rate_f: float | None
    limited_by: list[str]
    stable: bool

    @property
    def score(self) -> float:
        """The slower of the two rates (0 when unstable or not observed)."""
        if not self.stable:
            return 0.0
        return min(self.rate_v or 0.0, self.rate_f or 0.0)

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"pins": list(self.pins), "rate_v": self.rate_v, "rate_f": self.rate_f,
                "limited_by": self.limited_by, "stable": self.stable}


def rank_loop(exp: Experiment, m: int, gains=None, context=None) -> list[LoopChoice]:
    """Every m-set of pins scored by the loop, best first (ties: the smaller DG numbers)."""
    from gridswarm.analysis.loop_modes import analyse

    n = exp.n_dg
    if not 1 <= m <= n:
        raise ScenarioError(f"select: --m must be in 1..{n}, got {m}")
    if math.comb(n, m) > _EXACT_MAX:
        raise ScenarioError(f"select --model loop: C({n}, {m}) = {math.comb(n, m)} pin sets is "
                            f"more than {_EXACT_MAX}")
    gains = exp.gains if gains is None else gains
    point, shifted, plant = context or _context(exp, gains.ts)
    out = []
    for pins in itertools.combinations(range(1, n + 1), m):
        ana = analyse(exp, gains=gains, pins=pins, point=point, shifted=shifted, plant=plant)
        out.append(LoopChoice(pins, ana.rate_v, ana.rate_f, ana.limited_by, ana.stable))
    out.sort(key=lambda c: (-c.score, c.pins))
    return out


def main_loop(scenario: str, m: int | None, rate: float | None, as_json: bool = False,
              out: TextIO | None = None) -> dict:
    """``select --model loop``: rank pin sets of a scenario by the loop's predicted rates.

    ``"pins"`` is None in the result when no set tried is stable (see :data:`NO_ANSWER`).
    """
    from gridswarm.experiment.scenario import load_scenario
    from selector.paper import check_positive_rate

    stream = out if out is not None else sys.stdout
    if rate is not None:
        check_positive_rate(rate)
    elif m is None:
        raise UsageError("select --model loop: give --m M or --rate LAMBDA")
    exp = load_scenario(scenario)
    if not exp.scenario.control.secondary:
        raise ScenarioError(f"{scenario}: control.secondary is false: nothing to pin")
    ctx = _context(exp, exp.gains.ts)
    result: dict = {"scenario": scenario, "model": "loop", "target_rate": rate}
    ranked = rank_loop(exp, m, context=ctx) if m is not None else _fewest(exp, rate or 0.0, ctx)
    best = ranked[0]
    result.update(pins=list(best.pins), loop=best.to_dict(),
                  ranking=[c.to_dict() for c in ranked])
    if not best.stable:  # no answer: say so, never name an unstable set as the choice
        k = len(best.pins)
        result.update(pins=None, text=(
            f"no set of {k} pin(s) makes the loop stable (all {len(ranked)} analysed)"
            if m is not None else
            f"no set of 1 to {k} pin(s) makes the loop stable (every such set analysed)"))
    if rate is not None and best.score < rate:
        result["reached"] = False
        if best.stable:
            result["bottleneck"] = _bottleneck(exp, best, rate, ctx)
    elif rate is not None:
        result["reached"] = True
    if as_json:
        stream.write(json.dumps(result, allow_nan=False) + "\n")
    else:
        _render(result, stream)
    return result


def _fewest(exp: Experiment, rate: float, ctx) -> list[LoopChoice]:
    """The ranking of the fewest pins whose best set reaches ``rate``; or of the size where more
    pins stop helping (the best score grows less than 2%)."""
    ranked: list[LoopChoice] = []
    last = -1.0
    for size in range(1, exp.n_dg + 1):
        if math.comb(exp.n_dg, size) > _EXACT_MAX:
            break
        ranked = rank_loop(exp, size, context=ctx)
        if ranked[0].score >= rate or ranked[0].score <= 1.02 * last:
            break
        last = ranked[0].score
    return ranked


def _context(exp: Experiment, ts: float):
    from gridswarm.analysis.loop_modes import shifted_point
    from gridswarm.analysis.sampled_loop import discrete_plant, operating_point

    point = operating_point(exp)
    return point, shifted_point(exp), discrete_plant(point, ts)


def _bottleneck(exp: Experiment, best: LoopChoice, rate: float, ctx) -> dict:
    """Which loop holds the best set back, and single-gain changes that reach ``rate``."""
    from gridswarm.analysis.loop_modes import analyse

    which = "frequency" if (best.rate_f or 0.0) < (best.rate_v or 0.0) else "voltage"
    slow = best.rate_f if which == "frequency" else best.rate_v
    slow_text = "no rate found" if slow is None else f"{slow:.3g} 1/s"
    lifts = {}
    for name in ("c_v", "c_w", "c_p"):
        base = getattr(exp.gains, name)
        ok = []
        for k in _GAIN_GRID:
            gains = dataclasses.replace(exp.gains, **{name: base * k})
            ana = analyse(exp, gains=gains, pins=best.pins, point=ctx[0], shifted=ctx[1],
                          plant=ctx[2])
            score = min(ana.rate_v or 0.0, ana.rate_f or 0.0) if ana.stable else 0.0
            if score >= rate:
                ok.append(base * k)
        lifts[name] = [min(ok), max(ok)] if ok else None
    text = (f"{which} limited to {slow_text} for the best set "
            f"{{{', '.join(f'DG{p}' for p in best.pins)}}}, mode of "
            f"{', '.join(best.limited_by[:3])}")
    found = [f"{k} in [{v[0]:g}, {v[1]:g}]" for k, v in lifts.items() if v]
    text += ("; " + " or ".join(found) + f" reaches {rate:g} (gains tried one at a time, "
             f"{_GAIN_GRID[0]:g}-{_GAIN_GRID[-1]:g} times the scenario's)") if found else (
        f"; no single gain change within {_GAIN_GRID[0]:g}-{_GAIN_GRID[-1]:g} times the "
        f"scenario's reaches {rate:g}")
    return {"output": which, "rate": slow, "limited_by": best.limited_by,
            "gain_ranges": lifts, "text": text}


def _render(result: dict, stream) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(file=stream, highlight=False, soft_wrap=False)
    t = Table(title=f"pin sets of {result['scenario']} by the loop's predicted rates")
    for col in ("pins", "rate v 1/s", "rate f 1/s", "limited by"):
        t.add_column(col)
    for c in result["ranking"][:15]:
        t.add_row(", ".join(f"DG{p}" for p in c["pins"]), _f(c["rate_v"]), _f(c["rate_f"]),
                  ", ".join(c["limited_by"][:3]) if c["stable"] else "UNSTABLE")
    console.print(t)
    if result["pins"] is None:
        console.print(f"no answer: {result['text']}", soft_wrap=True)
        return
    console.print(f"chosen: {', '.join(f'DG{p}' for p in result['pins'])}")
    if "bottleneck" in result:
        console.print(f"target {result['target_rate']:g} 1/s not reached: "
                      f"{result['bottleneck']['text']}")


def _f(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def register(subparsers) -> None:
    """Add ``gridswarm select`` (the selector's command plus ``--model``)."""
    from selector import cli as selector_cli

    selector_cli.register(subparsers)
    p = subparsers.choices["select"]
    p.add_argument("--model", choices=("consensus", "loop"), default="consensus",
                   help="consensus: phi of L + gZ on GRAPH (default); loop: GRAPH is a "
                        "scenario file, ranked by the whole sampled loop's modes")
    consensus = p.get_default("func")
    p.set_defaults(func=lambda a: _run(a, consensus))


def _run(args: argparse.Namespace, consensus) -> int:
    if args.model == "consensus":
        return consensus(args)
    result = main_loop(args.graph, args.m, args.rate, args.json)
    return NO_ANSWER if result["pins"] is None else 0

