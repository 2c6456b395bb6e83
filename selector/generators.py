"""Generated communication graphs, and the one reader of a graph argument in any form.

Generated graphs (:func:`generate`, from a :class:`GraphSpec`, or ``KIND:N[,KEY=VALUE...]`` on a
command line, :func:`parse_spec`) are pure functions of their parameters and seed:
:func:`ring_graph`, :func:`path_graph`, :func:`star_graph`, :func:`small_world_graph`,
:func:`erdos_renyi_graph` and :func:`geometric_graph`. Each is built two-way (every link both
ways) and must then be connected; with ``directed=True`` each link is kept one way only: along the
DG numbers for a ring (DG N sends to DG1) and a path, out of the centre for a star, and in a
direction drawn from the seed for the random kinds.

:func:`load_graph` takes a graph as a scenario or a command line gives it: a graph, a built-in
name, a generated graph's spec, or an edge-list file (:mod:`selector.graphs`, which holds the
graphs themselves, the paper's built-ins and edge-list files).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import msgspec
import numpy as np

from selector.exceptions import GraphError
from selector.graphs import BUILTIN, MAX_DGS, builtin, from_links, read_edgelist

if TYPE_CHECKING:
    import networkx as nx

__all__ = [
    "GENERATED",
    "GraphSpec",
    "erdos_renyi_graph",
    "generate",
    "geometric_graph",
    "load_graph",
    "parse_spec",
    "path_graph",
    "ring_graph",
    "small_world_graph",
    "star_graph",
]

log = logging.getLogger(__name__)



GENERATED = ("small-world", "erdos-renyi", "ring", "path", "star", "geometric")
"""The kinds of generated graph (:class:`GraphSpec` ``kind``)."""

_Seed = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
_Prob = Annotated[float, msgspec.Meta(ge=0, le=1)]


class GraphSpec(msgspec.Struct, forbid_unknown_fields=True, kw_only=True, frozen=True):
    """A generated communication graph: ``{kind = "small-world", k = 4, p = 0.2, seed = 1}``.

    Attributes
    ----------
    kind : {"small-world", "erdos-renyi", "ring", "path", "star", "geometric"}
    k : int, optional
        small-world: each DG is joined to its ``k`` nearest DGs of the ring lattice (even,
        2 <= k < N) before rewiring.
    p : float, optional
        small-world: probability of rewiring each link; erdos-renyi: probability of each link.
    radius : float, optional
        geometric: DGs within this distance of each other are linked (the units of the bus
        coordinates; without coordinates the DGs are placed in the unit square from the seed).
    seed : int
        Seed of the random kinds (default 0): the same seed gives the same graph.
    directed : bool
        Keep each link one way only (default False: both ways).
    center : int
        star: the hub DG (default 1).
    tries : int
        small-world: rewirings tried for a connected graph before giving up (default 100).
    """

    kind: Literal["small-world", "erdos-renyi", "ring", "path", "star", "geometric"]
    k: Annotated[int, msgspec.Meta(ge=2)] | None = None
    p: _Prob | None = None
    radius: Annotated[float, msgspec.Meta(gt=0, le=1e12)] | None = None
    seed: _Seed = 0
    directed: bool = False
    center: Annotated[int, msgspec.Meta(ge=1)] = 1
    tries: Annotated[int, msgspec.Meta(ge=1, le=10_000)] = 100

    def label(self) -> str:
        """A short name: ``small-world(k=4, p=0.2, seed=1)``."""
        parts = [f"{f}={getattr(self, f)}" for f in ("k", "p", "radius")
                 if getattr(self, f) is not None]
        if self.kind in ("small-world", "erdos-renyi", "geometric"):
            parts.append(f"seed={self.seed}")
        if self.kind == "star":
            parts.append(f"center={self.center}")
        if self.directed:
            parts.append("directed")
        return f"{self.kind}({', '.join(parts)})"


def ring_graph(n: int, *, directed: bool = False) -> nx.DiGraph:
    """DG i linked to DG i + 1 and DG N to DG1 (one way: i sends to i + 1).

    Examples
    --------
    >>> sorted(ring_graph(3, directed=True).edges)
    [(1, 2), (2, 3), (3, 1)]
    >>> ring_graph(5).number_of_edges()
    10
    """
    _check_n(n, 3, "ring")
    return _oriented([(i, i % n + 1) for i in range(1, n + 1)], n, directed, None, f"ring:{n}")


def path_graph(n: int, *, directed: bool = False) -> nx.DiGraph:
    """DG i linked to DG i + 1 (one way: i sends to i + 1, a spanning tree from DG1).

    Examples
    --------
    >>> sorted(path_graph(3).edges)
    [(1, 2), (2, 1), (2, 3), (3, 2)]
    """
    _check_n(n, 2, "path")
    return _oriented([(i, i + 1) for i in range(1, n)], n, directed, None, f"path:{n}")


def star_graph(n: int, *, center: int = 1, directed: bool = False) -> nx.DiGraph:
    """DG ``center`` linked to every other DG (one way: the centre sends).

    Examples
    --------
    >>> sorted(star_graph(4, center=2, directed=True).edges)
    [(2, 1), (2, 3), (2, 4)]
    """
    _check_n(n, 2, "star")
    if not 1 <= center <= n:
        raise GraphError(f"star: center DG {center} does not exist (DGs are 1..{n})")
    links = [(center, i) for i in range(1, n + 1) if i != center]
    return _oriented(links, n, directed, None, f"star:{n}")


def small_world_graph(
    n: int, k: int, p: float, *, seed: int = 0, directed: bool = False, tries: int = 100
) -> nx.DiGraph:
    """A connected Watts-Strogatz graph: a ring lattice of ``k`` neighbours, each link rewired
    with probability ``p`` (:func:`networkx.connected_watts_strogatz_graph`, at most ``tries``
    draws).

    Raises
    ------
    GraphError
        ``k`` odd or not in 2..N-1, or no connected draw in ``tries``.

    Examples
    --------
    >>> import networkx as nx
    >>> G = small_world_graph(20, 4, 0.2, seed=1)
    >>> G.number_of_edges(), nx.is_strongly_connected(G)
    (80, True)
    >>> sorted(G.edges) == sorted(small_world_graph(20, 4, 0.2, seed=1).edges)
    True
    """
    _check_n(n, 3, "small-world")
    if k % 2 or not 2 <= k < n:
        raise GraphError(f"small-world: k = {k} must be even and in 2..{n - 1} for {n} DGs")
    import networkx as nx

    try:
        und = nx.connected_watts_strogatz_graph(n, k, p, tries=tries, seed=seed)
    except nx.NetworkXError:
        raise GraphError(
            f"small-world: no connected graph with n={n}, k={k}, p={p} in {tries} tries from "
            f"seed {seed}; lower p or raise k"
        ) from None
    return _oriented([(a + 1, b + 1) for a, b in und.edges], n, directed, seed,
                     f"small-world:{n}")


def erdos_renyi_graph(
    n: int, p: float, *, seed: int = 0, directed: bool = False
) -> nx.DiGraph:
    """Each pair of DGs linked with probability ``p`` (:func:`networkx.gnp_random_graph`).

    Raises
    ------
    GraphError
        The draw is not connected (the message says how to get one).

    Examples
    --------
    >>> erdos_renyi_graph(10, 1.0).number_of_edges()
    90
    >>> erdos_renyi_graph(10, 0.05, seed=3)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    selector.exceptions.GraphError: erdos-renyi: the graph with n=10, p=0.05, seed=3 is not \
