"""Algebraic laws of the selector on random graphs (hypothesis), and the large-graph engine.

A random digraph with a directed spanning tree:   a random undirected connected graph:

    root --> a --> b            (tree links,            1 --- 2 --- 3
      \\       ^                  then random extras)          \\   /
       `--> c -'                                                4
"""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import selector
from selector import methods
from selector._engine import Spectrum
from selector.bounds import corrected_bounds
from selector.graphs import from_links, parse_edgelist, root_groups
from selector.spectral import DENSE_MAX, phi, phi_sym, pinned_matrix

TOL = 1e-9


@st.composite
def digraphs(draw, min_n=3, max_n=8):
    """Random digraph on 1..n containing a directed spanning tree (rooted at a random DG)."""
    n = draw(st.integers(min_n, max_n))
    order = draw(st.permutations(range(1, n + 1)))
    links = set()
    for k in range(1, n):
        parent = order[draw(st.integers(0, k - 1))]
        links.add((parent, order[k]))
    pairs = [(j, i) for j in range(1, n + 1) for i in range(1, n + 1) if i != j]
    extra = draw(st.lists(st.sampled_from(pairs), max_size=2 * n))
    links.update(extra)
    return from_links(sorted(links), n, name="random")


@st.composite
def undirected(draw, min_n=2, max_n=8):
    """Random connected graph with every link both ways."""
    G = draw(digraphs(min_n, max_n))
    return from_links(sorted({*G.edges, *((i, j) for j, i in G.edges)}), len(G), name="und")


@st.composite
def graph_and_m(draw):
    G = draw(digraphs())
    m = draw(st.integers(1, min(3, len(G))))
    return G, m


@settings(max_examples=40, deadline=None)
@given(graph_and_m())
def test_exact_never_beaten(case):
    G, m = case
    best = phi(G, methods.exact(G, m).pins)
    for name, fn in methods.METHODS.items():
        pins = fn(G, m).pins
        assert phi(G, pins) <= best * (1 + TOL) + TOL, name


@settings(max_examples=40, deadline=None)
@given(graph_and_m())
def test_greedy_and_leftvec_return_m_distinct_dgs(case):
    G, m = case
    for fn in (methods.greedy, methods.leftvec, methods.swap, methods.paper, methods.degree):
        pins = fn(G, m).pins
        assert len(set(pins)) == m
        assert list(pins) == sorted(pins)
        assert all(1 <= p <= len(G) for p in pins)


@settings(max_examples=60, deadline=None)
@given(digraphs(), st.data())
def test_phi_monotone_in_pinning_set(G, data):
    n = len(G)
    small = data.draw(st.sets(st.integers(1, n), max_size=n))
    more = data.draw(st.sets(st.integers(1, n), max_size=n))
    assert phi(G, small) <= phi(G, small | more) + TOL


@settings(max_examples=40, deadline=None)
@given(digraphs(), st.data())
def test_phi_is_min_real_eigenvalue_and_above_phi_sym(G, data):
    pins = data.draw(st.sets(st.integers(1, len(G)), min_size=1))
    vals = np.linalg.eigvals(pinned_matrix(G, pins))
    value = phi(G, pins)
    assert value == pytest.approx(max(vals.real.min(), 0.0), abs=1e-7)
    assert phi_sym(G, pins) <= value + 1e-9
    assert value <= 0.2 + TOL  # phi <= g: pinning everything gives exactly g


@settings(max_examples=60, deadline=None)
@given(undirected(), st.data())
def test_corrected_bounds_hold_on_undirected_graphs(G, data):
    pins = sorted(data.draw(st.sets(st.integers(1, len(G)), min_size=1, max_size=len(G) - 1)))
    g = data.draw(st.sampled_from([0.05, 0.2, 1.0, 5.0]))
    lo, up = corrected_bounds(G, pins, g)
    value = phi(G, pins, g)
    assert value <= up * (1 + TOL) + TOL
    assert lo <= value * (1 + TOL) + TOL
    b = selector.select(G, m=len(pins), g=g, method="degree").bounds
    assert b["corrected_upper_holds"] and b["corrected_lower_holds"]
    assert b["undirected"]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 9), st.integers(1, 9)), min_size=1, max_size=20))
