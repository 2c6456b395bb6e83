"""The Appendix bounds on phi(Z), exactly as printed, and a corrected pair that holds.

Layers (eq. (set)): ``I_0 = P`` and ``I_j`` the DGs at distance j from P; k is the largest finite
distance. The printed definition writes ``a_pi = 1, p in I_{j-1}`` (DG i sends to p); that agrees
with the per-layer degrees below only when links run both ways, which is the case the Appendix
states the bounds for. Here ``I_j`` follows the links away from P (the reading the degrees use):

    d_out[i, j] = links from i (in I_j) into I_{j+1},   d_in[i, j] = links into i from I_{j-1},

with ``I_{-1} = I_{k+1} = {}``.

*As printed.* Because ``I_{-1}`` is empty, ``d_in`` of every pinned DG is 0, so the upper bound's
radicand is 1 and ``phi_u = 0``: it fails on every graph where phi > 0. The lower bound's
``alpha_0(mu) = g - mu`` has the root g, which exceeds phi unless every DG is pinned (phi <= g
always), so the printed lower bound fails too whenever all DGs lie within distance 1 of P.

*Corrected* (both hold on every undirected graph; proofs in the docstrings): the upper bound is
the Rayleigh-Ritz value of ``L + g Z`` on the two vectors ``1_P`` and ``1_I`` -- the printed
formula with ``d_in_min,0`` replaced by the mean out-degree ``deg(P)/m`` and the radicand's
``sum d_in^2`` by ``g deg(P)``; the lower bound ``1 / max_p sum_{j in T_p} (1/g + dist(P, j))``
follows from the Cauchy-Schwarz inequality along shortest paths.

References
----------
.. [1] Talebi et al., arXiv:1608.08465, Appendix (eq. (set), phi_u, eq. (lower_multiple)).
.. [2] S. Manaffam, A. Behal, "Pinning control for complex networks of linearly coupled
   oscillators", cited there as [Saeed], Theorem 2.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable

import networkx as nx
import numpy as np
import scipy.linalg as sla

from selector.graphs import _size, adjacency
from selector.paper import _distances_from
from selector.spectral import _pin_index

__all__ = [
    "bounds",
    "corrected_bounds",
    "is_undirected",
    "layers",
    "paper_bounds",
]

log = logging.getLogger(__name__)

#: Relative slack when checking ``lower <= phi <= upper`` (eigensolver round-off).
HOLD_RTOL = 1e-9


def layers(G: nx.DiGraph, pins: Iterable[int]) -> tuple[tuple[int, ...], ...]:
    """The sets ``I_0 = P, I_1, ..., I_k`` of eq. (set): DGs by distance from the pins.

    DGs that cannot be reached from the pins belong to no layer.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> layers(builtin("ring5"), [2])
    ((2,), (1, 3), (4, 5))
    """
    n = _size(G)
    dist = _distances_from(G, _pin_index(pins, n))
    finite = dist[np.isfinite(dist)]
    k = int(finite.max()) if finite.size else -1
    return tuple(tuple(int(i) + 1 for i in np.flatnonzero(dist == j)) for j in range(k + 1))


def paper_bounds(G: nx.DiGraph, pins: Iterable[int], g: float = 0.2) -> tuple[float, float]:
    """``(phi_l, phi_u)`` exactly as printed in the Appendix.

    ``phi_u = beta (1 - sqrt(1 - sum_{i in P} d_in[i,0]^2 / ((N - m) beta^2)))`` with
    ``beta = (sum_{i in P} d_out[i,0] + (N - m)(g + d_in_min,0)) / (2 (N - m))``, and ``phi_l``
    the smallest positive root of ``alpha_0, ..., alpha_{k-1}`` where
    ``alpha_k(mu) = d_in_min,k - mu`` and
    ``alpha_i(mu) = d_out_min,i-1 + d_in_min,i - mu - d_in_max,i^2 / alpha_{i+1}(mu)``,
    ``d_out_min,-1 = g``. The continued fraction is evaluated exactly: ``alpha_i = p_i/p_{i+1}``
    where ``p_i`` is the characteristic polynomial of the trailing tridiagonal matrix with
    diagonal ``a_i..a_k`` and off-diagonal ``d_in_max,i..d_in_max,k-1``, so the roots of
    ``alpha_i`` are that matrix's eigenvalues that are not also roots of ``p_{i+1}``.

    Returns
    -------
    (float, float)
        NaN where the printed formula is undefined (every DG pinned: ``N = m`` or ``k = 0``).

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> lo, up = paper_bounds(builtin("ring5"), [2])
    >>> round(lo, 4), up
    (0.2, 0.0)
    """
    n = _size(G)
    idx = _pin_index(pins, n)
    lay = [np.asarray(layer) - 1 for layer in layers(G, pins)]
    d_in, d_out = _layer_degrees(adjacency(G), lay)
    m = len(idx)
    return _printed_lower(lay, d_in, d_out, g), _printed_upper(lay[0], d_in, d_out, g, n, m)


def corrected_bounds(G: nx.DiGraph, pins: Iterable[int], g: float = 0.2) -> tuple[float, float]:
    """``(lower, upper)`` bounds on phi that hold on every undirected graph.

    Upper: for symmetric ``M = L + g Z``, ``phi = min_x x'Mx / x'x``; restricting x to
    ``a 1_P + b 1_I`` gives ``x'Mx = g m a^2 + e (a - b)^2`` (e = deg(P), links between P and the
    rest) and ``x'x = m a^2 + (N - m) b^2``. The smaller root of this 2 x 2 pencil is

        phi_u' = beta (1 - sqrt(1 - g e / ((N - m) beta^2))),
        beta = (e + (N - m)(g + e / m)) / (2 (N - m)),

    the printed form with ``d_in_min,0 -> e/m`` and ``sum d_in^2 -> g e``. For large g it tends
    to ``e / (N - m)``, the ``d_i / N`` limit of Section III-B.

    Lower: give every DG j its nearest pin p(j) (lowest DG on ties) and a shortest path
    ``p = v_0, ..., v_d = j``. Writing ``x_j = x_p + sum_t (x_{v_t} - x_{v_{t-1}})`` and applying
    Cauchy-Schwarz with weights ``(1/g, 1, ..., 1)`` gives
    ``x_j^2 <= (1/g + d)(g x_p^2 + sum_t (x_{v_t} - x_{v_{t-1}})^2)``; summing over j, each
    term ``g x_p^2`` or squared link difference is counted with weight at most
    ``W_p = sum_{j : p(j) = p} (1/g + dist(P, j))``, so ``|x|^2 <= max_p W_p * x'Mx`` and

        phi_l' = 1 / max_{p in P} sum_{j : p(j) = p} (1/g + dist(P, j)).

    For m = 1 this is ``1 / (N/g + path(P, I))``, the distance term Algorithm 1 minimises. Both
    bounds are 0 when some DG cannot be reached (then phi = 0). On a digraph neither is
    guaranteed (the quadratic form of L is then not a sum of squares); :func:`bounds` reports
    whether they hold.

    Returns
    -------
    (float, float)
        NaN for the upper bound when every DG is pinned (``N = m``, where phi = g).

    Examples
    --------
    >>> import networkx as nx
    >>> from selector.graphs import from_links
    >>> from selector.spectral import phi
    >>> G = from_links([(1, 2), (2, 1), (2, 3), (3, 2)], 3)
    >>> lo, up = corrected_bounds(G, [1])
    >>> lo <= phi(G, [1]) <= up
    True
    """
    n = _size(G)
    idx = _pin_index(pins, n)
    m = len(idx)
    dist_all = _pin_distances(G, idx)
    if not np.isfinite(dist_all.min(axis=0)).all():
        return 0.0, 0.0
    nearest = dist_all.argmin(axis=0)  # lowest pin on ties (rows are ascending pins)
    dist = dist_all.min(axis=0)
    weights = np.zeros(m)
    np.add.at(weights, nearest, 1.0 / g + dist)
    lower = 1.0 / float(weights.max())
    if m == n:
        return lower, math.nan
    pinned = {j + 1 for j in idx}
    e = float(sum(1 for j in pinned for i in G.successors(j) if i not in pinned))
    beta = (e + (n - m) * (g + e / m)) / (2.0 * (n - m))
    radicand = max(0.0, 1.0 - g * e / ((n - m) * beta * beta))
    return lower, beta * (1.0 - math.sqrt(radicand))


def bounds(
    G: nx.DiGraph, pins: Iterable[int], g: float = 0.2, phi_value: float | None = None
) -> dict[str, float | bool]:
    """Both bound pairs and whether each holds for the graph at hand.

    Parameters
    ----------
    G : networkx.DiGraph
    pins : iterable of int
    g : float, optional
    phi_value : float, optional
        phi of *pins* if already known (computed otherwise).

    Returns
    -------
    dict
        ``lower``, ``upper`` (as printed), ``lower_holds``, ``upper_holds``, ``corrected_lower``,
        ``corrected_upper``, ``corrected_lower_holds``, ``corrected_upper_holds``, and
        ``undirected`` (whether every link runs both ways, where the Appendix claims the bounds).
        A NaN bound does not hold.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> b = bounds(builtin("ring5"), [2])
    >>> b["upper"], b["upper_holds"], b["lower_holds"]
    (0.0, False, False)
    """
    from selector.spectral import phi as _phi

    pins = list(pins)
    value = _phi(G, pins, g) if phi_value is None else float(phi_value)
    lo, up = paper_bounds(G, pins, g)
    clo, cup = corrected_bounds(G, pins, g)
    tol = HOLD_RTOL * max(1.0, abs(value))
    return {
        "lower": lo,
        "upper": up,
        "lower_holds": bool(lo <= value + tol),
        "upper_holds": bool(up >= value - tol),
        "corrected_lower": clo,
        "corrected_upper": cup,
        "corrected_lower_holds": bool(clo <= value + tol),
        "corrected_upper_holds": bool(cup >= value - tol),
        "undirected": is_undirected(G),
    }


def is_undirected(G: nx.DiGraph) -> bool:
    """True when every link runs both ways.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> is_undirected(builtin("ring5"))
    False
    """
    return all(G.has_edge(i, j) for j, i in G.edges)


# --------------------------------------------------------------------------------------------


def _pin_distances(G: nx.DiGraph, idx: tuple[int, ...]) -> np.ndarray:
    """Distance from each pin (rows, ascending) to every DG (columns)."""
    return np.vstack([_distances_from(G, (p,)) for p in idx])


def _layer_degrees(A: np.ndarray, lay: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per-DG d_in (from the previous layer) and d_out (into the next layer); NaN off-layer."""
    n = A.shape[0]
    d_in = np.full(n, np.nan)
    d_out = np.full(n, np.nan)
    for j, layer in enumerate(lay):
        prev = lay[j - 1] if j > 0 else np.zeros(0, dtype=int)
        nxt = lay[j + 1] if j + 1 < len(lay) else np.zeros(0, dtype=int)
        d_in[layer] = A[np.ix_(layer, prev)].sum(axis=1) if prev.size else 0.0
        d_out[layer] = A[np.ix_(nxt, layer)].sum(axis=0) if nxt.size else 0.0
    return d_in, d_out


