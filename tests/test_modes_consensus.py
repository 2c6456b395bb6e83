"""Pure consensus: the whole-loop analysis reduces to the sampled iteration of the selector.

The "plant" is the agents' own integrators: each DG's ``v_od`` takes its set point ``V_n`` by
the next sample, no power flows. Neighbour values are ``d`` ticks old::

    v_int --(V_n)--> v_od --(e_v)--> own agent (fresh)
                          \\--(e_v, d ticks late)--> out-neighbours

Then the loop's modes are those of ``e_{k+1} = e_k - c ts ((D + gZ) e_k - A e_{k-d})``, for
``d = 0`` the eigenvalues of ``I - c ts (L + gZ)`` (once for voltage, once for frequency), and
the loop's stable delays are the selector's.
"""

from __future__ import annotations

import networkx as nx
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.control import ControlGains
from gridswarm.analysis.sampled_loop import LoopSpec, closed_loop, consensus_plant
from selector.graphs import adjacency, builtin
from selector.sampled import iteration_matrix, sampled_radius
from selector.spectral import pinned_matrix


@st.composite
def cases(draw):
    """A random digraph with a spanning tree from DG1, pins, gains and an age d."""
    n = draw(st.integers(2, 6))
    links = {(draw(st.integers(1, k - 1)), k) for k in range(2, n + 1)}
    pairs = [(j, i) for j in range(1, n + 1) for i in range(1, n + 1) if i != j]
    links |= set(draw(st.lists(st.sampled_from(pairs), max_size=2 * n)))
    graph = nx.DiGraph()
    graph.add_nodes_from(range(1, n + 1))
    graph.add_edges_from(links)
    pins = draw(st.sets(st.integers(1, n), min_size=1, max_size=n))
    g = draw(st.floats(0.1, 2.0))
    cts = draw(st.floats(0.01, 0.6))  # c * ts
    d = draw(st.integers(0, 3))
    return graph, sorted(pins | {1}), g, cts, d


def _loop(graph, pins, g, cts, d):
    n = graph.number_of_nodes()
    a = adjacency(graph)
    gains = ControlGains(c_v=cts / 1e-3, c_w=cts / 1e-3, c_p=0.0, g=g, ts=1e-3)
    pinned = np.array([i + 1 in pins for i in range(n)])
    spec = LoopSpec(a, pinned, gains, lag=np.where(a != 0, d, 0))
    f, _ = closed_loop(consensus_plant(n), spec)
    return np.linalg.eigvals(f)


@settings(max_examples=60, deadline=None)
@given(cases())
def test_loop_modes_are_the_sampled_iteration(case):
    graph, pins, g, cts, d = case
    z = _loop(graph, pins, g, cts, d)
    it = np.linalg.eigvals(iteration_matrix(graph, pins, g, cts / 1e-3, 1e-3, d))
    # every mode of the iteration is a mode of the loop, and the loop has no larger one; a
    # repeated eigenvalue of a defective matrix is computed only to about eps**(1/k) for a
    # Jordan block of size k (a hypothesis case with g = 1, c ts = 0.5 gave 0.50007 for 0.5)
    tol = 1e-3
    for w in it[np.abs(it) > 0.05]:
        assert np.min(np.abs(z - w)) < tol * max(1.0, abs(w))
    assert abs(np.max(np.abs(z)) - sampled_radius(graph, pins, g, cts / 1e-3, 1e-3, d)) < tol


def test_fresh_values_give_i_minus_c_ts_l_plus_gz():
    graph = builtin("ring5")
    z = _loop(graph, [3], 0.2, 0.2, 0)
    want = np.linalg.eigvals(np.eye(5) - 0.2 * pinned_matrix(graph, [3], 0.2))
    live = np.sort_complex(z[np.abs(z) > 1e-9])
    assert np.allclose(live, np.sort_complex(np.repeat(want, 2)), atol=1e-9)


def test_delay_limit_is_the_selectors():
    """The largest stable age of neighbour values, found on the loop and on the iteration."""
    graph = nx.complete_graph(range(1, 5), create_using=nx.DiGraph)

    def largest(stable):
        d = -1
        while d < 30 and stable(d + 1):
            d += 1
        return d

    found = []
    for cts in (0.3, 0.34, 0.36, 0.4):
        d_loop = largest(lambda d, c=cts: np.max(np.abs(_loop(graph, [1], 0.2, c, d))) < 1)
        d_sel = largest(lambda d, c=cts: sampled_radius(graph, [1], 0.2, c / 1e-3, 1e-3, d) < 1)
        assert d_loop == d_sel
        found.append(d_loop)
    assert min(found) < 30 and max(found) > min(found)  # some limit inside, and it moves
