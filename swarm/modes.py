"""``gridswarm modes``: eigenvalue analysis of the whole sampled closed loop.

The loop is what ``gridswarm simulate`` runs, linearised at the operating point the secondary
control drives to (every ``v_od`` at its reference, the common frequency at its reference, every
``mP_i P_i`` equal): per control period ``ts``

1. the plant is measured (``v_od``, ``omega = omega_n - mP P``, ``P``, ``Q``), possibly a
   fixed number of ticks late (the measurement path's delay);
2. each agent runs :func:`agents.control.step` on its measurement and its in-neighbours'
   consensus values of ``lag`` ticks ago (1 = one period old, the undelayed network; more with a
   fixed link delay), held in shift registers;
3. the new set points are held over the period (zero-order hold): the dq plant's linearisation
   discretised exactly, ``x_{k+1} = Phi x_k + Gamma u_k`` (:mod:`plant.linear`).

The scenario's events and ``[[link]]`` impairments are not part of it: the analysis is of the
loop before any event, with fixed delays given as whole ticks. The result is one matrix ``F``
with ``X_{k+1} = F X_k`` over the plant's states, the agents'
integrators ``v_int`` and ``omega_n``, and the registers. Its eigenvalues ``z`` are the modes:
``s = ln(z) / ts`` is the equivalent continuous eigenvalue, ``rate = -Re(s)`` the decay rate
(1/s; positive decays), damping ``-Re(s) / |s|``, and participation factors ``|l_k r_k|`` (left
and right eigenvectors) name the states that make up each mode. The loop is stable when every
``|z| < 1``; a neutral mode at ``|z| = 1`` (within 1e-9, e.g. the undetermined power sharing
with ``c_p = 0``) does not count as unstable.

The predicted voltage (frequency) rate is that of the slowest mode the voltages (frequencies)
show in the paper's 1% settling band: the response of the loop to a small load step (every load
1% up), summed mode by mode, and the decay of its envelope (the largest ``|v_od|`` or
``|omega|`` deviation of any DG from then on) from 1% to 0.1% of its peak. Near-equal modes
whose shares cancel are thus counted as the sum they make, not one by one.
:func:`step_rates` measures the same on ``gridswarm simulate``'s response to the same step.

References
----------
Talebi et al., arXiv:1608.08465, Section II-B (eqs. 3-7: the control law) and Section III
(eqs. 8-9: the consensus rate phi, which this analysis generalises to the whole loop);
Kundur, *Power System Stability and Control*, Section 12.2 (modes, participation factors).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg

from agents.control import ControlGains
from plant.linear import Linearisation, discretise, linearise
from swarm.exceptions import ScenarioError
from swarm.scenario import Experiment, load_scenario

__all__ = [
    "Analysis",
    "DiscretePlant",
    "Limits",
    "LoopSpec",
    "Mode",
    "ModesConfig",
    "analyse",
    "closed_loop",
    "consensus_plant",
    "discrete_plant",
    "envelope_rate",
    "limits",
    "loop_spec",
    "main",
    "modes",
    "operating_point",
    "register",
    "shifted_point",
    "spectral_radius",
    "step_experiments",
    "step_rates",
    "to_dict",
]

log = logging.getLogger(__name__)

_BAND = 0.01  # a mode counts for a rate when it exceeds this share of the response's peak
_LOAD_STEP = 0.01  # the small disturbance: every load 1% up (impedance / 1.01)
_N_SLOW = 8  # modes listed with their participations in the table
# |z| - 1 below this is a neutral mode, not an unstable one: with c_p = 0 nothing fixes how the
# DGs share power, a mode at z = 1 that neither voltage nor frequency sees
_MARGINAL = 1e-9


@dataclass(frozen=True)
class DiscretePlant:
    """A plant sampled every ``ts``: ``x_{k+1} = phi x_k + gamma [omega_n; V_n]``.

    Attributes
    ----------
    phi, gamma : ndarray
        ``(nx, nx)`` and ``(nx, 2 N)``.
    c : ndarray, shape (3 N, nx)
        Measured ``[v_od, P, Q]``.
    mp, nq : ndarray, shape (N,)
        Droop gains (``omega = omega_n - mP P``; ``V_n = nQ Q + v_int``).
    names : list of str
        Names of the plant states.
    """

    phi: np.ndarray
    gamma: np.ndarray
    c: np.ndarray
    mp: np.ndarray
    nq: np.ndarray
    names: list[str]


@dataclass(frozen=True)
class LoopSpec:
    """The control side of the loop.

    Attributes
    ----------
    adjacency : ndarray, shape (N, N)
        ``a[i, j] = 1`` when DG j+1 sends to DG i+1.
    pinned : ndarray of bool, shape (N,)
    gains : ControlGains
    lag : ndarray of int, shape (N, N)
        Age in ticks of the neighbour value DG i+1 uses from DG j+1 (1: one period old; 0: this
        period's, which no real network delivers, for the pure-consensus identity).
    meas_lag : int
        Age in ticks of the measurement an agent uses (0: fresh).
    secondary : bool
        False: primary droop only, the set points stay where they are.
    """

    adjacency: np.ndarray
    pinned: np.ndarray
    gains: ControlGains
    lag: np.ndarray
    meas_lag: int = 0
    secondary: bool = True


@dataclass(frozen=True)
class Mode:
    """One eigenvalue of the sampled loop (for a complex pair, the one with ``Im z >= 0``)."""

    z: complex
    rate: float
    freq_hz: float
    damping: float
    participation: dict[str, float]
    obs_v: float
    obs_f: float

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {
            "z": [self.z.real, self.z.imag], "abs_z": abs(self.z), "rate": _finite(self.rate),
            "freq_hz": self.freq_hz, "damping": self.damping, "obs_v": self.obs_v,
            "obs_f": self.obs_f, "participation": self.participation,
        }


@dataclass(frozen=True)
class Analysis:
    """The modes of one loop and what they predict."""

    ts: float
    stable: bool
    radius: float
    rate_v: float | None
    rate_f: float | None
    limited_by_v: list[str]
    limited_by_f: list[str]
    modes: list[Mode]
    n_states: int

    @property
    def limited_by(self) -> list[str]:
        """The states that participate most in the slower of the two predicted rates' modes."""
        if self.rate_f is not None and (self.rate_v is None or self.rate_f < self.rate_v):
            return self.limited_by_f
        return self.limited_by_v


@dataclass(frozen=True)
class Limits:
    """Stability limits of a loop, each found by bisection on the spectral radius.

    ``None`` where no limit was found inside the range searched (``*_searched``).
    """

    ts_max: float | None
    delay_max: float | None
    delay_max_plant: float | None
    gain_max: dict[str, float | None] = field(default_factory=dict)
    searched: dict[str, float] = field(default_factory=dict)


# --------------------------------------------------------------------------- building the loop


def closed_loop(plant: DiscretePlant, spec: LoopSpec) -> tuple[np.ndarray, list[str]]:
    """The matrix ``F`` of the sampled closed loop and the name of each of its states.

    State order: the plant's states, ``DGi.v_int``, ``DGi.omega_n``, then the measurement
    registers ``DGi.<v_od|omega|P|Q>[k-j]`` (j = 1..meas_lag) and the consensus registers
    ``DGi.<e_v|e_w|mpP>[k-j]`` (j = 1..max lag), deviations from the operating point.

    Examples
    --------
    A pure consensus: the "plant" puts each set point ``V_n`` on ``v_od`` by the next sample,
    neighbour values are fresh; the loop's modes are those of ``I - c ts (L + g Z)`` (twice:
    voltage and frequency) and zeros.

    >>> a = np.array([[0, 1.0], [1.0, 0]])
    >>> gains = ControlGains(c_v=100.0, c_w=100.0, c_p=0.0, g=1.0, ts=1e-3)
    >>> spec = LoopSpec(a, np.array([True, False]), gains, lag=np.zeros((2, 2), int))
    >>> f, names = closed_loop(consensus_plant(2), spec)
    >>> names[2:4]
    ['DG1.v_int', 'DG2.v_int']
    >>> m = np.eye(2) - 0.1 * (np.diag(a.sum(1)) - a + np.diag([1.0, 0.0]))
    >>> z = np.sort(np.linalg.eigvals(f).real)[-4:]
    >>> bool(np.allclose(z, np.sort(np.repeat(np.linalg.eigvals(m).real, 2))))
    True
    """
    return _Loop(plant, spec).matrix()


def consensus_plant(n: int) -> DiscretePlant:
    """The plant of a pure consensus: ``v_od`` takes the set point ``V_n`` by the next sample.

    No power flows (``P = Q = 0``) and ``mP = nQ = 0``, so the loop reduces to the sampled
    consensus iterations of the control law alone (see :func:`closed_loop`).
    """
    gamma = np.zeros((n, 2 * n))
    gamma[:, n:] = np.eye(n)
    c = np.zeros((3 * n, n))
    c[:n] = np.eye(n)
    return DiscretePlant(np.zeros((n, n)), gamma, c, np.zeros(n), np.zeros(n),
                         [f"DG{i + 1}.v_od" for i in range(n)])


class _Loop:
    """Index bookkeeping and the linear maps of one sampled loop."""

    def __init__(self, plant: DiscretePlant, spec: LoopSpec):
        self.plant, self.spec = plant, spec
        n = plant.mp.size
        self.n, self.nx = n, plant.phi.shape[0]
        lag = np.where(spec.adjacency != 0, np.asarray(spec.lag, dtype=int), 0)
        self.lag = lag
        self.l_max = int(lag.max()) if spec.secondary and lag.size else 0
        self.dp = int(spec.meas_lag) if spec.secondary else 0
        self.o_vi = self.nx
        self.o_w = self.nx + n
        self.o_m = self.nx + 2 * n  # measurement registers, 4 n each
        self.o_s = self.o_m + 4 * n * self.dp  # consensus registers, 3 n each
        self.size = self.o_s + 3 * n * self.l_max

    def names(self) -> list[str]:
        out = list(self.plant.names)
        dgs = [f"DG{i + 1}" for i in range(self.n)]
        out += [f"{d}.v_int" for d in dgs] + [f"{d}.omega_n" for d in dgs]
        for j in range(1, self.dp + 1):
            out += [f"{d}.{q}[k-{j}]" for q in ("v_od", "omega", "P", "Q") for d in dgs]
        for j in range(1, self.l_max + 1):
            out += [f"{d}.{q}[k-{j}]" for q in ("e_v", "e_w", "mpP") for d in dgs]
        return out

    def measured(self) -> np.ndarray:
        """``[v_od, omega, P, Q]`` (4 N rows) measured now, as a map of the loop state."""
        n, nx, c = self.n, self.nx, self.plant.c
        m = np.zeros((4 * n, self.size))
        m[:n, :nx] = c[:n]
        m[n : 2 * n, :nx] = -self.plant.mp[:, None] * c[n : 2 * n]
        m[n : 2 * n, self.o_w : self.o_w + n] = np.eye(n)
        m[2 * n : 3 * n, :nx] = c[n : 2 * n]
        m[3 * n :, :nx] = c[2 * n :]
        return m

    def matrix(self) -> tuple[np.ndarray, list[str]]:
        n, nx, sp = self.n, self.nx, self.spec
        f = np.zeros((self.size, self.size))
        m_now = self.measured()
        if not sp.secondary:  # set points held: u = u0; the integrators take no part (z = 0)
            f[:nx, :nx] = self.plant.phi
            return f, self.names()
        if self.dp:
            m_use = np.zeros_like(m_now)
            o = self.o_m + 4 * n * (self.dp - 1)
            m_use[:, o : o + 4 * n] = np.eye(4 * n)
        else:
            m_use = m_now
        share = np.vstack((m_use[:n], m_use[n : 2 * n],
                           self.plant.mp[:, None] * m_use[2 * n : 3 * n]))  # e_v, e_w, mpP
        g = sp.gains
        deg = (sp.adjacency != 0).sum(axis=1).astype(float)
        sums = [deg[:, None] * share[q * n : (q + 1) * n] for q in range(3)]
        for i, j in zip(*np.nonzero(sp.adjacency), strict=True):
            lag = int(self.lag[i, j])
            for q in range(3):
                if lag == 0:
                    sums[q][i] -= share[q * n + j]
                else:
                    sums[q][i, self.o_s + 3 * n * (lag - 1) + q * n + j] -= 1.0
        pin = g.g * np.asarray(sp.pinned, dtype=float)[:, None]
        u_v = -g.c_v * (sums[0] + pin * share[:n])
        u_w = -g.c_w * (sums[1] + pin * share[n : 2 * n]) - g.c_p * sums[2]
        eye_vi = np.zeros((n, self.size))
        eye_vi[:, self.o_vi : self.o_vi + n] = np.eye(n)
        eye_w = np.zeros((n, self.size))
        eye_w[:, self.o_w : self.o_w + n] = np.eye(n)
        vi_next = eye_vi + g.ts * u_v
        w_next = eye_w + g.ts * u_w
        u = np.vstack((w_next, self.plant.nq[:, None] * m_use[3 * n :] + vi_next))
        f[:nx] = self.plant.gamma @ u
        f[:nx, :nx] += self.plant.phi
        f[self.o_vi : self.o_vi + n] = vi_next
        f[self.o_w : self.o_w + n] = w_next
        for j in range(self.dp):
            o = self.o_m + 4 * n * j
            f[o : o + 4 * n] = m_now if j == 0 else _shift(self.size, o - 4 * n, 4 * n)
        for j in range(self.l_max):
            o = self.o_s + 3 * n * j
            f[o : o + 3 * n] = share if j == 0 else _shift(self.size, o - 3 * n, 3 * n)
        return f, self.names()

    def state_of(self, x: np.ndarray, omega_n: np.ndarray, v_int: np.ndarray) -> np.ndarray:
        """The loop state at rest in an equilibrium (registers hold the steady values)."""
        n = self.n
        big = np.zeros(self.size)
        big[: self.nx] = x
        big[self.o_vi : self.o_vi + n] = v_int
        big[self.o_w : self.o_w + n] = omega_n
        m = self.measured() @ big
        for j in range(self.dp):
            big[self.o_m + 4 * n * j : self.o_m + 4 * n * (j + 1)] = m
        s = np.concatenate((m[:n], m[n : 2 * n], self.plant.mp * m[2 * n : 3 * n]))
        for j in range(self.l_max):
            big[self.o_s + 3 * n * j : self.o_s + 3 * n * (j + 1)] = s
        return big


def _shift(size: int, src: int, width: int) -> np.ndarray:
    rows = np.zeros((width, size))
    rows[:, src : src + width] = np.eye(width)
    return rows


# --------------------------------------------------------------------------- from a scenario


def operating_point(exp: Experiment, system=None) -> Linearisation:
    """The dq plant linearised where the secondary control settles.

    Newton's method on ``f(x, u) = 0`` with every ``v_od = V_ref``, DG1's frequency at
    ``omega_ref`` (the plant's equilibrium makes every frequency equal) and every ``mP_i P_i``
    equal to DG1's, from the droop steady state at nominal set points. With secondary control
    off, the droop steady state itself.

    Raises
    ------
    ScenarioError
        The plant model is not ``dq``, or Newton's method does not converge.
    """
    system = exp.system if system is None else system
    if system.model != "dq":
        raise ScenarioError(f"{_src(exp)}: plant.model: modes need the dq model, not "
                            f"{system.model!r}")
    lin = linearise(system)
    if not exp.scenario.control.secondary:
        return lin
    n, g = lin.n_dg, exp.gains
    nx = lin.a.shape[0]
    x, u = lin.x0.copy(), lin.u0.copy()
    c_v, c_p = lin.c[:n], lin.c[n : 2 * n]
    for _ in range(30):
        res = np.concatenate((
            lin.f0, c_v @ x - g.v_ref, [u[0] - lin.mp[0] * (c_p[0] @ x) - g.omega_ref],
            lin.mp[1:] * (c_p[1:] @ x) - lin.mp[0] * (c_p[0] @ x),
        ))
        jac = np.zeros((nx + 2 * n, nx + 2 * n))
        jac[:nx, :nx], jac[:nx, nx:] = lin.a, lin.b
        jac[nx : nx + n, :nx] = c_v
        jac[nx + n, :nx] = -lin.mp[0] * c_p[0]
        jac[nx + n, nx] = 1.0
        jac[nx + n + 1 :, :nx] = lin.mp[1:, None] * c_p[1:] - lin.mp[0] * c_p[0]
        step = np.linalg.solve(jac, -res)
        x, u = x + step[:nx], u + step[nx:]
        lin = linearise(system, u[:n], u[n:], x)
        if np.max(np.abs(step[nx:])) < 1e-9 * np.max(np.abs(u)):
            return lin
    raise ScenarioError(f"{_src(exp)}: no operating point: Newton's method did not converge")


def discrete_plant(lin: Linearisation, ts: float) -> DiscretePlant:
    """Sample a linearised plant every ``ts`` with the set points held."""
    phi, gamma = discretise(lin.a, lin.b, ts)
    return DiscretePlant(phi, gamma, lin.c, lin.mp, lin.nq, lin.names)


def loop_spec(exp: Experiment, *, pins: tuple[int, ...] | None = None,
              gains: ControlGains | None = None, delay_ticks: int = 0,
              meas_ticks: int = 0) -> LoopSpec:
    """The control side of a scenario's loop; ``delay_ticks`` extra on every consensus link."""
    from selector.graphs import adjacency

    n = exp.n_dg
    a = adjacency(exp.graph).astype(float)
    pins = exp.pins if pins is None else pins
    pinned = np.array([i + 1 in pins for i in range(n)])
    lag = np.where(a != 0, 1 + int(delay_ticks), 0)
    return LoopSpec(a, pinned, exp.gains if gains is None else gains, lag, int(meas_ticks),
                    exp.scenario.control.secondary)


def modes(f: np.ndarray, names: list[str], ts: float,
          outputs: dict[str, np.ndarray] | None = None,
          disturbance: np.ndarray | None = None) -> list[Mode]:
    """Eigen-decompose a loop matrix into :class:`Mode` s, slowest first.

    ``outputs`` maps ``"v"`` and ``"f"`` to output maps (rows: one per DG) and ``disturbance``
    is an initial deviation; each mode's ``obs_v`` / ``obs_f`` is then its largest share of a
    DG's output in the response to that deviation, over the response's largest excursion.
    """
    return _modes(f, names, ts, outputs, disturbance)[0]


def _modes(f, names, ts, outputs, disturbance):
    """:func:`modes` and the modal response of each output to the disturbance (ticks x DGs)."""
    w, vl, vr = scipy.linalg.eig(f, left=True, right=True)
    keep = w.imag >= -1e-12 * np.maximum(1.0, np.abs(w))
    denom = np.sum(vl.conj() * vr, axis=0)
    part = np.abs(vl.conj() * vr / denom)
    part /= np.maximum(part.sum(axis=0), 1e-300)
    obs = {"v": np.zeros(w.size), "f": np.zeros(w.size)}
    resp = {}
    if outputs is not None and disturbance is not None:
        coef = (vl.conj().T @ disturbance) / denom
        for key, c_out in outputs.items():
            amp = np.abs(c_out @ vr) * np.abs(coef)  # per DG, per mode
            resp[key] = _response(c_out, vr, coef, w)
            peak = float(np.max(np.abs(resp[key][1])))
            obs[key] = np.max(amp, axis=0) / peak if peak > 0 else amp.max(axis=0) * 0.0
    out = []
    for k in np.flatnonzero(keep):
        z = complex(w[k])
        s = complex(np.log(z)) / ts if z != 0 else complex(-math.inf, 0.0)
        rate = -s.real
        damping = 1.0 if z == 0 or abs(s) == 0 else -s.real / abs(s)
        order = np.argsort(part[:, k])[::-1][:6]
        pf = {names[i]: round(float(part[i, k]), 4) for i in order if part[i, k] >= 0.02}
        out.append(Mode(z, rate, abs(s.imag) / (2 * math.pi), damping, pf,
                        float(obs["v"][k]), float(obs["f"][k])))
    out.sort(key=lambda m: m.rate)
    return out, resp


def analyse(exp: Experiment, *, ts: float | None = None, gains: ControlGains | None = None,
            pins: tuple[int, ...] | None = None, delay_ticks: int = 0, meas_ticks: int = 0,
            point: Linearisation | None = None, shifted: Linearisation | None = None,
            plant: DiscretePlant | None = None) -> Analysis:
    """The modes of a scenario's sampled loop and the rates they predict.

    Parameters
    ----------
    exp : Experiment
        The scenario.
    ts : float, optional
        Control period (default the scenario's).
    gains : ControlGains, optional
        Gains (default the scenario's; ``ts`` overrides theirs).
    pins : tuple of int, optional
        Pinned DGs (default the scenario's).
    delay_ticks, meas_ticks : int
        Fixed extra ticks of delay on every consensus link and on the measurement path.
    point : Linearisation, optional
        The operating point (default :func:`operating_point`), to share it between calls.
    shifted : Linearisation, optional
        The operating point after the small load step (default: solved here).
    plant : DiscretePlant, optional
        ``point`` sampled at this ``ts`` (default: discretised here).
    """
    gains = exp.gains if gains is None else gains
    if ts is not None:
        gains = dataclasses.replace(gains, ts=ts)
    point = operating_point(exp) if point is None else point
    spec = loop_spec(exp, pins=pins, gains=gains, delay_ticks=delay_ticks,
                     meas_ticks=meas_ticks)
    plant = discrete_plant(point, gains.ts) if plant is None else plant
    loop = _Loop(plant, spec)
    f, names = loop.matrix()
    shifted = shifted_point(exp) if shifted is None else shifted
    dist = _disturbance(point, shifted, loop)
    mo = loop.measured()
    n = exp.n_dg
    ms, resp = _modes(f, names, gains.ts, {"v": mo[:n], "f": mo[n : 2 * n]}, dist)
    radius = max(abs(m.z) for m in ms)
    rate_v, by_v = _predicted(ms, resp["v"], gains.ts, "obs_v")
    rate_f, by_f = _predicted(ms, resp["f"], gains.ts, "obs_f")
    return Analysis(gains.ts, bool(radius < 1.0 + _MARGINAL), radius, rate_v, rate_f, by_v, by_f,
                    ms, f.shape[0])


def spectral_radius(exp: Experiment, point: Linearisation, *, gains: ControlGains,
                    pins: tuple[int, ...] | None = None, delay_ticks: int = 0,
                    meas_ticks: int = 0) -> float:
    """The largest ``|z|`` of the loop (eigenvalues only, no vectors)."""
    spec = loop_spec(exp, pins=pins, gains=gains, delay_ticks=delay_ticks,
                     meas_ticks=meas_ticks)
    f, _ = _Loop(discrete_plant(point, gains.ts), spec).matrix()
    return _radius(f)


def _radius(f: np.ndarray) -> float:
    """Largest |eigenvalue| (dense: ARPACK was slower here, the slow modes cluster near 1)."""
    return float(np.max(np.abs(scipy.linalg.eigvals(f))))


def limits(exp: Experiment, point: Linearisation | None = None, *,
           pins: tuple[int, ...] | None = None, max_ticks: int | None = None) -> Limits:
    """Largest stable ``ts``, uniform consensus-link delay, measurement delay and gains.

    ``ts_max`` is searched from 1/1000 to 1000 times the scenario's period (below it too
    when the scenario's own period is unstable); the delay and gain limits are those at the
    scenario's period, ``None`` when it is unstable there. Delays are whole ticks on the
    lockstep bus (``round(delay / ts)`` ticks on top of the one
    period every neighbour value is old, :mod:`bus.impair`): with ``d`` the largest stable
    number of ticks, every delay below ``(d + 0.5) ts`` is stable and the next tick is not, so
    that is the limit reported. Delays are searched up to ``control.stale_after`` (beyond it a
    neighbour's value is dropped, not used late); gains up to 1000 times the scenario's.
    """
    point = operating_point(exp) if point is None else point
    g0 = exp.gains

    def stable_at(**kw) -> bool:
        gains = kw.pop("gains", g0)
        return spectral_radius(exp, point, gains=gains, pins=pins, **kw) < 1.0 + _MARGINAL

    searched: dict[str, float] = {"ts": g0.ts * 1e3}

    def ts_ok(t: float) -> bool:
        return stable_at(gains=dataclasses.replace(g0, ts=t))

    lo = g0.ts
    while not ts_ok(lo) and lo > g0.ts * 1e-3:  # unstable at its own period: look below
        lo /= 2.0
    ts_max = _bisect(ts_ok, lo, g0.ts * 1e3) if ts_ok(lo) else None
    max_ticks = exp.max_age - 1 if max_ticks is None else max_ticks
    d_c = _ticks(lambda d: stable_at(delay_ticks=d), max_ticks)
    d_p = _ticks(lambda d: stable_at(meas_ticks=d), max_ticks)
    searched["delay"] = max_ticks * g0.ts
    gain_max: dict[str, float | None] = {}
    for name in ("c_v", "c_w", "c_p"):
        base = getattr(g0, name) or 1.0
        gain_max[name] = _bisect(
            lambda c, name=name: stable_at(gains=dataclasses.replace(g0, **{name: c})),
            base, base * 1e3) if stable_at() else None
        searched[name] = base * 1e3
    return Limits(
        ts_max=ts_max,
        delay_max=None if d_c is None or d_c >= max_ticks else (d_c + 0.5) * g0.ts,
        delay_max_plant=None if d_p is None or d_p >= max_ticks else (d_p + 0.5) * g0.ts,
        gain_max=gain_max, searched=searched,
    )


def _bisect(ok: Callable[[float], bool], lo: float, hi: float, rel: float = 1e-4) -> float | None:
    """Largest x in [lo, hi] with ok(x), given ok(lo); None if ok(hi) (no limit found)."""
    x = lo
    while x < hi:  # bracket by doubling
        nxt = min(2.0 * x, hi)
        if not ok(nxt):
            lo, hi = x, nxt
            break
        x = nxt
    else:
        return None
    while hi - lo > rel * lo:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def _ticks(ok: Callable[[int], bool], max_ticks: int) -> int | None:
    """Largest d in [0, max_ticks] with ok(d) (stability is lost once, as delay grows); None if
    not even 0 is."""
    if not ok(0):
        return None
    lo, step = 0, 1
    while lo + step <= max_ticks and ok(lo + step):
        lo += step
        step *= 2
    hi = min(lo + step, max_ticks + 1)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def shifted_point(exp: Experiment) -> Linearisation:
    """The operating point once every load has stepped up 1% (impedance divided by 1.01)."""
    system = exp.system
    loads = tuple(dataclasses.replace(ld, r=ld.r / (1 + _LOAD_STEP), l=ld.l / (1 + _LOAD_STEP))
                  for ld in system.loads)
    return operating_point(exp, dataclasses.replace(system, loads=loads))


def _disturbance(point: Linearisation, new: Linearisation, loop: _Loop) -> np.ndarray:
    """Initial deviation after the small load step: old equilibrium minus the new one."""

    def state(lin: Linearisation) -> np.ndarray:
        n = lin.n_dg
        q = lin.c[2 * n :] @ lin.x0
        return loop.state_of(lin.x0, lin.u0[:n], lin.u0[n:] - lin.nq * q)

    return state(point) - state(new)


def _response(c_out: np.ndarray, vr: np.ndarray, coef: np.ndarray, w: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """The modal response ``sum_k C r_k coef_k z_k^t``: the ticks ``t`` (every one at first,
    then spaced out) and the outputs there (ticks x outputs), until it has fallen to 1e-5 of
    its peak (at most 40 000 ticks; 50 for an unstable loop)."""
    amp = (c_out @ vr) * coef
    size = np.max(np.abs(amp), axis=0)
    live = (np.abs(w) > 1e-6) & (size > 1e-6 * max(float(size.max()), 1e-300))
    amp, zl = amp[:, live], w[live]
    slow = float(np.max(np.abs(zl))) if zl.size else 0.0
    if slow >= 1.0:
        horizon = 50
    else:
        horizon = int(min(40000, max(200, 1.3 * math.log(1e5) / max(-math.log(slow), 1e-9))))
    t = _grid(horizon)
    with np.errstate(over="ignore", invalid="ignore"):
        powers = np.exp(np.log(zl)[:, None] * t[None, :])  # z^t, cheaper than a complex power
        return t, (amp @ powers).real.T


def _grid(horizon: int, dense: int = 2000, points: int = 4000) -> np.ndarray:
    """Every tick up to ``dense``, then about ``points`` evenly spaced ticks to ``horizon``."""
    head = np.arange(min(horizon, dense))
    if horizon <= dense:
        return head
    stride = max(1, (horizon - dense) // points)
    return np.concatenate((head, np.arange(dense, horizon, stride)))


def _predicted(ms: list[Mode], response: tuple[np.ndarray, np.ndarray], ts: float, key: str
               ) -> tuple[float | None, list[str]]:
    """The rate of the modal response's envelope between 1% and 0.1% of its peak, and the
    states of the mode nearest that rate among those the output sees (share >= 0.1%)."""
    ticks, resp = response
    if resp.size == 0 or not np.all(np.isfinite(resp)) or np.max(np.abs(resp)) == 0.0:
        return None, []
    try:
        rate = envelope_rate(ticks * ts, resp, 1e-3, _BAND)
    except ValueError:
        return None, []
    seen = [m for m in ms if getattr(m, key) >= 1e-3 and math.isfinite(m.rate)]
    if not seen:
        return rate, []
    near = min(seen, key=lambda m: abs(m.rate - rate))
    return rate, list(near.participation)


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _src(exp: Experiment) -> str:
    return str(exp.path) if exp.path else "<scenario>"


# --------------------------------------------------------------------------- checking by simulation


def step_rates(exp: Experiment, *, t_step: float = 0.5, after: float = 0.8, rtol: float = 1e-6,
               ts: float | None = None, band: tuple[float, float] = (1e-3, 1e-2)
               ) -> tuple[float, float]:
    """Voltage and frequency rates ``gridswarm simulate`` shows after the small load step.

    Two simulations of the scenario (islanding, then at ``t_step`` every load 1% up, the same
    step :func:`analyse` predicts for; and the same run without it), the step's response is
    their difference, and a rate is the slope of the log of that response's envelope (the
    largest ``|deviation|`` of any DG from then on) while it falls from ``band[1]`` to
    ``band[0]`` of its peak: the decay of the slowest mode that is still visible in the
    paper's 1% band. ``rtol`` tightens the plant's integrator, whose error otherwise shows at
    these levels.
    """
    from swarm.simulate import simulate

    base, step = step_experiments(exp, t_step=t_step, after=after, ts=ts)
    a = simulate(step, plant_options={"rtol": rtol}).traj
    b = simulate(base, plant_options={"rtol": rtol}).traj
    k0 = round(t_step / step.gains.ts)
    t = a.t[k0:] - a.t[k0]
    return tuple(envelope_rate(t, getattr(a, k)[k0:] - getattr(b, k)[k0:], *band)
                 for k in ("v_od", "omega"))


def step_experiments(exp: Experiment, *, t_step: float, after: float,
                     ts: float | None = None) -> tuple[Experiment, Experiment]:
    """The scenario without its events, run to ``t_step + after``: as is, and with the load step
    (a parallel branch of 100 times each load's impedance at its bus, i.e. every load 1% up).

    The experiment's system, pins and gains are kept as they are (they may differ from its
    file's), with the control period ``ts`` if given.
    """
    import msgspec

    from swarm.scenario import EventSpec, resolve

    sc = exp.scenario
    run = msgspec.structs.replace(sc.run, duration=t_step + after,
                                  ts=sc.run.ts if ts is None else ts)
    base = msgspec.structs.replace(sc, run=run, event=[], link=[])
    ev = [EventSpec(t=t_step, kind="load_on", bus=ld.bus, r=ld.r / _LOAD_STEP,
                    l=ld.l / _LOAD_STEP) for ld in exp.system.loads]
    step = msgspec.structs.replace(base, event=ev)
    keep = {"system": exp.system, "pins": exp.pins,
            "gains": dataclasses.replace(exp.gains, ts=run.ts)}  # overrides made in Python too
    return tuple(dataclasses.replace(resolve(s, exp.text, exp.path), **keep)
                 for s in (base, step))


def envelope_rate(t: np.ndarray, dev: np.ndarray, lo: float = 1e-3, hi: float = 1e-2) -> float:
    """Decay rate (1/s) of ``max_i |dev[:, i]|``'s envelope between ``hi`` and ``lo`` of its peak.

    Examples
    --------
    >>> t = np.linspace(0.0, 1.5, 6001)
    >>> dev = (np.exp(-8 * t) * np.cos(200 * t) - np.exp(-300 * t))[:, None]
    >>> round(envelope_rate(t, dev), 1)
    8.0
    """
    e = np.max(np.abs(dev), axis=1)
    env = np.maximum.accumulate(e[::-1])[::-1]
    peak = env[0]
    top = np.zeros(e.size, dtype=bool)  # where the envelope steps down: the later peaks
    top[:-1] = env[:-1] > env[1:]
    keep = (env <= hi * peak) & (env >= lo * peak) & top
    if np.count_nonzero(keep) < 3:
        raise ValueError("envelope_rate: the response does not fall through the band")
    return float(-np.polyfit(t[keep], np.log(env[keep]), 1)[0])


# --------------------------------------------------------------------------- command line


@dataclass(frozen=True)
class ModesConfig:
    """What ``gridswarm modes`` was asked.

    Attributes
    ----------
    scenario : str
        Scenario file.
    json : bool
        Print one JSON object.
    plot : str or None
        Folder for ``modes.png`` (the eigenvalues in the z-plane and as rates).
    all_modes : bool
        List every mode in the table (default: the slowest).
    no_limits : bool
        Skip the limit searches.
    """

    scenario: str
    json: bool = False
    plot: str | None = None
    all_modes: bool = False
    no_limits: bool = False


def main(cfg: ModesConfig, out=None) -> dict:
    """Analyse a scenario and print the result; returns the JSON-ready dict."""
    stream = out if out is not None else sys.stdout
    exp = load_scenario(cfg.scenario)
    point = operating_point(exp)
    ana = analyse(exp, point=point)
    lim = None if cfg.no_limits else limits(exp, point)
    result = to_dict(exp, ana, lim)
    if cfg.plot:
        _plot(ana, Path(cfg.plot))
    if cfg.json:
        stream.write(json.dumps(result, allow_nan=False) + "\n")
    else:
        _render(exp, ana, lim, stream, cfg.all_modes)
    return result


def to_dict(exp: Experiment, ana: Analysis, lim: Limits | None) -> dict:
    """The ``--json`` object."""
    out = {
        "scenario": _src(exp), "pins": list(exp.pins), "ts": ana.ts, "stable": ana.stable,
        "radius": ana.radius, "rate_v": ana.rate_v, "rate_f": ana.rate_f,
        "limited_by": ana.limited_by, "limited_by_v": ana.limited_by_v,
        "limited_by_f": ana.limited_by_f, "n_states": ana.n_states,
        "ts_max": None, "delay_max": None, "delay_max_plant": None, "gain_max": None,
        "modes": [m.to_dict() for m in ana.modes if m.rate < 1e4 or m.obs_v >= _BAND],
    }
    if lim is not None:
        out.update(ts_max=lim.ts_max, delay_max=lim.delay_max,
                   delay_max_plant=lim.delay_max_plant, gain_max=lim.gain_max,
                   searched=lim.searched)
    return out


def _render(exp: Experiment, ana: Analysis, lim: Limits | None, stream, all_modes: bool) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(file=stream, highlight=False, soft_wrap=False)
    pins = ", ".join(f"DG{p}" for p in exp.pins) or "none"
    t = Table(title=f"modes of {_src(exp)} (pins {pins}, ts {ana.ts * 1e3:g} ms, "
                    f"{ana.n_states} states)")
    for col in ("|z|", "rate 1/s", "f Hz", "damping", "obs v", "obs f", "participation"):
        t.add_column(col, justify="left" if col == "participation" else "right")
    shown = ana.modes if all_modes else [m for m in ana.modes if m.rate < 1e4][:_N_SLOW]
    for m in shown:
        t.add_row(f"{abs(m.z):.5f}", _f(m.rate), f"{m.freq_hz:.1f}", f"{m.damping:.3f}",
                  f"{m.obs_v:.2g}", f"{m.obs_f:.2g}",
                  ", ".join(f"{k} {v:.2f}" for k, v in list(m.participation.items())[:4]))
    console.print(t)
    console.print(f"stable: {'yes' if ana.stable else 'NO'} (spectral radius {ana.radius:.6f}); "
                  f"predicted rate v {_f(ana.rate_v)} 1/s, f {_f(ana.rate_f)} 1/s")
    console.print(f"voltage limited by: {', '.join(ana.limited_by_v[:4]) or '-'}")
    console.print(f"frequency limited by: {', '.join(ana.limited_by_f[:4]) or '-'}")
    if lim is not None:
        console.print(
            f"limits: ts_max {_ms(lim.ts_max)}, delay_max {_ms(lim.delay_max)} (consensus "
            f"links), delay_max_plant {_ms(lim.delay_max_plant)} (measurement path); "
            + ", ".join(f"{k} <= {_f(v)}" for k, v in lim.gain_max.items()))


def _f(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.4g}"


def _ms(x: float | None) -> str:
    return "none found" if x is None else f"{x * 1e3:.4g} ms"


def _plot(ana: Analysis, folder: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 5))
    z = np.array([m.z for m in ana.modes])
    z = np.concatenate((z, z.conj()))
    th = np.linspace(0, 2 * np.pi, 400)
    ax1.plot(np.cos(th), np.sin(th), "k-", lw=0.8)
    ax1.plot(z.real, z.imag, "x")
    ax1.set_aspect("equal")
    ax1.set_title("eigenvalues z of the sampled loop")
    ax1.set_xlabel("Re z")
    ax1.set_ylabel("Im z")
    slow = [m for m in ana.modes if m.rate < 2e3]
    ax2.scatter([-m.rate for m in slow], [m.freq_hz for m in slow],
                c=[max(m.obs_v, m.obs_f) for m in slow], cmap="viridis", vmin=0, vmax=1)
    ax2.set_xlabel("Re s = ln|z| / ts (1/s)")
    ax2.set_ylabel("frequency (Hz)")
    ax2.set_title("slow modes (colour: observed share)")
    fig.tight_layout()
    fig.savefig(folder / "modes.png", dpi=110)
    plt.close(fig)


def register(subparsers) -> None:
    """Add ``gridswarm modes``."""
    p = subparsers.add_parser("modes", help="eigenvalues of the sampled closed loop, limits")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="DIR", help="write modes.png into DIR")
    p.add_argument("--all", action="store_true", help="list every mode")
    p.add_argument("--no-limits", action="store_true", help="skip the limit searches")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    main(ModesConfig(args.scenario, args.json, args.plot, args.all, args.no_limits))
    return 0