connected (... parts); raise p or pick another seed
    """
    import networkx as nx

    _check_n(n, 2, "erdos-renyi")
    und = nx.gnp_random_graph(n, p, seed=seed)
    _connected(und, f"erdos-renyi: the graph with n={n}, p={p}, seed={seed}", "raise p")
    return _oriented([(a + 1, b + 1) for a, b in und.edges], n, directed, seed,
                     f"erdos-renyi:{n}")


def geometric_graph(
    n: int,
    radius: float,
    *,
    pos: Sequence[tuple[float, float]] | None = None,
    seed: int = 0,
    directed: bool = False,
) -> nx.DiGraph:
    """DGs within ``radius`` of each other linked (:func:`networkx.random_geometric_graph`).

    Parameters
    ----------
    n : int
        Number of DGs.
    radius : float
        Largest distance of a link, in the units of ``pos``.
    pos : sequence of (x, y), optional
        Position of DG1..DGN (its bus's coordinates); default: drawn in the unit square from
        ``seed``.
    seed : int
        Seed of the positions (when not given) and of the directions (``directed``).
    directed : bool
        One way per link, in a direction drawn from ``seed``.

    Examples
    --------
    >>> sorted(geometric_graph(3, 1.5, pos=[(0, 0), (1, 0), (2, 0)]).edges)
    [(1, 2), (2, 1), (2, 3), (3, 2)]
    """
    _check_n(n, 2, "geometric")
    if pos is not None and len(pos) != n:
        raise GraphError(f"geometric: {len(pos)} positions for {n} DGs")
    where = None if pos is None else {i: tuple(map(float, xy)) for i, xy in enumerate(pos)}
    import networkx as nx

    und = nx.random_geometric_graph(n, radius, pos=where, seed=seed)
    _connected(und, f"geometric: the graph with n={n}, radius={radius}, seed={seed}",
               "raise the radius")
    return _oriented([(a + 1, b + 1) for a, b in und.edges], n, directed, seed,
                     f"geometric:{n}")


def generate(
    spec: GraphSpec, n: int, pos: Sequence[tuple[float, float]] | None = None
) -> nx.DiGraph:
    """The graph ``spec`` describes on DGs 1..``n`` (``pos``: DG positions, for geometric).

    ``G.graph["name"]`` is ``spec.label()``.

    Raises
    ------
    GraphError
        A parameter the kind needs is missing or impossible, or the draw is not connected.

    Examples
    --------
    >>> generate(GraphSpec(kind="star", directed=True), 4).graph["name"]
    'star(center=1, directed)'
    >>> generate(GraphSpec(kind="small-world", p=0.2), 10)
    Traceback (most recent call last):
    ...
    selector.exceptions.GraphError: small-world needs k (even, 2..N-1) and p (0..1)
    """
    s = spec
    if s.kind == "small-world":
        if s.k is None or s.p is None:
            raise GraphError("small-world needs k (even, 2..N-1) and p (0..1)")
        G = small_world_graph(n, s.k, s.p, seed=s.seed, directed=s.directed, tries=s.tries)
    elif s.kind == "erdos-renyi":
        if s.p is None:
            raise GraphError("erdos-renyi needs p (0..1), the probability of each link")
        G = erdos_renyi_graph(n, s.p, seed=s.seed, directed=s.directed)
    elif s.kind == "geometric":
        if s.radius is None:
            raise GraphError("geometric needs radius (the longest link)")
        G = geometric_graph(n, s.radius, pos=pos, seed=s.seed, directed=s.directed)
    elif s.kind == "star":
        G = star_graph(n, center=s.center, directed=s.directed)
    else:
        G = (ring_graph if s.kind == "ring" else path_graph)(n, directed=s.directed)
    G.graph["name"] = s.label()
    return G


def parse_spec(text: str) -> tuple[GraphSpec, int] | None:
    """A generated graph written on a command line, ``KIND:N[,KEY=VALUE...]``; None if ``text``
    does not start with a kind of :data:`GENERATED` and a colon.

    Examples
    --------
    >>> spec, n = parse_spec("small-world:20,k=4,p=0.2,seed=1")
    >>> n, spec.label()
    (20, 'small-world(k=4, p=0.2, seed=1)')
    >>> parse_spec("ring:10,directed=true")[0].directed, parse_spec("graph.txt")
    (True, None)
    >>> parse_spec("ring:10,q=1")
    Traceback (most recent call last):
    ...
    selector.exceptions.GraphError: ring:10,q=1: Object contains unknown field `q`
    """
    kind, sep, rest = text.partition(":")
    if not sep or kind not in GENERATED:
        return None
    count, *pairs = rest.split(",")
    if not count.strip().isdigit():
        raise GraphError(f"{text}: expected {kind}:N[,KEY=VALUE...] with N the number of DGs")
    fields: dict[str, object] = {"kind": kind}
    for pair in pairs:
        key, eq, value = pair.partition("=")
        if not eq:
            raise GraphError(f"{text}: {pair!r} is not KEY=VALUE")
        fields[key.strip()] = _value(value.strip())
    try:
        spec = msgspec.convert(fields, GraphSpec)
    except msgspec.ValidationError as exc:
        raise GraphError(f"{text}: {exc}") from None
    return spec, int(count)


def _value(text: str) -> object:
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _check_n(n: int, low: int, kind: str) -> None:
    if not low <= n <= MAX_DGS:
        raise GraphError(f"{kind}: {n} DGs; expected {low}..{MAX_DGS}")


def _connected(und: nx.Graph, what: str, hint: str) -> None:
    import networkx as nx

    parts = nx.number_connected_components(und)
    if parts > 1:
        raise GraphError(f"{what} is not connected ({parts} parts); {hint} or pick another seed")


def _oriented(
    links: Iterable[tuple[int, int]], n: int, directed: bool, seed: int | None, name: str
) -> nx.DiGraph:
    """Links both ways, or one way: as given (``seed`` None) or flipped at random."""
    pairs = sorted((min(a, b), max(a, b)) if seed is not None else (a, b) for a, b in links)
    if not directed:
        return from_links([*pairs, *((b, a) for a, b in pairs)], n, name=name)
    if seed is not None:
        flip = np.random.default_rng([seed, 1]).random(len(pairs)) < 0.5
        pairs = [(b, a) if f else (a, b) for (a, b), f in zip(pairs, flip, strict=True)]
    return from_links(pairs, n, name=name)


def load_graph(spec: str | os.PathLike[str] | nx.DiGraph) -> nx.DiGraph:
    """Return a graph given as a graph, a built-in name, or an edge-list file.

    A string that is a built-in name ("ring5", "bidram4") is the built-in even if a file of that
    name exists, and one of the form ``KIND:N[,KEY=VALUE...]`` (:func:`parse_spec`) a generated
    graph; anything else is read as a file.

    Examples
    --------
    >>> load_graph("bidram4").graph["name"]
    'bidram4'
    >>> load_graph("star:5").graph["name"]
    'star(center=1)'
    """
    import networkx as nx

    if isinstance(spec, nx.DiGraph):
        return spec
    if isinstance(spec, str) and spec in BUILTIN:
        return builtin(spec)
    generated = parse_spec(spec) if isinstance(spec, str) else None
    if generated is not None:
        return generate(*generated)
    file = Path(spec)
    if not file.exists():
        known = ", ".join(sorted(BUILTIN))
        raise GraphError(f"{file}: no such file and not a built-in graph ({known})")
    return read_edgelist(file)
