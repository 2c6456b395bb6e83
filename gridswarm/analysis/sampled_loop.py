"""The sampled closed loop of ``gridswarm simulate``, linearised: its matrix and operating point.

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

The scenario's events and ``[[link]]`` impairments are not part of it: the loop is the one
before any event, with fixed delays given as whole ticks. The result is one matrix ``F`` with
``X_{k+1} = F X_k`` over the plant's states, the agents' integrators ``v_int`` and ``omega_n``,
and the registers. The loop is stable when every eigenvalue ``|z| < 1``; a neutral mode at
``|z| = 1`` (within :data:`MARGINAL`, e.g. the undetermined power sharing with ``c_p = 0``) does
not count as unstable. Its modes are :mod:`gridswarm.analysis.loop_modes`, its stability limits
:mod:`gridswarm.analysis.limits`.

References
----------
Talebi et al., arXiv:1608.08465, Section II-B (eqs. 3-7: the control law).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from agents.control import ControlGains
from gridswarm.exceptions import ScenarioError
from gridswarm.experiment.scenario import Experiment
from plant.linear import Linearisation, discretise, linearise

if TYPE_CHECKING:
    from plant.systems import System

__all__ = [
    "MARGINAL",
    "DiscretePlant",
    "Loop",
    "LoopSpec",
    "closed_loop",
    "consensus_plant",
    "discrete_plant",
    "loop_spec",
    "operating_point",
]

# |z| - 1 below this is a neutral mode, not an unstable one: with c_p = 0 nothing fixes how the
# DGs share power, a mode at z = 1 that neither voltage nor frequency sees
MARGINAL = 1e-9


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
    act_lag : {0, 1}
        Ticks between computing a set point and the plant applying it: 0 in lockstep (the set
        point of tick k acts over [t_k, t_{k+1})), 1 in realtime (computed from the state of
        tick k, it acts over [t_{k+1}, t_{k+2}): one period of actuation delay).
    secondary : bool
        False: primary droop only, the set points stay where they are.
    """

    adjacency: np.ndarray
    pinned: np.ndarray
    gains: ControlGains
    lag: np.ndarray
    meas_lag: int = 0
    secondary: bool = True
    act_lag: int = 0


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
    return Loop(plant, spec).matrix()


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


def operating_point(exp: Experiment, system: System | None = None) -> Linearisation:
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
              meas_ticks: int = 0, act_ticks: int = 0) -> LoopSpec:
    """The control side of a scenario's loop; ``delay_ticks`` extra on every consensus link,
    ``act_ticks`` of actuation delay (1: realtime mode, see :class:`LoopSpec`)."""
    from selector.graphs import adjacency

    n = exp.n_dg
    a = adjacency(exp.graph).astype(float)
    pins = exp.pins if pins is None else pins
    pinned = np.array([i + 1 in pins for i in range(n)])
    lag = np.where(a != 0, 1 + int(delay_ticks), 0)
    return LoopSpec(a, pinned, exp.gains if gains is None else gains, lag, int(meas_ticks),
                    exp.scenario.control.secondary, int(act_ticks))


class Loop:
    """Index bookkeeping and the linear maps of one sampled loop (see :func:`closed_loop`)."""

    def __init__(self, plant: DiscretePlant, spec: LoopSpec):
        self.plant, self.spec = plant, spec
        n = plant.mp.size
        self.n, self.nx = n, plant.c.shape[1]
        lag = np.where(spec.adjacency != 0, np.asarray(spec.lag, dtype=int), 0)
        self.lag = lag
        self.l_max = int(lag.max()) if spec.secondary and lag.size else 0
        self.dp = int(spec.meas_lag) if spec.secondary else 0
        self.o_vi = self.nx
        self.o_w = self.nx + n
        self.o_m = self.nx + 2 * n  # measurement registers, 4 n each
        self.o_s = self.o_m + 4 * n * self.dp  # consensus registers, 3 n each
        self.da = int(spec.act_lag) if spec.secondary else 0
        if self.da not in (0, 1):
            raise ValueError(f"act_lag {spec.act_lag}: 0 (lockstep) or 1 (realtime)")
        self.o_a = self.o_s + 3 * n * self.l_max  # V_n computed last tick, n (realtime)
        self.size = self.o_a + n * self.da

    def names(self) -> list[str]:
        """The name of each loop state, in the order of :func:`closed_loop`."""
        out = list(self.plant.names)
        dgs = [f"DG{i + 1}" for i in range(self.n)]
        out += [f"{d}.v_int" for d in dgs] + [f"{d}.omega_n" for d in dgs]
        for j in range(1, self.dp + 1):
            out += [f"{d}.{q}[k-{j}]" for q in ("v_od", "omega", "P", "Q") for d in dgs]
        for j in range(1, self.l_max + 1):
            out += [f"{d}.{q}[k-{j}]" for q in ("e_v", "e_w", "mpP") for d in dgs]
        out += [f"{d}.V_n[k-1]" for d in dgs] * self.da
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
        """The loop matrix ``F`` and the names of its states (see :func:`closed_loop`)."""
        nx = self.nx
        u, f = self.control()
        if u is not None:
            f[:nx] = self.plant.gamma @ u
        f[:nx, :nx] += self.plant.phi
        return f, self.names()

    def control(self) -> tuple[np.ndarray | None, np.ndarray]:
        """The control side of ``F``: the set points ``u = [omega_n; V_n]`` the plant is given
        over the period, as a map of the loop state (None: held, primary droop only), and ``F``
        with its plant rows still zero (``F[:nx] = Phi x + Gamma u``)."""
        n, sp = self.n, self.spec
        f = np.zeros((self.size, self.size))
        m_now = self.measured()
        if not sp.secondary:  # set points held: u = u0; the integrators take no part (z = 0)
            return None, f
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
        v_set = self.plant.nq[:, None] * m_use[3 * n :] + vi_next
        if self.da:  # realtime: the plant applies what was computed a tick ago (omega_n is
            # the integrator's value before this tick's step, V_n its register)
            eye_a = np.zeros((n, self.size))
            eye_a[:, self.o_a : self.o_a + n] = np.eye(n)
            u = np.vstack((eye_w, eye_a))
            f[self.o_a : self.o_a + n] = v_set
        else:
            u = np.vstack((w_next, v_set))
        f[self.o_vi : self.o_vi + n] = vi_next
        f[self.o_w : self.o_w + n] = w_next
        for j in range(self.dp):
            o = self.o_m + 4 * n * j
            f[o : o + 4 * n] = m_now if j == 0 else _shift(self.size, o - 4 * n, 4 * n)
        for j in range(self.l_max):
            o = self.o_s + 3 * n * j
            f[o : o + 3 * n] = share if j == 0 else _shift(self.size, o - 3 * n, 3 * n)
        return u, f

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
        if self.da:
            big[self.o_a : self.o_a + n] = self.plant.nq * m[3 * n :] + v_int
        return big


def _shift(size: int, src: int, width: int) -> np.ndarray:
    rows = np.zeros((width, size))
    rows[:, src : src + width] = np.eye(width)
    return rows


def _src(exp: Experiment) -> str:
    return str(exp.path) if exp.path else "<scenario>"
