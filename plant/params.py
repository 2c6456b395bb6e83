"""Plant parameters, each declared once with its unit and default.

The electrical parameters are frozen dataclasses (:class:`DGParams`, :class:`LineParams`,
:class:`LoadParams`); every field carries its unit in ``dataclasses.field(metadata=...)``, read
back with :func:`unit`. The scenario file's plant part is decoded into msgspec Structs
(:class:`PlantConfig` = the ``[plant]`` table with ``[[plant.dg]]`` and ``[[plant.line]]``
overrides, :class:`LoadSpec` = one ``[[load]]`` entry), all with unknown keys forbidden.
Structural checks that need the system (does DG 7 exist?) happen in
:func:`plant.systems.build_system`, which this module does not import (the systems
are built from these parameters, not the other way round).

References
----------
Pogaku, Prodanovic, Green, "Modeling, analysis and testing of autonomous operation of an
inverter-based microgrid", IEEE TPEL 22(2), 2007 (inverter and filter parameters).
Talebi et al., arXiv 1608.08465, Section V and its Table (droop gains and loads).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

import msgspec

from plant.exceptions import ModelError

__all__ = [
    "DG_FIELDS",
    "TYPE_I",
    "TYPE_II",
    "DGOverride",
    "DGParams",
    "LineOverride",
    "LineParams",
    "LoadParams",
    "LoadSpec",
    "PlantConfig",
    "load_from_spec",
    "unit",
]


def _p(default: float, unit_: str, doc: str):
    return field(default=default, metadata={"unit": unit_, "doc": doc})


@dataclass(frozen=True)
class DGParams:
    """One inverter-based DG: droop gains, inner loops, LC filter, coupling inductor.

    Defaults are the paper's Type I DG (Table in Section V) with the remaining values from
    Pogaku et al. 2007.

    Examples
    --------
    >>> DGParams().mp, unit(DGParams, "mp")
    (9.4e-05, 'rad/(s W)')
    """

    mp: float = _p(9.4e-5, "rad/(s W)", "active-power droop gain m_P, eq. (ndg)")
    nq: float = _p(1.3e-3, "V/var", "reactive-power droop gain n_Q, eq. (ndg)")
    kpv: float = _p(0.1, "A/V", "voltage loop proportional gain")
    kiv: float = _p(420.0, "A/(V s)", "voltage loop integral gain")
    kpc: float = _p(15.0, "V/A", "current loop proportional gain")
    kic: float = _p(20000.0, "V/(A s)", "current loop integral gain")
    rf: float = _p(0.1, "ohm", "LC filter resistance")
    lf: float = _p(1.35e-3, "H", "LC filter inductance")
    cf: float = _p(50e-6, "F", "LC filter capacitance")
    rc: float = _p(0.03, "ohm", "coupling (output) resistance")
    lc: float = _p(0.35e-3, "H", "coupling (output) inductance")
    f: float = _p(0.75, "1", "feed-forward gain F of the output current in the voltage loop")
    omega_c: float = _p(31.41, "rad/s", "corner frequency of the P, Q low-pass filter, eq. (PQ)")
    v_n: float = _p(380.0, "V", "nominal d-axis voltage set point V_n (primary control)")
    omega_n: float = _p(
        2.0 * math.pi * 50.0, "rad/s", "nominal frequency set point; also the decoupling frequency"
    )


TYPE_I = DGParams()
"""The paper's Type I DG (DG1, DG2, DG5)."""

TYPE_II = DGParams(mp=12.5e-5, nq=1.5e-3, kpv=0.05, kiv=390.0, kpc=10.5, kic=16000.0)
"""The paper's Type II DG (DG3, DG4)."""

DG_FIELDS = tuple(f.name for f in dataclasses.fields(DGParams))
"""Names of the DG parameters a ``[[plant.dg]]`` override may set."""


@dataclass(frozen=True)
class LineParams:
    """A series RL line between two buses (1-based), in the common frame.

    Examples
    --------
    >>> LineParams(1, 2, 0.23, 0.318e-3).r
    0.23
    """

    from_bus: int = field(metadata={"unit": "1", "doc": "sending bus (1-based)"})
    to_bus: int = field(metadata={"unit": "1", "doc": "receiving bus (1-based)"})
    r: float = _p(0.23, "ohm", "series resistance")
    l: float = _p(0.318e-3, "H", "series inductance")  # noqa: E741


@dataclass(frozen=True)
class LoadParams:
    """A series RL load from a bus to neutral; ``l == 0`` is a pure resistor (no state).

    Examples
    --------
    >>> LoadParams(bus=1, r=3.0, l=0.0064).l
    0.0064
    """

    bus: int = field(metadata={"unit": "1", "doc": "bus (1-based)"})
    r: float = _p(0.0, "ohm", "series resistance")
    l: float = _p(0.0, "H", "series inductance")  # noqa: E741


