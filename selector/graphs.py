"""Communication graphs: the paper's built-ins, edge-list files, generated graphs, adjacency and
Laplacian.

Generated graphs (:func:`generate`, from a :class:`GraphSpec`) are pure functions of their
parameters and seed: :func:`ring_graph`, :func:`path_graph`, :func:`star_graph`,
:func:`small_world_graph`, :func:`erdos_renyi_graph` and :func:`geometric_graph`. Each is built
two-way (every link both ways) and must then be connected; with ``directed=True`` each link is
kept one way only: along the DG numbers for a ring (DG N sends to DG1) and a path, out of the
centre for a star, and in a direction drawn from the seed for the random kinds.

A communication graph is a :class:`networkx.DiGraph` whose nodes are the DG numbers 1..N. An edge
``(j, i)`` means DG *j* sends to DG *i*, i.e. ``a_ij = 1`` in the paper's adjacency matrix
(Section II-B, eq. (4)). Edge attributes are ignored: links are unweighted.

References
----------
.. [1] M. Talebi, S. Manaffam, A. K. Jain, A. Behal, "Intelligent Pinning Based Cooperative
   Secondary Control of Distributed Generators for Microgrid in Islanding Operation Mode",
   arXiv:1608.08465, Sections II-B (eqs. (4), (Laplacian)) and V (Figs. 4b, 5b).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal, overload

import msgspec
import networkx as nx
import numpy as np

from selector.exceptions import GraphError, NoSpanningTreeError

if TYPE_CHECKING:  # scipy only for the sparse forms: a small graph's command pays nothing for it
    import scipy.sparse as sp

__all__ = [
    "BUILTIN",
    "GENERATED",
    "MAX_DGS",
    "GraphSpec",
    "adjacency",
    "builtin",
    "check_reachable",
    "erdos_renyi_graph",
    "from_links",
    "generate",
    "geometric_graph",
    "laplacian",
    "load_graph",
    "out_degrees",
    "parse_edgelist",
    "parse_spec",
    "path_graph",
    "reachable_from",
    "read_edgelist",
    "ring_graph",
    "root_groups",
    "small_world_graph",
    "star_graph",
]

log = logging.getLogger(__name__)

#: Largest DG number an edge-list file may use (a typo like ``1 1000000000`` must not allocate).
MAX_DGS = 100_000

#: The paper's communication graphs as ``(FROM, TO)`` links, reconstructed from its text.
BUILTIN: dict[str, tuple[tuple[int, int], ...]] = {
    # 5-bus (Fig. 5b): DG1<->DG2<->DG3<->DG4, plus DG1->DG5 and DG4->DG5; DG5 sends nothing.
    "ring5": ((1, 2), (2, 1), (2, 3), (3, 2), (3, 4), (4, 3), (1, 5), (4, 5)),
    # 4-bus of Bidram et al. (Fig. 4b): DG1<->DG2, DG2->DG3, DG3->DG4; DG4 sends nothing.
    "bidram4": ((1, 2), (2, 1), (2, 3), (3, 4)),
}


def builtin(name: str) -> nx.DiGraph:
    """Return one of the paper's communication graphs.

    Parameters
    ----------
    name : {"ring5", "bidram4"}
        ``ring5``: the 5-bus system of Section V, links DG1<->DG2<->DG3<->DG4 both ways plus
        DG1->DG5 and DG4->DG5. ``bidram4``: the 4-bus system of Case 3, DG1<->DG2, DG2->DG3,
        DG3->DG4.

    Returns
    -------
    networkx.DiGraph
        Nodes 1..N, edge ``(j, i)`` when DG *j* sends to DG *i*; ``G.graph["name"]`` is *name*.

    Raises
    ------
    GraphError
        If *name* is not a built-in graph.

    References
    ----------
    Talebi et al., Section V, Figs. 4b and 5b; Case 1 and Case 3 reproduce from these links.

    Examples
    --------
    >>> G = builtin("ring5")
    >>> sorted(G.successors(4))
    [3, 5]
    >>> builtin("bidram4").number_of_edges()
    4
    """
    try:
        links = BUILTIN[name]
    except KeyError:
        known = ", ".join(sorted(BUILTIN))
        raise GraphError(f"unknown built-in graph {name!r} (known: {known})") from None
    n = max(max(link) for link in links)
    return from_links(links, n, name=name)


def from_links(links: Iterable[tuple[int, int]], n: int, *, name: str = "") -> nx.DiGraph:
    """Build a communication graph on DGs 1..*n* from ``(FROM, TO)`` links.

    Parameters
    ----------
    links : iterable of (int, int)
        ``(j, i)``: DG *j* sends to DG *i*. Repeated links count once.
    n : int
        Number of DGs; DGs without links are kept as isolated nodes.
    name : str, optional
        Stored as ``G.graph["name"]``.

    Returns
    -------
    networkx.DiGraph

    Raises
    ------
    GraphError
        If a DG number is outside 1..*n* or a link is a self-loop.

    Examples
    --------
    >>> G = from_links([(1, 2), (2, 3)], 4)
    >>> sorted(G.nodes), G.number_of_edges()
    ([1, 2, 3, 4], 2)
    """
    G = nx.DiGraph(name=name)
    G.add_nodes_from(range(1, n + 1))
    for j, i in links:
        for dg in (j, i):
            if not 1 <= dg <= n:
                raise GraphError(f"link {j} -> {i}: DG {dg} out of range 1..{n}")
        if i == j:
            raise GraphError(f"link {j} -> {i}: a DG cannot send to itself")
        G.add_edge(j, i)
    return G


def parse_edgelist(text: str, *, source: str = "<text>", n: int | None = None) -> nx.DiGraph:
    """Parse edge-list text, one ``FROM TO`` link per line.

    DGs are numbered from 1; ``#`` starts a comment (whole line or the rest of a line); blank
    lines are ignored; an undirected (two-way) link is written as two lines. The number of DGs is
    *n* if given, else the largest DG number that appears.

    Parameters
    ----------
    text : str
        The file contents.
    source : str, optional
        Name used in error messages (the file path).
    n : int, optional
        Number of DGs; a DG number above *n* is an error.

    Returns
    -------
    networkx.DiGraph
        ``G.graph["name"]`` is *source*.

    Raises
    ------
    GraphError
        Naming ``source:line`` and the problem: not two fields, not integers, a DG number out of
        range, a self-loop, or no link at all.

    Examples
    --------
    >>> G = parse_edgelist("# ring\\n1 2\\n2 1  # back\\n2 3\\n")
    >>> sorted(G.edges)
    [(1, 2), (2, 1), (2, 3)]
    >>> parse_edgelist("1 x\\n", source="g.txt")
    Traceback (most recent call last):
    ...
    selector.exceptions.GraphError: g.txt:1: malformed link '1 x': expected two DG numbers FROM TO
    """
    limit = MAX_DGS if n is None else n
    links: list[tuple[int, int]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        links.append(_parse_link(line, f"{source}:{lineno}", limit))
    if not links:
        raise GraphError(f"{source}: no links (expected lines 'FROM TO', DGs numbered from 1)")
    size = n if n is not None else max(max(link) for link in links)
    return from_links(links, size, name=source)


_EDGELIST_MAX = 16 * 1024 * 1024
"""Largest edge-list file read, bytes (a 1,000-DG complete graph is about 8 MB)."""


def read_edgelist(path: str | os.PathLike[str], *, n: int | None = None) -> nx.DiGraph:
    """Read a communication graph from an edge-list file (see :func:`parse_edgelist`).

    Parameters
    ----------
    path : str or path-like
        The file; one ``FROM TO`` link per line, DGs from 1, ``#`` comments.
    n : int, optional
        Number of DGs (default: the largest DG number in the file).

    Returns
    -------
    networkx.DiGraph

    Raises
    ------
    GraphError
        If the file is missing or unreadable, or a line is malformed (message ``path:line: ...``).

    Examples
    --------
    >>> import pathlib, tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     f = pathlib.Path(tmp, "g.txt")
    ...     _ = f.write_text("1 2\\n2 1\\n")
    ...     sorted(read_edgelist(f).edges)
    [(1, 2), (2, 1)]
    """
    file = Path(path)
    try:
        if file.exists() and not file.is_file():  # /dev/zero, a fifo: never read
            raise GraphError(f"{file}: not a regular file")
        with file.open("rb") as fh:
            data = fh.read(_EDGELIST_MAX + 1)
        if len(data) > _EDGELIST_MAX:
            raise GraphError(f"{file}: more than {_EDGELIST_MAX} bytes: not an edge list")
        text = data.decode("utf-8")
    except FileNotFoundError:
        raise GraphError(f"{file}: no such file") from None
    except UnicodeDecodeError:
        raise GraphError(f"{file}: not a text file") from None
    except OSError as exc:
        raise GraphError(f"{file}: cannot read: {exc.strerror or exc}") from None
    return parse_edgelist(text, source=str(file), n=n)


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


# ------------------------------------------------------------------------ generated graphs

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
    >>> G = small_world_graph(20, 4, 0.2, seed=1)
    >>> G.number_of_edges(), nx.is_strongly_connected(G)
    (80, True)
    >>> sorted(G.edges) == sorted(small_world_graph(20, 4, 0.2, seed=1).edges)
    True
    """
    _check_n(n, 3, "small-world")
    if k % 2 or not 2 <= k < n:
        raise GraphError(f"small-world: k = {k} must be even and in 2..{n - 1} for {n} DGs")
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


