"""System files: a microgrid written down as TOML, decoded and checked into a :class:`System`.

A system file lists the DGs, the lines and the loads of a microgrid, and optionally its buses::

    name = "feeder"                 # optional, default: the file's stem
    description = "where it comes from, what was assumed"   # optional

    [source]                        # optional: an imported network (gridswarm system import)
    kind = "pandapower"
    network = "synthetic_voltage_control_lv_network"   # or file = "net.json"
    args = { network_class = "village_2" }
    f_hz = 50.0
    vn_kv = 0.4
    assumptions = ["loads at constant impedance", "..."]

    [[bus]]                         # optional: coordinates, or a bus with no DG and no load
    id = 1
    x = 0.0
    y = 0.0
    name = "busbar"                 # optional, and the source's bus indices (imported)
    source = [1]

    [[dg]]                          # DG1, DG2, ... in the order given
    bus = 1
    type = "I"                      # "I" or "II" (the paper's), any parameter overrides it
    # or, without a type, every parameter of plant.params.DGParams in its unit:
    # mp (rad/(s W)), nq (V/var), kpv (A/V), kiv (A/(V s)), kpc (V/A), kic (V/(A s)),
    # rf (ohm), lf (H), cf (F), rc (ohm), lc (H), f (1), omega_c (rad/s), v_n (V), omega_n (rad/s)

    [[line]]
    from = 1
    to = 2
    r = 0.23                        # ohm, >= 0
    l = 0.318e-3                    # H, > 0

    [[load]]                        # as a scenario's [[load]]: bus and r + l, or p + q
    bus = 1
    p = 12000.0                     # W at the nominal voltage of DG1
    q = 12000.0                     # var

Buses are numbered 1..n: every bus a DG, a load or a ``[[bus]]`` entry names exists, and no
other; every number up to the largest must be used, every line must join two buses that exist,
and every bus must reach a DG through the lines. The entries are the parameter dataclasses of
:mod:`plant.params` (the DG and line structs are made from their fields, so every parameter is
declared once, with its unit). Reading the file from disk is the caller's (the scenario's
reader, which refuses what is not a regular file of bounded size); :func:`parse_system` takes
its bytes. Every problem raises :class:`~plant.exceptions.ModelError` naming the key (``line[2].to:
bus 9 does not exist ...``; entries count from 0, as in scenario files).
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Annotated, Literal

import msgspec
import networkx as nx

from plant.exceptions import ModelError
from plant.params import (
    DG_FIELDS,
    TYPE_I,
    TYPE_II,
    DGParams,
    LineParams,
    LoadSpec,
    load_from_spec,
    unit,
)
from plant.systems import System, _check_dg_value

__all__ = ["DG_TYPES", "BusEntry", "SourceEntry", "SystemFile", "decode_system", "parse_system",
           "to_system"]

DG_TYPES = {"I": TYPE_I, "II": TYPE_II}
"""The DG types a ``[[dg]]`` entry may name."""

_BIG = 1e12
_Bus = Annotated[int, msgspec.Meta(ge=1, le=100_000)]
_Num = Annotated[float, msgspec.Meta(ge=-_BIG, le=_BIG)]


class BusEntry(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """One ``[[bus]]`` entry: its number and, optionally, its coordinates (any unit), its name
    and the buses of the network it was imported from (``source``: their indices; several when
    closed bus-bus switches fused them)."""

    id: _Bus
    x: _Num | None = None
    y: _Num | None = None
    name: str | None = None
    source: list[Annotated[int, msgspec.Meta(ge=0)]] = msgspec.field(default_factory=list)


_Arg = str | int | float | bool


class SourceEntry(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """The ``[source]`` table of an imported system: where it came from and what was assumed.

    ``network`` (a function of ``pandapower.networks``, without ``create_``) with its ``args``,
    or ``file`` (a pandapower JSON file, relative to the system file); ``f_hz`` and ``vn_kv``
    the network's frequency and nominal voltage (the one voltage base); ``assumptions`` every
    choice the conversion made. ``gridswarm system check`` rebuilds the network from it.
    """

    kind: Literal["pandapower"]
    network: str | None = None
    args: dict[str, _Arg] = msgspec.field(default_factory=dict)
    file: str | None = None
    version: str = ""
    f_hz: Annotated[float, msgspec.Meta(gt=0, le=1e4)]
    vn_kv: Annotated[float, msgspec.Meta(gt=0, le=1e3)]
    dg_type: Literal["I", "II", "mixed"] = "I"
    dg_bus: list[str] = msgspec.field(default_factory=list)
    assumptions: list[str] = msgspec.field(default_factory=list)


def _dg_struct() -> type[msgspec.Struct]:
    """``[[dg]]``: ``bus``, ``type`` and every :class:`DGParams` field, optional."""
    fields: list[tuple[str, object, object]] = [("bus", _Bus, msgspec.NODEFAULT),
                                                 ("type", Literal["I", "II"] | None, None)]
    fields += [(name, float | None, None) for name in DG_FIELDS]
    return msgspec.defstruct("DGEntry", fields, forbid_unknown_fields=True, kw_only=True)


def _line_struct() -> type[msgspec.Struct]:
    """``[[line]]``: the fields of :class:`LineParams`, all required, ``from``/``to`` renamed."""
    hints = typing.get_type_hints(LineParams)
    limits = {"from_bus": _Bus, "to_bus": _Bus,
              "r": Annotated[float, msgspec.Meta(ge=0, le=_BIG)],
              "l": Annotated[float, msgspec.Meta(gt=0, le=_BIG)]}
    fields = [(f.name, limits.get(f.name, hints[f.name])) for f in dataclasses.fields(LineParams)]
    return msgspec.defstruct("LineEntry", fields, forbid_unknown_fields=True, kw_only=True,
                             rename={"from_bus": "from", "to_bus": "to"})


DGEntry = _dg_struct()
LineEntry = _line_struct()


class SystemFile(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """A whole system file, decoded (see the module docstring)."""

    name: Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_.:-]{1,64}$")] | None = None
    description: str = ""
    source: SourceEntry | None = None
    bus: list[BusEntry] = msgspec.field(default_factory=list)
    dg: list[DGEntry] = msgspec.field(default_factory=list)  # type: ignore[valid-type]
    line: list[LineEntry] = msgspec.field(default_factory=list)  # type: ignore[valid-type]
    load: list[LoadSpec] = msgspec.field(default_factory=list)


def parse_system(data: bytes, name: str = "system") -> System:
    """Decode and check the bytes of a system file into a :class:`System`.

    Parameters
    ----------
    data : bytes
        The file's contents (TOML).
    name : str
        The system's name when the file gives none (the file's stem).

    Raises
    ------
    ModelError
        Naming the key and the problem, without the file (the caller adds it).

    Examples
    --------
    >>> s = parse_system(b'[[dg]]\\nbus = 1\\ntype = "I"\\n[[dg]]\\nbus = 2\\ntype = "II"\\n'
    ...                  b'[[line]]\\nfrom = 1\\nto = 2\\nr = 0.1\\nl = 1e-3\\n', name="two")
    >>> s.name, s.n_bus, s.dg_bus, s.dgs[1].mp
    ('two', 2, (1, 2), 0.000125)
    >>> parse_system(b'[[dg]]\\nbus = 1\\ntype = "I"\\n[[line]]\\nfrom = 1\\nto = 2\\nr = -1\\n'
    ...              b'l = 1e-3\\n')
    Traceback (most recent call last):
    ...
    plant.exceptions.ModelError: line[0].r: Expected `float` >= 0.0
    """
    return to_system(decode_system(data), name)


def decode_system(data: bytes) -> SystemFile:
    """Decode the bytes of a system file (TOML) into a :class:`SystemFile`, unchecked.

    Raises
    ------
    ModelError
        Not TOML, an unknown key, a value of the wrong type or out of range (naming the key).
    """
    try:
        return msgspec.toml.decode(data, type=SystemFile)
    except msgspec.ValidationError as exc:
        raise ModelError(_where(str(exc))) from None
    except msgspec.DecodeError as exc:
        raise ModelError(f"not valid TOML: {exc}") from None


def to_system(spec: SystemFile, name: str = "system") -> System:
    """Check a decoded :class:`SystemFile` and build its :class:`System` (ModelError if bad)."""
    if not spec.dg:
        raise ModelError("dg: a system needs at least one [[dg]]")
    dgs = tuple(_dg(entry, f"dg[{k}]") for k, entry in enumerate(spec.dg))
    n_bus = _n_bus(spec)
    lines = tuple(_line(entry, f"line[{k}]", n_bus) for k, entry in enumerate(spec.line))
    loads = tuple(load_from_spec(entry, v_n=dgs[0].v_n, key=f"load[{k}]")
                  for k, entry in enumerate(spec.load))
    dg_bus = tuple(int(entry.bus) for entry in spec.dg)  # type: ignore[attr-defined]
    _check_connected(n_bus, lines, dg_bus)
    return System(name=spec.name or name, n_bus=n_bus, dgs=dgs, dg_bus=dg_bus, lines=lines,
                  loads=loads, bus_xy=_coordinates(spec, n_bus))


# --------------------------------------------------------------------------------- private


def _where(message: str) -> str:
    """msgspec's "problem - at `$.a[0].b`" as "a[0].b: problem"."""
    problem, sep, where = message.rpartition(" - at `")
    if not sep:
        return message
    return f"{where.rstrip('`').removeprefix('$.')}: {problem}"


