"""``gridswarm system import`` and ``gridswarm system check``: real networks from pandapower.

    gridswarm system import NETWORK|FILE.json [--arg KEY=VALUE ...] [--dg-bus BUS ...]
                            [--dg-type I|II|mixed] [--name NAME] --out FILE.toml
    gridswarm system check FILE [--slack K] [--duration S] [--model dq|phasor]

``import`` converts a low-voltage network of ``pandapower.networks`` (its ``create_`` function
without the prefix: ``synthetic_voltage_control_lv_network --arg network_class=village_2``,
``cigre_network_lv``, ``kerber_dorfnetz``, ...) or a saved pandapower JSON file into a system
file (:mod:`plant.pp_import`: cut at the transformer, DGs at the buses named or at every static
generator). ``check`` simulates an imported system (a system file, or a scenario whose system is
one) with the secondary control until it settles, and compares the settled state with
pandapower's own power flow of the same model (:mod:`plant.pp_check`): a table, and exit code 1
when a difference is beyond the tolerance (0.05 % in voltage, 1 % in the slack's P and Q).
pandapower is the optional extra ``grids``; without it both say so in one line (exit code 2).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal, TextIO

import msgspec
import numpy as np

from gridswarm.exceptions import ScenarioError, UsageError

if TYPE_CHECKING:
    from gridswarm.experiment.scenario import Experiment
    from plant.pp_check import Comparison, Settled

__all__ = ["CheckResult", "check", "import_network", "register", "settle"]

log = logging.getLogger(__name__)

JSON_LIMIT = 256 * 1024 * 1024
"""Largest pandapower JSON file read (bytes)."""
HOLD_STEP = 0.1
"""Simulated seconds between two looks at whether the held plant has settled."""
HOLD_MAX = 20.0
"""Longest the held plant is simulated for (s) before the check gives up on it settling."""
SETTLED_REL = 1e-7
"""Settled: between two looks no bus voltage and no DG power moved by more than this share."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``system import`` and ``system check`` to ``gridswarm system``."""
    imp = sub.add_parser("import", help="convert a pandapower LV network into a system file",
                         description="convert a pandapower LV network into a system file")
    imp.add_argument("source", metavar="NETWORK|FILE.json",
                     help="a network of pandapower.networks (without create_) or a JSON file")
    imp.add_argument("--arg", action="append", default=[], metavar="KEY=VALUE",
                     help="an argument of the network's create_ function (repeatable)")
    imp.add_argument("--dg-bus", action="append", default=None, metavar="BUS",
                     help="a DG at this bus (name or index; repeatable); default: every sgen")
    imp.add_argument("--dg-type", default="I", choices=("I", "II", "mixed"),
                     help="the paper's inverter type of every DG, or mixed (I, I, II, II, ...)")
    imp.add_argument("--name", help="the system's name (default: the output file's stem)")
    imp.add_argument("--out", "-o", type=Path, required=True, metavar="FILE.toml",
                     help="the system file to write")
    imp.set_defaults(func=_run_import)
    chk = sub.add_parser("check", help="settled state against pandapower's power flow",
                         description="settled state against pandapower's power flow")
    chk.add_argument("target", metavar="FILE", help="an imported system file, or a scenario")
    chk.add_argument("--slack", type=int, default=1, metavar="K",
                     help="the DG whose bus is the power flow's slack (default 1)")
    chk.add_argument("--duration", type=float, metavar="S",
                     help="simulated seconds of secondary control (default: the scenario's, 3 s "
                          "for a system file)")
    chk.add_argument("--model", choices=("dq", "phasor"), help="the plant model (default: the "
                     "scenario's)")
    chk.add_argument("--without-node-resistor", action="store_true",
                     help="leave the virtual node resistor out of the power flow (shows what a "
                          "mismatched model leaves; the check then fails)")
    chk.set_defaults(func=_run_check)


# --------------------------------------------------------------------------------- import


