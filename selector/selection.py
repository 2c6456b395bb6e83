"""``select``: one call for both pinning problems, with everything needed to judge the answer.

References
----------
.. [1] Talebi et al., arXiv:1608.08465, Section III-B (Pinning Problems 1 and 2), Section IV
   (Algorithms 1 and 2), Appendix (bounds).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field

import networkx as nx

from selector._engine import Spectrum
from selector.bounds import bounds as _bounds
from selector.exceptions import ParameterError
from selector.generators import load_graph
from selector.graphs import _size, check_reachable, root_groups
from selector.methods import Choice
from selector.methods import method as _method
from selector.paper import (
    _check_m,
    _PaperScore,
    algorithm2,
    check_gains,
    check_rate,
    tie_sets,
)
from selector.spectral import _pin_index, phi_sym

__all__ = ["Selection", "select"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Selection:
    """A pinning set and what it achieves.

    Attributes
    ----------
    graph : str
        Name of the graph (built-in name or file path).
    n : int
        Number of DGs.
    method : str
        The method asked for; ``via`` says which one ran (``best`` picks one).
    via : str
    pins : tuple of int
        Pinned DGs, 1-based, ascending.
    phi : float
        ``min Re lambda(L + g Z)`` for these pins (see :func:`selector.spectral.phi`).
    rate : float
        ``c * phi``, the guaranteed decay rate of the voltage and frequency errors in 1/s.
    phi_sym : float
        Smallest eigenvalue of the symmetric part of ``L + g Z``.
    bounds : dict
        The Appendix bounds as printed (``lower``, ``upper``) and corrected (``corrected_lower``,
        ``corrected_upper``), each with ``*_holds``; see :func:`selector.bounds.bounds`.
    ties : tuple of tuple of int
        Equally good pinning sets found by the method, ``pins`` first.
    scores : dict of int to float
        Per-candidate scores of the method's last step; ``score_name`` says what they are.
    score_name : str
    order : tuple of int
        The pins in the order they were chosen.
    m : int
        Number of pins.
    g, c : float
        Pinning gain and coupling gain used.
    target_rate : float or None
        The desired rate ``lambda*`` (Pinning Problem 2), else None.
    mu_star : float or None
        ``lambda* / c``.
    m0 : int or None
        Algorithm 2's starting m from the out-degrees (method ``paper`` with a rate).
    """

    graph: str
    n: int
    method: str
    via: str
    pins: tuple[int, ...]
    phi: float
    rate: float
    phi_sym: float
    bounds: dict[str, float | bool] = field(repr=False)
    ties: tuple[tuple[int, ...], ...]
    scores: dict[int, float] = field(repr=False)
    score_name: str = field(repr=False)
    order: tuple[int, ...] = field(repr=False)
    m: int = field(repr=False)
    g: float = field(repr=False)
    c: float = field(repr=False)
    target_rate: float | None = field(default=None, repr=False)
    mu_star: float | None = field(default=None, repr=False)
    m0: int | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """JSON-ready dict: NaN and infinite numbers become None, tuples lists.

        Examples
        --------
        >>> d = select("bidram4", m=1).to_dict()
        >>> d["pins"], round(d["phi"], 4), d["bounds"]["upper_holds"]
        ([1], 0.095, False)
        """
        return {
            "graph": self.graph,
            "n": self.n,
            "method": self.method,
            "via": self.via,
            "pins": list(self.pins),
            "phi": _num(self.phi),
            "rate": _num(self.rate),
            "phi_sym": _num(self.phi_sym),
            "bounds": {k: _num(v) for k, v in self.bounds.items()},
            "ties": [list(t) for t in self.ties],
            "m": self.m,
            "g": self.g,
            "c": self.c,
            "target_rate": self.target_rate,
            "mu_star": self.mu_star,
            "m0": self.m0,
            "order": list(self.order),
            "score_name": self.score_name,
            "scores": [{"dg": k, "score": _num(v)} for k, v in sorted(self.scores.items())],
        }


def select(
    G: nx.DiGraph | str | os.PathLike[str],
    *,
    m: int | None = None,
    rate: float | None = None,
    g: float = 0.2,
    c: float = 400.0,
    method: str = "best",
) -> Selection:
    """Choose the DGs to pin: m of them (Problem 1) or the fewest for a rate (Problem 2).

    Parameters
    ----------
    G : networkx.DiGraph, str or path-like
        The communication graph, a built-in name ("ring5", "bidram4") or an edge-list file.
    m : int, optional
        Number of pins (Pinning Problem 1). Give exactly one of *m* and *rate*.
    rate : float, optional
        Desired convergence rate ``lambda*`` in 1/s (Pinning Problem 2): the smallest pinning
        set the method finds with ``c * phi >= lambda*``. For ``paper`` this is Algorithm 2
        (starting m from the out-degrees); for the other methods m grows from the number of root
        groups until the method's set reaches the rate.
    g : float, optional
        Pinning gain, default 0.2.
    c : float, optional
        Coupling gain ``c_v = c_omega``, default 400.
    method : {"best", "paper", "exact", "greedy", "leftvec", "degree", "swap"}, optional
        See :mod:`selector.methods`. Default "best".

    Returns
    -------
    Selection

    Raises
    ------
    GraphError
        The graph is missing or malformed, or no m pins reach every DG
        (:class:`NoSpanningTreeError`, naming the unreached DGs).
    ParameterError
        Bad m, rate, gains or method; ``exact`` beyond its size limit.

    References
    ----------
    Talebi et al., Sections III-B and IV; Section V Case 1 for the rate examples.

    Examples
    --------
    >>> s = select("ring5", rate=20, method="paper")
    >>> s.pins, s.ties, round(s.rate, 1)
    ((2, 4), ((2, 4), (1, 3)), 38.0)
    >>> select("ring5", m=1).pins
    (2,)
    """
    graph = load_graph(G)
    n = _size(graph)
    check_gains(g, c)
    if (m is None) == (rate is None):
        raise ParameterError("give exactly one of m (number of pins) and rate (desired 1/s)")
    fn = _method(method)
    sp = Spectrum(graph, g)
    target = mu = m0 = None
    if m is not None:
        _check_m(m, n)
        check_reachable(graph, m)
        choice = fn(graph, m, g, spectrum=sp)
    else:
        assert rate is not None  # exactly one of m and rate, checked above
        target = float(rate)
        mu = check_rate(target, g, c)
        if method == "paper":
            choice, m0 = _paper_rate(graph, target, g, c, sp)
        else:
            choice = _grow(graph, fn, mu, g, sp)
    value = sp.phi(_pin_index(choice.pins, n))
    result = Selection(
        graph=str(graph.graph.get("name") or "graph"),
        n=n,
        method=method,
        via=choice.via,
        pins=choice.pins,
        phi=value,
        rate=c * value,
        phi_sym=phi_sym(graph, choice.pins, g),
        bounds=_bounds(graph, choice.pins, g, value),
        ties=choice.ties,
        scores=choice.scores,
        score_name=choice.score_name,
        order=choice.order,
        m=len(choice.pins),
        g=float(g),
        c=float(c),
        target_rate=target,
        mu_star=mu,
        m0=m0,
    )
    log.info(
        "%s: %s pins %s, phi %.6g, rate %.4g 1/s",
        result.graph,
        method,
        result.pins,
        value,
        result.rate,
    )
    return result


# --------------------------------------------------------------------------------------------


def _paper_rate(
    G: nx.DiGraph, rate: float, g: float, c: float, sp: Spectrum
) -> tuple[Choice, int]:
    n = _size(G)
    mu = rate / c
    result, m0 = algorithm2(G, rate, g=g, c=c)
    k = len(result.pins)
    rule = _PaperScore(G).scores
    ties = [t for t in tie_sets(rule, n, k) if sp.phi(_pin_index(t, n)) >= mu * (1 - 1e-9)]
    ties = [result.pins, *(t for t in ties if t != result.pins)]
    choice = Choice(
        result.pins,
        tuple(ties),
        result.steps[-1].scores,
        "deg(P+i) - path(P+i, I-i)",
        result.order,
        "paper",
    )
    return choice, m0


def _grow(
    G: nx.DiGraph, fn: Callable[..., Choice], mu: float, g: float, sp: Spectrum
) -> Choice:
    n = _size(G)
    start = max(1, len(root_groups(G)))
    for k in range(start, n + 1):
        choice = fn(G, k, g, spectrum=sp)
        if sp.phi(_pin_index(choice.pins, n)) >= mu * (1 - 1e-9):
            return choice
    raise ParameterError(  # pragma: no cover - mu <= g is checked and m = N gives phi = g
        f"no pinning set reaches phi = {mu:g}"
    )


def _num(value: float | bool | None) -> float | bool | None:
    if isinstance(value, bool) or value is None:
        return value
    value = float(value)
    return value if math.isfinite(value) else None
