"""The sampled loop of a large system as an operator: its slowest modes without a dense ``F``.

A loop of hundreds of DGs has thousands of states; ``Phi = e^{A ts}`` is dense and the dense
eigen-decomposition of ``F`` costs its size cubed. Here ``F`` is never formed: one period is

``x_{k+1} = [e^{[[A, B], [0, 0]] ts} [x_k; u_k]]_x``, ``u_k = U X_k`` (the set points the control
law computes from the loop state), the other rows of ``F`` (integrators and registers) sparse,

with the matrix exponential applied by extrapolated implicit Euler (:class:`ZOH`; the dq plant
is far too stiff for a Taylor-based ``expm_multiply``: its fastest mode is near 1e8 1/s, so
``|A ts|`` is about 1e5), and its transpose likewise. The slowest modes of a stable loop are
its eigenvalues of largest ``|z|`` (a mode of rate ``r`` sits at ``|z| = e^{-r ts}``, the fast
ones near 0), which ARPACK finds from products with ``F`` alone (:func:`slow_modes`): right
eigenvectors from ``F``, left ones from ``F^T``, paired by eigenvalue.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from gridswarm.analysis.sampled_loop import DiscretePlant, Loop, LoopSpec
from plant.linear import Linearisation

__all__ = ["SPARSE_ABOVE", "LoopOperator", "loop_operator", "slow_modes"]

log = logging.getLogger(__name__)

SPARSE_ABOVE = 1200
"""Loop size (states) above which ``gridswarm modes`` takes the sparse path (the dense
eigen-decomposition of a loop this size took seconds on an idle core)."""
_MAXITER = 3000  # ARPACK restarts at most (it says so if it stops there)


class ZOH:
    """``x -> e^{A ts} x + int_0^ts e^{A s} ds B u`` for a sparse ``A``, and its transpose.

    Each of ``macro`` steps of ``H = ts / macro`` is implicit Euler with ``n_j = 1 .. order``
    substeps of ``H / n_j``, extrapolated (Aitken-Neville, the error of implicit Euler being a
    series in ``h``) to order ``order`` (Hairer, Wanner, *Solving ODEs II*, Section IV.9: these
    schemes are L-stable for the stiffest modes, which they send to 0 as ``e^{A ts}`` does).
    One sparse LU per substep length, reused. The error on a mode of rate ``r`` is of order
    ``(r H)^(order + 1)``: about 1e-12 relative for the slow modes a loop's rates come from.
    """

    def __init__(self, a: sp.spmatrix, b: np.ndarray, ts: float, *, order: int = 6,
                 macro: int = 1) -> None:  # fmt: skip
        self.nx, self.nu = b.shape
        self.b = sp.csr_matrix(b)
        self.bt = self.b.T.tocsr()
        self.macro = macro
        h = ts / macro
        a = sp.csc_matrix(a)
        eye = sp.identity(self.nx, format="csc")
        self.steps = [(nj, h / nj, spla.splu((eye - (h / nj) * a).tocsc()))
                      for nj in range(1, order + 1)]
        self.weights = _extrapolation_weights([s[0] for s in self.steps])

    def apply(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``Phi x + Gamma u``."""
        bu = self.b @ u
        for _ in range(self.macro):
            out = np.zeros_like(x)
            for (nj, h, lu), wgt in zip(self.steps, self.weights, strict=True):
                z, hbu = x, h * bu
                for _ in range(nj):
                    z = lu.solve(z + hbu)
                out += wgt * z
            x = out
        return x

    def apply_t(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(Phi^T y, Gamma^T y)``."""
        w = np.zeros(self.nu, dtype=y.dtype)
        for _ in range(self.macro):
            out, dw = np.zeros_like(y), np.zeros_like(w)
            for (nj, h, lu), wgt in zip(self.steps, self.weights, strict=True):
                z = y
                for _ in range(nj):
                    z = lu.solve(z, trans="T")
                    dw += wgt * h * (self.bt @ z)
                out += wgt * z
            y, w = out, w + dw
        return y, w


def _extrapolation_weights(n: list[int]) -> np.ndarray:
    """``T_KK = sum_j w_j T_j1`` of the Aitken-Neville table for a first-order method with
    ``n_j`` substeps (``T_jk = T_j,k-1 + (T_j,k-1 - T_j-1,k-1) / (n_j / n_j-k+1 - 1)``)."""
    k = len(n)
    table = [np.eye(k)[j] for j in range(k)]  # column 1: T_j1 as weights over the T_j1
    for col in range(1, k):
        table = [table[j] if j < col else
                 table[j] + (table[j] - table[j - 1]) / (n[j] / n[j - col] - 1.0)
                 for j in range(k)]
    return table[-1]


@dataclass(frozen=True)
class LoopOperator:
    """``F`` of one sampled loop as products (see the module docstring).

    Attributes
    ----------
    size, nx : int
        Loop states, plant states (the first ``nx`` of the loop's).
    zoh : ZOH
        The plant over one period.
    u : scipy.sparse.csr_matrix or None
        ``(2 N, size)``: the set points from the loop state (None: held, primary droop only).
    rest : scipy.sparse.csr_matrix
        ``(size - nx, size)``: the loop's other rows.
    """

    size: int
    nx: int
    zoh: ZOH
    u: sp.csr_matrix | None
    rest: sp.csr_matrix

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """``F x``."""
        x = np.asarray(x).reshape(-1)
        u = self.u @ x if self.u is not None else np.zeros(self.zoh.nu, dtype=x.dtype)
        return np.concatenate((self.zoh.apply(x[: self.nx], u), self.rest @ x))

    def rmatvec(self, y: np.ndarray) -> np.ndarray:
        """``F^T y``."""
        y = np.asarray(y).reshape(-1)
        nx = self.nx
        zx, zu = self.zoh.apply_t(y[:nx])
        out = self.rest.T @ y[nx:]
        out[:nx] += zx
        if self.u is not None:
            out += self.u.T @ zu
        return out

    def operator(self, transpose: bool = False) -> spla.LinearOperator:
        """``F`` (or ``F^T``) for :func:`scipy.sparse.linalg.eigs`."""
        mv = self.rmatvec if transpose else self.matvec
        return spla.LinearOperator((self.size, self.size), matvec=mv, dtype=float)


def loop_operator(point: Linearisation, spec: LoopSpec) -> tuple[LoopOperator, Loop]:
    """The operator of the loop of ``spec`` around ``point`` (``point.a`` dense or sparse),
    and the loop's index bookkeeping (names, measured outputs, equilibrium states)."""
    nx = point.c.shape[1]
    empty = np.zeros((0, 0))
    loop = Loop(DiscretePlant(empty, empty, point.c, point.mp, point.nq, point.names), spec)
    u, f = loop.control()
    zoh = ZOH(sp.csc_matrix(point.a), point.b, spec.gains.ts)
    rest = sp.csr_matrix(f[nx:])
    return LoopOperator(loop.size, nx, zoh, None if u is None else sp.csr_matrix(u), rest), loop


def slow_modes(op: LoopOperator, k: int, *, tol: float = 1e-10
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``k`` eigenvalues of largest ``|z|`` with left and right eigenvectors.

    Returns ``(w, vl, vr)`` as :func:`scipy.linalg.eig` with ``left=True`` would for those
    modes: ``F vr[:, i] = w[i] vr[:, i]`` and ``vl[:, i]^H F = w[i] vl[:, i]^H``. Each left
    eigenvector is the one of ``F^T`` whose eigenvalue is nearest (``F^T`` has ``conj(w)`` too,
    as ``F`` is real).

    Raises
    ------
    scipy.sparse.linalg.ArpackNoConvergence
        ARPACK did not converge within its restarts.
    """
    k = max(1, min(k, op.size - 2))
    ncv = min(op.size, max(2 * k + 1, k + 24))
    w, vr = spla.eigs(op.operator(), k=k, which="LM", ncv=ncv, tol=tol, maxiter=_MAXITER)
    wl, ul = spla.eigs(op.operator(transpose=True), k=k, which="LM", ncv=ncv, tol=tol,
                       maxiter=_MAXITER)
    vl = np.empty_like(vr)
    for i, z in enumerate(w):
        # F^T u = z u  =>  conj(u)^H F = z conj(u)^H: the left eigenvector is conj(u)
        near = int(np.argmin(np.abs(wl - z)))
        vl[:, i] = ul[:, near].conj()
    return w, vl, vr
