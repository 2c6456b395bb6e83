"""The sampled loop of a large system as an operator: its slowest modes without a dense ``F``.

A loop of hundreds of DGs has thousands of states; ``Phi = e^{A ts}`` is dense and the dense
eigen-decomposition of ``F`` costs its size cubed. Here ``F`` is never formed: one period is
``x_{k+1} = Phi x_k + Gamma u_k`` with ``u_k = U X_k`` (the set points the control law computes
from the loop state) and the other rows of ``F`` (integrators, registers) sparse, the plant's
period applied by extrapolated implicit Euler (:class:`ZOH`; the dq plant is far too stiff for a
Taylor-based ``expm_multiply``: its fastest mode is near 1e8 1/s, ``|A ts|`` about 1e5).

The slow modes sit near ``z = 1`` (rate ``r``: ``|z| = e^{-r ts}``; the fast ones near 0).
Shift-invert ARPACK finds those nearest 1 (:func:`slow_modes`) from solves with
``F - sigma I``: one sparse system over the loop's state and every substep of the plant's
period (:func:`shift_invert`), one LU for ``F`` and ``F^T`` (right and left eigenvectors, paired
by eigenvalue). ARPACK on ``F`` itself (largest ``|z|``) took 5000 products at 30 DGs and did
not finish at 100: the slow modes cluster.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from gridswarm.analysis.sampled_loop import DiscretePlant, Loop, LoopSpec
from plant.linear import Linearisation

__all__ = ["SIGMA", "SPARSE_ABOVE", "ZOH", "LoopOperator", "loop_operator", "shift_invert",
           "slow_modes"]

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
        a = self.a = sp.csc_matrix(a)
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


SIGMA = 1.0 + 1e-4
"""The shift: just outside z = 1, where the slowest modes and the neutral ones are."""


def slow_modes(op: LoopOperator, k: int, *, tol: float = 1e-10
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``k`` eigenvalues nearest ``z = 1`` (:data:`SIGMA`) with left and right eigenvectors.

    Shift-invert ARPACK on ``F`` and on ``F^T`` (:func:`shift_invert`, one sparse LU for both).
    Nearest ``z = 1`` are the slow modes that do not oscillate fast: a mode of rate ``r`` and
    frequency ``f`` sits at about ``|z - 1| = ts |r + 2 pi i f|``. Returns ``(w, vl, vr)`` as
    :func:`scipy.linalg.eig` with ``left=True`` would for those modes:
    ``F vr[:, i] = w[i] vr[:, i]`` and ``vl[:, i]^H F = w[i] vl[:, i]^H``; each left
    eigenvector is the one of ``F^T`` whose eigenvalue is nearest.

    Raises
    ------
    scipy.sparse.linalg.ArpackNoConvergence
        ARPACK did not converge within its restarts.
    """
    k = max(1, min(k, op.size - 2))
    inv, inv_t = shift_invert(op, SIGMA)
    w, vr = spla.eigs(op.operator(), k=k, sigma=SIGMA, OPinv=inv, tol=tol, maxiter=_MAXITER)
    wl, ul = spla.eigs(op.operator(transpose=True), k=k, sigma=SIGMA, OPinv=inv_t, tol=tol,
                       maxiter=_MAXITER)
    vl = np.empty_like(vr)
    for i, z in enumerate(w):
        # F^T u = z u  =>  conj(u)^H F = z conj(u)^H: the left eigenvector is conj(u)
        near = int(np.argmin(np.abs(wl - z)))
        vl[:, i] = ul[:, near].conj()
    return w, vl, vr


def shift_invert(op: LoopOperator, sigma: float) -> tuple[spla.LinearOperator,
                                                          spla.LinearOperator]:
    """``(F - sigma I)^{-1}`` and its transpose, from one sparse LU.

    ``F`` is never formed: ``(F - sigma I) X = Y`` is one sparse system over ``X`` and every
    substep state ``z_jm`` of :class:`ZOH` (``(I - h_j A) z_jm = z_j,m-1 + h_j B U X``, with
    ``z_j0 = x``; ``sum_j w_j z_j,n_j - sigma x = Y_x``; ``R X - sigma X_rest = Y_rest``),
    with ``macro`` 1. The transpose solves the transposed system with the same factors.
    """
    zoh, size, nx = op.zoh, op.size, op.nx
    if zoh.macro != 1:
        raise ValueError("shift_invert: one macro step only")
    blocks = [(nj, h, wgt) for (nj, h, _), wgt in zip(zoh.steps, zoh.weights, strict=True)]
    n_sub = sum(nj for nj, _, _ in blocks)
    total = size + n_sub * nx
    a = zoh.a
    eye = sp.identity(nx, format="csr")
    px = sp.csr_matrix((np.ones(nx), (np.arange(nx), np.arange(nx))), shape=(nx, size))
    bu = (zoh.b @ op.u).tocsr() if op.u is not None else sp.csr_matrix((nx, size))
    rows = []  # (row offset, col offset, block)
    rest = op.rest - sigma * sp.csr_matrix(
        (np.ones(size - nx), (np.arange(size - nx), np.arange(nx, size))), shape=(size - nx, size))
    rows.append((nx, 0, rest))
    rows.append((0, 0, -sigma * px))
    off = size
    for nj, h, wgt in blocks:
        for m in range(nj):
            r = off + m * nx
            rows.append((r, r, (eye - h * a).tocsr()))
            rows.append((r, 0, -h * bu))
            if m == 0:
                rows.append((r, 0, -px))
            else:
                rows.append((r, r - nx, -eye))
        rows.append((0, off + (nj - 1) * nx, wgt * eye))
        off += nj * nx
    coo = [blk.tocoo() for _, _, blk in rows]
    pairs = list(zip(rows, coo, strict=True))
    m = sp.csc_matrix((np.concatenate([c.data for c in coo]),
                       (np.concatenate([c.row + r for (r, _, _), c in pairs]),
                        np.concatenate([c.col + k for (_, k, _), c in pairs]))),
                      shape=(total, total))
    lu = spla.splu(m)
    pad = np.zeros(total - size)

    def solve(y: np.ndarray, trans: str = "N") -> np.ndarray:
        y = np.asarray(y).reshape(-1)
        return lu.solve(np.concatenate((y, pad.astype(y.dtype))), trans=trans)[:size]

    shape = (size, size)
    return (spla.LinearOperator(shape, matvec=solve, dtype=float),
            spla.LinearOperator(shape, matvec=lambda y: solve(y, "T"), dtype=float))