def _dg(entry: msgspec.Struct, key: str) -> DGParams:
    kind = getattr(entry, "type")  # noqa: B009 - a defstruct field
    given = {f: getattr(entry, f) for f in DG_FIELDS if getattr(entry, f) is not None}
    if kind is None:
        missing = [f for f in DG_FIELDS if f not in given]
        if missing:
            f = missing[0]
            raise ModelError(
                f"{key}.{f}: missing ({unit(DGParams, f)}); give type = \"I\" or \"II\", or "
                f"every parameter ({len(missing)} missing)"
            )
    for f, value in given.items():
        _check_dg_value(f"{key}.{f}", f, value)
    base = DG_TYPES[kind] if kind is not None else DGParams()
    return dataclasses.replace(base, **given)


def _n_bus(spec: SystemFile) -> int:
    named: dict[int, str] = {}
    for k, b in enumerate(spec.bus):
        if b.id in named and named[b.id].startswith("bus["):
            raise ModelError(f"bus[{k}].id: bus {b.id} is listed twice")
        named[b.id] = f"bus[{k}]"
        if (b.x is None) != (b.y is None):
            raise ModelError(f"bus[{k}]: give both x and y, or neither")
    for k, d in enumerate(spec.dg):
        named.setdefault(int(d.bus), f"dg[{k}]")  # type: ignore[attr-defined]
    for k, ld in enumerate(spec.load):
        if ld.bus < 1:
            raise ModelError(f"load[{k}].bus: buses count from 1, got {ld.bus}")
        named.setdefault(ld.bus, f"load[{k}]")
    n = max(named)
    gaps = sorted(set(range(1, n + 1)) - set(named))
    if gaps:
        raise ModelError(
            f"{named[n]}.bus: bus {n} is named but bus {gaps[0]} is not (buses are numbered "
            "1..n; a bus with no DG and no load needs a [[bus]] entry)"
        )
    return n