@overload
def adjacency(G: nx.DiGraph, *, sparse: Literal[False] = ...) -> np.ndarray: ...
@overload
def adjacency(G: nx.DiGraph, *, sparse: Literal[True]) -> sp.csr_array: ...
@overload
def adjacency(G: nx.DiGraph, *, sparse: bool) -> np.ndarray | sp.csr_array: ...
def adjacency(G: nx.DiGraph, *, sparse: bool = False) -> np.ndarray | sp.csr_array:
    """Adjacency matrix A with ``A[i-1, j-1] = 1`` when DG *j* sends to DG *i*.

    Parameters
    ----------
    G : networkx.DiGraph
        Communication graph on DGs 1..N.
    sparse : bool, optional
        Return a :class:`scipy.sparse.csr_array` instead of a dense array.

    Returns
    -------
    numpy.ndarray or scipy.sparse.csr_array
        N x N, entries 0/1; row *i* lists the DGs that DG *i* hears from.

    References
    ----------
    Talebi et al., Section II-B, below eq. (4): "a_ij = 1 indicates a connection from j-th DG to
    i-th DG".

    Examples
    --------
    >>> adjacency(builtin("bidram4")).astype(int)
    array([[0, 1, 0, 0],
           [1, 0, 0, 0],
           [0, 1, 0, 0],
           [0, 0, 1, 0]])
    """
    n = _size(G)
    rows, cols = _edge_index(G)
    if not sparse:  # a DiGraph has each link once: the same 0/1 entries as the sparse form
        A = np.zeros((n, n))
        A[rows, cols] = 1.0
        return A
    import scipy.sparse as sp

    return sp.csr_array((np.ones(len(rows)), (rows, cols)), shape=(n, n))


