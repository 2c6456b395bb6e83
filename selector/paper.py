"""The paper's measures and algorithms: path-length, path(P, I), deg(P), Algorithms 1 and 2.

Definitions as in Section IV ("nomenclature"), with ``a_ij = 1`` when DG j sends to DG i:

- ``path-length(i, j)``: length of the shortest directed path from DG i to DG j (links followed
  in their direction; infinite when there is none, 0 when i = j);
- ``path(P, I) = sum_{j in I} min_{i in P} path-length(i, j)``;
- ``deg(P) = sum_{j in P} sum_{i in I} a_ij`` with ``I = N \\ P``: links from P to the rest.

Algorithm 1 grows P greedily by ``argmax_i deg(P u {i}) - path(P u {i}, I \\ {i})``. Algorithm 2
takes the smallest m whose m largest out-degrees sum to ``(N - 1) mu*`` and runs Algorithm 1,
adding one DG at a time until the rate test passes.

Ties are broken by the lowest DG number; every tied candidate is recorded in the step, and
:func:`tie_sets` follows every tied branch to list the equally good pinning sets.

References
----------
.. [1] Talebi et al., arXiv:1608.08465, Section IV (nomenclature, Algorithms 1 and 2) and
   Section V, Cases 1 and 3.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from selector._engine import Spectrum
from selector.exceptions import ParameterError
from selector.graphs import _size, adjacency, out_degrees
from selector.spectral import _pin_index

__all__ = [
    "MAX_TIES",
    "GreedyResult",
    "Step",
    "algorithm1",
    "algorithm2",
    "check_gains",
    "check_positive_rate",
    "check_rate",
    "deg",
    "path",
    "path_length",
    "tie_sets",
]

log = logging.getLogger(__name__)

#: At most this many equally good pinning sets are listed.
MAX_TIES = 16
#: Relative tolerance under which two scores (or two phi values) count as tied.
TIE_RTOL = 1e-9


@dataclass(frozen=True)
class Step:
    """One greedy step: the DG added, every DG tied with it, and every candidate's score.

    Attributes
    ----------
    chosen : int
        The DG added (the lowest-numbered of the tied ones).
    tied : tuple of int
        Every candidate with the winning score, ascending (``chosen`` first).
    scores : dict of int to float
        Score of every candidate examined at this step (``-inf`` for a candidate that leaves
        some DG unreachable in Algorithm 1).
    """

    chosen: int
    tied: tuple[int, ...]
    scores: dict[int, float] = field(repr=False)


@dataclass(frozen=True)
class GreedyResult:
    """Outcome of a greedy selection.

    Attributes
    ----------
    pins : tuple of int
        The pinning set, ascending, 1-based.
    steps : tuple of Step
        One step per added DG, in order.
    """

    pins: tuple[int, ...]
    steps: tuple[Step, ...]

    @property
    def order(self) -> tuple[int, ...]:
        """The DGs in the order they were added."""
        return tuple(s.chosen for s in self.steps)


def path_length(G: nx.DiGraph, i: int, j: int) -> float:
    """Length of the shortest directed path from DG *i* to DG *j* (Section IV).

    Returns
    -------
    float
        Number of links; ``0`` when ``i == j``, ``inf`` when *j* cannot be reached from *i*.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> G = builtin("ring5")
    >>> path_length(G, 1, 4), path_length(G, 5, 1)
    (3.0, inf)
    """
    try:
        return float(nx.shortest_path_length(G, i, j))
    except nx.NetworkXNoPath:
        return math.inf


def path(G: nx.DiGraph, P: Iterable[int], I: Iterable[int]) -> float:  # noqa: E741
    """``path(P, I) = sum_{j in I} min_{i in P} path-length(i, j)`` (Section IV).

    Parameters
    ----------
    G : networkx.DiGraph
    P : iterable of int
        The (candidate) pinning set.
    I : iterable of int
        The DGs whose distances from P are summed.

    Returns
    -------
    float
        ``inf`` when some DG of *I* cannot be reached from *P*; ``0`` for an empty *I*.

    References
    ----------
    Talebi et al., Section IV; Case 1 gives path(DG1, N \\ {DG1}) = 7 on ``ring5``.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> G = builtin("ring5")
    >>> [path(G, [i], set(G) - {i}) for i in G]
    [7.0, 6.0, 6.0, 7.0, inf]
    >>> path(G, [2, 4], [1, 3, 5])
    3.0
    """
    n = _size(G)
    dist = _distances_from(G, _pin_index(P, n))
    targets = [int(j) - 1 for j in I]
    return float(dist[targets].sum()) if targets else 0.0


def deg(G: nx.DiGraph, P: Iterable[int]) -> int:
    """``deg(P)``: the number of links from DGs in *P* to DGs outside *P* (Section IV).

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> G = builtin("ring5")
    >>> deg(G, [2]), deg(G, [2, 4]), deg(G, [1, 2, 3, 4])
    (2, 4, 2)
    """
    inside = set(P)
    return sum(1 for j in inside for i in G.successors(j) if i not in inside)


def algorithm1(G: nx.DiGraph, m: int, *, start: Sequence[int] = ()) -> GreedyResult:
    """Algorithm 1 of Section IV: greedy deg - path selection of m pinning DGs.

    Starting from ``P = start`` (empty by default), repeatedly add

        i* = argmax_{i in I} deg(P u {i}) - path(P u {i}, I \\ {i}),

    where ``I = N \\ P``, until ``|P| = m``. A candidate that leaves some DG unreachable has
    path = inf and scores ``-inf``. Ties go to the lowest DG number; :attr:`Step.tied` lists
    all of them.

    Parameters
    ----------
    G : networkx.DiGraph
    m : int
        Size of the pinning set, ``1 <= m <= N``.
    start : sequence of int, optional
        DGs already pinned (Algorithm 2 continues from its previous set).

    Returns
    -------
    GreedyResult

    References
    ----------
    Talebi et al., Section IV, Algorithm 1; Section V, Case 1 (ring5) and Case 3 (bidram4:
    "our pinning algorithm indicates that DG2 should be pinned").

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> algorithm1(builtin("bidram4"), 1).pins
    (2,)
    >>> r = algorithm1(builtin("ring5"), 2)
    >>> r.pins, r.steps[0].tied, r.steps[1].scores
    ((2, 4), (2, 3), {1: -2.0, 3: -2.0, 4: 1.0, 5: -2.0})
    """
    n = _size(G)
    _check_m(m, n)
    scorer = _PaperScore(G)
    steps = _greedy(scorer.scores, n, m, _pin_index(start, n))
    return GreedyResult(tuple(sorted([*start, *(s.chosen for s in steps)])), tuple(steps))


def algorithm2(
    G: nx.DiGraph, rate: float, *, g: float = 0.2, c: float = 400.0
) -> tuple[GreedyResult, int]:
    """Algorithm 2 of Section IV: the fewest pins for a desired convergence rate.

    With ``mu* = rate / c``: sort the out-degrees ``d_1 >= ... >= d_N``; take the smallest m
    with ``d_1 + ... + d_m >= (N - 1) mu*``; run Algorithm 1 to m pins; while the rate test
    fails, add one more DG by Algorithm 1's rule.

    The rate test is read as "every eigenvalue of ``L + g Z`` has real part >= mu*", i.e.
    ``phi(Z) >= mu*``, which guarantees the error decays at least at ``c mu* = rate``. The
    printed test ``L + g Z - mu* I >= 0`` (positive semidefinite, which for a non-symmetric
    matrix means its symmetric part) asks ``phi_sym >= mu*``. On ``ring5`` at g = 0.2,
    ``phi_sym`` is negative for every set of one or two pins, so the literal test would never
    stop at the sets the paper reports ({DG2}/{DG3} for rate 10, {DG1, DG3}/{DG2, DG4} for 20).

    Parameters
    ----------
    G : networkx.DiGraph
    rate : float
        Desired convergence rate ``lambda*`` in 1/s (> 0).
    g : float, optional
        Pinning gain (default 0.2).
    c : float, optional
        Coupling gain ``c_v = c_omega`` (default 400).

    Returns
    -------
    result : GreedyResult
        The pinning set and the Algorithm 1 steps that built it.
    m0 : int
        The starting m of step 2 (the degree estimate).

    Raises
    ------
    ParameterError
        If the rate is not positive or exceeds ``c g`` (then even pinning every DG, which gives
        ``phi = g``, is too slow).

    References
    ----------
    Talebi et al., Section IV, Algorithm 2; Section V, Case 1.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> G = builtin("ring5")
    >>> algorithm2(G, 10.0)[0].pins, algorithm2(G, 20.0)[0].pins
    ((2,), (2, 4))
    """
    n = _size(G)
    mu = check_rate(rate, g, c)
    d = np.sort(out_degrees(G))[::-1]
    m0 = int(np.searchsorted(np.cumsum(d), (n - 1) * mu * (1 - 1e-12)) + 1)
    m0 = min(max(m0, 1), n)
    spectrum = Spectrum(G, g)
    result = algorithm1(G, m0)
    while spectrum.phi(_pin_index(result.pins, n)) < mu * (1 - TIE_RTOL):
        more = algorithm1(G, len(result.pins) + 1, start=result.pins)
        result = GreedyResult(more.pins, result.steps + more.steps)
    return result, m0


def tie_sets(
    scores: Callable[[tuple[int, ...]], dict[int, float]],
    n: int,
    m: int,
    *,
    start: tuple[int, ...] = (),
    limit: int = MAX_TIES,
) -> list[tuple[int, ...]]:
    """Every pinning set a greedy rule reaches when all of its ties are followed.

    Parameters
    ----------
    scores : callable
        Maps the current 0-based pin tuple to ``{candidate (0-based): score}``.
    n, m : int
        Graph size and final set size.
    start : tuple of int, optional
        0-based pins already chosen.
    limit : int, optional
        Stop after this many distinct sets (default :data:`MAX_TIES`).

    Returns
    -------
    list of tuple of int
        1-based, each ascending; the lowest-DG branch first.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> rule = _PaperScore(builtin("ring5")).scores
    >>> tie_sets(rule, 5, 2)
    [(2, 4), (1, 3)]
    """
    found: list[tuple[int, ...]] = []
    budget = [8 * limit]

    def walk(pins: tuple[int, ...]) -> None:
        if len(found) >= limit or budget[0] <= 0:
            return
        budget[0] -= 1
        if len(pins) >= m:
            key = tuple(sorted(p + 1 for p in pins))
            if key not in found:
                found.append(key)
            return
        for cand in _tied(scores(pins)):
            walk((*pins, cand))

    walk(tuple(start))
    return found


def check_rate(rate: float, g: float, c: float) -> float:
    """Validate a desired rate and return ``mu* = rate / c``.

    Examples
    --------
    >>> check_rate(10.0, 0.2, 400.0)
    0.025
    >>> check_rate(100.0, 0.2, 400.0)
    Traceback (most recent call last):
    ...
    selector.exceptions.ParameterError: rate 100 1/s is out of reach: pinning every DG gives \
