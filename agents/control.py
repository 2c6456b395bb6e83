"""The paper's distributed cooperative secondary control, as a pure per-agent step.

One DG agent samples its own measurement every control period ``ts`` and combines it with the
latest consensus values it holds from its in-neighbours (one period old on a real network, plus
whatever delay the link adds). Nothing here does I/O: the same functions run inside the agent
process (over the bus) and inside ``gridswarm simulate`` (one process, no bus), so the control law
is written once.

References
----------
Talebi, Manaffam, Jain, Behal, "Intelligent Pinning Based Cooperative Secondary Control of
Distributed Generators for Microgrid in Islanding Operation Mode", arXiv:1608.08465, Section II-B,
eqs. (3)-(7).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

__all__ = [
    "AgentSpec",
    "Consensus",
    "ControlGains",
    "ControlState",
    "Measurement",
    "Setpoint",
    "fresh",
    "initial_state",
    "share",
    "step",
]


@dataclass(frozen=True, slots=True)
class ControlGains:
    """Gains and references of the secondary control, shared by every agent.

    Attributes
    ----------
    c_v, c_w, c_p : float
        Voltage, frequency and power-sharing consensus gains, 1/s (eqs. 4, 6, 7).
    g : float
        Pinning gain of a pinned DG, dimensionless (``g_i`` in eq. 4).
    v_ref : float
        Voltage reference, V (d-axis output voltage).
    omega_ref : float
        Angular frequency reference, rad/s.
    ts : float
        Control period, s. Sampled with neighbour values one period old, the consensus alone
        needs ``ts < 2 / (c * lambda_max(L + gZ))``; with the inverter's voltage loop adding
        about one more period of lag, ``c ts lambda_max < 1``: 1 ms diverges at c = 400 on the
        paper's 5-bus case, 0.5 ms (the default) converges.
    """

    c_v: float = 400.0
    c_w: float = 400.0
    c_p: float = 400.0
    g: float = 0.2
    v_ref: float = 380.0
    omega_ref: float = 2.0 * math.pi * 50.0
    ts: float = 5e-4


@dataclass(frozen=True, slots=True)
class AgentSpec:
    """What one agent knows about itself.

    Attributes
    ----------
    dg : int
        DG number, from 1.
    in_neighbours : tuple of int
        DGs ``j`` with ``a_ij = 1`` (DG j sends to this DG).
    pinned : bool
        ``zeta_i``: whether this DG receives the reference.
    mp : float
        Active-power droop coefficient, rad/s/W.
    nq : float
        Reactive-power droop coefficient, V/var.
    """

    dg: int
    in_neighbours: tuple[int, ...]
    pinned: bool
    mp: float
    nq: float


@dataclass(frozen=True, slots=True)
class Measurement:
    """An agent's own measurement at one sample: d-axis output voltage (V), angular frequency
    (rad/s), filtered active (W) and reactive (var) power."""

    v_od: float
    omega: float
    p: float
    q: float


@dataclass(frozen=True, slots=True)
class Consensus:
    """What a DG shares with its out-neighbours each period: its voltage error (V), frequency
    error (rad/s) and droop-scaled active power ``mP_i P_i`` (rad/s)."""

    e_v: float
    e_w: float
    mp_p: float


@dataclass(frozen=True, slots=True)
class ControlState:
    """The agent's integrators: ``v_int`` = integral of ``u_v`` (V) and ``omega_n`` (rad/s)."""

    v_int: float
    omega_n: float


@dataclass(frozen=True, slots=True)
class Setpoint:
    """Primary-control set points sent to the inverter: ``omega_n`` (rad/s) and ``v_n`` (V)."""

    omega_n: float
    v_n: float


def initial_state(spec: AgentSpec, meas: Measurement, v_n0: float, omega_n0: float) -> ControlState:
    """Integrator state that keeps ``V_n`` and ``omega_n`` continuous at the hand-over.

    With ``V_n = nQ Q + integral(u_v)`` (eq. 3), starting the integral at ``v_n0 - nQ Q(0)`` makes
    the first set point equal the droop set point in force before islanding.

    Examples
    --------
    >>> spec = AgentSpec(dg=1, in_neighbours=(2,), pinned=False, mp=1e-4, nq=1e-3)
    >>> s = initial_state(spec, Measurement(370.0, 314.0, 5000.0, 2000.0), 380.0, 314.6)
    >>> round(s.v_int, 6), s.omega_n
    (378.0, 314.6)
    """
    return ControlState(v_int=v_n0 - spec.nq * meas.q, omega_n=omega_n0)


