"""Repeated phi evaluations on one graph: strongly connected blocks, caching, factor reuse.

``M = L + g Z`` is block lower-triangular over the strongly connected blocks of the graph, so
``phi = min_b tau(M_b)`` with ``tau`` the minimal (real) eigenvalue of an M-matrix block, and a
block's tau depends only on the pins inside it. Small graphs are solved whole with LAPACK;
large blocks by inverse iteration on ``M_b^{-1}`` (entrywise positive for an irreducible
non-singular M-matrix), whose Collatz-Wielandt quotients ``min/max (M_b^{-1} x)_i / x_i``
bracket ``1/tau`` from both sides for any positive x: the iteration stops when the bracket is
closed to a relative 1e-10, a certified answer. ARPACK (Arnoldi on ``M_b^{-1}``) takes over when
the bracket closes slowly. A block's LU factors are reused, through the Woodbury identity, for
pin sets that differ from the factorised one in at most :data:`MAX_UPDATE` DGs.

References
----------
.. [1] A. Berman, R. J. Plemmons, "Nonnegative Matrices in the Mathematical Sciences", SIAM 1994,
   Ch. 2 (Collatz-Wielandt bounds) and Ch. 6 (M-matrices).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

import networkx as nx
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from selector.graphs import _size, laplacian, root_groups

__all__ = ["DENSE_MAX", "MAX_UPDATE", "Spectrum", "null_of_block"]

log = logging.getLogger(__name__)

#: Graphs (and strongly connected blocks) up to this size are solved densely (LAPACK).
DENSE_MAX = 96

#: Largest number of changed pins served from an existing factorisation (Woodbury rank).
MAX_UPDATE = 8
#: Relative width at which the Collatz-Wielandt bracket counts as closed.
INVIT_RTOL = 1e-10
#: Inverse iterations before handing over to ARPACK.
INVIT_MAXITER = 40

_Solve = Callable[[np.ndarray], np.ndarray]
_ONE = np.ones(1)


class Spectrum:
    """phi of many pin sets on one graph and gain; pins are sorted 0-based index tuples.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> s = Spectrum(builtin("ring5"), 0.2)
    >>> round(s.phi((2,)), 4), s.covers((4,)), s.phi((4,))
    (0.0464, False, 0.0)
    """

    def __init__(self, G: nx.DiGraph, g: float) -> None:
        self.n = _size(G)
        self.g = float(g)
        self.L: sp.csr_array = laplacian(G, sparse=True)
        comps = [np.array(sorted(c)) - 1 for c in nx.strongly_connected_components(G)]
        comps.sort(key=lambda c: int(c[0]))
        self.blocks = comps
        self.block_of = np.empty(self.n, dtype=int)
        for b, idx in enumerate(comps):
            self.block_of[idx] = b
        roots = {tuple(np.asarray(grp) - 1) for grp in root_groups(G)}
        self.is_root = [tuple(idx.tolist()) in roots for idx in comps]
        self.dense = self.L.toarray() if self.n <= DENSE_MAX else None
        self._base: dict[int, sp.csr_array] = {}
        self._tau: dict[tuple[int, tuple[int, ...]], float] = {}
        self._vec: dict[tuple[int, tuple[int, ...]], tuple[float, np.ndarray, np.ndarray]] = {}
        self._factor: dict[int, _Factor] = {}
        self._tau0: np.ndarray | None = None

    # -- whole pin sets -----------------------------------------------------------------------

    def covers(self, pins: Sequence[int]) -> bool:
        """True when every root block holds a pin (exactly when phi > 0)."""
        hit = {int(self.block_of[p]) for p in pins}
        return all(b in hit for b, root in enumerate(self.is_root) if root)

    def phi(self, pins: Sequence[int]) -> float:
        """phi of one pin set."""
        pins = tuple(sorted(int(p) for p in pins))
        if not self.covers(pins):
            return 0.0
        if self.dense is not None:
            M = self.dense.copy()
            M[list(pins), list(pins)] += self.g
            return max(float(np.linalg.eigvals(M).real.min()), 0.0)
        return float(min(self.block_taus(pins).values()))

    def phi_many(self, sets: np.ndarray | Sequence[Sequence[int]]) -> np.ndarray:
        """phi of many pin sets of equal size (rows of 0-based indices); batched when small."""
        arr = np.asarray(sets, dtype=int)
        if arr.ndim != 2:
            arr = arr.reshape(len(arr), -1)
        out = np.zeros(len(arr))
        if self.dense is None:
            for k, row in enumerate(arr):
                out[k] = self.phi(row.tolist())
            return out
        blocks = self.block_of[arr]
        live = np.ones(len(arr), dtype=bool)
        for b, root in enumerate(self.is_root):
            if root:
                live &= (blocks == b).any(axis=1)
        rows = np.flatnonzero(live)
        for start in range(0, rows.size, 512):
            chunk = rows[start : start + 512]
            stack = np.repeat(self.dense[None, :, :], chunk.size, axis=0)
            sel = arr[chunk]
            stack[np.arange(chunk.size)[:, None], sel, sel] += self.g
            out[chunk] = np.maximum(np.linalg.eigvals(stack).real.min(axis=1), 0.0)
        return out

    def block_taus(self, pins: Sequence[int]) -> dict[int, float]:
        """tau of the pinned blocks and of the lowest unpinned block: their min is phi."""
        by_block = self._split(pins)
        out = {b: self.block_tau(b, p) for b, p in by_block.items()}
        tau0 = self._unpinned_taus()
        for b in np.argsort(tau0, kind="stable"):
            if int(b) not in by_block:
                out[int(b)] = float(tau0[b])
                break
        return out

    def critical(self, pins: Sequence[int]) -> list[int]:
        """Blocks whose tau equals phi: only a pin in one of them can raise phi."""
        by_block = self._split(pins)
        taus = self._unpinned_taus().copy()
        for b, p in by_block.items():
            taus[b] = self.block_tau(b, p)
        low = float(taus.min())
        return [int(b) for b in np.flatnonzero(taus <= low + 1e-9 * max(1.0, abs(low)))]

    def pins_in(self, b: int, pins: Sequence[int]) -> tuple[int, ...]:
        """The pins (0-based) that lie in block *b*, ascending."""
        return tuple(sorted(int(p) for p in pins if self.block_of[p] == b))

    # -- blocks -------------------------------------------------------------------------------

    def block_tau(self, b: int, pins: tuple[int, ...]) -> float:
        """Minimal eigenvalue of block *b* with *pins* (the pins inside it) pinned."""
        key = (b, pins)
        if key not in self._tau:
            self._tau[key] = self._solve(b, pins, vectors=False)[0]
        return self._tau[key]

    def block_perron(self, b: int, pins: tuple[int, ...]) -> tuple[float, np.ndarray, np.ndarray]:
        """``(tau, w, v)`` of block *b*: minimal eigenvalue, left and right Perron vectors."""
        key = (b, pins)
        if key not in self._vec:
            self._vec[key] = self._solve(b, pins, vectors=True)
            self._tau[key] = self._vec[key][0]
        return self._vec[key]

    def _unpinned_taus(self) -> np.ndarray:
        if self._tau0 is None:
            self._tau0 = np.array([self.block_tau(b, ()) for b in range(len(self.blocks))])
        return self._tau0

    def _split(self, pins: Sequence[int]) -> dict[int, tuple[int, ...]]:
        by_block: dict[int, list[int]] = {}
        for p in pins:
            by_block.setdefault(int(self.block_of[p]), []).append(int(p))
        return {b: tuple(sorted(v)) for b, v in by_block.items()}

    def _block_matrix(self, b: int, pins: tuple[int, ...]) -> sp.csr_array:
        idx = self.blocks[b]
        if b not in self._base:
            self._base[b] = self.L[idx][:, idx].tocsr()
        z = np.zeros(len(idx))
        if pins:
            z[np.searchsorted(idx, pins)] = self.g
        return (self._base[b] + sp.diags_array(z)).tocsr()

    def _solve(
        self, b: int, pins: tuple[int, ...], *, vectors: bool
    ) -> tuple[float, np.ndarray, np.ndarray]:
        idx = self.blocks[b]
        if len(idx) == 1:
            return float(self.L[idx[0], idx[0]]) + (self.g if pins else 0.0), _ONE, _ONE
        if self.is_root[b] and not pins:  # singular Laplacian block: tau = 0, v = 1, w = null
            w = self._null_vector(b) if vectors else _ONE
            return 0.0, w, np.ones(len(idx))
        if len(idx) <= DENSE_MAX:
            return _perron_dense(self._block_matrix(b, pins).toarray(), vectors=vectors)
        return self._solve_sparse(b, pins, vectors=vectors)

    def _null_vector(self, b: int) -> np.ndarray:
        """Left null vector of a root block's Laplacian, sum 1.

        With one pin c, ``w^T (L + g e_c e_c^T) = g w_c e_c^T``, so ``w`` is proportional to
        ``(L + g e_c e_c^T)^{-T} e_c``: one solve with a factorisation that later pin sets reuse.
        """
        idx = self.blocks[b]
        if len(idx) <= DENSE_MAX:
            return null_of_block(self._block_matrix(b, ()))
        factor = self._factor.get(b)
        if factor is None:
            factor = _Factor(self._block_matrix(b, (int(idx[0]),)), frozenset({0}))
            self._factor[b] = factor
        c = min(factor.pins)
        solve = factor.solver(frozenset({c}), self.g, trans=True)
        if solve is None:
            return null_of_block(self._block_matrix(b, ()))
        e = np.zeros(len(idx))
        e[c] = 1.0
        w = np.clip(solve(e), 0.0, None)
        return w / w.sum()

    def _solve_sparse(
        self, b: int, pins: tuple[int, ...], *, vectors: bool
    ) -> tuple[float, np.ndarray, np.ndarray]:
        local = frozenset(np.searchsorted(self.blocks[b], pins).tolist())
        factor = self._factor.get(b)
        solver = factor.solver(local, self.g) if factor is not None else None
        if factor is None or solver is None:
            factor = _Factor(self._block_matrix(b, pins), local)
            self._factor[b] = factor
            solver = factor.exact(local)
        tau, v = _perron(solver, factor.v, len(self.blocks[b]))
        if factor.v is None or local == factor.pins:
            factor.v = v
        if not vectors:
            return tau, _ONE, v
        trans = factor.solver(local, self.g, trans=True) or factor.exact(local, trans=True)
        _, w = _perron(trans, factor.w, len(self.blocks[b]))
        if factor.w is None or local == factor.pins:
            factor.w = w
        return tau, w, v


class _Factor:
    """Sparse LU of one block at one pin set, with the columns ``M^{-1} e_s`` it has served."""

    def __init__(self, M: sp.csr_array, pins: frozenset[int]) -> None:
        self.lu = sla.splu(sp.csc_matrix(M))
        self.pins = pins
        self.cols: dict[tuple[int, str], np.ndarray] = {}
        self.v: np.ndarray | None = None
        self.w: np.ndarray | None = None

    def _col(self, s: int, trans: str) -> np.ndarray:
        key = (s, trans)
        if key not in self.cols:
            e = np.zeros(self.lu.shape[0])
            e[s] = 1.0
            self.cols[key] = self.lu.solve(e, trans=trans)
        return self.cols[key]

    def exact(self, pins: frozenset[int], *, trans: bool = False) -> _Solve:
        """``x -> M^{-1} x`` (or ``M^{-T} x``) at the factor's own *pins* (no update needed)."""
        if pins != self.pins:
            raise ValueError(f"factor of pins {sorted(self.pins)} asked for {sorted(pins)}")
        t = "T" if trans else "N"
        return lambda x: self.lu.solve(x, trans=t)

    def solver(self, pins: frozenset[int], g: float, *, trans: bool = False) -> _Solve | None:
        """``x -> M'^{-1} x`` (or ``M'^{-T} x``) for the block with *pins*; None if too far."""
        changed = sorted(pins ^ self.pins)
        if not changed:
            return self.exact(pins, trans=trans)
        t = "T" if trans else "N"
        if len(changed) > MAX_UPDATE:
            return None
        U = np.column_stack([self._col(s, t) for s in changed])
        delta = np.array([g if s in pins else -g for s in changed])
        cap = np.diag(1.0 / delta) + U[changed, :]
        try:
            cap_inv = np.linalg.inv(cap)
        except np.linalg.LinAlgError:
            return None

        def solve(x: np.ndarray) -> np.ndarray:
            z = self.lu.solve(x, trans=t)
            return z - U @ (cap_inv @ z[changed])

        return solve


