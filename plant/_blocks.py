"""Solves with ``W = I - gamma h J`` that eliminate the per-DG blocks first (private).

The dq model's states fall in two sets: each DG's inverter states (``delta`` to ``v_oq``, 11 of
them), which touch only their own DG's states and the coupled currents, and the rest (the
output currents, the line and load currents, and DG1's power, on which every angle and the
turning of the common frame depend). Ordered so, ``W = [[A, B], [C, D]]`` with ``A``
block-diagonal (one 11 x 11 block per DG), and

    x_rest = S^-1 (v_rest - C A^-1 v_loc),   S = D - C A^-1 B   (the Schur complement),
    x_loc  = A^-1 v_loc - A^-1 B x_rest.

``A^-1`` is one batched inverse of the blocks; ``S`` keeps the network's sparsity (a few
nonzeros per current) and is factored with ``splu``, on a third of the states. Each solve is
then two sparse products (the permutations folded into them) around one sparse LU solve, at
about half the cost of ``splu`` of the whole ``W`` on a 100-DG ring (``bench/plant.py``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

from plant.exceptions import IntegrationError

try:  # scipy's own CSR kernel, called without its per-call checks and dispatch
    from scipy.sparse._sparsetools import csr_matvec as _csr_matvec
except ImportError:  # pragma: no cover - a scipy that moved it: the public product
    _csr_matvec = None

__all__ = ["DENSE_SCHUR_MAX", "BlockPlan", "block_solver", "csr_dot", "join_blocks",
           "splu_solver"]

DENSE_SCHUR_MAX = 600
"""Largest Schur complement kept as a dense inverse rather than sparse LU factors: SuperLU's
solve costs about 12 ns per nonzero of its factors, a dense product 0.2 ns per entry (measured
on ``ring:100``, 301 coupled states: 57 us against 19 us a solve; ``ring:40``: 14 against 2 us),
and the inverse costs ``n^3`` once per factorisation."""


class BlockPlan:
    """Which states form the per-DG blocks, fixed while the topology holds.

    Parameters
    ----------
    groups : ndarray of int, shape (N, b)
        Indices (into the integrated state ``y``) of each block's states; ``-1`` pads a block
        that has fewer (its slot is an identity row and column).
    n : int
        Number of integrated states.
    """

    def __init__(self, groups: np.ndarray, n: int):
        groups = np.asarray(groups, dtype=np.int64)
        self.n, (self.n_blocks, self.b) = n, groups.shape
        flat = groups.ravel()
        self.pad = flat < 0
        self.loc_pos = np.full(n, -1, dtype=np.int64)  # y index -> flat block position
        self.loc_pos[flat[~self.pad]] = np.flatnonzero(~self.pad)
        self.rest = np.flatnonzero(self.loc_pos < 0)
        self.rest_pos = np.full(n, -1, dtype=np.int64)
        self.rest_pos[self.rest] = np.arange(self.rest.size)
        self.flat = flat
        pb, ps = np.divmod(np.flatnonzero(self.pad), self.b)
        self._pad_idx = (pb, ps, ps)
        # the permutations y -> (flat block positions | rest) and back, fixed with the plan
        nl, nr, keep = self.n_blocks * self.b, self.rest.size, ~self.pad
        self.to_flat = sp.csr_matrix((np.ones(int(keep.sum())), (np.flatnonzero(keep),
                                      flat[keep])), shape=(nl, n))
        self.to_rest = sp.csr_matrix((np.ones(nr), (np.arange(nr), self.rest)), shape=(nr, n))
        self.back_loc = self.to_flat.T.tocsr()  # (n, nl)
        self.back_rest = self.to_rest.T.tocsr()  # (n, nr)


def join_blocks(groups: np.ndarray, owner: np.ndarray, members: np.ndarray) -> np.ndarray:
    """``groups`` (as :class:`BlockPlan` takes them) with each row of ``members`` added to the
    block ``owner`` names (``-1``: to none, the states stay coupled), padded with ``-1``.

    Examples
    --------
    >>> join_blocks(np.array([[0, 1], [2, 3]]), np.array([1, -1, 1]),
    ...             np.array([[4, 5], [6, 7], [8, 9]])).tolist()
    [[0, 1, -1, -1, -1, -1], [2, 3, 4, 5, 8, 9]]
    """
    per: list[list[int]] = [[] for _ in range(groups.shape[0])]
    for blk, row in zip(owner.tolist(), members.tolist(), strict=True):
        if blk >= 0:
            per[blk] += row
    extra = np.full((groups.shape[0], max(len(x) for x in per)), -1, dtype=np.int64)
    for i, ks in enumerate(per):
        extra[i, : len(ks)] = ks
    return np.hstack((groups, extra))


def block_solver(plan: BlockPlan, w: sp.spmatrix) -> Callable[[np.ndarray], np.ndarray] | None:
    """``v -> W^-1 v`` by elimination of the blocks, or None if ``W`` does not fit the plan
    (an entry between two blocks: then a plain sparse LU is the answer).

    Raises
    ------
    IntegrationError
        A singular block or Schur complement, or non-finite factors.
    """
    b, nb, n = plan.b, plan.n_blocks, plan.n
    nl, nr = nb * b, plan.rest.size
    coo = sp.coo_matrix(w)
    nz = coo.data != 0.0
    r, c, v = coo.row[nz], coo.col[nz], coo.data[nz]
    lr, lc = plan.loc_pos[r], plan.loc_pos[c]
    ll = (lr >= 0) & (lc >= 0)
    if np.any(lr[ll] // b != lc[ll] // b):
        return None
    a = np.zeros((nb, b, b))
    at = (lr[ll] // b, lr[ll] % b, lc[ll] % b)
    if sp.csc_matrix(w).has_canonical_format:  # each entry once: a plain scatter
        a[at] = v[ll]
    else:
        np.add.at(a, at, v[ll])
    a[plan._pad_idx] = 1.0
    try:
        a_inv = np.linalg.inv(a)
    except np.linalg.LinAlgError as exc:
        raise IntegrationError(f"singular iteration matrix (a DG's block: {exc})") from None
    if not np.all(np.isfinite(a_inv)):
        raise IntegrationError("singular iteration matrix (non-finite block inverse)")
    a_inv[plan._pad_idx] = 0.0  # a padded slot maps to nothing
    # block-diagonal A^-1 over the flat block positions, (nl, nl), built as CSR directly
    cols = (np.arange(nb)[:, None, None] * b + np.arange(b)[None, None, :]).repeat(b, axis=1)
    ai = sp.csr_matrix((a_inv.ravel(), cols.ravel(), np.arange(0, nl * b + 1, b)),
                       shape=(nl, nl))

    def part(mask: np.ndarray, rows: np.ndarray, cols: np.ndarray, shape) -> sp.csr_matrix:
        return sp.csr_matrix((v[mask], (rows[mask], cols[mask])), shape=shape)

    rp, cp = plan.rest_pos[r], plan.rest_pos[c]
    bm = part((lr >= 0) & (lc < 0), lr, cp, (nl, nr))
    cm = part((lr < 0) & (lc >= 0), rp, lc, (nr, nl))
    dm = part((lr < 0) & (lc < 0), rp, cp, (nr, nr))
    aib = ai @ bm
    cai = cm @ ai
    solve_s = _schur_solver(sp.csc_matrix(dm - cm @ aib))
    # fold the permutations in: y -> (flat block positions | rest), and back
    to_flat, to_rest, back_loc = plan.to_flat, plan.to_rest, plan.back_loc
    into = sp.csr_matrix(to_rest - cai @ to_flat)  # v -> v_rest - C A^-1 v_loc
    out_v = sp.csr_matrix(back_loc @ ai @ to_flat)  # v -> A^-1 v_loc, in y order
    out_x = sp.csr_matrix(plan.back_rest - back_loc @ aib)  # x_rest -> its part of x
    out = sp.hstack((out_v, out_x), format="csr")
    buf = np.empty(n + nr)
    dot_into, dot_out = csr_dot(into), csr_dot(out)

    def solve(rhs: np.ndarray) -> np.ndarray:
        buf[:n] = rhs
        buf[n:] = solve_s(dot_into(rhs))
        return dot_out(buf)

    return solve


def csr_dot(m: sp.csr_matrix) -> Callable[[np.ndarray], np.ndarray]:
    """``x -> m @ x`` for a float CSR matrix and a float vector: the kernel ``m.dot`` calls
    (``csr_matvec``, the same numbers to the last digit), without scipy's checks and dispatch
    around it, which cost as much as the product itself on a matrix of a few thousand
    nonzeros (about 9 of 16 us on ``ring:100``'s block solve). ``m`` must not change after.

    Examples
    --------
    >>> m = sp.random(50, 40, density=0.1, format="csr", random_state=1)
    >>> x = np.random.default_rng(1).normal(size=40)
    >>> bool(np.array_equal(csr_dot(m)(x), m.dot(x)))
    True
    """
    m = sp.csr_matrix(m)
    if _csr_matvec is None or m.dtype != np.float64:  # pragma: no cover - fallback
        return m.dot
    n_row, n_col = m.shape
    ip, ix, data = m.indptr, m.indices, m.data

    def dot(x: np.ndarray) -> np.ndarray:
        out = np.zeros(n_row)
        _csr_matvec(n_row, n_col, ip, ix, data, x, out)
        return out

    return dot


def _schur_solver(s: sp.csc_matrix) -> Callable[[np.ndarray], np.ndarray]:
    """``r -> S^-1 r``: a product with the dense inverse (small ``S``) or sparse LU solves."""
    if not np.all(np.isfinite(s.data)):
        raise IntegrationError("singular iteration matrix (non-finite Jacobian)")
    if s.shape[0] <= DENSE_SCHUR_MAX:
        try:
            s_inv = np.linalg.inv(s.toarray())
        except np.linalg.LinAlgError as exc:
            raise IntegrationError(f"singular iteration matrix ({exc})") from None
        if not np.all(np.isfinite(s_inv)):
            raise IntegrationError("singular iteration matrix (non-finite inverse)")
        return s_inv.dot
    return splu_solver(s)


def splu_solver(w: sp.spmatrix) -> Callable[[np.ndarray], np.ndarray]:
    """``r -> W^-1 r`` by one sparse LU of ``w``; a singular or non-finite factorisation is an
    :class:`~plant.exceptions.IntegrationError`."""
    import scipy.sparse.linalg as spla  # here: the small dense systems never need it

    try:
        lu = spla.splu(w)
    except RuntimeError as exc:  # "Factor is exactly singular"
        raise IntegrationError(f"singular iteration matrix ({exc})") from None
    if not (np.all(np.isfinite(lu.U.data)) and np.all(np.isfinite(lu.L.data))):
        raise IntegrationError("singular iteration matrix (non-finite factors)")
    return lu.solve