def unit(cls: type, name: str) -> str:
    """The unit declared for parameter ``name`` of dataclass ``cls``.

    Examples
    --------
    >>> unit(LineParams, "l")
    'H'
    """
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata["unit"]
    raise KeyError(name)


# --------------------------------------------------------------------------- scenario structs


class DGOverride(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """One ``[[plant.dg]]`` entry: ``index`` (1-based) and any :class:`DGParams` field."""

    index: int
    mp: float | None = None
    nq: float | None = None
    kpv: float | None = None
    kiv: float | None = None
    kpc: float | None = None
    kic: float | None = None
    rf: float | None = None
    lf: float | None = None
    cf: float | None = None
    rc: float | None = None
    lc: float | None = None
    f: float | None = None
    omega_c: float | None = None
    v_n: float | None = None
    omega_n: float | None = None

    def changes(self) -> dict[str, float]:
        """The fields this override sets (``index`` excluded)."""
        return {k: getattr(self, k) for k in DG_FIELDS if getattr(self, k) is not None}


class LineOverride(
    msgspec.Struct,
    forbid_unknown_fields=True,
    kw_only=True,
    rename={"from_bus": "from", "to_bus": "to"},
):
    """One ``[[plant.line]]`` entry naming an existing line by its ``from``/``to`` buses."""

    from_bus: int
    to_bus: int
    r: float | None = None
    l: float | None = None  # noqa: E741


class PlantConfig(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """The scenario's ``[plant]`` table.

    Examples
    --------
    >>> import msgspec
    >>> cfg = msgspec.toml.decode(b'model = "phasor"\\n[[dg]]\\nindex = 2\\nmp = 1e-4',
    ...                           type=PlantConfig)
    >>> cfg.model, cfg.dg[0].changes()
    ('phasor', {'mp': 0.0001})
    """

    model: Literal["dq", "phasor"] = "dq"
    r_n: float = 1e4
    dg: list[DGOverride] = msgspec.field(default_factory=list)
    line: list[LineOverride] = msgspec.field(default_factory=list)


class LoadSpec(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """One ``[[load]]`` entry: ``bus`` and either ``r`` + ``l`` or ``p`` + ``q``.

    ``p`` (W) and ``q`` (var) are taken at nominal voltage: ``Z = V_n^2 / conj(S)``.

    Examples
    --------
    >>> load_from_spec(LoadSpec(bus=1, p=12000.0, q=12000.0), v_n=380.0).r
    6.016666666666667
    """

    bus: int
    r: float | None = None
    l: float | None = None  # noqa: E741
    p: float | None = None
    q: float | None = None


def load_from_spec(spec: LoadSpec, v_n: float, key: str = "load") -> LoadParams:
    """Convert a :class:`LoadSpec` to a series RL :class:`LoadParams`.

    Parameters
    ----------
    spec : LoadSpec
        The entry.
    v_n : float
        Nominal voltage (V) at which ``p`` and ``q`` are given.
    key : str
        Name of the entry in error messages (``"load[2]"``).

    Raises
    ------
    ModelError
        Both or neither of the two forms, negative values, a capacitive load.
    """
    rl = spec.r is not None or spec.l is not None
    pq = spec.p is not None or spec.q is not None
    if rl == pq:
        raise ModelError(f"{key}: give either r and l (ohm, henry) or p and q (W, var), not "
                         + ("both" if rl else "neither"))
    if rl:
        r, l_ = float(spec.r or 0.0), float(spec.l or 0.0)
        _finite_nonneg(f"{key}.r", r)
        _finite_nonneg(f"{key}.l", l_)
        if r == 0.0 and l_ == 0.0:
            raise ModelError(f"{key}: r = l = 0 is a short circuit")
        return LoadParams(bus=spec.bus, r=r, l=l_)
    p, q = float(spec.p or 0.0), float(spec.q or 0.0)
    _finite_nonneg(f"{key}.p", p)
    if not math.isfinite(q):
        raise ModelError(f"{key}.q: must be finite, got {q}")
    if q < 0.0:
        raise ModelError(f"{key}.q: {q} var is capacitive; only RL loads are modelled")
    s2 = p * p + q * q
    if s2 == 0.0:
        raise ModelError(f"{key}: p = q = 0 is no load")
    omega = DGParams().omega_n
    return LoadParams(bus=spec.bus, r=v_n * v_n * p / s2, l=v_n * v_n * q / s2 / omega)


def _finite_nonneg(key: str, value: float) -> None:
    if not math.isfinite(value) or value < 0.0:
        raise ModelError(f"{key}: must be finite and >= 0, got {value}")
