"""Scenario files: typed, validated before anything starts, resolved into one experiment.

A scenario is a TOML file with the sections ``[run]``, ``[control]``, ``[plant]``, ``[[load]]``,
``[[event]]`` and ``[[link]]``. :func:`load_scenario` decodes it into typed structs (unknown keys
and wrong types are errors) and :func:`resolve` checks what needs the system at hand (pins and
buses that exist, events inside the run) and builds everything a run needs: the electrical
system, the communication graph, the pinning set and the control gains. Every problem raises
:class:`~gridswarm.exceptions.ScenarioError` naming the file, the key and what is wrong.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import msgspec

from agents.control import AgentSpec, ControlGains
from bus.impair import Links, LinkSpec
from bus.link_intake import CutStep
from gridswarm.exceptions import ScenarioError
from plant.events import PlantEvent
from plant.params import LoadSpec, PlantConfig
from selector.generators import GraphSpec

if TYPE_CHECKING:
    import networkx as nx

    from plant.systems import System

__all__ = [
    "MAX_SEED",
    "MAX_TICKS",
    "MIN_TS",
    "ControlSection",
    "EventSpec",
    "Experiment",
    "RunSection",
    "Scenario",
    "SelectSpec",
    "check_seed",
    "is_system_file",
    "links",
    "load_scenario",
    "parse_scenario",
    "read_system",
    "resolve",
]

MAX_TICKS = 10**8
"""Most control periods (warm-up included) a scenario may ask for without ``--force``: 10^8
ticks is about 14 hours of lockstep at the fastest tick measured here, and each holds a few
hundred bytes of recording per DG."""
MIN_TS = 1e-6
"""Shortest control period [s] a scenario may ask for without ``--force``."""
MAX_SEED = 2**63 - 1
"""Largest seed (the impairments' generators take 64-bit seeds)."""

_BIG = 1e12  # an upper bound for every number: msgspec's gt/ge alone let inf through
_Pos = Annotated[float, msgspec.Meta(gt=0, le=_BIG)]
_NonNeg = Annotated[float, msgspec.Meta(ge=0, le=_BIG)]
_RunId = Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]

_GAINS = ControlGains()  # the control defaults are declared once, in the control law

# communication graph of each built-in system (the paper's; see selector.graphs.BUILTIN) and of
# each family (chain:N, ring:N): the same topology as the lines, every link both ways
_SYSTEM_GRAPHS: dict[str, str | GraphSpec] = {
    "ring5": "ring5", "bidram4": "bidram4",
    "chain": GraphSpec(kind="path"), "ring": GraphSpec(kind="ring"),
}


