"""Adaptive two-stage Rosenbrock-W integrator ROS2 (private).

L-stable, second order for any approximation of the Jacobian (a W-method), so the Jacobian is
evaluated once per chunk (one control period) and reused on every substep. Substeps are
``H / 2**k`` for a chunk of length ``H``; the factor of ``I - gamma h J`` is kept per level ``k``
while the Jacobian is unchanged. The error estimate against the embedded first-order solution is
filtered through ``(I - gamma h J)^-1`` (Shampine) so that decaying stiff components do not force
tiny steps.

References
----------
Verwer, Spee, Blom, Hundsdorfer, "A second-order Rosenbrock method applied to photochemical
dispersion problems", SIAM J. Sci. Comput. 20(4), 1999.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np
import scipy.linalg as sla

from plant.exceptions import IntegrationError

__all__ = ["Ros2"]

log = logging.getLogger(__name__)

_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)
_KMAX = 24
_GETRF = sla.lapack.dgetrf
_GETRS = sla.lapack.dgetrs


class Ros2:
    """Integrate ``y' = f(y)`` (autonomous) over chunks with one Jacobian per chunk.

    Parameters
    ----------
    fun, jac : callable
        Right-hand side and its Jacobian (dense ndarray).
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
    ):
        self.fun, self.jac = fun, jac
        self.rtol, self.atol = rtol, atol
        self.chunk = chunk
        self.level = 0
        self.n_steps = 0
        self.n_rejected = 0
        self.n_jac = 0
        self.jac_every = max(1, int(jac_every))
        self._age = self.jac_every
        self._solvers: dict[float, Callable[[np.ndarray], np.ndarray]] = {}
        self._jac: np.ndarray | None = None

    def advance(self, y: np.ndarray, dt: float) -> np.ndarray:
        """Return the state after ``dt`` seconds (``dt >= 0``)."""
        if dt <= 0.0:
            return y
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
        jac = self._jac
        solvers = self._solvers
        eye = None
        total = 1 << _KMAX
        done = 0
        k = self.level
        while done < total:
            while done % (1 << (_KMAX - k)):  # keep steps aligned to the level grid
                k += 1
            h = big_h / (1 << k)
            if h not in solvers:
                if eye is None:
                    eye = np.eye(len(y))
                solvers[h] = _solver(eye - (_GAMMA * h) * jac)
            y_new, err = _step(self.fun, solvers[h], y, h)
            scale = self.atol + self.rtol * np.maximum(np.abs(y), np.abs(y_new))
            e = float(np.max(np.abs(err) / scale)) if len(y) else 0.0
            if not math.isfinite(e):
                e = math.inf
            if e <= 1.0 or k >= _KMAX:
                if e > 1.0:
                    log.warning("step floor reached at h=%g s (error ratio %.3g)", h, e)
                if not np.all(np.isfinite(y_new)):
                    raise IntegrationError(f"non-finite state after a step of {h:g} s")
                y = y_new
                done += 1 << (_KMAX - k)
                self.n_steps += 1
                if e < 0.1 and k > 0 and done % (1 << (_KMAX - k + 1)) == 0:
                    k -= 1
            else:
                self.n_rejected += 1
                self._age = self.jac_every  # fresh Jacobian for the next chunk
                k += 1 if e < 8.0 else 2
                k = min(k, _KMAX)
        self.level = k
        return y


def _step(fun, solve, y: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    k1 = solve(fun(y))
    k2 = solve(fun(y + h * k1) - 2.0 * k1)
    y_new = y + (1.5 * h) * k1 + (0.5 * h) * k2
    err = solve((0.5 * h) * (k1 + k2))
    return y_new, err


def _solver(w: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    lu, piv, info = _GETRF(w)
    if info != 0:
        raise IntegrationError(f"singular iteration matrix (getrf info {info})")
    return lambda v: _GETRS(lu, piv, v)[0]
