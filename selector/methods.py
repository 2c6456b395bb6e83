"""Selection methods beyond the paper, so that every answer can be compared.

Every method takes a graph, the number of pins m and the gain g (and optionally a shared
evaluation cache ``spectrum``, which only the phi-based methods use), and returns a
:class:`Choice`:

=========  ==============================================================================
paper      Algorithm 1 of Section IV (deg - path greedy); see :mod:`selector.paper`
exact      every m-set, the true optimum of Pinning Problem 1 (refused above a size limit)
greedy     greedy on the exact phi: add the DG that raises phi most
leftvec    the m largest entries of the left null vector w of L (``w^T L = 0``)
degree     the m highest out-degrees
swap       greedy seeded by first-order eigenvalue sensitivity, refined by 1-for-1 swaps
best       exact when it is cheap, else swap: the best quality that finishes fast
=========  ==============================================================================

Tie-breaking is deterministic everywhere: among equal scores the lowest DG number wins, and
``Choice.ties`` lists the equally good pinning sets found (capped at
:data:`selector.paper.MAX_TIES`).

References
----------
.. [1] Talebi et al., arXiv:1608.08465, Section III-B (Pinning Problems 1 and 2), Section IV.
.. [2] F. Pasqualetti, S. Zampieri, F. Bullo, "Controllability metrics, limitations and
   algorithms for complex networks", IEEE TCNS 2014 (greedy selection on spectral metrics).
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from selector._engine import Spectrum
from selector.exceptions import ExactLimitError, ParameterError
from selector.graphs import _size, out_degrees, reachable_from, root_groups
from selector.paper import (
    MAX_TIES,
    TIE_RTOL,
    _check_m,
    _greedy,
    _PaperScore,
    _tied,
    tie_sets,
)
from selector.spectral import DENSE_MAX, left_null_vector

__all__ = [
    "EXACT_LIMIT",
    "EXACT_LIMIT_SPARSE",
    "METHODS",
    "Choice",
    "best",
    "degree",
    "exact",
    "greedy",
    "leftvec",
    "method",
    "paper",
    "swap",
]

log = logging.getLogger(__name__)

#: ``exact`` refuses when ``C(N, m) * max(1, (N/20)^3)`` exceeds this on graphs up to
#: DENSE_MAX (96) DGs: 100 000 sets of 20 DGs, some 5 s of batched LAPACK calls ...
EXACT_LIMIT = 100_000
#: ... and when ``C(N, m)`` exceeds this on larger graphs (a sparse eigensolve per set).
EXACT_LIMIT_SPARSE = 2_000
#: ``best`` runs ``exact`` while ``C(N, m) * max(1, (N/20)^3)`` is at most this (< 0.5 s).
BEST_EXACT_SETS = 5_000
#: ``swap`` tries every DG as a candidate up to this size; above, a sensitivity shortlist.
SWAP_FULL = 32
#: Size of the shortlist of candidates ``swap`` evaluates exactly on large graphs.
SHORTLIST = 6
#: Rounds of 1-for-1 swaps ``swap`` tries at most.
SWAP_ROUNDS = 6


@dataclass(frozen=True)
class Choice:
    """A method's answer for a given m.

    Attributes
    ----------
    pins : tuple of int
        Pinned DGs, ascending, 1-based.
    ties : tuple of tuple of int
        Pinning sets scoring as well as ``pins`` by the method's own measure (``pins`` first):
        equal phi for exact and greedy, equal w or degree for leftvec and degree.
    scores : dict of int to float
        Per-candidate scores of the method's last step (see ``score_name``).
    score_name : str
        What the scores are.
    order : tuple of int
        The pins in the order they were chosen (``pins`` if the method has no order).
    via : str
        The method that produced the answer (``best`` says which one it ran).
    """

    pins: tuple[int, ...]
    ties: tuple[tuple[int, ...], ...]
    scores: dict[int, float] = field(repr=False)
    score_name: str
    order: tuple[int, ...]
    via: str


def paper(G: nx.DiGraph, m: int, g: float = 0.2, *, spectrum: Spectrum | None = None) -> Choice:
    """Algorithm 1 of Section IV (see :func:`selector.paper.algorithm1`), with its ties.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> paper(builtin("ring5"), 2).ties
    ((2, 4), (1, 3))
    """
    n = _size(G)
    _check_m(m, n)
    rule = _PaperScore(G).scores
    steps = _greedy(rule, n, m)
    pins = tuple(sorted(s.chosen for s in steps))
    ties = _with_first(pins, tie_sets(rule, n, m))
    order = tuple(s.chosen for s in steps)
    return Choice(pins, ties, steps[-1].scores, "deg(P+i) - path(P+i, I-i)", order, "paper")


def exact(G: nx.DiGraph, m: int, g: float = 0.2, *, spectrum: Spectrum | None = None) -> Choice:
    """The optimum of Pinning Problem 1 by examining every m-set.

    Refuses (:class:`ExactLimitError`) when ``C(N, m) * max(1, (N/20)^3)`` exceeds
    :data:`EXACT_LIMIT` = 100 000 on graphs up to 96 DGs (batched dense eigenvalues, a few
    seconds at the limit: e.g. N = 20 allows m <= 7 or m >= 13), or when ``C(N, m)`` exceeds
    :data:`EXACT_LIMIT_SPARSE` = 2 000 on larger graphs (one sparse eigensolve per set).

    The score of a DG is the best phi over the m-sets that contain it.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> c = exact(builtin("ring5"), 2)
    >>> c.pins, c.ties
    ((1, 3), ((1, 3), (1, 4), (2, 3), (2, 4)))
    """
    n = _size(G)
    _check_m(m, n)
    sets = math.comb(n, m)
    if _exact_cost(n, m) > (EXACT_LIMIT if n <= DENSE_MAX else EXACT_LIMIT_SPARSE):
        limit = EXACT_LIMIT if n <= DENSE_MAX else EXACT_LIMIT_SPARSE
        scaled = "" if n <= 20 or n > DENSE_MAX else f" scaled by (N/20)^3 = {(n / 20) ** 3:.3g}"
        raise ExactLimitError(
            f"exact search over C({n}, {m}) = {sets} pinning sets{scaled} exceeds the limit of "
            f"{limit}; use method 'best' (or 'greedy')"
        )
    sp = spectrum or Spectrum(G, g)
    tied: list[tuple[int, ...]] = []
    best_val, per_dg = -1.0, np.full(n, -1.0)
    combos = itertools.combinations(range(n), m)
    while chunk := list(itertools.islice(combos, 4096)):
        arr = np.asarray(chunk, dtype=int)
        vals = sp.phi_many(arr)
        np.maximum.at(per_dg, arr.ravel(), np.repeat(vals, m))
        top = float(vals.max())
        tol = TIE_RTOL * max(1.0, abs(top))
        if top > best_val + TIE_RTOL * max(1.0, abs(best_val)):
            best_val, tied = top, []
        if top >= best_val - tol and len(tied) < MAX_TIES:
            tied.extend(arr[k] for k in np.flatnonzero(vals >= best_val - tol)[:MAX_TIES])
    ties = tuple(tuple(int(i) + 1 for i in t) for t in tied[:MAX_TIES])
    scores = {i + 1: float(v) for i, v in enumerate(per_dg)}
    return Choice(ties[0], ties, scores, "best phi of an m-set containing the DG", ties[0], "exact")


def greedy(G: nx.DiGraph, m: int, g: float = 0.2, *, spectrum: Spectrum | None = None) -> Choice:
    """Greedy on the exact phi: repeatedly add the DG that gives the largest ``phi(P u {i})``.

    While some DG is still unreached (phi = 0 for every candidate, possible only with several
    root groups), a candidate scores minus the fraction of DGs it leaves unreached, so the rule
    first reaches everyone. Only candidates in the blocks that set phi (see
    :meth:`Spectrum.critical`) can raise it; the others score ``phi(P)`` without a solve.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> c = greedy(builtin("ring5"), 2)
    >>> c.pins, c.ties, round(c.scores[4], 4)
    ((2, 3), ((2, 3), (2, 4), (1, 3)), 0.095)
    """
    n = _size(G)
    _check_m(m, n)
    sp = spectrum or Spectrum(G, g)
    rule = _memo(lambda pins: _phi_scores(G, sp, pins))
    steps = _greedy(rule, n, m)
    pins = tuple(sorted(s.chosen for s in steps))
    ties = tie_sets(rule, n, m) if n <= DENSE_MAX else [pins]
    order = tuple(s.chosen for s in steps)
    return Choice(pins, _with_first(pins, ties), steps[-1].scores, "phi(P+i)", order, "greedy")


def leftvec(G: nx.DiGraph, m: int, g: float = 0.2, *, spectrum: Spectrum | None = None) -> Choice:
    """Pin the m largest entries of the left null vector w of L (``w^T L = 0``).

    For small g, ``phi(P) ~ g sum_{i in P} w_i`` (first-order perturbation of the zero
    eigenvalue, right vector 1, left vector w, ``sum w = 1``), so on digraphs w says which DGs'
    information reaches the others. w vanishes outside the root group; with several root groups
    the largest entry of each group is taken first so that every DG is reached.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> leftvec(builtin("bidram4"), 1).ties
    ((1,), (2,))
    """
    n = _size(G)
    _check_m(m, n)
    w = left_null_vector(G)
    groups = root_groups(G)
    forced = []
    if len(groups) > 1:
        forced = [int(max(grp, key=lambda d: (w[d - 1], -d))) - 1 for grp in groups]
    pins, ties = _top_m(w, m, forced)
    scores = {i + 1: float(v) for i, v in enumerate(w)}
    return Choice(pins, ties, scores, "w_i (left null vector of L)", pins, "leftvec")


def degree(G: nx.DiGraph, m: int, g: float = 0.2, *, spectrum: Spectrum | None = None) -> Choice:
    """Pin the m DGs with the highest out-degree (the number of DGs each sends to).

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> degree(builtin("ring5"), 1).ties
    ((1,), (2,), (3,), (4,))
    """
    n = _size(G)
    _check_m(m, n)
    d = out_degrees(G).astype(float)
    pins, ties = _top_m(d, m, [])
    scores = {i + 1: float(v) for i, v in enumerate(d)}
    return Choice(pins, ties, scores, "out-degree", pins, "degree")


def swap(G: nx.DiGraph, m: int, g: float = 0.2, *, spectrum: Spectrum | None = None) -> Choice:
    """Greedy with a sensitivity shortlist, then 1-for-1 swaps while phi improves.

    Seed: at each step rank the candidates by the first-order gain of the block that sets phi,
    ``g w_i v_i / (w^T v)`` (w, v its left and right Perron vectors), evaluate the best
    :data:`SHORTLIST` exactly (every candidate up to :data:`SWAP_FULL` DGs) and add the best.
    Refine: try replacing each pin by each shortlisted candidate, take the best improving swap,
    repeat up to :data:`SWAP_ROUNDS` times. On graphs up to SWAP_FULL DGs this is greedy on the
    exact phi followed by a full 1-swap local search.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> swap(builtin("ring5"), 2).pins
    (2, 3)
    """
    n = _size(G)
    _check_m(m, n)
    sp = spectrum or Spectrum(G, g)
    k = n if n <= SWAP_FULL else SHORTLIST
    pins: list[int] = _cover_roots(G, sp, m)
    scores: dict[int, float] = {}
    while len(pins) < m:
        cands = _shortlist(sp, pins, k)
        vals = sp.phi_many([sorted([*pins, c]) for c in cands])
        table = {c: float(v) for c, v in zip(cands, vals, strict=True)}
        scores = {c + 1: v for c, v in table.items()}
        pins.append(_tied(table)[0])
    order = tuple(p + 1 for p in pins)
    pins = _refine(sp, pins, k)
    final = tuple(sorted(p + 1 for p in pins))
    return Choice(final, (final,), scores, "phi(P+i), last seeding step", order, "swap")


def best(G: nx.DiGraph, m: int, g: float = 0.2, *, spectrum: Spectrum | None = None) -> Choice:
    """The best quality that finishes fast: ``exact`` while ``C(N, m) * max(1, (N/20)^3)`` is at
    most :data:`BEST_EXACT_SETS` (graphs up to 96 DGs), else ``swap``.

    Measured (bench/selector.py): the exact optimum on every one of 80 random digraphs with
    N 10-20, m 1-3; at N = 1000, m = 5 about 0.3 s, and the same phi as ``greedy`` (10-17 s).

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> c = best(builtin("ring5"), 1)
    >>> c.pins, c.via
    ((2,), 'exact')
    """
    n = _size(G)
    _check_m(m, n)
    sp = spectrum or Spectrum(G, g)
    if n <= DENSE_MAX and _exact_cost(n, m) <= BEST_EXACT_SETS:
        return exact(G, m, g, spectrum=sp)
    return swap(G, m, g, spectrum=sp)


#: Method name -> function ``(G, m, g) -> Choice``.
METHODS: dict[str, Callable[..., Choice]] = {
    "paper": paper,
    "exact": exact,
    "greedy": greedy,
    "leftvec": leftvec,
    "degree": degree,
    "swap": swap,
    "best": best,
}


def method(name: str) -> Callable[..., Choice]:
    """Look a method up by name, raising :class:`ParameterError` for an unknown one."""
    try:
        return METHODS[name]
    except KeyError:
        known = ", ".join(METHODS)
        raise ParameterError(f"unknown method {name!r} (known: {known})") from None


# --------------------------------------------------------------------------------------------


def _exact_cost(n: int, m: int) -> float:
    """Work of an exhaustive search in units of one 20-DG eigenvalue problem."""
    return math.comb(n, m) * max(1.0, (n / 20.0) ** 3)


def _with_first(pins: tuple[int, ...], ties: list[tuple[int, ...]]) -> tuple[tuple[int, ...], ...]:
    rest = [t for t in ties if t != pins]
    return (pins, *rest)[:MAX_TIES]


def _memo(
    fn: Callable[[tuple[int, ...]], dict[int, float]],
) -> Callable[[tuple[int, ...]], dict[int, float]]:
    cache: dict[tuple[int, ...], dict[int, float]] = {}

    def wrapped(pins: tuple[int, ...]) -> dict[int, float]:
        key = tuple(sorted(pins))
        if key not in cache:
            cache[key] = fn(key)
        return cache[key]

    return wrapped


def _phi_scores(G: nx.DiGraph, sp: Spectrum, pins: tuple[int, ...]) -> dict[int, float]:
    """phi(P u {i}) for every candidate i (0-based); minus the unreached fraction if phi = 0."""
    n = sp.n
    taken = set(pins)
    cands = [i for i in range(n) if i not in taken]
    if not sp.covers(list(pins)):
        reached = {i: len(reachable_from(G, [p + 1 for p in (*pins, i)])) for i in cands}
        vals = sp.phi_many([sorted([*pins, i]) for i in cands])
        return {
            i: (float(v) if v > 0 else -(n - reached[i]) / n)
            for i, v in zip(cands, vals, strict=True)
        }
    current = sp.phi(pins)
    if sp.dense is not None:
        vals = sp.phi_many([sorted([*pins, i]) for i in cands])
        return {i: float(v) for i, v in zip(cands, vals, strict=True)}
    crit = set(sp.critical(pins))
    out = {}
    for i in cands:
        out[i] = sp.phi(tuple(sorted([*pins, i]))) if sp.block_of[i] in crit else current
    return out


def _top_m(values: np.ndarray, m: int, forced: list[int]) -> tuple[tuple[int, ...], tuple]:
    """The m largest entries (lowest index on ties) after *forced*; 1-based pins and ties."""
    order = sorted(range(len(values)), key=lambda i: (-values[i], i))
    chosen = list(dict.fromkeys(forced))[:m]
    for i in order:
        if len(chosen) >= m:
            break
        if i not in chosen:
            chosen.append(i)
    pins = tuple(sorted(i + 1 for i in chosen))
    if forced:
        return pins, (pins,)
    cut = values[chosen[-1]]
    tol = TIE_RTOL * max(1.0, abs(cut))
    above = [i for i in chosen if values[i] > cut + tol]
    at = [i for i in range(len(values)) if abs(values[i] - cut) <= tol]
    ties = []
    for extra in itertools.combinations(at, m - len(above)):
        ties.append(tuple(sorted(i + 1 for i in (*above, *extra))))
        if len(ties) >= MAX_TIES:
            break
    return pins, _with_first(pins, ties)


def _cover_roots(G: nx.DiGraph, sp: Spectrum, m: int) -> list[int]:
    """With several root groups, start from the best-w DG of each (0-based); else empty."""
    groups = root_groups(G)
    if len(groups) <= 1:
        return []
    w = left_null_vector(G)
    return [int(max(grp, key=lambda d: (w[d - 1], -d))) - 1 for grp in groups][:m]


def _shortlist(sp: Spectrum, pins: list[int], k: int) -> list[int]:
    """Up to k unpinned candidates (0-based) ranked by first-order gain in the critical blocks."""
    taken = set(pins)
    free = [i for i in range(sp.n) if i not in taken]
    if k >= len(free):
        return free
    gain = np.zeros(sp.n)
    for b in sp.critical(pins):
        _, w, v = sp.block_perron(b, sp.pins_in(b, pins))
        idx = sp.blocks[b]
        wv = w * v
        gain[idx] = wv / max(float(wv.sum()), 1e-300)
    ranked = sorted(free, key=lambda i: (-gain[i], i))
    return ranked[:k]


def _refine(sp: Spectrum, pins: list[int], k: int) -> list[int]:
    """Best-improvement 1-for-1 swaps among shortlisted candidates, at most SWAP_ROUNDS."""
    current = sp.phi(tuple(sorted(pins)))
    for _ in range(SWAP_ROUNDS):
        cands = _shortlist(sp, pins, k)
        trials = [sorted([*(q for q in pins if q != p), c]) for p in pins for c in cands]
        if not trials:
            break
        vals = sp.phi_many(trials)
        top = int(np.argmax(vals))
        if vals[top] <= current * (1 + 1e-9) + 1e-15:
            break
        pins, current = list(trials[top]), float(vals[top])
    return pins
