"""Algebraic connectivity to the reference, phi(Z), and the spectra behind it.

The error dynamics of the secondary control are ``de/dt = -c (L + G Z) e`` (eqs. (8)-(9)); with a
common pinning gain g the rate is governed by ``M = L + g Z``. M is an M-matrix: its off-diagonal
entries are ``-a_ij <= 0`` and its row sums ``g zeta_i`` are non-negative. By Perron-Frobenius
applied to ``s I - M`` (s the largest diagonal entry), the eigenvalue of M with the smallest real
part is *real*, and every eigenvalue lies in the disc ``|lambda - s| <= s - phi``. So

    phi(Z) = min Re lambda(L + g Z) = the real eigenvalue of M nearest to 0,

which is the paper's ``lambda_min(L + g Z)`` (Section III-B) read for a digraph; on an undirected
graph M is symmetric and phi is its smallest eigenvalue. ``phi > 0`` exactly when every DG is
reached from a pinned DG along the links; otherwise it is exactly 0 (and returned as 0.0).

M is block lower-triangular over the strongly connected parts of the graph (in topological
order), so its spectrum is the union of the spectra of the diagonal blocks. Large graphs are
evaluated block by block: a sparse LU factorisation and inverse iteration on the positive matrix
M_b^{-1}, whose Collatz-Wielandt quotients bracket phi from both sides (a certified answer);
ARPACK shift-invert about 0 takes over if the bracket closes slowly. Pin sets that differ from a
factorised one in a few DGs reuse its factors through the Woodbury identity.

References
----------
.. [1] Talebi et al., arXiv:1608.08465, Section II-B eqs. (8)-(9), Section III-B (phi(Z)).
.. [2] A. Berman, R. J. Plemmons, "Nonnegative Matrices in the Mathematical Sciences", SIAM 1994,
   Ch. 6 (M-matrices: the minimal eigenvalue tau(M) is real and bounds all real parts).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable

import networkx as nx
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from selector._engine import DENSE_MAX, Spectrum, null_of_block
from selector.exceptions import ParameterError
from selector.graphs import _size, laplacian, root_groups

__all__ = [
    "DENSE_MAX",
    "left_null_vector",
    "phi",
    "phi_sym",
    "pinned_matrix",
]

log = logging.getLogger(__name__)

#: The symmetric part is solved densely up to this size.
DENSE_SYM_MAX = 400


def pinned_matrix(
    G: nx.DiGraph, pins: Iterable[int], g: float = 0.2, *, sparse: bool = False
) -> np.ndarray | sp.csr_array:
    """The closed-loop matrix ``L + g Z`` of eqs. (8)-(9).

    Parameters
    ----------
    G : networkx.DiGraph
        Communication graph on DGs 1..N.
    pins : iterable of int
        Pinned DGs (1-based); ``zeta_i = 1`` for them.
    g : float, optional
        Pinning gain, the same for every pinned DG (default 0.2, as in Section V).
    sparse : bool, optional
        Return a :class:`scipy.sparse.csr_array`.

    Returns
    -------
    numpy.ndarray or scipy.sparse.csr_array

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> pinned_matrix(builtin("bidram4"), [2], 0.5)
    array([[ 1. , -1. ,  0. ,  0. ],
           [-1. ,  1.5,  0. ,  0. ],
           [ 0. , -1. ,  1. ,  0. ],
           [ 0. ,  0. , -1. ,  1. ]])
    """
    n = _size(G)
    z = _pin_vector(pins, n, g)
    M = (laplacian(G, sparse=True) + sp.diags_array(z)).tocsr()
    return M if sparse else M.toarray()


def phi(G: nx.DiGraph, pins: Iterable[int], g: float = 0.2) -> float:
    """Algebraic connectivity to the reference, ``phi(Z) = min Re lambda(L + g Z)``.

    For the M-matrix ``L + g Z`` that eigenvalue is real (see the module notes), so this is the
    paper's ``lambda_min(L + g Z)`` on any digraph and the plain smallest eigenvalue on an
    undirected graph. The errors of eqs. (8)-(9) decay at rate ``c * phi``.

    Parameters
    ----------
    G : networkx.DiGraph
        Communication graph on DGs 1..N.
    pins : iterable of int
        Pinned DGs (1-based).
    g : float, optional
        Pinning gain (default 0.2).

    Returns
    -------
    float
        ``phi >= 0``; exactly 0.0 when some DG cannot be reached from the pins.

    Notes
    -----
    On ``bidram4`` pinning DG1 or DG2 gives the same spectrum: both leave the block
    ``[[1 + g, -1], [-1, 1]]`` (or its mirror) over DG1, DG2, whose smaller eigenvalue is
    ``1 + g/2 - sqrt(1 + g^2/4)`` = 0.0950 at g = 0.2, while DG3, DG4 add the eigenvalue 1 twice.
    The paper's preference for DG2 (Case 3) is therefore not visible in phi.

    References
    ----------
    Talebi et al., Section III-B, ``phi(Z) = lambda_min(L + g Z)``; Section V, Case 3.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> round(phi(builtin("bidram4"), [1]), 4), round(phi(builtin("bidram4"), [2]), 4)
    (0.095, 0.095)
    >>> round(400 * phi(builtin("ring5"), [3]), 2)
    18.55
    >>> phi(builtin("ring5"), [5])
    0.0
    """
    return Spectrum(G, g).phi(_pin_index(pins, _size(G)))


def phi_sym(G: nx.DiGraph, pins: Iterable[int], g: float = 0.2) -> float:
    """Smallest eigenvalue of the symmetric part ``(M + M^T) / 2`` of ``M = L + g Z``.

    ``phi_sym <= phi`` always (the eigenvalues of M lie in its field of values, whose leftmost
    point is ``phi_sym``); equality holds on undirected graphs. It can be negative on digraphs:
    this is why the literal test ``L + g Z - mu* I >= 0`` of Algorithm 2 fails (see
    :func:`selector.paper.algorithm2`).

    Parameters
    ----------
    G : networkx.DiGraph
    pins : iterable of int
    g : float, optional

    Returns
    -------
    float

    References
    ----------
    Talebi et al., Section IV, Algorithm 2, step 5.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> round(phi_sym(builtin("ring5"), [2]), 4)
    -0.086
    """
    n = _size(G)
    M = pinned_matrix(G, pins, g, sparse=True)
    S = ((M + M.T) * 0.5).tocsr()
    if n <= DENSE_SYM_MAX:
        return float(np.linalg.eigvalsh(S.toarray())[0])
    try:
        val = sla.eigsh(S, k=1, which="SA", tol=1e-10, return_eigenvectors=False)
        return float(val[0])
    except sla.ArpackNoConvergence:  # pragma: no cover - rare; exact dense answer instead
        log.debug("eigsh did not converge on %d DGs; dense fallback", n)
        return float(np.linalg.eigvalsh(S.toarray())[0])


def left_null_vector(G: nx.DiGraph) -> np.ndarray:
    """The left null vector w of L (``w^T L = 0``), non-negative, sum 1 on each root group.

    With a directed spanning tree, w is unique up to scale, positive exactly on the DGs that
    reach every other DG (the root group) and zero elsewhere; to first order in a small gain,
    pinning DG i raises phi by ``g * w_i`` (``v = 1`` is the right null vector). With several root
    groups, w is the concatenation of each group's vector, each scaled to sum 1.

    Parameters
    ----------
    G : networkx.DiGraph

    Returns
    -------
    numpy.ndarray
        Indexed from 0 for DG1.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> left_null_vector(builtin("ring5")).round(3).tolist()
    [0.25, 0.25, 0.25, 0.25, 0.0]
    """
    n = _size(G)
    L = laplacian(G, sparse=True)
    w = np.zeros(n)
    for group in root_groups(G):
        idx = np.asarray(group) - 1
        w[idx] = null_of_block(L[idx][:, idx])
    return w


# --------------------------------------------------------------------------------------------
# private helpers


def _pin_index(pins: Iterable[int], n: int) -> tuple[int, ...]:
    """Sorted 0-based indices of 1-based *pins*, checked against 1..n."""
    out = set()
    for p in pins:
        if not 1 <= int(p) <= n:
            raise ParameterError(f"pin DG {p} out of range 1..{n}")
        out.add(int(p) - 1)
    return tuple(sorted(out))


def _pin_vector(pins: Iterable[int], n: int, g: float) -> np.ndarray:
    z = np.zeros(n)
    z[list(_pin_index(pins, n))] = g
    return z