def test_edgelist_round_trip(links):
    links = [(j, i) for j, i in links if i != j]
    if not links:
        return
    text = "# generated\n" + "".join(f"{j} {i}  # link\n" for j, i in links)
    G = parse_edgelist(text)
    assert set(G.edges) == set(links)
    assert len(G) == max(max(link) for link in links)


# -- the large-graph engine (sparse blocks, Woodbury updates) -----------------------------------


@pytest.fixture(scope="module")
def big():
    """A 150-DG digraph with a spanning tree: sparse path of the engine (N > DENSE_MAX)."""
    rng = np.random.default_rng(7)
    n = 150
    links = {(int(rng.integers(1, k)), k) for k in range(2, n + 1)}  # tree rooted at DG1
    links |= {(k, k - 1) for k in range(2, n + 1)}  # back links: one big strong block
    while len(links) < 4 * n:
        j, i = (int(x) for x in rng.integers(1, n + 1, size=2))
        if i != j:
            links.add((j, i))
    G = from_links(sorted(links), n, name="big")
    assert n > DENSE_MAX and len(root_groups(G)) == 1
    return G


def test_sparse_engine_matches_dense(big):
    sp = Spectrum(big, 0.2)
    pin_sets = [(0,), (0, 5), (3, 40, 77), (3, 40, 78), (10, 20, 30, 40, 50), (1, 2, 3, 4, 5, 6)]
    for pins in pin_sets:  # all but the first served from one factorisation by Woodbury
        dense = np.linalg.eigvals(pinned_matrix(big, [p + 1 for p in pins])).real.min()
        assert sp.phi(pins) == pytest.approx(dense, rel=1e-8)


def test_sparse_engine_perron_vectors(big):
    sp = Spectrum(big, 0.2)
    b = sp.critical((0, 9))[0]
    tau, w, v = sp.block_perron(b, sp.pins_in(b, (0, 9)))
    idx = sp.blocks[b]
    M = pinned_matrix(big, [1, 10])[np.ix_(idx, idx)]
    np.testing.assert_allclose(M @ v, tau * v, atol=1e-8 * np.abs(v).max())
    np.testing.assert_allclose(w @ M, tau * w, atol=1e-8 * np.abs(w).max())


def test_large_methods_agree_with_greedy(big):
    swap = methods.swap(big, 3)
    greedy = methods.greedy(big, 3)
    assert phi(big, swap.pins) >= phi(big, greedy.pins) * (1 - 1e-9)
    assert selector.select(big, m=3).via == "swap"


def test_condensation_blocks():
    # two strong blocks {1,2} -> {3,4}: phi is the smaller block eigenvalue
    G = from_links([(1, 2), (2, 1), (2, 3), (3, 4), (4, 3)], 4)
    sp = Spectrum(G, 0.2)
    assert len(sp.blocks) == 2
    for pins in itertools.chain.from_iterable(itertools.combinations(range(4), k) for k in (1, 2)):
        dense = max(np.linalg.eigvals(pinned_matrix(G, [p + 1 for p in pins])).real.min(), 0.0)
        assert sp.phi(pins) == pytest.approx(dense, abs=1e-12)


def test_several_root_groups_need_a_pin_each():
    G = from_links([(1, 2), (3, 4), (3, 2)], 4, name="two roots")
    with pytest.raises(selector.NoSpanningTreeError, match="DG1 cannot be reached from DG3"):
        selector.select(G, m=1)
    for name in ("greedy", "leftvec", "swap", "best", "exact"):
        sel = selector.select(G, m=2, method=name)
        assert sel.pins == (1, 3), name
        assert sel.phi > 0
    assert nx.is_directed(G)
