"""Communication graphs: the paper's built-ins, edge-list files, adjacency and Laplacian, and
the reach of a pinning set.

Generated graphs (``ring:N``, ``small-world:N,k=4,p=0.2`` ...) and reading a graph argument of
any form (:func:`selector.generators.load_graph`) are in :mod:`selector.generators`.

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
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Literal, overload

import numpy as np

from selector.exceptions import GraphError, NoSpanningTreeError

if TYPE_CHECKING:  # scipy only for the sparse forms: a small graph's command pays nothing for it
    import networkx as nx  # imported where a graph is built or analysed, not for its links
    import scipy.sparse as sp

__all__ = [
    "BUILTIN",
    "MAX_DGS",
    "adjacency",
    "builtin",
    "builtin_links",
    "check_reachable",
    "from_links",
    "laplacian",
    "link_list",
    "out_degrees",
    "parse_edgelist",
    "parse_links",
    "reachable_from",
    "reached_by",
    "read_edgelist",
    "read_links",
    "root_groups",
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
    return from_links(*builtin_links(name), name=name)


def builtin_links(name: str) -> tuple[tuple[tuple[int, int], ...], int]:
    """The links of :func:`builtin`'s graph ``name`` (in :func:`link_list`'s order) and its
    number of DGs, without building the graph (nor importing networkx).

    >>> builtin_links("bidram4")
    (((1, 2), (2, 1), (2, 3), (3, 4)), 4)
    """
    try:
        links = BUILTIN[name]
    except KeyError:
        known = ", ".join(sorted(BUILTIN))
        raise GraphError(f"unknown built-in graph {name!r} (known: {known})") from None
    n = max(max(link) for link in links)
    return link_list(links, n), n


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
    import networkx as nx

    G = nx.DiGraph(name=name)
    G.add_nodes_from(range(1, n + 1))
    G.add_edges_from(link_list(links, n))
    return G


def link_list(links: Iterable[tuple[int, int]], n: int) -> tuple[tuple[int, int], ...]:
    """The links of :func:`from_links`'s graph, checked as it checks them, in the order its
    ``edges`` lists them (by sending DG, each DG's in the order given; repeats once), without
    building the graph.

    >>> link_list([(2, 1), (1, 3), (2, 1), (1, 2)], 3)
    ((1, 3), (1, 2), (2, 1))
    """
    seen: dict[tuple[int, int], None] = {}
    for j, i in links:
        for dg in (j, i):
            if not 1 <= dg <= n:
                raise GraphError(f"link {j} -> {i}: DG {dg} out of range 1..{n}")
        if i == j:
            raise GraphError(f"link {j} -> {i}: a DG cannot send to itself")
        seen[(int(j), int(i))] = None
    return tuple(sorted(seen, key=lambda link: link[0]))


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
    return from_links(*parse_links(text, source=source, n=n), name=source)


def parse_links(text: str, *, source: str = "<text>", n: int | None = None
                ) -> tuple[tuple[tuple[int, int], ...], int]:  # fmt: skip
    """The links of :func:`parse_edgelist`'s graph (in :func:`link_list`'s order) and its
    number of DGs, checked as it checks them, without building the graph.

    >>> parse_links("1 2\\n2 1\\n")
    (((1, 2), (2, 1)), 2)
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
    return link_list(links, size), size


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
    return from_links(*read_links(path, n=n), name=str(Path(path)))


def read_links(path: str | os.PathLike[str], *, n: int | None = None
               ) -> tuple[tuple[tuple[int, int], ...], int]:  # fmt: skip
    """The links of :func:`read_edgelist`'s graph and its number of DGs, read and checked as
    it reads and checks them (:func:`parse_links`), without building the graph."""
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
    return parse_links(text, source=str(file), n=n)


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
    import networkx as nx

    seen: set[int] = set()
    for p in pins:
        if p not in seen:
            seen.add(p)
            seen.update(nx.descendants(G, p))
    return seen


def reached_by(links: Iterable[tuple[int, int]], pins: Iterable[int]) -> set[int]:
    """DGs reached from *pins* along ``links`` (``(j, i)``: DG j sends to DG i; the pins
    included): :func:`reachable_from` of their graph, without building it.

    >>> sorted(reached_by(BUILTIN["bidram4"], [3]))
    [3, 4]
    """
    out: dict[int, list[int]] = {}
    for j, i in links:
        out.setdefault(j, []).append(i)
    seen = set(pins)
    todo = list(seen)
    while todo:
        for i in out.get(todo.pop(), ()):
            if i not in seen:
                seen.add(i)
                todo.append(i)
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
    import networkx as nx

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