def import_network(source: str, args: list[str], out: Path, *, dg_bus: list[str] | None = None,
                   dg_type: str = "I", name: str | None = None) -> str:
    """Convert ``source`` and write the system file ``out`` (atomically); returns a summary."""
    from gridswarm.files import write_atomic
    from plant import pp_import

    pp = pp_import.require()
    src, text = _source(source, args, out)
    net = pp_import.load_network(src, text)
    cut = pp_import.cut(net, dg_bus)
    stem = name or out.stem
    toml = pp_import.to_toml(cut, src, name=_name(stem), dg_type=dg_type, dg_names=dg_bus,
                             version=str(pp.__version__))
    from plant.sysfile import parse_system

    parse_system(toml.encode(), name=stem)  # what is written reads back
    write_atomic(out, toml)
    return (f"wrote {out}: {len(cut.buses)} buses, {len(cut.dg_bus)} DGs, {len(cut.lines)} "
            f"lines, {len(cut.loads)} loads from {src.describe()}")


def _name(stem: str) -> str:
    safe = "".join(c if c.isalnum() or c in "_.:-" else "_" for c in stem)[:64]
    return safe or "imported"


def _source(source: str, args: list[str], out: Path):
    from plant.pp_import import Source

    if source.endswith(".json") or "/" in source:
        if args:
            raise UsageError("system import: --arg is for a named network, not a JSON file")
        text = _read(Path(source), "pandapower JSON file")
        rel = os.path.relpath(Path(source).resolve(), out.resolve().parent)
        return Source(file=rel), text
    parsed = {}
    for item in args:
        key, sep, value = item.partition("=")
        if not sep or not key.isidentifier():
            raise UsageError(f"--arg {item!r}: give KEY=VALUE")
        parsed[key] = _literal(value)
    return Source(network=source.removeprefix("create_"), args=parsed), None


def _literal(text: str) -> str | int | float | bool:
    """A TOML literal (``12``, ``0.5``, ``true``, ``"x"``), else the text as a string."""
    try:
        value = msgspec.toml.decode(f"v = {text}".encode())["v"]
    except msgspec.DecodeError:
        return text
    return value if isinstance(value, str | int | float | bool) else text


def _read(path: Path, what: str) -> str:
    from gridswarm.files import read_input

    try:
        return read_input(path, limit=JSON_LIMIT, what=what).decode()
    except FileNotFoundError:
        raise UsageError(f"{path}: no such {what}") from None
    except UnicodeDecodeError:
        raise UsageError(f"{path}: not a text file") from None
    except ValueError as exc:
        raise UsageError(str(exc)) from None


# --------------------------------------------------------------------------------- check


@dataclass(frozen=True)
class CheckResult:
    """A check: the comparison, and how the settled state was reached.

    Attributes
    ----------
    comparison : plant.pp_check.Comparison
    names : list of str
        The buses' names (the file's).
    model : str
        The plant model simulated.
    duration : float
        Simulated seconds of secondary control.
    held_s : float
        Simulated seconds the plant then ran with the final set points held, until settled.
    drift : float
        Largest relative change of a DG's v_od, P or Q over the last tenth of the closed-loop
        run (how far it had settled).
    held_vs_loop : float
        Largest relative difference of v_od, P, Q between the held plant and the closed loop's
        last sample.
    omega : float
        The settled frequency (rad/s).
    """

    comparison: Comparison
    names: list[str]
    model: str
    duration: float
    held_s: float
    drift: float
    held_vs_loop: float
    omega: float


def check(target: str, *, slack: int = 1, duration: float | None = None,
          model: str | None = None, node_resistor: bool = True) -> CheckResult:
    """Simulate ``target`` until it settles and compare with pandapower's power flow."""
    from plant import pp_check, pp_import

    pp_import.require()
    exp, sys_path = _experiment(target, duration, model)
    spec = _decode(sys_path)
    if spec.source is None:
        raise ScenarioError(f"{sys_path}: no [source] table: system check needs a system file "
                            "made by gridswarm system import")
    src = spec.source
    text = None
    if src.file is not None:
        text = _read(sys_path.parent / src.file, "pandapower JSON file")
    net = pp_import.load_network(
        pp_import.Source(network=src.network, args=dict(src.args), file=src.file), text)
    buses = sorted(spec.bus, key=lambda b: b.id)
    sources = [list(b.source) for b in buses]
    state, info = settle(exp)
    comp = pp_check.compare(net, sources, exp.system, state, slack, shunt=node_resistor)
    names = [b.name or f"bus{b.id}" for b in buses]
    return CheckResult(comp, names, exp.scenario.plant.model, exp.scenario.run.duration,
                       info["held_s"], info["drift"], info["held_vs_loop"], state.omega)