@overload
def laplacian(G: nx.DiGraph, *, sparse: Literal[False] = ...) -> np.ndarray: ...
@overload
def laplacian(G: nx.DiGraph, *, sparse: Literal[True]) -> sp.csr_array: ...
@overload
def laplacian(G: nx.DiGraph, *, sparse: bool) -> np.ndarray | sp.csr_array: ...
def laplacian(G: nx.DiGraph, *, sparse: bool = False) -> np.ndarray | sp.csr_array:
    """Graph Laplacian L of eq. (Laplacian): ``l_ij = -a_ij`` (i != j), ``l_ii = sum_j a_ij``.

    Row *i* sums the links *into* DG *i* (its in-degree), so ``L @ 1 = 0``.

    Parameters
    ----------
    G : networkx.DiGraph
        Communication graph on DGs 1..N.
    sparse : bool, optional
        Return a :class:`scipy.sparse.csr_array`.

    Returns
    -------
    numpy.ndarray or scipy.sparse.csr_array

    References
    ----------
    Talebi et al., Section II-B, eq. (Laplacian).

    Examples
    --------
    >>> laplacian(builtin("bidram4")).astype(int)
    array([[ 1, -1,  0,  0],
           [-1,  1,  0,  0],
           [ 0, -1,  1,  0],
           [ 0,  0, -1,  1]])
    """
    if not sparse:
        A = adjacency(G)
        return np.diag(A.sum(axis=1)) - A
    import scipy.sparse as sp

    As = adjacency(G, sparse=True)
    d = np.asarray(As.sum(axis=1)).ravel()
    return (sp.diags_array(d) - As).tocsr()


def out_degrees(G: nx.DiGraph) -> np.ndarray:
    """Out-degree of every DG (the number of DGs it sends to), indexed from 0 for DG1.

    Examples
    --------
    >>> out_degrees(builtin("ring5")).tolist()
    [2, 2, 2, 2, 0]
    """
    n = _size(G)
    return np.array([G.out_degree(k) for k in range(1, n + 1)], dtype=int)


