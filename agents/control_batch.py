"""The control law of :mod:`agents.control` over every DG at once, in numpy arrays.

``gridswarm simulate`` runs every DG's agent in one process; with no link impairments it steps
them all together with :class:`Batch` instead of calling :func:`agents.control.step` once per DG.
The result is the same to the last digit: every quantity goes through the same IEEE operations in
the same order as the scalar law (``e_v - other.e_v`` summed over the in-neighbours one by one, in
the order of :attr:`agents.control.AgentSpec.in_neighbours`, not by a pairwise ``np.sum``; a
neighbour that is missing or stale adds ``+0.0``, which leaves a sum started at ``+0.0``
unchanged; numpy's elementwise multiply and add are separate roundings, as Python's are). The
swarm's agents keep the scalar law, one per process; ``tests/test_control_batch.py`` checks the two
bitwise.

Every array is allocated once (:class:`Batch`); a step writes into them in place.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agents.control import AgentSpec, ControlGains

__all__ = ["LEAN_BELOW", "NEVER", "Batch", "Lean", "batch"]

LEAN_BELOW = 16
"""DG count below which :func:`batch` steps DG by DG (:class:`Lean`), measured in
``bench/engine.py``."""

NEVER = -(2**62)
"""Tick "sampled" of a neighbour value never held (older than any ``max_age``)."""


class Batch:
    """The agents of DGs 1..N, their integrators and the consensus values they last shared.

    Parameters
    ----------
    specs : sequence of AgentSpec
        One per DG, DG ``i + 1`` at index ``i``.
    gains : ControlGains
        Shared gains.
    max_age : int
        Ticks after which a neighbour's value is stale (:func:`agents.control.fresh`).

    Attributes
    ----------
    v_int, omega_n : ndarray, shape (N,)
        The integrators (:class:`agents.control.ControlState`), valid once :meth:`start` ran.
    v_n : ndarray, shape (N,)
        The voltage set points of the last step.
    e_v, e_w, mp_p : ndarray, shape (N,)
        The consensus values each DG last shared (:class:`agents.control.Consensus`), sampled at
        ``sampled`` (:data:`NEVER` before the first).
    """

    def __init__(self, specs: Sequence[AgentSpec], gains: ControlGains, max_age: int) -> None:
        n = len(specs)
        width = max((len(s.in_neighbours) for s in specs), default=0)
        self.n, self.gains, self.max_age = n, gains, int(max_age)
        # slot s of DG i: the index of its s-th in-neighbour, or n (a sender never fresh)
        self.nbr = np.full((width, n), n, dtype=np.intp)
        for i, spec in enumerate(specs):
            for s, j in enumerate(spec.in_neighbours):
                self.nbr[s, i] = j - 1
        self.mp = np.array([s.mp for s in specs], dtype=float)
        self.nq = np.array([s.nq for s in specs], dtype=float)
        self.pin = np.array([gains.g if s.pinned else 0.0 for s in specs], dtype=float)
        self._c = np.array([[-gains.c_v], [-gains.c_w]])  # u_v, u_w = c * (sum + pin * e)
        self._x = np.zeros((2, n))  # v_int, omega_n
        self.v_int, self.omega_n = self._x[0], self._x[1]
        self.v_n = np.zeros(n)
        self._held = np.zeros((3, n + 1))  # e_v, e_w, mP P last shared; column n: nobody
        self.e_v, self.e_w, self.mp_p = (self._held[q, :n] for q in range(3))
        self.sampled = np.full(n, NEVER, dtype=np.int64)
        # scratch, written in place every step
        self._e, self._sum, self._other = np.zeros((3, n)), np.zeros((3, n)), np.zeros((3, n))
        self._u, self._t = np.zeros((2, n)), np.zeros(n)
        self._age = np.zeros(n, dtype=np.int64)
        self._fresh = np.zeros(n + 1, dtype=bool)  # per sender; [n] stays False
        self._use = np.zeros(n, dtype=bool)

    def start(self, q: np.ndarray, v_n0: np.ndarray, omega_n0: np.ndarray) -> None:
        """The integrators at the hand-over (:func:`agents.control.initial_state`, every DG)."""
        np.multiply(self.nq, q, out=self._t)
        np.subtract(v_n0, self._t, out=self.v_int)
        self.omega_n[:] = omega_n0
        self.v_n[:] = v_n0

    def step(self, tick: int, v_od: np.ndarray, omega: np.ndarray, p: np.ndarray,
             q: np.ndarray, running: np.ndarray | None = None) -> None:  # fmt: skip
        """One period of :func:`agents.control.step` for every DG, then what each shares.

        Each DG uses its own measurement (``v_od``, ``omega``, ``p``, ``q``, shape (N,)) and the
        newest value each in-neighbour shared before this call, if at most ``max_age`` ticks old
        at ``tick``. Only the DGs where ``running`` is True (default all) step and share; the
        others keep their integrators, set points and last shared values. The new set points are
        ``omega_n`` and ``v_n``.
        """
        g, e, acc, other, u, t = self.gains, self._e, self._sum, self._other, self._u, self._t
        np.subtract(v_od, g.v_ref, out=e[0])  # agents.control._errors
        np.subtract(omega, g.omega_ref, out=e[1])
        np.multiply(self.mp, p, out=e[2])
        np.subtract(tick, self.sampled, out=self._age)  # agents.control.fresh, per sender
        np.less_equal(self._age, self.max_age, out=self._fresh[: self.n])
        acc.fill(0.0)
        for j in self.nbr:  # the neighbours one by one, in spec order: sum += e - other
            np.take(self._fresh, j, out=self._use)
            np.take(self._held, j, axis=1, out=other)
            np.subtract(e, other, out=other)
            np.add(acc, other, out=acc, where=self._use)
        # u_v = -c_v (sum_v + pin e_v), u_w = -c_w (sum_w + pin e_w), u_p = -c_p sum_p
        np.multiply(self.pin, e[:2], out=u)
        np.add(acc[:2], u, out=u)
        np.multiply(self._c, u, out=u)
        np.multiply(-g.c_p, acc[2], out=t)
        np.add(u[1], t, out=u[1])
        # v_int += ts u_v; omega_n += ts (u_w + u_p)
        np.multiply(g.ts, u, out=u)
        if running is None:
            np.add(self._x, u, out=self._x)
        else:
            np.add(self._x, u, out=self._x, where=running)
        # V_n = nq q + v_int
        np.multiply(self.nq, q, out=t)
        np.add(t, self.v_int, out=t)
        if running is None:
            self.v_n[:] = t
            self._held[:, : self.n] = e  # what each DG shares for the next tick
            self.sampled.fill(tick)
        else:
            np.copyto(self.v_n, t, where=running)
            np.copyto(self._held[:, : self.n], e, where=running)
            np.copyto(self.sampled, tick, where=running)


class Lean:
    """:class:`Batch`'s interface, stepped DG by DG over Python floats, with no objects.

    At a few DGs a numpy call costs more than the arithmetic it does (measured with
    ``bench/engine.py``, CPU per tick: at N = 5 7.4 us here and 10.4 us for :class:`Batch`, at
    N = 100 226 us and 163 us). The operations and their order are :func:`agents.control.step`'s.
    """

    def __init__(self, specs: Sequence[AgentSpec], gains: ControlGains, max_age: int) -> None:
        n = len(specs)
        self.n, self.gains, self.max_age = n, gains, int(max_age)
        self._nbr = [tuple(j - 1 for j in s.in_neighbours) for s in specs]
        self._pin = [gains.g if s.pinned else 0.0 for s in specs]
        self._mp, self._nq = [s.mp for s in specs], [s.nq for s in specs]
        self._held = [(NEVER, 0.0, 0.0, 0.0)] * n  # tick sampled, e_v, e_w, mP P last shared
        self._vi, self._w, self._v = [0.0] * n, [0.0] * n, [0.0] * n
        self.omega_n, self.v_n = np.zeros(n), np.zeros(n)

    @property
    def v_int(self) -> np.ndarray:
        """The voltage integrators (a copy)."""
        return np.array(self._vi)

    def start(self, q: np.ndarray, v_n0: np.ndarray, omega_n0: np.ndarray) -> None:
        """The integrators at the hand-over (:func:`agents.control.initial_state`, every DG)."""
        self._v, self._w = np.asarray(v_n0, dtype=float).tolist(), np.asarray(
            omega_n0, dtype=float).tolist()
        self._vi = [v - nq * qi for v, nq, qi in zip(self._v, self._nq, q.tolist(), strict=True)]
        self.omega_n[:], self.v_n[:] = self._w, self._v

    def step(self, tick: int, v_od: np.ndarray, omega: np.ndarray, p: np.ndarray,
             q: np.ndarray, running: np.ndarray | None = None) -> None:  # fmt: skip
        """As :meth:`Batch.step`."""
        g = self.gains
        v_ref, w_ref, c_v, c_w, c_p, ts = g.v_ref, g.omega_ref, g.c_v, g.c_w, g.c_p, g.ts
        held, max_age, vi, w, v, nq = self._held, self.max_age, self._vi, self._w, self._v, self._nq
        new = list(held)
        run = range(self.n) if running is None else np.flatnonzero(running).tolist()
        v_od_l, omega_l, p_l, q_l = v_od.tolist(), omega.tolist(), p.tolist(), q.tolist()
        for i in run:
            e_v, e_w, mp_p = v_od_l[i] - v_ref, omega_l[i] - w_ref, self._mp[i] * p_l[i]
            sum_v = sum_w = sum_p = 0.0
            for j in self._nbr[i]:
                sampled, o_v, o_w, o_p = held[j]
                if tick - sampled <= max_age:
                    sum_v += e_v - o_v
                    sum_w += e_w - o_w
                    sum_p += mp_p - o_p
            pin = self._pin[i]
            u_v = -c_v * (sum_v + pin * e_v)
            u_w = -c_w * (sum_w + pin * e_w)
            u_p = -c_p * sum_p
            vi[i] = vi[i] + ts * u_v
            w[i] = w[i] + ts * (u_w + u_p)
            v[i] = nq[i] * q_l[i] + vi[i]
            new[i] = (tick, e_v, e_w, mp_p)
        self._held = new
        self.omega_n[:], self.v_n[:] = w, v


def batch(specs: Sequence[AgentSpec], gains: ControlGains, max_age: int) -> Batch | Lean:
    """The faster of :class:`Batch` and :class:`Lean` for this many DGs (:data:`LEAN_BELOW`)."""
    cls = Lean if len(specs) < LEAN_BELOW else Batch
    return cls(specs, gains, max_age)