class RunSection(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """``[run]``: what to simulate and for how long (seconds are simulated time).

    The control period ``ts`` defaults to 0.5 ms: at 1 ms the paper's gains (c = 400) with the
    dq plant diverge, since the inverter's voltage loop adds about one period of lag to the
    consensus iteration, which then needs ``c ts lambda_max(L + gZ) < 1`` rather than ``< 2``.
    """

    system: str = "ring5"
    duration: _Pos = 1.5
    warmup: _NonNeg = 1.0
    initial: Literal["rest", "steady"] = "rest"
    ts: _Pos = _GAINS.ts
    seed: Annotated[int, msgspec.Meta(ge=0, le=MAX_SEED)] = 0
    mode: Literal["lockstep", "realtime"] = "lockstep"
    name: _RunId | None = None
    security: bool = False


class SelectSpec(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """``select = {method = ..., m = ... | rate = ...}``: let the selector choose the pins."""

    method: Literal["paper", "greedy", "leftvec", "degree", "exact", "swap", "best"] = "best"
    m: Annotated[int, msgspec.Meta(ge=1)] | None = None
    rate: _Pos | None = None


class ControlSection(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """``[control]``: the secondary control (gains default to the paper's)."""

    secondary: bool = True
    pins: list[int] | None = None
    select: SelectSpec | None = None
    graph: str | GraphSpec | None = None
    g: _NonNeg = _GAINS.g
    c_v: _Pos = _GAINS.c_v
    c_w: _Pos = _GAINS.c_w
    c_p: _NonNeg = _GAINS.c_p
    v_ref: _Pos = _GAINS.v_ref
    omega_ref: _Pos = _GAINS.omega_ref
    stale_after: _Pos = 0.05


class EventSpec(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """``[[event]]``: a load step, a DG trip or a link event at simulated time ``t``."""

    t: _NonNeg
    kind: Literal["load_on", "load_off", "dg_trip", "link_cut", "link_restore"]
    bus: int | None = None
    dg: int | None = None
    p: _NonNeg | None = None
    q: _NonNeg | None = None
    r: _NonNeg | None = None
    l: _NonNeg | None = None  # noqa: E741 - the scenario key is the inductance symbol
    src: int | None = msgspec.field(default=None, name="from")
    dst: int | None = msgspec.field(default=None, name="to")


class Scenario(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """A whole scenario file."""

    run: RunSection = msgspec.field(default_factory=RunSection)
    control: ControlSection = msgspec.field(default_factory=ControlSection)
    plant: PlantConfig = msgspec.field(default_factory=PlantConfig)
    load: list[LoadSpec] | None = None
    event: list[EventSpec] = msgspec.field(default_factory=list)
    link: list[LinkSpec] = msgspec.field(default_factory=list)


@dataclass(frozen=True)
class Experiment:
    """A scenario resolved against its system: everything a run or a simulation needs.

    Attributes
    ----------
    scenario : Scenario
        The decoded file.
    path : Path or None
        Where it came from.
    text : str
        The file's text, as recorded with the run.
    system : plant.systems.System
        The electrical system with every override applied.
    edges : tuple of (int, int)
        The communication graph's links, (j, i) when DG j sends to DG i, in the order of
        :attr:`graph`'s ``edges``.
    pins : tuple of int
        The pinned DGs (empty with secondary control off).
    gains : ControlGains
        Gains, references and control period.
    """

    scenario: Scenario
    path: Path | None
    text: str
    system: System
    edges: tuple[tuple[int, int], ...]
    pins: tuple[int, ...]
    gains: ControlGains
    graph_name: str = ""
    built: nx.DiGraph | None = field(default=None, repr=False, compare=False)
    """The graph, when resolving built it (a generated one): :attr:`graph` then is it."""

    @cached_property
    def graph(self) -> nx.DiGraph:
        """The communication graph: nodes 1..N, edge (j, i) when DG j sends to DG i,
        ``graph["name"]`` its name (built when first asked for, so that a run of a built-in or
        edge-list graph never imports networkx)."""
        if self.built is not None:
            return self.built
        from selector.graphs import from_links

        return from_links(self.edges, self.n_dg, name=self.graph_name)

    @property
    def n_dg(self) -> int:
        """Number of DGs."""
        return len(self.system.dgs)

    @property
    def max_age(self) -> int:
        """Ticks after which a neighbour's value is stale (``control.stale_after``, >= 1)."""
        return max(1, round(self.scenario.control.stale_after / self.gains.ts))

    @property
    def n_ticks(self) -> int:
        """Control periods after islanding: ``round(duration / ts)``."""
        return round(self.scenario.run.duration / self.gains.ts)

    def plant_events(self) -> list[PlantEvent]:
        """The scenario's events in time order, each with the tick that applies it.

        An event at ``t`` is applied at the first tick with ``t_k >= t`` (after that tick's set
        points), in both engines.
        """
        ts = self.gains.ts
        return [
            PlantEvent(tick=math.ceil(ev.t / ts - 1e-9), kind=ev.kind, bus=ev.bus, dg=ev.dg,
                       p=ev.p, q=ev.q, r=ev.r, l=ev.l, src=ev.src, dst=ev.dst)
            for ev in sorted(self.scenario.event, key=lambda e: e.t)
        ]

    def cut_steps(self) -> list[CutStep]:
        """The link events (``link_cut``, ``link_restore``) as the receivers apply them."""
        return [CutStep(tick=ev.tick, src=ev.src, dst=ev.dst, cut=ev.kind == "link_cut")
                for ev in self.plant_events()
                if ev.kind in ("link_cut", "link_restore")
                and ev.src is not None and ev.dst is not None]

    def links(self, seed: int | None = None) -> Links:
        """Every link's impairment model (``[[link]]``) with ``seed`` (default: the run's)."""
        return links(self.scenario, self.edges, self.n_dg, str(self.path or "<scenario>"),
                     seed=seed)

    def agent_spec(self, dg: int) -> AgentSpec:
        """The control law's view of DG ``dg`` (from 1)."""
        params = self.system.dgs[dg - 1]
        return AgentSpec(
            dg=dg,
            in_neighbours=tuple(sorted(j for j, i in self.edges if i == dg)),
            pinned=dg in self.pins,
            mp=params.mp,
            nq=params.nq,
        )


def load_scenario(path: str | Path, *, force: bool = False) -> Experiment:
    """Read, validate and resolve a scenario file.

    Parameters
    ----------
    path : str or Path
        A TOML scenario file.
    force : bool
        Accept a run beyond :data:`MAX_TICKS` or a control period below :data:`MIN_TS`.

    Returns
    -------
    Experiment

    Raises
    ------
    ScenarioError
        One line naming the file, the key and the problem.
    """
    from gridswarm.files import read_input

    path = Path(path)
    try:
        raw = read_input(path, what="scenario file")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except ValueError as exc:  # not a regular file (/dev/zero, a fifo), or too large
        raise ScenarioError(str(exc)) from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode()
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not a text file") from None
    return resolve(parse_scenario(text, source=str(path)), text=text, path=path, force=force)


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Decode scenario text into typed structs (no system-dependent checks).

    Examples
    --------
    >>> parse_scenario('[run]\\nduration = 0.5').run.duration
    0.5
    >>> parse_scenario('[run]\\nts = -1')
    Traceback (most recent call last):
    ...
    gridswarm.exceptions.ScenarioError: <scenario>: run.ts: Expected `float` > 0.0
    """
    try:
        return msgspec.toml.decode(text.encode(), type=Scenario)
    except msgspec.ValidationError as exc:
        raise ScenarioError(f"{source}: {_with_choices(_where(str(exc)))}") from None
    except msgspec.DecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {' '.join(str(exc).split())}") from None
    except RecursionError:
        raise ScenarioError(f"{source}: arrays or tables nested too deeply") from None


def resolve(
    scenario: Scenario, text: str = "", path: Path | None = None, *, force: bool = False
) -> Experiment:
    """Check a decoded scenario against its system and build the :class:`Experiment`.

    ``force`` lifts the limits that protect the user (:data:`MAX_TICKS`, :data:`MIN_TS`).
    """
    from plant.exceptions import ModelError
    from plant.systems import build_system

    source = str(path) if path else "<scenario>"
    if not force:
        _check_limits(scenario.run, source)
    base = read_system(scenario.run.system, path, source)
    try:
        system = build_system(base or scenario.run.system, scenario.plant, scenario.load)
    except ModelError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    edges, name, built = _graph(scenario, system, path, source)
    _check_events(scenario, system, set(edges), source)
    pins = _pins(scenario, built, edges, name, len(system.dgs), source)
    _check_generated_reach(scenario, built, pins, source)
    links(scenario, edges, len(system.dgs), source)
    c = scenario.control
    gains = ControlGains(
        c_v=c.c_v, c_w=c.c_w, c_p=c.c_p, g=c.g, v_ref=c.v_ref, omega_ref=c.omega_ref,
        ts=scenario.run.ts,
    )
    return Experiment(scenario, path, text, system, edges, pins, gains, name, built)


def links(scenario: Scenario, edges: Iterable[tuple[int, int]], n_dg: int,
          source: str = "<scenario>", seed: int | None = None) -> Links:
    """The per-link impairment models of a scenario's ``[[link]]`` entries (checked), seeded
    with ``seed`` (default ``run.seed``).

    Raises
    ------
    ScenarioError
        Naming the entry (``link[k]``) and the field.
    """
    from bus.exceptions import BusError
    from bus.impair import build_links

    try:
        return build_links(
            scenario.link, edges, n_dg=n_dg,
            seed=scenario.run.seed if seed is None else seed, ts=scenario.run.ts,
        )
    except BusError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def check_seed(value: int, where: str = "seed") -> int:
    """Return ``value`` if it is a seed (an integer in 0..:data:`MAX_SEED`), else ScenarioError.

    >>> check_seed(3)
    3
    >>> check_seed(10**23)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    gridswarm.exceptions.ScenarioError: seed 100000000000000000000000: expected an integer in ...
    """
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEED:
        raise ScenarioError(f"{where} {value!r}: expected an integer in 0..{MAX_SEED}")
    return value


def _check_limits(run: RunSection, source: str) -> None:
    """Refuse what would run for days or fill the disk by mistake (``--force`` lifts it)."""
    if run.ts < MIN_TS:
        raise ScenarioError(
            f"{source}: run.ts: {run.ts:g} s is below {MIN_TS:g} s (1 us); use --force to run "
            "it anyway"
        )
    ticks = (run.duration + run.warmup) / run.ts
    if ticks > MAX_TICKS:
        raise ScenarioError(
            f"{source}: run.duration: {run.duration:g} s (plus {run.warmup:g} s warm-up) at ts "
            f"{run.ts:g} s is {ticks:.3g} ticks, more than {MAX_TICKS:.0e}; use --force to run "
            "it anyway"
        )


def _where(message: str) -> str:
    """Turn msgspec's "problem - at `$.a.b[0]`" into "a.b[0]: problem"."""
    problem, sep, where = message.rpartition(" - at `")
    if not sep:
        return message
    return f"{where.rstrip('`').removeprefix('$.')}: {problem}"


def _with_choices(message: str) -> str:
    """``message`` ("a.b[0].c: Invalid enum value 'x'") with the values the field accepts.

    >>> _with_choices("run.mode: Invalid enum value 'fast'")
    "run.mode: Invalid enum value 'fast'; expected one of lockstep, realtime"
    """
    where, sep, problem = message.partition(": ")
    if not sep or not problem.startswith("Invalid enum value"):
        return message
    import re

    from msgspec import inspect as mi

    info: object = mi.type_info(Scenario)
    for part in re.sub(r"\[\d+\]", "", where).split("."):
        while isinstance(info, mi.ListType | mi.UnionType):  # list of structs, or optional
            info = info.item_type if isinstance(info, mi.ListType) else next(
                (t for t in info.types if not isinstance(t, mi.NoneType)), None)
        fields = {f.encode_name: f.type for f in getattr(info, "fields", ())}
        if part not in fields:
            return message
        info = fields[part]
    if isinstance(info, mi.UnionType):
        info = next((t for t in info.types if isinstance(t, mi.LiteralType)), info)
    if not isinstance(info, mi.LiteralType):
        return message
    return f"{message}; expected one of {', '.join(map(str, info.values))}"


def is_system_file(name: str) -> bool:
    """Whether ``run.system`` names a system file (``.toml``, or a path) rather than a built-in
    system or a family."""
    return name.endswith(".toml") or "/" in name


def read_system(name: str, path: Path | None, source: str) -> System | None:
    """The system of ``run.system`` when it names a system file (relative to the scenario's
    folder), read through :func:`gridswarm.files.read_input`; None for a built-in or a family."""
    if not is_system_file(name):
        return None
    from gridswarm.files import read_input
    from plant.exceptions import ModelError
    from plant.sysfile import parse_system

    file = Path(name)
    if not file.is_absolute() and path is not None:
        file = path.parent / file
    try:
        return parse_system(read_input(file, what="system file"), name=file.stem)
    except FileNotFoundError:
        raise ScenarioError(f"{source}: run.system: {file}: no such system file") from None
    except OSError as exc:
        raise ScenarioError(f"{source}: run.system: {file}: cannot read: {exc.strerror}") from None
    except ValueError as exc:  # ModelError, or read_input's refusal (not regular, too large)
        text = str(exc) if isinstance(exc, ModelError) else str(exc).removeprefix(f"{file}: ")
        raise ScenarioError(f"{source}: run.system: {file}: {text}") from None


def _graph(scenario: Scenario, system: System, path: Path | None, source: str
           ) -> tuple[tuple[tuple[int, int], ...], str, nx.DiGraph | None]:  # fmt: skip
    """The graph's links, its name and, when generated, the graph itself (a built-in or an
    edge-list graph is not built: networkx is imported where a graph is analysed)."""
    from selector import generators, graphs
    from selector.exceptions import SelectorError

    name = scenario.run.system
    key = name.partition(":")[0] if ":" in name and not is_system_file(name) else name
    spec = scenario.control.graph or _SYSTEM_GRAPHS.get(key)  # chain:N -> chain
    if spec is None:
        raise ScenarioError(
            f"{source}: control.graph: system {scenario.run.system!r} has no built-in "
            "communication graph; give a graph name, an edge-list file or a generated graph "
            '({kind = "small-world", k = 4, p = 0.2, seed = 1})'
        )
    n = len(system.dgs)
    built = None
    try:
        if isinstance(spec, GraphSpec):
            pos = [system.bus_xy[b - 1] for b in system.dg_bus] if system.bus_xy else None
            built = generators.generate(spec, n, pos=pos)
            edges = tuple((int(j), int(i)) for j, i in built.edges)
            size, name = built.number_of_nodes(), str(built.graph.get("name") or "")
        elif spec in graphs.BUILTIN:
            (edges, size), name = graphs.builtin_links(spec), spec
        else:
            file = Path(spec)
            if not file.is_absolute() and path is not None:
                file = path.parent / file
            (edges, size), name = graphs.read_links(file), str(file)
    except (SelectorError, OSError) as exc:
        raise ScenarioError(f"{source}: control.graph: {exc}") from None
    if size != n:
        raise ScenarioError(
            f"{source}: control.graph: {size} DGs in the graph but "
            f"{n} in system {scenario.run.system!r}"
        )
    return edges, name, built


def _check_generated_reach(
    scenario: Scenario, graph: nx.DiGraph | None, pins: tuple[int, ...], source: str
) -> None:
    """A generated one-way graph must reach every DG from the pins (two-way ones are connected
    by construction)."""
    spec = scenario.control.graph
    if not isinstance(spec, GraphSpec) or not spec.directed or not pins or graph is None:
        return
    from selector.graphs import reachable_from

    missed = sorted(set(graph.nodes) - reachable_from(graph, pins))
    if missed:
        shown = ", ".join(map(str, missed[:10])) + (", ..." if len(missed) > 10 else "")
        raise ScenarioError(
            f"{source}: control.graph: {spec.label()}: DGs {shown} cannot be reached from the "
            f"pins {list(pins)}; pin more DGs, pick another seed, or make it two-way"
        )


def _pins(scenario: Scenario, graph: nx.DiGraph | None, edges: tuple[tuple[int, int], ...],
          name: str, n: int, source: str) -> tuple[int, ...]:  # fmt: skip
    c = scenario.control
    if c.pins is not None and c.select is not None:
        raise ScenarioError(f"{source}: control: give either pins or select, not both")
    if not c.secondary:
        return tuple(sorted(set(c.pins or ())))
    if c.pins is not None:
        if not c.pins:
            raise ScenarioError(f"{source}: control.pins: at least one DG must be pinned")
        for k, dg in enumerate(c.pins):
            if not 1 <= dg <= n:
                raise ScenarioError(
                    f"{source}: control.pins[{k}]: DG {dg} does not exist (DGs are 1..{n})"
                )
        return tuple(sorted(set(c.pins)))
    if c.select is None:
        raise ScenarioError(f"{source}: control: secondary control needs pins or select")
    if (c.select.m is None) == (c.select.rate is None):
        raise ScenarioError(f"{source}: control.select: give exactly one of m and rate")
    from selector import select
    from selector.exceptions import SelectorError
    from selector.graphs import from_links

    try:
        chosen = select(
            graph if graph is not None else from_links(edges, n, name=name), m=c.select.m,
            rate=c.select.rate, g=c.g, c=c.c_v, method=c.select.method,
        )
    except SelectorError as exc:
        raise ScenarioError(f"{source}: control.select: {exc}") from None
    return tuple(chosen.pins)


def _check_events(scenario: Scenario, system: System, links: set[tuple[int, int]],
                  source: str) -> None:  # fmt: skip
    duration, n, n_bus = scenario.run.duration, len(system.dgs), system.n_bus
    if scenario.run.ts > duration:
        raise ScenarioError(
            f"{source}: run.ts: the control period {scenario.run.ts} s is longer than the run "
            f"({duration} s)"
        )
    loads = Counter(load.bus for load in system.loads)  # loads connected, per bus, in time order
    for k, ev in sorted(enumerate(scenario.event), key=lambda item: item[1].t):
        key = f"{source}: event[{k}]"
        if ev.t > duration:
            raise ScenarioError(f"{key}.t: {ev.t} s is after the end of the run ({duration} s)")
        if ev.kind in ("load_on", "load_off"):
            if ev.bus is None or not 1 <= ev.bus <= n_bus:
                raise ScenarioError(f"{key}.bus: {ev.kind} needs a bus in 1..{n_bus}")
            if ev.kind == "load_on" and not _one_load_form(ev):
                raise ScenarioError(f"{key}: load_on needs either p and q, or r and l")
            if ev.kind == "load_off" and loads[ev.bus] == 0:
                raise ScenarioError(f"{key}.bus: no load is connected at bus {ev.bus} then")
            loads[ev.bus] += 1 if ev.kind == "load_on" else -1
        elif ev.kind == "dg_trip":
            if ev.dg is None or not 1 <= ev.dg <= n:
                raise ScenarioError(f"{key}.dg: dg_trip needs a DG in 1..{n}")
        elif ev.src is None or ev.dst is None or (ev.src, ev.dst) not in links:
            raise ScenarioError(f"{key}: {ev.kind} needs from/to naming a link of the graph")


def _one_load_form(ev: EventSpec) -> bool:
    pq = ev.p is not None and ev.q is not None
    rl = ev.r is not None and ev.l is not None
    return pq != rl
