"""Adaptive two-stage Rosenbrock-W integrator ROS2 (private).

L-stable, second order for any approximation of the Jacobian (a W-method), so one Jacobian is
evaluated at the start of a chunk and reused on every substep, and on up to ``jac_every``
chunks. Substeps are ``H / 2**k`` for a chunk of length ``H``; a solver of ``I - gamma h J`` is
kept per level ``k`` while the Jacobian is unchanged: for a dense Jacobian its inverse (on
systems of a few hundred states at most, a matrix-vector product costs a fraction of a pair of
triangular solves), for a sparse one (``scipy.sparse``) its sparse LU factors (``splu``), whose
solve costs grow with their nonzeros, linearly in the size of a network of bounded degree. The error
estimate against the embedded first-order solution is filtered through ``(I - gamma h J)^-1``
(Shampine) so that decaying stiff components do not force tiny steps.

References
----------
Verwer, Spee, Blom, Hundsdorfer, "A second-order Rosenbrock method applied to photochemical
dispersion problems", SIAM J. Sci. Comput. 20(4), 1999.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from plant._blocks import BlockPlan, block_solver, splu_solver
from plant.exceptions import IntegrationError, StepLimitError

__all__ = ["Ros2"]

log = logging.getLogger(__name__)

_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)
_KMAX = 24
MAX_SUBSTEPS = 4096
"""Default budget of substeps (accepted and rejected) of one chunk: 8 times the most a shipped
scenario takes (512, the first chunk after a load step on ``ring5``; 419 in a warm-up from
rest), so that a state the step control cannot follow costs a bounded time, not ``2**24``
steps."""
_MAX = np.maximum.reduce
_SUM = np.add.reduce


class Ros2:
    """Integrate ``y' = f(y)`` (autonomous) over chunks with one Jacobian per chunk.

    Parameters
    ----------
    fun, jac : callable
        Right-hand side and its Jacobian (a dense ndarray, or a ``scipy.sparse`` matrix).
    rtol : float
        Relative tolerance.
    atol : ndarray or float
        Absolute tolerance per component.
    chunk : float
        Longest interval integrated as one piece (s); the Jacobian is evaluated at the start
        of a chunk.
    jac_every : int
        Reuse one Jacobian (and its factors) for up to this many chunks; it is re-evaluated
        earlier after a rejected step. The method stays second order with an old Jacobian.
    plan : BlockPlan, optional
        With a sparse Jacobian: the per-DG blocks to eliminate before the sparse LU
        (:mod:`plant._blocks`); without, one ``splu`` of the whole matrix.
    max_substeps : int
        Budget of substeps (accepted and rejected) per chunk: a chunk that would need more
        raises :class:`~plant.exceptions.StepLimitError` (the step is at its floor), so the cost
        of a chunk is bounded whatever the state. (A step at the finest level ``H / 2**24`` is
        taken even if its error is too large: a jump of the state, as when a load is switched
        off, passes there in a few steps; a state the control cannot follow spends the budget.)

    Examples
    --------
    >>> import numpy as np
    >>> r = Ros2(lambda y: -y, lambda y: -np.eye(1), rtol=1e-6, atol=1e-9, chunk=0.1)
    >>> y = r.advance(np.array([1.0]), 1.0)
    >>> bool(abs(y[0] - np.exp(-1.0)) < 1e-5)
    True
    """

    def __init__(
        self,
        fun: Callable[[np.ndarray], np.ndarray],
        jac: Callable[[np.ndarray], np.ndarray],
        rtol: float,
        atol: np.ndarray | float,
        chunk: float = 1e-3,
        jac_every: int = 1,
        max_substeps: int = MAX_SUBSTEPS,
        plan: BlockPlan | None = None,
    ):
        self.fun, self.jac = fun, jac
        self.rtol, self.atol = rtol, atol
        self.chunk = chunk
        self.level = 0
        self.n_steps = 0
        self.n_rejected = 0
        self.n_jac = 0
        self.jac_every = max(1, int(jac_every))
        self.max_substeps = max(1, int(max_substeps))
        self.plan = plan
        self._age = self.jac_every
        self._solvers: dict[float, Callable[[np.ndarray], np.ndarray]] = {}  # W^-1 per step
        self._jac: np.ndarray | sp.spmatrix = np.zeros((0, 0))  # set at the first chunk
        self._tmp = self._y1 = np.zeros(0)

    def advance(self, y: np.ndarray, dt: float) -> np.ndarray:
        """Return the state after ``dt`` seconds (``dt >= 0``)."""
        if dt <= 0.0:
            return y
        if dt <= self.chunk:  # one control period: one chunk
            return self._chunk(y, dt)
        n_chunks = max(1, math.ceil(dt / self.chunk - 1e-9))
        h_chunk = dt / n_chunks
        for _ in range(n_chunks):
            y = self._chunk(y, h_chunk)
        return y

    def _chunk(self, y: np.ndarray, big_h: float) -> np.ndarray:
        if self._age >= self.jac_every:
            self._jac = self.jac(y)
            self.n_jac += 1
            self._solvers = {}
            self._age = 0
        self._age += 1
        fun, solvers = self.fun, self._solvers
        rtol = self.rtol
        a_r = self.atol / rtol
        abs_y = np.abs(y)
        if self._tmp.shape != y.shape:
            self._tmp, self._y1 = np.empty_like(y), np.empty_like(y)
        tmp, y1 = self._tmp, self._y1  # scratch: nothing returned lives in them
        add, sub, mul, div = np.add, np.subtract, np.multiply, np.divide
        state = [y, abs_y]

        def step(h: float) -> float:
            """One ROS2 step of ``h`` from ``state[0]``: its error ratio (``state[2:]`` the
            step's end and its magnitudes)."""
            w_inv = solvers.get(h)
            if w_inv is None:
                w_inv = solvers[h] = _solver(self._jac, _GAMMA * h, self.plan)
            y, abs_y = state[0], state[1]
            # one ROS2 step (Verwer et al. 1999): W k1 = f(y), W k2 = f(y + h k1) - 2 k1,
            # y+ = y + 3/2 h k1 + 1/2 h k2; error W^-1 (h/2)(k1 + k2) (Shampine's filter)
            k1 = w_inv(fun(y))
            add(y, mul(k1, h, out=tmp), out=y1)
            f2 = fun(y1)
            k12 = w_inv(sub(f2, mul(k1, 2.0, out=tmp), out=f2))
            add(k12, k1, out=k12)
            y_new = y1 + mul(k12, 0.5 * h, out=tmp)
            abs_new = np.abs(y_new)
            err = np.abs(w_inv(k12))
            div(err, add(np.maximum(abs_y, abs_new, out=tmp), a_r, out=tmp), out=err)
            state[2:] = [y_new, abs_new]
            return (0.5 * h / rtol) * float(_MAX(err)) if len(y) else 0.0

        def accept(h: float) -> None:
            if not math.isfinite(_SUM(state[3])):
                raise IntegrationError(f"non-finite state after a step of {h:g} s")
            state[:] = state[2:]

        level_steps(self, big_h, step, accept)
        return state[0]


class Levelled(Protocol):
    """What :func:`level_steps` reads and counts on its integrator."""

    level: int
    max_substeps: int
    jac_every: int
    n_steps: int
    n_rejected: int
    _age: int


def level_steps(owner: Levelled, big_h: float, step: Callable[[float], float],
                accept: Callable[[float], None]) -> None:
    """ROS2's step control over one chunk of ``big_h`` s, on the level grid.

    A step of level ``k`` is ``big_h / 2**k``; steps stay aligned to their level's grid; a step
    whose error ratio ``step(h)`` is at most 1 (or any step at the finest level, where a jump
    passes) is kept by ``accept(h)``, and the level coarsens after an error under 0.1 on an
    aligned boundary; a rejected one refines by one level (two above an error of 8) and asks
    for a fresh Jacobian at the next chunk. Stops with :class:`StepLimitError` after
    ``owner.max_substeps`` steps; leaves the last level in ``owner.level``.
    """
    total = 1 << _KMAX
    done = 0
    k = owner.level
    budget, h = owner.max_substeps, big_h
    while done < total:
        budget -= 1
        if budget < 0:
            raise StepLimitError(f"step at its floor: {owner.max_substeps} substeps of a "
                                 f"{big_h:g} s chunk were not enough (last {h:g} s)", h=h)
        while done % (1 << (_KMAX - k)):  # keep steps aligned to the level grid
            k += 1
        h = big_h / (1 << k)
        e = step(h)
        if not math.isfinite(e):
            e = math.inf
        if e <= 1.0 or k >= _KMAX:  # a jump (a load switched off) passes at the finest level
            if e > 1.0:
                log.warning("step floor reached at h=%g s (error ratio %.3g)", h, e)
            accept(h)
            done += 1 << (_KMAX - k)
            owner.n_steps += 1
            if e < 0.1 and k > 0 and done % (1 << (_KMAX - k + 1)) == 0:
                k -= 1
        else:
            owner.n_rejected += 1
            owner._age = owner.jac_every  # fresh Jacobian for the next chunk
            k += 1 if e < 8.0 else 2
            k = min(k, _KMAX)
    owner.level = k


def _solver(jac: np.ndarray | sp.spmatrix, gh: float,
            plan: BlockPlan | None = None) -> Callable[[np.ndarray], np.ndarray]:
    """``v -> (I - gh J)^-1 v``: a product with the inverse (dense), or sparse LU solves (of
    the whole matrix, or of its Schur complement after the blocks of ``plan``)."""
    if not sp.issparse(jac):
        return _inverse(np.eye(jac.shape[0]) - gh * jac).dot
    w = sp.csc_matrix(sp.identity(jac.shape[0], format="csc") - gh * jac)
    if not np.all(np.isfinite(w.data)):
        raise IntegrationError("singular iteration matrix (non-finite Jacobian)")
    if plan is not None:
        solve = block_solver(plan, w)
        if solve is not None:
            return solve
    return splu_solver(w)


def _inverse(w: np.ndarray) -> np.ndarray:
    """``W^-1``: a product with it costs less than a triangular solve on a matrix this small."""
    try:
        w_inv = np.linalg.inv(w)
    except np.linalg.LinAlgError as exc:
        raise IntegrationError(f"singular iteration matrix ({exc})") from None
    if not np.all(np.isfinite(w_inv)):
        raise IntegrationError("singular iteration matrix (non-finite inverse)")
    return w_inv