def share(spec: AgentSpec, gains: ControlGains, meas: Measurement) -> Consensus:
    """The consensus message a DG sends at this sample.

    Examples
    --------
    >>> spec = AgentSpec(dg=1, in_neighbours=(), pinned=True, mp=1e-4, nq=1e-3)
    >>> share(spec, ControlGains(), Measurement(379.0, 314.0, 5000.0, 0.0)).e_v
    -1.0
    """
    return Consensus(*_errors(spec, gains, meas))


def step(
    spec: AgentSpec,
    gains: ControlGains,
    state: ControlState,
    meas: Measurement,
    neighbours: Mapping[int, Consensus],
) -> tuple[ControlState, Setpoint]:
    """Advance the secondary control by one period and return the new set points.

    Parameters
    ----------
    spec, gains : AgentSpec, ControlGains
        The agent and the shared gains.
    state : ControlState
        Integrators after the previous period.
    meas : Measurement
        The agent's own measurement at this sample.
    neighbours : mapping of int to Consensus
        The newest value held from each in-neighbour. A neighbour missing from the mapping (never
        heard from, or stale) contributes no term, as if the link were absent.

    Returns
    -------
    state : ControlState
        Integrators after this period (forward Euler with step ``ts``).
    setpoint : Setpoint
        ``omega_n`` and ``V_n = nQ Q + integral(u_v)`` for the next period.

    References
    ----------
    Talebi et al., Section II-B: eq. (3) ``V_n``; eq. (4) ``u_v``; eq. (5) ``omega_n``; the
    ``u_omega`` equation after it; eq. (6) ``u_p``.

    Examples
    --------
    Two DGs; DG1 is pinned and 1 V low, its neighbour on reference: DG1 raises its voltage.

    >>> spec = AgentSpec(dg=1, in_neighbours=(2,), pinned=True, mp=1e-4, nq=1e-3)
    >>> g = ControlGains(ts=1e-3)
    >>> meas = Measurement(379.0, g.omega_ref, 0.0, 0.0)
    >>> s0 = initial_state(spec, meas, 380.0, g.omega_ref)
    >>> s1, sp = step(spec, g, s0, meas, {2: Consensus(0.0, 0.0, 0.0)})
    >>> round(sp.v_n - 380.0, 6)
    0.48
    """
    e_v, e_w, mp_p = _errors(spec, gains, meas)  # what share() sends
    sum_v = sum_w = sum_p = 0.0
    get = neighbours.get
    for j in spec.in_neighbours:
        other = get(j)
        if other is None:
            continue
        sum_v += e_v - other.e_v
        sum_w += e_w - other.e_w
        sum_p += mp_p - other.mp_p
    pin = gains.g if spec.pinned else 0.0
    u_v = -gains.c_v * (sum_v + pin * e_v)
    u_w = -gains.c_w * (sum_w + pin * e_w)
    u_p = -gains.c_p * sum_p
    ts = gains.ts
    v_int = state.v_int + ts * u_v
    omega_n = state.omega_n + ts * (u_w + u_p)
    return ControlState(v_int, omega_n), Setpoint(omega_n, spec.nq * meas.q + v_int)


def fresh(
    held: Mapping[int, tuple[int, Consensus]], tick: int, max_age: int
) -> dict[int, Consensus]:
    """The neighbour values still usable at ``tick``: those at most ``max_age`` ticks old.

    ``held`` maps a neighbour to the tick its newest value was sampled at and the value. An agent
    marks a value stale past a configurable age, so a silent neighbour (crashed, cut off) drops
    out of the consensus sums instead of pinning them to an old value.

    Examples
    --------
    >>> c = Consensus(0.0, 0.0, 0.0)
    >>> sorted(fresh({2: (9, c), 3: (4, c)}, tick=10, max_age=5))
    [2]
    """
    return {j: value for j, (sampled, value) in held.items() if tick - sampled <= max_age}


def _errors(spec: AgentSpec, gains: ControlGains, meas: Measurement) -> tuple[float, float, float]:
    """Voltage error, frequency error and ``mP_i P_i``: the terms of eqs. (4)-(6)."""
    return meas.v_od - gains.v_ref, meas.omega - gains.omega_ref, spec.mp * meas.p
