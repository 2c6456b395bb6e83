"""Low-voltage networks from pandapower, cut at the transformer and written as a system file.

:func:`load_network` makes a pandapower network from a name of ``pandapower.networks`` (the
CIGRE LV benchmark, the Kerber and Dickert feeders, the synthetic voltage-control LV networks)
with its arguments, or from the text of a pandapower JSON file. :func:`cut` turns it into the
island this package simulates, and :func:`to_toml` writes that as a system file
(:mod:`plant.sysfile`) that states its source and every assumption:

1. Only what is in service counts; a line is open when a switch at either end is open.
2. Closed bus-bus switches fuse their buses into one; a line between two fused buses is
   dropped (the switch shorts it).
3. Buses that no external grid supplies (through lines, closed switches and transformers) are
   pruned; then every transformer is removed (the cut) and of what is left only the part that
   holds the DG buses is kept. It must be one island at one nominal voltage.
4. DGs go at the buses named, else at the bus of every in-service static generator (one DG per
   bus; the generators' own powers are not used: the DGs share the load by their droop).
5. A line becomes ``R = r_ohm_per_km * length_km / parallel`` and ``L = X / (2 pi f_hz)``;
   its shunt capacitance and conductance are neglected.
6. The loads of a bus are summed (``p_mw``, ``q_mvar`` times ``scaling``) into one
   constant-impedance load, ``Z = V_n^2 / conj(S)`` at the network's nominal voltage, whatever
   the source says of constant power or current.
7. Each DG is the paper's inverter (Type I, Type II, or the two alternating in pairs) with its
   nominal voltage the network's (``v_n = 1000 vn_kv``) and ``omega_n = 2 pi f_hz``.

pandapower is an optional dependency (``pip install '.[grids]'``): it is imported only inside
these functions, and :func:`require` raises a one-line :class:`~plant.exceptions.ModelError`
when it is missing.
"""

from __future__ import annotations

import inspect
import json
import logging
import math
import warnings
from dataclasses import dataclass, field
from types import ModuleType
from typing import TYPE_CHECKING

import networkx as nx

from plant.exceptions import ModelError

if TYPE_CHECKING:
    from pandapower.auxiliary import pandapowerNet

__all__ = ["NETWORKS", "Cut", "Source", "cut", "load_network", "require", "to_toml"]

log = logging.getLogger(__name__)

NETWORKS = (
    "cigre_network_lv",
    "kerber_landnetz_freileitung_1",
    "kerber_landnetz_freileitung_2",
    "kerber_landnetz_kabel_1",
    "kerber_landnetz_kabel_2",
    "kerber_dorfnetz",
    "kerber_vorstadtnetz_kabel_1",
    "kerber_vorstadtnetz_kabel_2",
    "dickert_lv_network",
    "synthetic_voltage_control_lv_network",
)
"""The low-voltage networks of ``pandapower.networks`` one may name (without ``create_``)."""

Arg = str | int | float | bool


@dataclass(frozen=True)
class Source:
    """Where a network comes from: a name of :data:`NETWORKS` with its arguments, or a file.

    Attributes
    ----------
    network : str or None
        A name of :data:`NETWORKS`.
    args : dict
        Keyword arguments of its ``create_`` function.
    file : str or None
        A pandapower JSON file (as the user named it).
    """

    network: str | None = None
    args: dict[str, Arg] = field(default_factory=dict)
    file: str | None = None

    def describe(self) -> str:
        """``name(arg=value, ...)`` or ``file NAME``."""
        if self.file is not None:
            return f"pandapower JSON file {self.file}"
        args = ", ".join(f"{k}={v!r}" for k, v in self.args.items())
        return f"pandapower.networks.create_{self.network}({args})"


@dataclass(frozen=True)
class Bus:
    """One bus of the island: its source buses (fused), name and coordinates."""

    source: tuple[int, ...]
    name: str
    xy: tuple[float, float] | None


