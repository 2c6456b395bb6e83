"""Built-in test systems and the scenario overrides applied to them.

A :class:`System` is a frozen tree: per-DG :class:`~plant.params.DGParams` with the bus each DG
feeds, RL lines, RL loads, the virtual bus resistor ``r_n`` and, where known, the buses'
coordinates. Build one with :func:`build_system` (a built-in name, a family ``chain:N`` /
``ring:N`` or a :class:`System` read from a system file, plus the scenario's ``[plant]``
overrides and ``[[load]]`` list), or :func:`chain` / :func:`ring` for N-DG benchmark systems.

``chain:N`` (N = 2..1000), ``ring:N`` (N = 3..1000)
    :func:`chain` / :func:`ring`: ``bidram4``'s DG types, lines and loads repeated along a chain
    or around a ring (see :func:`chain`). Their buses have coordinates: the chain on a line and
    the ring on a circle, one unit between neighbouring buses.

``bidram4``
    4 DGs on the chain bus1-bus2-bus3-bus4 (Bidram et al.; Section V, Case 3 of the paper).
    DG1, DG2 Type I, DG3, DG4 Type II. Lines 1-2 and 3-4: 0.23 ohm + 0.318 mH; 2-3: 0.35 ohm +
    1.847 mH. Loads: 12 kW + j12 kvar at bus 1 and 15.3 kW + j7.6 kvar at bus 3, at 380 V.

``ring5``
    5 DGs on the ring bus1-bus2-bus3-bus4-bus5-bus1 (Section V, Cases 1 and 2). The paper gives
    no figure data for this system; the assumptions made here are:

    1. DG i feeds bus i through its own coupling inductor, one DG per bus.
    2. DG3 and DG4 are Type II, DG1, DG2, DG5 Type I (as the paper states); every other inverter
       parameter (filters, inner loops, F, omega_c, V_n = 380 V d-axis, omega_n = 2 pi 50) is
       Pogaku's, the same as in ``bidram4``.
    3. Lines 1-2, 3-4, 5-1: 0.23 ohm + 0.318 mH; lines 2-3, 4-5: 0.35 ohm + 1.847 mH (the
       ``bidram4`` line data, alternated around the ring).
    4. The paper's two loads (its Table): 12 kW + j12 kvar at bus 1 and 15.3 kW + j7.6 kvar at
       bus 3 (power factor 0.9), each a series RL branch with Z = V_n^2 / conj(S) at 380 V and
       50 Hz, i.e. constant impedance, not constant power.
    5. The Case 2 load step (12 kW + j1 kvar at bus 3) is a scenario event, not part of the
       system.
    6. Bus voltages are defined through a virtual resistor r_N = 1e4 ohm from each bus to
       neutral (Pogaku's device; it draws about 14 W per bus at 380 V).

References
----------
Talebi et al., arXiv 1608.08465, Section V; Bidram et al., IEEE TPWRS 28(3), 2013;
Pogaku et al., IEEE TPEL 22(2), 2007.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from plant.exceptions import ModelError
from plant.params import (
    TYPE_I,
    TYPE_II,
    DGParams,
    LineParams,
    LoadParams,
    LoadSpec,
    PlantConfig,
    load_from_spec,
)

__all__ = [
    "FAMILIES",
    "MAX_FAMILY_N",
    "SYSTEMS",
    "System",
    "base_system",
    "bidram4",
    "build_system",
    "chain",
    "family",
    "ring",
    "ring5",
]


@dataclass(frozen=True)
class System:
    """A microgrid: DGs (each at a bus), RL lines, RL loads, virtual bus resistor.

    Attributes
    ----------
    name : str
        Name of the system.
    n_bus : int
        Number of buses, numbered 1..n_bus.
    dgs : tuple of DGParams
        Parameters of DG1..DGn.
    dg_bus : tuple of int
        Bus (1-based) each DG feeds.
    lines : tuple of LineParams
    loads : tuple of LoadParams
    r_n : float
        Virtual resistor from every bus to neutral (ohm).
    model : str
        The scenario's default model, ``"dq"`` or ``"phasor"``.
    bus_xy : tuple of (float, float)
        Coordinates of bus 1..n_bus (any unit; drawings and geometric communication graphs),
        or empty when the system has none.

    Examples
    --------
    >>> s = bidram4()
    >>> s.n_bus, len(s.dgs), [(ln.from_bus, ln.to_bus) for ln in s.lines]
    (4, 4, [(1, 2), (2, 3), (3, 4)])
    """

    name: str
    n_bus: int
    dgs: tuple[DGParams, ...]
    dg_bus: tuple[int, ...]
    lines: tuple[LineParams, ...]
    loads: tuple[LoadParams, ...]
    r_n: float = 1e4
    model: str = "dq"
    bus_xy: tuple[tuple[float, float], ...] = ()

    @property
    def n_dg(self) -> int:
        """Number of DGs."""
        return len(self.dgs)


def bidram4() -> System:
    """The 4-bus chain of Bidram et al. (see the module docstring)."""
    return chain(4, name="bidram4")


def ring5() -> System:
    """The paper's 5-bus ring (see the module docstring for every assumption).

    Examples
    --------
    >>> [(ln.from_bus, ln.to_bus, ln.r) for ln in ring5().lines][-1]
    (5, 1, 0.23)
    """
    system = ring(5, name="ring5")
    return dataclasses.replace(system, loads=system.loads[:2])  # buses 1 and 3 only


SYSTEMS = {"bidram4": bidram4, "ring5": ring5}
"""Built-in systems by name."""


def chain(n: int, *, name: str | None = None) -> System:
    """An n-DG chain bus1-...-busn, one DG per bus, extending ``bidram4``'s pattern.

    DG types repeat I, I, II, II; lines alternate short (0.23 ohm + 0.318 mH) and long
    (0.35 ohm + 1.847 mH); the paper's two loads repeat every four buses (at buses 1, 3, 5, ...
    alternately 12 kW + j12 kvar and 15.3 kW + j7.6 kvar), so ``chain(4)`` is ``bidram4``.

    Examples
    --------
    >>> s = chain(100)
    >>> s.n_dg, len(s.lines), len(s.loads)
    (100, 99, 50)
    """
    if n < 1:
        raise ModelError(f"chain: n must be >= 1, got {n}")
    lines = tuple(_line(b, b + 1, b % 2 == 1) for b in range(1, n))
    xy = tuple((float(b), 0.0) for b in range(n))
    return _repeating(name or f"chain{n}", n, lines, xy)


def ring(n: int, *, name: str | None = None) -> System:
    """An n-DG ring: :func:`chain` plus a short line from bus n back to bus 1 (n >= 3)."""
    if n < 3:
        raise ModelError(f"ring: n must be >= 3, got {n}")
    lines = (*tuple(_line(b, b + 1, b % 2 == 1) for b in range(1, n)), _line(n, 1, True))
    radius = 0.5 / math.sin(math.pi / n)  # one unit between neighbours
    xy = tuple((radius * math.cos(2 * math.pi * b / n), radius * math.sin(2 * math.pi * b / n))
               for b in range(n))
    return _repeating(name or f"ring{n}", n, lines, xy)


FAMILIES = {"chain": (chain, 2), "ring": (ring, 3)}
"""System families ``KIND:N``: the builder and the smallest N (a ring of two buses would be a
chain with a doubled line)."""
MAX_FAMILY_N = 1000
"""Largest N of a family (``ring:1000``)."""


def family(name: str) -> System | None:
    """The system ``chain:N`` or ``ring:N`` names, None if ``name`` is not of that form.

    Raises
    ------
    ModelError
        ``chain:`` or ``ring:`` with an N that is not an integer in range.

    Examples
    --------
    >>> family("ring:20").n_dg, family("bidram4")
    (20, None)
    >>> family("ring:x")
    Traceback (most recent call last):
    ...
    plant.exceptions.ModelError: run.system: 'ring:x': N must be an integer in 3..1000
    """
    kind, sep, count = name.partition(":")
    if not sep or kind not in FAMILIES:
        return None
    build, low = FAMILIES[kind]
    text = count.strip()
    n = int(text) if text.isdigit() and len(text) <= 5 else None
    if n is None or not low <= n <= MAX_FAMILY_N:
        why = " (a ring needs 3 buses)" if kind == "ring" and n == 2 else ""
        raise ModelError(
            f"run.system: {name!r}: N must be an integer in {low}..{MAX_FAMILY_N}{why}"
        )
    return build(n, name=name)


def base_system(name: str) -> System:
    """A built-in system (:data:`SYSTEMS`) or a family member (``chain:N``, ``ring:N``).

    Examples
    --------
    >>> base_system("chain:3").dg_bus
    (1, 2, 3)
    >>> base_system("chain10")
    Traceback (most recent call last):
    ...
    plant.exceptions.ModelError: run.system: unknown system 'chain10'; valid: bidram4, ring5, \