def _printed_upper(
    pinned: np.ndarray, d_in: np.ndarray, d_out: np.ndarray, g: float, n: int, m: int
) -> float:
    if n == m:
        return math.nan
    beta = (d_out[pinned].sum() + (n - m) * (g + d_in[pinned].min())) / (2.0 * (n - m))
    radicand = 1.0 - (d_in[pinned] ** 2).sum() / ((n - m) * beta * beta)
    if beta <= 0 or radicand < 0:
        return math.nan
    return float(beta * (1.0 - math.sqrt(radicand)))


def _printed_lower(lay: list[np.ndarray], d_in: np.ndarray, d_out: np.ndarray, g: float) -> float:
    k = len(lay) - 1
    if k <= 0:
        return math.nan
    din_min = [float(d_in[layer].min()) for layer in lay]
    din_max = [float(d_in[layer].max()) for layer in lay]
    dout_min = [g] + [float(d_out[layer].min()) for layer in lay]  # index i -> d_out_min,i-1
    a = [dout_min[i] + din_min[i] for i in range(k)] + [din_min[k]]
    b = din_max[:k]
    best = math.inf
    for i in range(k):
        roots = _tridiag_eigs(a[i:], b[i:])
        poles = _tridiag_eigs(a[i + 1 :], b[i + 1 :])
        for r in roots:
            is_pole = poles.size and np.min(np.abs(poles - r)) <= 1e-9 * max(1.0, abs(r))
            if r > 1e-12 and not is_pole:
                best = min(best, float(r))
    return best if math.isfinite(best) else math.nan


def _tridiag_eigs(diag: list[float], off: list[float]) -> np.ndarray:
    if not diag:
        return np.zeros(0)
    if len(diag) == 1:
        return np.asarray(diag, dtype=float)
    return sla.eigh_tridiagonal(np.asarray(diag, float), np.asarray(off, float), eigvals_only=True)