def _line(entry: msgspec.Struct, key: str, n_bus: int) -> LineParams:
    a, b = int(getattr(entry, "from_bus")), int(getattr(entry, "to_bus"))  # noqa: B009
    for side, bus in (("from", a), ("to", b)):
        if bus > n_bus:
            raise ModelError(
                f"{key}.{side}: bus {bus} does not exist (buses 1..{n_bus}: those a DG, a load "
                "or a [[bus]] entry names)"
            )
    if a == b:
        raise ModelError(f"{key}: a line from bus {a} to itself")
    return LineParams(a, b, float(getattr(entry, "r")), float(getattr(entry, "l")))  # noqa: B009


def _check_connected(n_bus: int, lines: tuple[LineParams, ...], dg_bus: tuple[int, ...]) -> None:
    g = nx.Graph()
    g.add_nodes_from(range(1, n_bus + 1))
    g.add_edges_from((ln.from_bus, ln.to_bus) for ln in lines)
    fed = set(dg_bus)
    for part in nx.connected_components(g):
        if not part & fed:
            raise ModelError(
                f"line: bus {min(part)} is not connected to any DG (an island with no source)"
            )


def _coordinates(spec: SystemFile, n_bus: int) -> tuple[tuple[float, float], ...]:
    xy = {b.id: (float(b.x), float(b.y)) for b in spec.bus if b.x is not None and b.y is not None}
    if not xy:
        return ()
    missing = sorted(set(range(1, n_bus + 1)) - set(xy))
    if missing:
        raise ModelError(
            f"bus: bus {missing[0]} has no coordinates; give x and y for every bus or for none"
        )
    return tuple(xy[b] for b in range(1, n_bus + 1))