def _perron(solve: _Solve, x0: np.ndarray | None, n: int) -> tuple[float, np.ndarray]:
    """Minimal eigenvalue and Perron vector of an irreducible M-matrix given ``x -> M^{-1} x``."""
    x = x0 / x0.max() if x0 is not None and x0.min() > 0 else np.ones(n)
    for _ in range(INVIT_MAXITER):
        y = solve(x)
        if y.min() <= 0:
            break
        ratio = y / x
        lo, hi = float(ratio.min()), float(ratio.max())
        x = y / y.max()
        if hi - lo <= INVIT_RTOL * hi:
            return 0.5 * (1.0 / hi + 1.0 / lo), x
    log.debug("Collatz-Wielandt bracket still open on %d DGs; ARPACK on the inverse", n)
    op = sla.LinearOperator((n, n), matvec=solve, dtype=float)
    vals, vecs = sla.eigs(op, k=1, which="LM", v0=np.abs(x) + 1e-12, tol=1e-12)
    vec = np.real(vecs[:, 0])
    vec = vec if vec.sum() >= 0 else -vec
    return float(1.0 / vals[0].real), np.clip(vec, 0.0, None)


def _perron_dense(M: np.ndarray, *, vectors: bool) -> tuple[float, np.ndarray, np.ndarray]:
    """Minimal eigenvalue of a small M-matrix block, with its left/right vectors if asked."""
    if not vectors:
        return float(np.linalg.eigvals(M).real.min()), _ONE, _ONE
    vals, right = np.linalg.eig(M)
    k = int(np.argmin(vals.real))
    lvals, left = np.linalg.eig(M.T)
    kl = int(np.argmin(np.abs(lvals - vals[k])))
    return float(vals[k].real), _positive(right[:, k]), _positive(left[:, kl])


def _positive(vec: np.ndarray) -> np.ndarray:
    v = np.real(vec)
    v = v if v.sum() >= 0 else -v
    return np.clip(v, 0.0, None)


def null_of_block(B: sp.csr_array) -> np.ndarray:
    """Positive left null vector (sum 1) of the Laplacian block of a strongly connected group."""
    k = B.shape[0]
    if k == 1:
        return np.ones(1)
    A = B.T.tolil()
    A[k - 1, :] = np.ones(k)
    rhs = np.zeros(k)
    rhs[-1] = 1.0
    w = sla.spsolve(A.tocsc(), rhs) if k > DENSE_MAX else np.linalg.solve(A.toarray(), rhs)
    w = np.clip(np.asarray(w, dtype=float), 0.0, None)
    return w / w.sum()