phi = g = 0.2, i.e. rate c*g = 80 1/s at most
    """
    check_gains(g, c)
    check_positive_rate(rate)
    if rate > c * g * (1 + 1e-12):
        raise ParameterError(
            f"rate {rate:g} 1/s is out of reach: pinning every DG gives phi = g = {g:g}, "
            f"i.e. rate c*g = {c * g:g} 1/s at most"
        )
    return rate / c


def check_positive_rate(rate: float) -> float:
    """``rate`` if it is a finite number of 1/s above 0; else :class:`ParameterError`.

    >>> check_positive_rate(float("nan"))
    Traceback (most recent call last):
    ...
    selector.exceptions.ParameterError: rate must be a positive number of 1/s, got nan
    """
    if not (isinstance(rate, int | float) and math.isfinite(rate) and rate > 0):
        raise ParameterError(f"rate must be a positive number of 1/s, got {rate!r}")
    return rate


def check_gains(g: float, c: float) -> None:
    """Raise :class:`ParameterError` unless ``g > 0`` and ``c > 0`` are finite numbers."""
    for name, value in (("pinning gain g", g), ("coupling gain c", c)):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ParameterError(f"{name} must be a positive number, got {value!r}")


# --------------------------------------------------------------------------------------------


def _check_m(m: int, n: int) -> None:
    if isinstance(m, bool) or not isinstance(m, int | np.integer):
        raise ParameterError(f"m must be an integer number of pins, got {m!r}")
    if not 1 <= m <= n:
        raise ParameterError(f"m = {m} pins is out of range: the graph has {n} DGs (1 <= m <= N)")


def _distances_from(G: nx.DiGraph, sources: Sequence[int]) -> np.ndarray:
    """Shortest directed path length from the nearest of *sources* (0-based) to every DG."""
    n = _size(G)
    if not sources:
        return np.full(n, math.inf)
    dist = csgraph.shortest_path(
        _sender_rows(G), method="D", unweighted=True, indices=list(sources)
    )
    return np.atleast_2d(dist).min(axis=0)


def _sender_rows(G: nx.DiGraph) -> sp.csr_array:
    """Matrix with entry [j, i] = 1 when DG j+1 sends to DG i+1 (csgraph follows rows)."""
    return adjacency(G, sparse=True).T.tocsr()


def _tied(scores: dict[int, float]) -> list[int]:
    """Candidates within tolerance of the best score, ascending (empty dict: none)."""
    if not scores:
        return []
    best = max(scores.values())
    if best == -math.inf:
        return sorted(scores)
    tol = TIE_RTOL * max(1.0, abs(best))
    return sorted(k for k, v in scores.items() if v >= best - tol)


def _greedy(
    scores: Callable[[tuple[int, ...]], dict[int, float]],
    n: int,
    m: int,
    start: tuple[int, ...] = (),
) -> list[Step]:
    """Run a greedy rule (0-based scores) from *start* to *m* pins; steps are 1-based."""
    pins = tuple(start)
    steps: list[Step] = []
    while len(pins) < m:
        table = scores(pins)
        tied = _tied(table)
        steps.append(
            Step(tied[0] + 1, tuple(t + 1 for t in tied), {k + 1: v for k, v in table.items()})
        )
        pins = (*pins, tied[0])
    return steps


class _PaperScore:
    """Algorithm 1's combined measure deg(P u {i}) - path(P u {i}, I \\ {i}), vectorised."""

    def __init__(self, G: nx.DiGraph) -> None:
        self.n = _size(G)
        self.A = adjacency(G)  # A[i, j] = 1: j sends to i
        self.D = csgraph.shortest_path(_sender_rows(G), method="D", unweighted=True)

    def scores(self, pins: tuple[int, ...]) -> dict[int, float]:
        n = self.n
        inside = np.zeros(n, dtype=bool)
        inside[list(pins)] = True
        cands = np.flatnonzero(~inside)
        if not cands.size:
            return {}
        d_p = self.D[list(pins)].min(axis=0) if pins else np.full(n, math.inf)
        # path(P u {i}, I \ {i}): nearest of P and i, summed over the DGs outside P u {i}
        near = np.minimum(self.D[cands], d_p[None, :])
        near[:, inside] = 0.0
        near[np.arange(cands.size), cands] = 0.0
        paths = near.sum(axis=1)
        # deg(P u {i}) = deg(P) - links P -> i + links i -> outside (P u {i})
        out = ~inside
        deg_p = self.A[np.ix_(out, inside)].sum()
        from_p = self.A[np.ix_(cands, inside)].sum(axis=1)
        to_out = self.A[:, cands][out].sum(axis=0)
        degs = deg_p - from_p + to_out
        return {int(i): float(dg - pa) for i, dg, pa in zip(cands, degs, paths, strict=True)}