def settle(exp: Experiment) -> tuple[Settled, dict[str, float]]:
    """The settled state of ``exp``: its closed loop, then the plant with the last set points.

    The secondary control runs for the scenario's duration (:func:`~gridswarm.experiment.engine.
    simulate`); then the plant alone, from its droop steady state, is driven with the set
    points the control sent last, until no bus voltage or DG power moves (at most
    :data:`HOLD_MAX` s). Returns the :class:`plant.pp_check.Settled` state and how it was
    reached (``held_s``, ``drift``, ``held_vs_loop``).
    """
    from gridswarm.experiment.engine import simulate
    from plant.model import Simulator
    from plant.pp_check import bus_side

    res = simulate(exp)
    if res.diverged is not None:
        raise ScenarioError(f"the simulation diverged ({res.diverged}); nothing settled to check")
    tr = res.traj
    tail = max(2, len(tr.t) // 10)
    drift = max(_rel(getattr(tr, k)[-tail:], getattr(tr, k)[-1]) for k in ("v_od", "p", "q"))
    sim = Simulator(exp.system, model=exp.scenario.plant.model)
    sim.initialise(initial="steady", warmup=0.0)
    sim.set_setpoints(res.omega_n[-1], res.v_n[-1])
    m, held = sim.measure(), 0.0
    while True:
        sim.advance(HOLD_STEP)
        held += HOLD_STEP
        new = sim.measure()
        moved = max(_rel(new.v_bus, m.v_bus), _rel(new.p, m.p), _rel(new.q, m.q))
        m = new
        if moved <= SETTLED_REL:
            break
        if held >= HOLD_MAX:
            raise ScenarioError(f"the plant did not settle within {HOLD_MAX:g} s with the last "
                                f"set points held (still moving by {moved:.2g})")
    versus = max(_rel(np.stack([m.v_od]), tr.v_od[-1]), _rel(np.stack([m.p]), tr.p[-1]),
                 _rel(np.stack([m.q]), tr.q[-1]))
    state = bus_side(exp.system, m.p, m.q, m.i_od, m.i_oq, m.v_bus, float(m.omega[0]))
    return state, {"held_s": held, "drift": drift, "held_vs_loop": versus}


def render(result: CheckResult, out: TextIO) -> None:
    """Print the comparison as tables: every bus, then the slack's powers."""
    from rich.console import Console
    from rich.table import Table

    from plant.pp_check import PQ_TOL_PCT, V_TOL_PCT

    c = result.comparison
    console = Console(file=out, highlight=False, soft_wrap=False, width=110)
    console.print(
        f"settled state ({result.model} plant, {result.duration:g} s of secondary control, then "
        f"{result.held_s:.1f} s held; closed loop's last tenth moved by {result.drift:.1e}, held "
        f"vs loop {result.held_vs_loop:.1e}; f = {result.omega / (2 * np.pi):.6f} Hz) against "
        f"pandapower's runpp ({c.iterations} iterations, {c.runpp_s * 1e3:.1f} ms), slack at "
        f"DG{c.slack}")
    t = Table(title=f"bus voltages (tolerance {V_TOL_PCT:g} %)")
    for col in ("bus", "name", "V sim V", "V pandapower V", "dV %"):
        t.add_column(col, justify="right")
    for k, (vs, vp, dv) in enumerate(zip(c.v_sim, c.v_pp, c.dv_pct, strict=True), start=1):
        t.add_row(str(k), result.names[k - 1], f"{vs:.4f}", f"{vp:.4f}", f"{dv:+.5f}")
    console.print(t)
    t = Table(title=f"slack DG{c.slack} at its bus (tolerance {PQ_TOL_PCT:g} %)")
    for col in ("", "sim", "pandapower", "diff %", "of"):
        t.add_column(col, justify="right")
    t.add_row("P W", f"{c.p_sim:.2f}", f"{c.p_pp:.2f}", f"{c.dp_pct:+.4f}", "|P|")
    of = "|Q|" if c.q_scale == abs(c.q_pp) else "|S|"
    t.add_row("Q var", f"{c.q_sim:.2f}", f"{c.q_pp:.2f}", f"{c.dq_pct:+.4f}", of)
    console.print(t)
    worst = float(np.max(np.abs(c.dv_pct)))
    extra = f"; {c.extra_buses} buses supplied that the file lacks" if c.extra_buses else ""
    console.print(f"{'PASS' if c.ok else 'FAIL'}: max |dV| {worst:.5f} %, slack dP "
                  f"{c.dp_pct:+.4f} %, dQ {c.dq_pct:+.4f} %{extra}")


# --------------------------------------------------------------------------------- private


def _rel(rows: np.ndarray, last: np.ndarray) -> float:
    scale = max(float(np.max(np.abs(last))), 1e-12)
    return float(np.max(np.abs(np.asarray(rows) - np.asarray(last)))) / scale


def _decode(path: Path):
    from plant.exceptions import ModelError
    from plant.sysfile import decode_system

    data = _read(path, "system file").encode()
    try:
        return decode_system(data)
    except ModelError as exc:
        raise ScenarioError(f"{path}: {exc}") from None


def _experiment(target: str, duration: float | None, model: str | None):
    """The experiment to settle, and the path of its system file."""
    from gridswarm.experiment.scenario import (
        ControlSection,
        RunSection,
        Scenario,
        is_system_file,
        parse_scenario,
        resolve,
    )
    from plant.params import PlantConfig
    from selector.generators import GraphSpec

    if duration is not None and not (0.0 < duration <= 600.0):
        raise UsageError(f"--duration: {duration} s; give 0 < S <= 600")
    if target.endswith(".toml") and _is_scenario(Path(target)):
        path = Path(target)
        scenario = parse_scenario(_read(path, "scenario file"), source=target)
        if not is_system_file(scenario.run.system):
            raise ScenarioError(f"{target}: run.system = {scenario.run.system!r} is not a system "
                                "file; system check needs an imported one")
        sys_path = Path(scenario.run.system)
        if not sys_path.is_absolute():
            sys_path = path.parent / sys_path
    else:
        path, sys_path = None, Path(target)
        v_n, w_n = _nominal(sys_path)
        scenario = Scenario(
            run=RunSection(system=str(sys_path.resolve()), duration=3.0, warmup=0.5,
                           initial="steady"),
            control=ControlSection(pins=[1], graph=GraphSpec(kind="ring"), v_ref=v_n,
                                   omega_ref=w_n))
    if duration is not None:
        scenario.run.duration = duration
    if model is not None:
        kind: Literal["dq", "phasor"] = "phasor" if model == "phasor" else "dq"
        scenario.plant = PlantConfig(model=kind, r_n=scenario.plant.r_n, dg=scenario.plant.dg,
                                     line=scenario.plant.line)
    if scenario.event or scenario.load:
        raise ScenarioError(f"{target}: system check compares the system's own loads: a "
                            "scenario with [[event]] or [[load]] entries changes them")
    return resolve(scenario, path=path), sys_path


def _is_scenario(path: Path) -> bool:
    """Whether the TOML file ``path`` is a scenario (it has a ``[run]`` table)."""
    try:
        doc = msgspec.toml.decode(_read(path, "system file").encode())
    except msgspec.DecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return isinstance(doc, dict) and "run" in doc


def _nominal(path: Path) -> tuple[float, float]:
    from plant.exceptions import ModelError
    from plant.sysfile import to_system

    spec = _decode(path)
    try:
        s = to_system(spec, path.stem)
    except ModelError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    return s.dgs[0].v_n, s.dgs[0].omega_n


def _run_import(args: argparse.Namespace) -> int:
    print(import_network(args.source, args.arg, args.out, dg_bus=args.dg_bus,
                         dg_type=args.dg_type, name=args.name))
    return 0


def _run_check(args: argparse.Namespace) -> int:
    result = check(args.target, slack=args.slack, duration=args.duration, model=args.model,
                   node_resistor=not args.without_node_resistor)
    render(result, sys.stdout)
    return 0 if result.comparison.ok else 1