chain:N (N 2..1000), ring:N (N 3..1000), or a system file (.toml)
    """
    if name in SYSTEMS:
        return SYSTEMS[name]()
    system = family(name)
    if system is None:
        valid = ", ".join([*SYSTEMS, *(f"{k}:N (N {low}..{MAX_FAMILY_N})"
                                       for k, (_, low) in FAMILIES.items())])
        raise ModelError(
            f"run.system: unknown system {name!r}; valid: {valid}, or a system file (.toml)"
        )
    return system


def build_system(
    name: str | System, config: PlantConfig | None = None, loads: list[LoadSpec] | None = None
) -> System:
    """Build a system with the scenario's overrides applied.

    Parameters
    ----------
    name : str or System
        One of :data:`SYSTEMS`, a family ``chain:N`` / ``ring:N`` (:func:`base_system`), or a
        system already built (from a system file).
    config : PlantConfig, optional
        The ``[plant]`` table: model, r_n, ``[[plant.dg]]`` and ``[[plant.line]]`` overrides.
    loads : list of LoadSpec, optional
        When given (and not empty), these replace the system's loads.

    Raises
    ------
    ModelError
        Unknown system, a DG or line that does not exist, an impossible value; the message
        names the key (``plant.dg[2].index: ...``).

    Examples
    --------
    >>> from plant.params import DGOverride
    >>> build_system("ring5", PlantConfig(dg=[DGOverride(index=2, mp=2e-4)])).dgs[1].mp
    0.0002
    >>> build_system("ring5", PlantConfig(dg=[DGOverride(index=7)]))
    Traceback (most recent call last):
    ...
    plant.exceptions.ModelError: plant.dg[1].index: DG 7 does not exist in ring5 (5 DGs)
    >>> build_system("ring9")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    plant.exceptions.ModelError: run.system: unknown system 'ring9'; valid: bidram4, ring5, ...
    """
    system = base_system(name) if isinstance(name, str) else name
    name = system.name
    config = config if config is not None else PlantConfig()
    if not math.isfinite(config.r_n) or config.r_n <= 0.0:
        raise ModelError(f"plant.r_n: must be finite and > 0, got {config.r_n}")
    dgs = list(system.dgs)
    for k, ov in enumerate(config.dg, start=1):
        key = f"plant.dg[{k}]"
        if not 1 <= ov.index <= len(dgs):
            raise ModelError(
                f"{key}.index: DG {ov.index} does not exist in {name} ({len(dgs)} DGs)"
            )
        changes = ov.changes()
        for field_, value in changes.items():
            _check_dg_value(f"{key}.{field_}", field_, value)
        dgs[ov.index - 1] = dataclasses.replace(dgs[ov.index - 1], **changes)
    lines = list(system.lines)
    for k, line_ov in enumerate(config.line, start=1):
        lines = _override_line(lines, line_ov, f"plant.line[{k}]", name)
    new_loads = system.loads
    if loads:
        new_loads = tuple(
            _load(spec, f"load[{k}]", system.n_bus, name, dgs[0].v_n)
            for k, spec in enumerate(loads, start=1)
        )
    return dataclasses.replace(
        system, dgs=tuple(dgs), lines=tuple(lines), loads=new_loads, r_n=float(config.r_n),
        model=config.model,
    )


# --------------------------------------------------------------------------- private

_LOAD_1 = (12000.0, 12000.0)
_LOAD_2 = (15300.0, 7600.0)
_POSITIVE = {"lf", "cf", "lc", "omega_c", "v_n", "omega_n"}


def _line(a: int, b: int, short: bool) -> LineParams:
    return LineParams(a, b, 0.23, 0.318e-3) if short else LineParams(a, b, 0.35, 1.847e-3)


def _repeating(
    name: str, n: int, lines: tuple[LineParams, ...], xy: tuple[tuple[float, float], ...]
) -> System:
    dgs = tuple(TYPE_II if (i % 4) in (2, 3) else TYPE_I for i in range(n))
    loads = []
    for k, bus in enumerate(range(1, n + 1, 2)):
        p, q = _LOAD_1 if k % 2 == 0 else _LOAD_2
        loads.append(load_from_spec(LoadSpec(bus=bus, p=p, q=q), v_n=TYPE_I.v_n))
    return System(
        name=name, n_bus=n, dgs=dgs, dg_bus=tuple(range(1, n + 1)), lines=lines,
        loads=tuple(loads), bus_xy=xy,
    )


def _check_dg_value(key: str, field_: str, value: float) -> None:
    if not math.isfinite(value):
        raise ModelError(f"{key}: must be finite, got {value}")
    if field_ in _POSITIVE and value <= 0.0:
        raise ModelError(f"{key}: must be > 0, got {value}")
    if value < 0.0:
        raise ModelError(f"{key}: must be >= 0, got {value}")


def _override_line(
    lines: list[LineParams], ov, key: str, name: str
) -> list[LineParams]:
    want = {ov.from_bus, ov.to_bus}
    hits = [k for k, ln in enumerate(lines) if {ln.from_bus, ln.to_bus} == want]
    if not hits:
        raise ModelError(
            f"{key}: no line between bus {ov.from_bus} and bus {ov.to_bus} in {name}"
        )
    for field_, value in (("r", ov.r), ("l", ov.l)):
        if value is not None and (not math.isfinite(value) or value < 0.0):
            raise ModelError(f"{key}.{field_}: must be finite and >= 0, got {value}")
    if ov.l is not None and ov.l == 0.0:
        raise ModelError(f"{key}.l: must be > 0 (a line is an RL branch)")
    out = list(lines)
    for k in hits:
        changes = {f: v for f, v in (("r", ov.r), ("l", ov.l)) if v is not None}
        out[k] = dataclasses.replace(out[k], **changes)
    return out


def _load(spec: LoadSpec, key: str, n_bus: int, name: str, v_n: float) -> LoadParams:
    if not 1 <= spec.bus <= n_bus:
        raise ModelError(f"{key}.bus: bus {spec.bus} does not exist in {name} ({n_bus} buses)")
    return load_from_spec(spec, v_n=v_n, key=key)