def reachable_from(G: nx.DiGraph, pins: Iterable[int]) -> set[int]:
    """DGs reached from *pins* along the links (the pins included).

    Examples
    --------
    >>> sorted(reachable_from(builtin("bidram4"), [3]))
    [3, 4]
    """
    seen: set[int] = set()
    for p in pins:
        if p not in seen:
            seen.add(p)
            seen.update(nx.descendants(G, p))
    return seen


def root_groups(G: nx.DiGraph) -> list[tuple[int, ...]]:
    """Groups of DGs that hear from no DG outside their group (source strongly connected parts).

    Every pinning set that reaches all DGs holds at least one DG of each group; the graph has a
    directed spanning tree exactly when there is one group, and then any DG of it may lead.

    Returns
    -------
    list of tuple of int
        Each group sorted, the groups ordered by their lowest DG.

    Examples
    --------
    >>> root_groups(builtin("ring5"))
    [(1, 2, 3, 4)]
    >>> root_groups(builtin("bidram4"))
    [(1, 2)]
    """
    cond = nx.condensation(G)
    groups = [tuple(sorted(cond.nodes[c]["members"])) for c in cond.nodes if cond.in_degree(c) == 0]
    return sorted(groups)


def check_reachable(G: nx.DiGraph, m: int) -> None:
    """Raise :class:`NoSpanningTreeError` if no *m* pins can reach every DG.

    With one root group (a directed spanning tree) any *m* >= 1 passes. Otherwise at least one pin
    per root group is needed; the message names the DGs that the best-reaching group misses.

    Examples
    --------
    >>> check_reachable(from_links([(1, 2), (2, 1), (3, 4)], 4, name="two"), 1)
    Traceback (most recent call last):
    ...
    selector.exceptions.NoSpanningTreeError: two: no directed spanning tree: DGs 3, 4 cannot be \
reached from DGs 1, 2; 2 pins needed, one in each of {1, 2}, {3}
    """
    groups = root_groups(G)
    if len(groups) <= m:
        return
    reach = [reachable_from(G, grp) for grp in groups]
    best = max(range(len(groups)), key=lambda k: (len(reach[k]), -k))
    missed = sorted(set(G.nodes) - reach[best])
    name = G.graph.get("name") or "graph"
    need = ", ".join("{" + ", ".join(map(str, grp)) + "}" for grp in groups)
    raise NoSpanningTreeError(
        f"{name}: no directed spanning tree: {_dgs(missed)} cannot be reached from "
        f"{_dgs(groups[best])}; {len(groups)} pins needed, one in each of {need}"
    )


# --------------------------------------------------------------------------------------------


def _parse_link(line: str, where: str, limit: int) -> tuple[int, int]:
    fields = line.split()
    if len(fields) != 2:
        raise GraphError(f"{where}: malformed link {line!r}: expected two DG numbers FROM TO")
    try:
        j, i = int(fields[0]), int(fields[1])
    except ValueError:
        raise GraphError(
            f"{where}: malformed link {line!r}: expected two DG numbers FROM TO"
        ) from None
    for dg in (j, i):
        if dg < 1:
            raise GraphError(f"{where}: DG {dg} out of range in link {line!r}: DGs count from 1")
        if dg > limit:
            raise GraphError(f"{where}: DG {dg} out of range 1..{limit} in link {line!r}")
    if i == j:
        raise GraphError(f"{where}: link {line!r}: a DG cannot send to itself")
    return j, i


def _size(G: nx.DiGraph) -> int:
    """Number of DGs, checking the nodes are exactly 1..N."""
    n = G.number_of_nodes()
    if n == 0:
        raise GraphError("the graph has no DGs")
    if set(G.nodes) != set(range(1, n + 1)):
        bad = sorted(set(G.nodes) - set(range(1, n + 1)), key=str)[:3]
        raise GraphError(f"DGs must be numbered 1..{n}; found {', '.join(map(repr, bad))}")
    return n


def _edge_index(G: nx.DiGraph) -> tuple[np.ndarray, np.ndarray]:
    """Row (receiver) and column (sender) 0-based indices of every link, self-loops dropped."""
    pairs = [(i - 1, j - 1) for j, i in G.edges if i != j]
    if not pairs:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    rows, cols = zip(*pairs, strict=True)
    return np.asarray(rows, dtype=int), np.asarray(cols, dtype=int)


def _dgs(dgs: Iterable[int]) -> str:
    """``DG3`` or ``DGs 3, 4`` (long lists shortened)."""
    items = list(dgs)
    if len(items) == 1:
        return f"DG{items[0]}"
    text = ", ".join(map(str, items[:20]))
    return "DGs " + text + (f", ... ({len(items)} in all)" if len(items) > 20 else "")
