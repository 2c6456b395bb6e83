"""``gridswarm select``: choose the DGs to pin and show what the choice achieves.

    gridswarm select GRAPH (--m M | --rate LAMBDA) [--g 0.2] [--c 400]
                     [--method paper|greedy|leftvec|degree|exact|swap|best] [--json]

GRAPH is a built-in graph (``ring5``, ``bidram4``), a generated graph ``KIND:N[,KEY=VALUE...]``
(``small-world:20,k=4,p=0.2,seed=1``, ``erdos-renyi:30,p=0.2``, ``ring:10,directed=true``,
``path:N``, ``star:N``, ``geometric:N,radius=0.3``; :func:`selector.generators.parse_spec`) or an
edge-list file (one ``FROM TO`` link per line, DGs from 1, ``#`` comments). Bad input raises a
:class:`selector.exceptions.SelectorError` (a ``ValueError``), which the ``gridswarm`` entry point
prints as one line with exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TextIO

from rich.console import Console
from rich.table import Table

from selector.methods import METHODS
from selector.selection import Selection, select

__all__ = ["SelectConfig", "main", "register", "render"]

log = logging.getLogger(__name__)

#: Candidate scores shown in the human table (the best ones); --json lists them all.
SHOW_SCORES = 15


@dataclass(frozen=True)
class SelectConfig:
    """What ``gridswarm select`` was asked (one field per command-line option).

    Attributes
    ----------
    graph : str
        Built-in graph name or edge-list file.
    m : int or None
        Number of pins (Pinning Problem 1).
    rate : float or None
        Desired convergence rate in 1/s (Pinning Problem 2).
    g : float
        Pinning gain, default 0.2.
    c : float
        Coupling gain, default 400.
    method : str
        Selection method, default "best".
    json : bool
        Print one JSON object instead of tables.
    """

    graph: str
    m: int | None = None
    rate: float | None = None
    g: float = 0.2
    c: float = 400.0
    method: str = "best"
    json: bool = False


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``select`` sub-command to the ``gridswarm`` parser."""
    p = subparsers.add_parser(
        "select",
        help="choose the DGs to pin (paper's Algorithms 1-2, exact, greedy, ...)",
        description="Choose the pinning set of a communication graph (Talebi et al., Sec. IV).",
    )
    p.add_argument(
        "graph", metavar="GRAPH",
        help="built-in graph (ring5, bidram4), generated graph KIND:N[,KEY=VALUE...] "
             "(small-world:20,k=4,p=0.2,seed=1) or edge-list file"
    )
    want = p.add_mutually_exclusive_group(required=True)
    want.add_argument("--m", type=int, metavar="M", help="number of pins (Pinning Problem 1)")
    want.add_argument(
        "--rate", type=float, metavar="LAMBDA", help="desired convergence rate, 1/s (Problem 2)"
    )
    p.add_argument("--g", type=float, default=0.2, help="pinning gain (default 0.2)")
    p.add_argument("--c", type=float, default=400.0, help="coupling gain c_v = c_w (default 400)")
    p.add_argument("--method", choices=list(METHODS), default="best", help="default: best")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_run)


def main(cfg: SelectConfig, out: TextIO | None = None) -> int:
    """Run a selection and print it; returns the exit code (0).

    Examples
    --------
    >>> import io
    >>> buf = io.StringIO()
    >>> main(SelectConfig("ring5", rate=10, method="paper", json=True), buf)
    0
    >>> json.loads(buf.getvalue())["pins"]
    [2]
    """
    stream = out if out is not None else sys.stdout
    sel = select(cfg.graph, m=cfg.m, rate=cfg.rate, g=cfg.g, c=cfg.c, method=cfg.method)
    if cfg.json:
        stream.write(json.dumps(sel.to_dict(), allow_nan=False) + "\n")
    else:
        render(sel, Console(file=stream, highlight=False, soft_wrap=False))
    return 0


def render(sel: Selection, console: Console) -> None:
    """Print a selection as rich tables: the choice, the bounds, the last step's scores."""
    console.print(_summary(sel))
    console.print(_bounds_table(sel))
    console.print(_scores_table(sel))


# --------------------------------------------------------------------------------------------


def _run(args: argparse.Namespace) -> int:
    cfg = SelectConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(SelectConfig)})
    return main(cfg)


def _dgs(pins: Iterable[int]) -> str:
    return "{" + ", ".join(f"DG{p}" for p in pins) + "}"


def _fmt(value: float | None) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.6g}"


def _summary(sel: Selection) -> Table:
    t = Table(title=f"pinning set for {sel.graph} ({sel.n} DGs)", show_header=False)
    t.add_column("key", style="bold")
    t.add_column("value")
    via = sel.method if sel.via == sel.method else f"{sel.method} (ran {sel.via})"
    t.add_row("method", via)
    if sel.target_rate is not None:
        t.add_row("desired rate", f"{sel.target_rate:g} 1/s  (mu* = {sel.mu_star:.6g})")
    t.add_row("pins", _dgs(sel.pins))
    others = [_dgs(tie) for tie in sel.ties if tie != sel.pins]
    t.add_row("tied sets", ", ".join(others) if others else "none")
    t.add_row("phi = min Re eig(L + gZ)", _fmt(sel.phi))
    t.add_row("rate = c * phi", f"{sel.rate:.4g} 1/s")
    t.add_row("lambda_min sym. part", _fmt(sel.phi_sym))
    t.add_row("g, c", f"{sel.g:g}, {sel.c:g}")
    return t


def _bounds_table(sel: Selection) -> Table:
    b = sel.bounds
    t = Table(title="Appendix bounds (phi_l <= phi <= phi_u)")
    for col in ("bound", "lower", "holds", "upper", "holds"):
        t.add_column(col)
    yes = {True: "yes", False: "NO"}
    t.add_row(
        "as printed",
        _fmt(b["lower"]),
        yes[bool(b["lower_holds"])],
        _fmt(b["upper"]),
        yes[bool(b["upper_holds"])],
    )
    t.add_row(
        "corrected",
        _fmt(b["corrected_lower"]),
        yes[bool(b["corrected_lower_holds"])],
        _fmt(b["corrected_upper"]),
        yes[bool(b["corrected_upper_holds"])],
    )
    if not b["undirected"]:
        t.caption = "the graph has one-way links: the Appendix bounds are stated for two-way links"
    return t


def _scores_table(sel: Selection) -> Table:
    ranked = sorted(sel.scores.items(), key=lambda kv: (-_key(kv[1]), kv[0]))
    shown = ranked[:SHOW_SCORES]
    t = Table(title=f"last step: {sel.score_name}")
    t.add_column("DG", justify="right")
    t.add_column("score", justify="right")
    t.add_column("", justify="left")
    for dg, value in shown:
        mark = "chosen" if dg in sel.pins else ""
        t.add_row(str(dg), _fmt_score(value), mark)
    if len(ranked) > len(shown):
        t.caption = f"{len(shown)} of {len(ranked)} candidates shown (--json lists all)"
    return t


def _key(value: float) -> float:
    return value if math.isfinite(value) else -math.inf


def _fmt_score(value: float) -> str:
    if value == -math.inf:
        return "-inf"
    return _fmt(value)
