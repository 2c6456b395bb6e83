"""``gridswarm system show``: a microgrid as tables, and drawn to a PNG.

    gridswarm system show FILE|NAME [--graph GRAPH] [--png PATH]

FILE is a system file (``[[dg]]``, ``[[line]]``, ``[[load]]``, ``[[bus]]``; see
:mod:`plant.sysfile`) or a scenario file (its system and communication graph, every override
applied); NAME a built-in system (``bidram4``, ``ring5``) or a family (``chain:N``, ``ring:N``).
The tables list the DGs (bus, type, droop gains, coupling impedance, set points), the lines and
the loads; ``--png`` draws the buses, the lines, the DGs and the communication graph (matplotlib
is imported only then; the file is written whole or not at all). ``--graph`` names the
communication graph to show: a built-in, an edge-list file, or a generated graph
``KIND[,KEY=VALUE...]`` (``small-world,k=4,p=0.2,seed=1``; see
:func:`selector.generators.parse_spec`); by default the system's own (none for a system file).
"""

from __future__ import annotations

import argparse
import io
import logging
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import msgspec
import networkx as nx

from gridswarm.exceptions import ScenarioError, UsageError

if TYPE_CHECKING:
    from plant.systems import System

__all__ = ["SystemView", "draw", "load_view", "register", "render"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SystemView:
    """What ``system show`` shows: the system and its communication graph (None: none given)."""

    system: System
    graph: nx.DiGraph | None
    source: str


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``gridswarm system`` (sub-commands ``show``, ``import``, ``check``)."""
    p = subparsers.add_parser("system", help="show, import (pandapower) or check a microgrid",
                              description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="action", required=True, parser_class=type(p))
    show = sub.add_parser("show", help="print a system as tables; --png draws it")
    show.add_argument("target", metavar="FILE|NAME",
                      help="system file, scenario file, built-in system or chain:N / ring:N")
    show.add_argument("--graph", metavar="GRAPH",
                      help="communication graph: built-in, edge-list file or KIND[,KEY=VALUE...]")
    show.add_argument("--png", type=Path, metavar="PATH", help="draw the system to this PNG")
    show.set_defaults(func=_run)
    from gridswarm.experiment import grid_cmd

    grid_cmd.register(sub)


def load_view(target: str, graph: str | None = None) -> SystemView:
    """The system (and graph) ``target`` names; ScenarioError (one line) if anything is wrong."""
    from gridswarm.experiment.scenario import (
        ControlSection,
        RunSection,
        Scenario,
        is_system_file,
        load_scenario,
        read_system,
        resolve,
    )

    if target.endswith(".toml") and _is_scenario(target):
        if graph is not None:
            raise UsageError("system show: --graph is for a system; a scenario has its own graph")
        exp = load_scenario(target)
        return SystemView(exp.system, exp.graph, target)
    path = Path(target) if is_system_file(target) else None
    name = path.name if path is not None else target
    spec = _graph_arg(graph) if graph is not None else None
    if path is not None and spec is None:  # a system file has no graph of its own
        from plant.exceptions import ModelError
        from plant.systems import build_system

        base = read_system(name, path, target)
        assert base is not None
        try:
            return SystemView(build_system(base), None, target)
        except ModelError as exc:
            raise ScenarioError(f"{target}: {exc}") from None
    scenario = Scenario(run=RunSection(system=name, duration=1.0),
                        control=ControlSection(secondary=False, graph=spec))
    try:
        exp = resolve(scenario, path=path)
    except ScenarioError as exc:  # a name has no file to name: "<scenario>: " says nothing
        raise ScenarioError(str(exc).removeprefix("<scenario>: ")) from None
    return SystemView(exp.system, exp.graph, target)


def render(view: SystemView, out: TextIO) -> None:
    """Print the system as tables: summary, DGs, lines, loads."""
    from rich.console import Console
    from rich.table import Table

    from plant.params import TYPE_I, TYPE_II

    s = view.system
    console = Console(file=out, highlight=False, soft_wrap=False, width=110)
    g = view.graph
    graph = "none" if g is None else (f"{g.graph.get('name') or 'graph'}: "
                                      f"{g.number_of_edges()} links")
    console.print(f"system {s.name} ({view.source}): {s.n_bus} buses, {s.n_dg} DGs, "
                  f"{len(s.lines)} lines, {len(s.loads)} loads; r_n = {s.r_n:g} ohm; "
                  f"model {s.model}; communication graph {graph}")
    t = Table(title="DGs")
    for col in ("DG", "bus", "type", "mp rad/(s W)", "nq V/var", "rc ohm", "lc mH", "v_n V",
                "f_n Hz", "sends to"):
        t.add_column(col, justify="right")
    for k, (dg, bus) in enumerate(zip(s.dgs, s.dg_bus, strict=True), start=1):
        kind = "I" if dg == TYPE_I else "II" if dg == TYPE_II else "own"
        sends = "-" if g is None else _short(sorted(g.successors(k)))
        t.add_row(str(k), str(bus), kind, f"{dg.mp:.4g}", f"{dg.nq:.4g}", f"{dg.rc:.4g}",
                  f"{dg.lc * 1e3:.4g}", f"{dg.v_n:g}", f"{dg.omega_n / (2 * math.pi):.4g}",
                  sends)
    console.print(t)
    t = Table(title="lines")
    for col in ("line", "from", "to", "r ohm", "l mH", "|z| at f_n ohm"):
        t.add_column(col, justify="right")
    w = s.dgs[0].omega_n
    for k, ln in enumerate(s.lines):
        t.add_row(str(k), str(ln.from_bus), str(ln.to_bus), f"{ln.r:.4g}", f"{ln.l * 1e3:.4g}",
                  f"{math.hypot(ln.r, w * ln.l):.4g}")
    console.print(t)
    t = Table(title=f"loads (P, Q at {s.dgs[0].v_n:g} V)")
    for col in ("load", "bus", "r ohm", "l mH", "P kW", "Q kvar"):
        t.add_column(col, justify="right")
    v2 = s.dgs[0].v_n ** 2
    for k, ld in enumerate(s.loads):
        z2 = ld.r ** 2 + (w * ld.l) ** 2
        t.add_row(str(k), str(ld.bus), f"{ld.r:.4g}", f"{ld.l * 1e3:.4g}",
                  f"{v2 * ld.r / z2 / 1e3:.4g}", f"{v2 * w * ld.l / z2 / 1e3:.4g}")
    console.print(t)


def draw(view: SystemView, path: Path) -> Path:
    """Draw buses, lines, DGs and the communication graph to the PNG ``path`` (atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gridswarm.files import write_atomic

    s = view.system
    xy = _positions(s)
    xs, ys = [p[0] for p in xy.values()], [p[1] for p in xy.values()]
    lift = 0.08 * max(max(xs) - min(xs), max(ys) - min(ys), 1e-9)
    dg_xy = _dg_positions(s, xy, lift)
    fig, ax = plt.subplots(figsize=(9, 7), dpi=100)
    try:
        for ln in s.lines:
            (x0, y0), (x1, y1) = xy[ln.from_bus], xy[ln.to_bus]
            ax.plot([x0, x1], [y0, y1], color="0.2", lw=2, zorder=1)
        loaded = {ld.bus for ld in s.loads}
        for bus, (x, y) in xy.items():
            ax.scatter([x], [y], s=40, color="tab:orange" if bus in loaded else "0.5", zorder=2)
            if s.n_bus <= 60:
                ax.annotate(f"bus{bus}", (x, y), textcoords="offset points", xytext=(4, -12),
                            fontsize=7, color="0.3")
        for k, bus in enumerate(s.dg_bus, start=1):
            (x, y), (bx, by) = dg_xy[k], xy[bus]
            ax.plot([bx, x], [by, y], color="tab:blue", lw=1, zorder=1)
            ax.scatter([x], [y], s=90, marker="s", color="tab:blue", zorder=3)
            if s.n_dg <= 60:
                ax.annotate(f"DG{k}", (x, y), textcoords="offset points", xytext=(5, 4),
                            fontsize=8, color="tab:blue")
        if view.graph is not None:
            _draw_graph(ax, view.graph, dg_xy)
        title = f"{s.name}: {s.n_bus} buses, {s.n_dg} DGs"
        if view.graph is not None:
            title += f"; communication: {view.graph.graph.get('name') or 'graph'} (red)"
        ax.set_title(title + "\nlines black, loads orange, DGs blue squares", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.axis("off")
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
    finally:
        plt.close(fig)
    write_atomic(path, buf.getvalue())
    return path


# --------------------------------------------------------------------------------- private


def _run(args: argparse.Namespace) -> int:
    view = load_view(args.target, args.graph)
    render(view, sys.stdout)
    if args.png is not None:
        print(f"drew {draw(view, args.png)}")
    return 0


def _is_scenario(target: str) -> bool:
    """Whether the TOML file ``target`` is a scenario (it has a ``[run]`` table)."""
    from gridswarm.files import read_input

    try:
        data = read_input(target, what="system file")
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    try:
        doc = msgspec.toml.decode(data)
    except msgspec.DecodeError as exc:
        raise ScenarioError(f"{target}: not valid TOML: {exc}") from None
    return isinstance(doc, dict) and "run" in doc


def _graph_arg(text: str):
    """``--graph``: a generated graph (``KIND[:N][,KEY=VALUE...]``) or a name / file as is."""
    from selector.exceptions import SelectorError
    from selector.generators import GENERATED, parse_spec

    kind, _, rest = text.partition(",")
    head = kind.partition(":")[0]
    if head not in GENERATED:
        return text
    form = text if ":" in kind else f"{kind}:0" + (f",{rest}" if rest else "")
    try:
        parsed = parse_spec(form)
    except SelectorError as exc:
        raise UsageError(f"--graph {text!r}: {exc}") from None
    assert parsed is not None
    return parsed[0]


def _short(dgs: list[int]) -> str:
    return ", ".join(map(str, dgs[:8])) + (f", ... ({len(dgs)})" if len(dgs) > 8 else "")


def _positions(s: System) -> dict[int, tuple[float, float]]:
    """Bus coordinates: the system's own, else a layout of the lines (seeded, reproducible)."""
    if s.bus_xy:
        return {b: (float(x), float(y)) for b, (x, y) in enumerate(s.bus_xy, start=1)}
    g = nx.Graph()
    g.add_nodes_from(range(1, s.n_bus + 1))
    g.add_edges_from((ln.from_bus, ln.to_bus) for ln in s.lines)
    layout = nx.kamada_kawai_layout(g) if s.n_bus <= 200 else nx.spring_layout(g, seed=0)
    return {int(b): (float(p[0]), float(p[1])) for b, p in layout.items()}


def _dg_positions(
    s: System, xy: dict[int, tuple[float, float]], lift: float
) -> dict[int, tuple[float, float]]:
    """Each DG drawn a little above its bus; several DGs on one bus side by side."""
    out, seen = {}, dict.fromkeys(xy, 0)
    for k, bus in enumerate(s.dg_bus, start=1):
        x, y = xy[bus]
        out[k] = (x + 0.6 * lift * seen[bus], y + lift)
        seen[bus] += 1
    return out


def _draw_graph(ax, graph: nx.DiGraph, dg_xy: dict[int, tuple[float, float]]) -> None:
    from matplotlib.patches import FancyArrowPatch

    for j, i in graph.edges:
        two_way = graph.has_edge(i, j)
        if two_way and j > i:
            continue
        arrow = FancyArrowPatch(dg_xy[j], dg_xy[i], arrowstyle="<|-|>" if two_way else "-|>",
                                mutation_scale=8, color="tab:red", lw=0.8, alpha=0.7,
                                linestyle="--", connectionstyle="arc3,rad=0.25", zorder=2)
        ax.add_patch(arrow)