@dataclass(frozen=True)
class Cut:
    """The island cut out of a network, numbered for a system file (buses 1..n).

    Attributes
    ----------
    buses : tuple of Bus
        Bus k + 1 of the system is ``buses[k]``.
    lines : tuple of (int, int, float, float)
        ``(from, to, r ohm, l H)``.
    loads : tuple of (int, float, float)
        ``(bus, p W, q var)`` at ``vn_kv``, one per loaded bus.
    dg_bus : tuple of int
        The DGs' buses, in bus order.
    f_hz, vn_kv : float
        Frequency and nominal voltage of the island.
    assumptions : tuple of str
        What the conversion assumed or dropped, in words.
    """

    buses: tuple[Bus, ...]
    lines: tuple[tuple[int, int, float, float], ...]
    loads: tuple[tuple[int, float, float], ...]
    dg_bus: tuple[int, ...]
    f_hz: float
    vn_kv: float
    assumptions: tuple[str, ...]

    def bus_of(self) -> dict[int, int]:
        """Source bus index -> system bus number, for every bus kept."""
        return {s: k for k, b in enumerate(self.buses, start=1) for s in b.source}


def require() -> ModuleType:
    """The ``pandapower`` module, or a one-line ModelError saying how to install it."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import pandapower
    except ImportError:
        raise ModelError(
            "pandapower is not installed: pip install 'gridswarm[grids]' (or '.[grids]' in "
            "a checkout) for system import and system check"
        ) from None
    for name in ("pandapower", "numba"):
        logging.getLogger(name).setLevel(logging.ERROR)
    return pandapower


def load_network(source: Source, text: str | None = None) -> pandapowerNet:
    """Make the network ``source`` names (``text``: the JSON file's contents, for a file).

    Raises
    ------
    ModelError
        An unknown network, an argument its function does not take or refuses, a file that is
        not a pandapower network.
    """
    pp = require()
    if source.file is not None:
        if text is None:
            raise ModelError(f"{source.file}: no contents given")
        return _from_json(pp, source.file, text)
    name = str(source.network)
    if name.removeprefix("create_") not in NETWORKS:
        raise ModelError(f"unknown network {name!r}; valid: {', '.join(NETWORKS)}, or a "
                         "pandapower JSON file (.json)")
    import pandapower.networks as pn

    fn = getattr(pn, "create_" + name.removeprefix("create_"))
    try:
        inspect.signature(fn).bind(**source.args)
    except TypeError as exc:
        params = ", ".join(inspect.signature(fn).parameters) or "none"
        raise ModelError(f"{name}: {exc} (its arguments: {params})") from None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return fn(**source.args)
    except Exception as exc:
        raise ModelError(f"{source.describe()}: {type(exc).__name__}: {_line(exc)}") from None


def cut(net: pandapowerNet, dg_buses: list[str] | None = None) -> Cut:
    """Cut the island out of ``net`` (see the module docstring, steps 1-6).

    Parameters
    ----------
    net : pandapowerNet
        The network (not changed).
    dg_buses : list of str, optional
        The DG buses, each a bus name or a bus index of ``net``; default: the buses of the
        in-service static generators.

    Raises
    ------
    ModelError
        A bus name that does not exist or is ambiguous, no DG bus, DGs in several islands, an
        island with several nominal voltages, a line without reactance, a capacitive or
        generating load.
    """
    notes: list[str] = []
    group = _fuse(net)
    supplied = _supplied(net, group)
    dgs = _dg_sources(net, dg_buses, notes)
    island = _island(net, group, supplied, {group[b] for b in dgs})
    reps = sorted(island)
    vn = {float(net.bus.vn_kv.at[r]) for r in reps}
    if len(vn) > 1:
        raise ModelError(f"the island holds buses of several nominal voltages ({sorted(vn)} kV); "
                         "a system has one voltage base")
    vn_kv, f_hz = vn.pop(), float(net.f_hz)
    number = {r: k for k, r in enumerate(reps, start=1)}
    buses = tuple(_bus(net, [b for b, g in group.items() if g == r]) for r in reps)
    if not all(b.xy is not None for b in buses):
        buses = tuple(Bus(b.source, b.name, None) for b in buses)
    _unmodelled(net, group, number, notes)
    lines = _lines(net, group, number, f_hz, notes)
    loads = _loads(net, group, number, notes)
    dg_bus = tuple(sorted({number[group[b]] for b in dgs}))
    if len(dg_bus) < len(dgs):
        notes.append(f"{len(dgs)} DG buses named or generators found on {len(dg_bus)} buses: "
                     "one DG per bus")
    dropped = len(net.bus) - sum(len(b.source) for b in buses)
    notes[:0] = [
        "cut at the transformer: every transformer removed; buses no external grid supplied, "
        f"and the parts without a DG, pruned ({dropped} of {len(net.bus)} buses)",
        "closed bus-bus switches fused their buses; open switches opened their lines",
        f"loads at constant impedance, Z = V_n^2 / conj(S) at the nominal {vn_kv * 1e3:g} V, "
        "several on one bus summed (p_mw, q_mvar times scaling)",
        "lines: R = r_ohm_per_km * length_km / parallel, L = X / (2 pi f_hz); shunt "
        "capacitance and conductance neglected",
        f"DGs: the paper's inverter at v_n = {vn_kv * 1e3:g} V, omega_n = 2 pi {f_hz:g} Hz",
    ]
    return Cut(buses, lines, loads, dg_bus, f_hz, vn_kv, tuple(notes))


def to_toml(c: Cut, source: Source, *, name: str, dg_type: str = "I",
            dg_names: list[str] | None = None, version: str = "") -> str:
    """The system file of an island (TOML text), with its source and assumptions.

    ``dg_type``: ``"I"``, ``"II"`` or ``"mixed"`` (I, I, II, II, ... along the DGs).
    """
    if dg_type not in ("I", "II", "mixed"):
        raise ModelError(f"--dg-type: {dg_type!r}; valid: I, II, mixed")
    out = [f"# Imported by `gridswarm system import` from {source.describe()}.",
           f"# {len(c.buses)} buses, {len(c.dg_bus)} DGs, {len(c.lines)} lines, "
           f"{len(c.loads)} loads. Assumptions:"]
    out += [f"#   - {a}" for a in c.assumptions]
    out += [f"name = {_q(name)}",
            f"description = {_q(f'{source.describe()}, cut at the transformer')}", "",
            "[source]", 'kind = "pandapower"']
    if source.file is not None:
        out.append(f"file = {_q(source.file)}")
    else:
        out.append(f"network = {_q(str(source.network).removeprefix('create_'))}")
        out.append("args = {" + ", ".join(f"{k} = {_value(v)}" for k, v in source.args.items())
                   + "}")
    out += [f"version = {_q(version)}", f"f_hz = {c.f_hz!r}", f"vn_kv = {c.vn_kv!r}",
            f"dg_type = {_q(dg_type)}",
            "dg_bus = [" + ", ".join(_q(b) for b in dg_names or []) + "]",
            "assumptions = [", *(f"    {_q(a)}," for a in c.assumptions), "]"]
    for k, entry in enumerate(c.buses, start=1):
        out += ["", "[[bus]]", f"id = {k}"]
        if entry.xy is not None:
            out += [f"x = {entry.xy[0]!r}", f"y = {entry.xy[1]!r}"]
        out += [f"name = {_q(entry.name)}", f"source = {list(entry.source)}"]
    v_n, w_n = c.vn_kv * 1e3, 2.0 * math.pi * c.f_hz
    for k, bus in enumerate(c.dg_bus):
        kind = dg_type if dg_type != "mixed" else ("I" if k % 4 in (0, 1) else "II")
        out += ["", "[[dg]]", f"bus = {bus}", f"type = {_q(kind)}", f"v_n = {v_n!r}",
                f"omega_n = {w_n!r}"]
    for a, b, r, l_ in c.lines:
        out += ["", "[[line]]", f"from = {a}", f"to = {b}", f"r = {r!r}", f"l = {l_!r}"]
    for bus, p, q in c.loads:
        out += ["", "[[load]]", f"bus = {bus}"]
        if c.f_hz == 50.0:  # p, q are read at DG1's v_n and 50 Hz: the nominal V here
            out += [f"p = {p!r}", f"q = {q!r}"]
        else:
            r, l_ = _rl(p, q, v_n, w_n)
            out += [f"r = {r!r}", f"l = {l_!r}"]
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------------- private


def _line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else "(no message)"


def _from_json(pp: ModuleType, where: str, text: str) -> pandapowerNet:
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise ModelError(f"{where}: not JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("_module") != "pandapower.auxiliary":
        raise ModelError(f"{where}: not a pandapower network (no pandapowerNet object in it)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            net = pp.from_json_string(text)
    except Exception as exc:
        raise ModelError(f"{where}: not a pandapower network: {_line(exc)}") from None
    if not isinstance(net, pp.pandapowerNet) or "bus" not in net:
        raise ModelError(f"{where}: not a pandapower network")
    return net


def _on(table, index) -> bool:
    return bool(table.in_service.at[index])


def _fuse(net) -> dict[int, int]:
    """In-service bus -> the smallest bus index of its group of closed bus-bus switches."""
    g = nx.Graph()
    g.add_nodes_from(int(b) for b in net.bus.index if _on(net.bus, b))
    sw = net.switch
    for k in sw.index:
        if sw.et.at[k] == "b" and bool(sw.closed.at[k]):
            a, b = int(sw.bus.at[k]), int(sw.element.at[k])
            if a in g and b in g:
                g.add_edge(a, b)
    return {b: min(part) for part in nx.connected_components(g) for b in part}


def _open_lines(net) -> set[int]:
    sw = net.switch
    return {int(sw.element.at[k]) for k in sw.index
            if sw.et.at[k] == "l" and not bool(sw.closed.at[k])}


def _live_lines(net, group: dict[int, int]):
    """(index, from group, to group) of every line in service, closed and between live buses."""
    opened = _open_lines(net)
    ln = net.line
    for k in ln.index:
        a, b = int(ln.from_bus.at[k]), int(ln.to_bus.at[k])
        if _on(ln, k) and k not in opened and a in group and b in group:
            yield int(k), group[a], group[b]


def _supplied(net, group: dict[int, int]) -> set[int]:
    """Groups an external grid reaches through lines, fused switches and transformers."""
    g = nx.Graph()
    g.add_nodes_from(set(group.values()))
    g.add_edges_from((a, b) for _, a, b in _live_lines(net, group))
    for table, sides in (("trafo", ("hv_bus", "lv_bus")),
                         ("trafo3w", ("hv_bus", "mv_bus", "lv_bus"))):
        t = net[table]
        for k in t.index:
            ends = [int(t[s].at[k]) for s in sides]
            if _on(t, k) and all(e in group for e in ends):
                g.add_edges_from((group[ends[0]], group[e]) for e in ends[1:])
    roots = {group[int(b)] for k, b in net.ext_grid.bus.items()
             if _on(net.ext_grid, k) and int(b) in group}
    return set().union(*(nx.node_connected_component(g, r) for r in roots)) if roots else set()


def _resolve_bus(net, name: str) -> int:
    hits = [int(b) for b in net.bus.index if str(net.bus.name.at[b]) == name]
    if len(hits) > 1:
        raise ModelError(f"--dg-bus {name!r}: {len(hits)} buses have that name; give the index")
    if hits:
        return hits[0]
    if name.isdigit() and int(name) in net.bus.index:
        return int(name)
    names = [str(n) for n in net.bus.name if isinstance(n, str)][:6]
    hint = f" (names such as {', '.join(map(repr, names))})" if names else ""
    span = f"{len(net.bus)} buses, indices {min(net.bus.index)}..{max(net.bus.index)}"
    raise ModelError(f"--dg-bus {name!r}: no bus of that name or index in the network ({span})"
                     f"{hint}")


def _dg_sources(net, names: list[str] | None, notes: list[str]) -> list[int]:
    if names:
        out = [_resolve_bus(net, n) for n in names]
        notes.append(f"DGs at the buses named: {', '.join(names)}")
        return out
    sg = net.sgen
    out = [int(sg.bus.at[k]) for k in sg.index if _on(sg, k)]
    if not out:
        raise ModelError("the network has no static generator in service: name the DG buses "
                         "(--dg-bus NAME|INDEX ...)")
    notes.append(f"DGs at the {len(out)} in-service static generators' buses (their p_mw, "
                 "q_mvar unused: the DGs share the load by droop)")
    return out


def _island(net, group, supplied: set[int], dg_groups: set[int]) -> set[int]:
    """The groups of the one island (transformers removed) that holds every DG."""
    for d in dg_groups:
        if d not in supplied:
            raise ModelError(f"DG bus {d} is not supplied in the source network (out of service "
                             "or cut off by open switches)")
    g = nx.Graph()
    g.add_nodes_from(supplied)
    g.add_edges_from((a, b) for _, a, b in _live_lines(net, group)
                     if a in supplied and b in supplied)
    parts = [p for p in nx.connected_components(g) if p & dg_groups]
    if len(parts) > 1:
        firsts = ", ".join(str(min(p & dg_groups)) for p in parts)
        raise ModelError(f"the DG buses lie in {len(parts)} islands once the transformers are "
                         f"cut (at buses {firsts}); name DG buses of one island")
    if not parts:
        raise ModelError("nothing is left of the network once it is cut at the transformer")
    return set(parts[0])


def _bus(net, members: list[int]) -> Bus:
    members = sorted(members)
    names = [str(net.bus.name.at[b]) for b in members if isinstance(net.bus.name.at[b], str)]
    name = names[0] if names else f"bus {members[0]}"
    return Bus(tuple(members), name, _xy(net, members[0]))


def _xy(net, b: int) -> tuple[float, float] | None:
    geo = net.bus.geo.at[b] if "geo" in net.bus else None
    if not isinstance(geo, str):
        return None
    try:
        x, y = json.loads(geo)["coordinates"][:2]
        return float(x), float(y)
    except (ValueError, KeyError, TypeError):
        return None


_REFUSED = ("shunt", "ward", "xward", "impedance", "svc", "tcsc", "ssc", "motor")
_DROPPED = ("gen", "storage", "asymmetric_load", "asymmetric_sgen")


def _at(net, table: str, group, number) -> int:
    """How many in-service elements of ``table`` sit at a bus of the island."""
    if table not in net or not len(net[table]):
        return 0
    t = net[table]
    cols = [c for c in ("bus", "from_bus", "to_bus") if c in t]
    return sum(1 for k in t.index if _on(t, k) and any(
        group.get(int(t[c].at[k])) in number for c in cols))


def _unmodelled(net, group, number, notes: list[str]) -> None:
    for table in _REFUSED:
        n = _at(net, table, group, number)
        if n:
            raise ModelError(f"the island has {n} in-service {table} element(s), which a system "
                             "file cannot model (RL lines and loads, DGs)")
    for table in _DROPPED:
        n = _at(net, table, group, number)
        if n:
            notes.append(f"{n} in-service {table} element(s) in the island dropped")


def _lines(net, group, number, f_hz, notes) -> tuple[tuple[int, int, float, float], ...]:
    ln, out, shorted = net.line, [], 0
    for k, a, b in _live_lines(net, group):
        if a not in number or b not in number:
            continue
        if a == b:
            shorted += 1
            continue
        par = float(ln.parallel.at[k]) if "parallel" in ln else 1.0
        length = float(ln.length_km.at[k])
        r = float(ln.r_ohm_per_km.at[k]) * length / par
        x = float(ln.x_ohm_per_km.at[k]) * length / par
        if not (math.isfinite(r) and math.isfinite(x) and r >= 0.0 and x > 0.0):
            raise ModelError(f"line {k}: R = {r:g} ohm, X = {x:g} ohm; a line needs R >= 0 and "
                             "X > 0")
        out.append((number[a], number[b], r, x / (2.0 * math.pi * f_hz)))
    if shorted:
        notes.append(f"{shorted} lines between buses fused by a closed switch dropped")
    return tuple(out)


def _loads(net, group, number, notes) -> tuple[tuple[int, float, float], ...]:
    ld = net.load
    total: dict[int, tuple[float, float]] = {}
    for k in ld.index:
        b = int(ld.bus.at[k])
        if not _on(ld, k) or b not in group or group[b] not in number:
            continue
        s = float(ld.scaling.at[k]) if "scaling" in ld else 1.0
        p, q = float(ld.p_mw.at[k]) * s * 1e6, float(ld.q_mvar.at[k]) * s * 1e6
        bus = number[group[b]]
        tp, tq = total.get(bus, (0.0, 0.0))
        total[bus] = (tp + p, tq + q)
    out = []
    for bus, (p, q) in sorted(total.items()):
        if p == 0.0 and q == 0.0:
            continue
        if p < 0.0 or q < 0.0:
            raise ModelError(f"the loads at bus {bus} sum to {p:g} W, {q:g} var: only "
                             "consuming, inductive (RL) loads are modelled")
        out.append((bus, p, q))
    n_src = sum(1 for k in ld.index if _on(ld, k))
    notes.append(f"{n_src} loads in service in the source, {len(out)} loaded buses kept")
    return tuple(out)


def _rl(p: float, q: float, v_n: float, w_n: float) -> tuple[float, float]:
    s2 = p * p + q * q
    return v_n * v_n * p / s2, v_n * v_n * q / s2 / w_n


def _q(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)


def _value(v: Arg) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return _q(v)
    return repr(v)
