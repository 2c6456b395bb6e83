"""Communication graphs generated with a seed, in a scenario and on ``gridswarm select``.

::

    ring:N      1 -> 2 -> ... -> N -> 1     (both ways unless directed)
    path:N      1 -> 2 -> ... -> N
    star:N      c -> every other DG
    small-world ring lattice of k, rewired with p (connected, bounded tries)
    erdos-renyi every pair with p             (refused when not connected)
    geometric   DGs within a radius (bus coordinates, else the unit square from the seed)
"""

from __future__ import annotations

import io
import json

import networkx as nx
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gridswarm.exceptions import ScenarioError
from gridswarm.experiment.scenario import parse_scenario, resolve
from selector.exceptions import GraphError
from selector.generators import (
    GraphSpec,
    erdos_renyi_graph,
    generate,
    geometric_graph,
    load_graph,
    parse_spec,
    path_graph,
    ring_graph,
    small_world_graph,
    star_graph,
)

KINDS = st.sampled_from(["small-world", "erdos-renyi", "geometric"])


def _random_spec(kind: str, seed: int, directed: bool) -> GraphSpec:
    extra = {"small-world": {"k": 4, "p": 0.3}, "erdos-renyi": {"p": 0.6},
             "geometric": {"radius": 0.9}}[kind]
    return GraphSpec(kind=kind, seed=seed, directed=directed, **extra)


@settings(max_examples=30, deadline=None)
@given(kind=KINDS, seed=st.integers(0, 2**63 - 1), n=st.integers(6, 30), directed=st.booleans())
def test_same_seed_same_graph(kind, seed, n, directed):
    spec = _random_spec(kind, seed, directed)
    try:
        first = generate(spec, n)
    except GraphError:  # a draw that is not connected is refused the same way every time
        with pytest.raises(GraphError):
            generate(spec, n)
        return
    assert sorted(first.edges) == sorted(generate(spec, n).edges)
    assert sorted(first.nodes) == list(range(1, n + 1))
    und = first.to_undirected()
    assert nx.is_connected(und)
    if directed:  # one way: never both directions of a link
        assert not any(first.has_edge(i, j) for j, i in first.edges)
    else:
        assert all(first.has_edge(i, j) for j, i in first.edges)


def test_different_seeds_give_different_small_worlds():
    graphs = {tuple(sorted(small_world_graph(30, 4, 0.3, seed=s).edges)) for s in range(5)}
    assert len(graphs) > 1


@given(n=st.integers(3, 200), directed=st.booleans())
def test_edge_counts_of_ring_path_star(n, directed):
    per = 1 if directed else 2
    assert ring_graph(n, directed=directed).number_of_edges() == per * n
    assert path_graph(n, directed=directed).number_of_edges() == per * (n - 1)
    star = star_graph(n, center=n, directed=directed)
    assert star.number_of_edges() == per * (n - 1) and star.out_degree(n) == n - 1
    for G in (ring_graph(n, directed=directed), path_graph(n, directed=directed), star):
        assert nx.descendants(G, 1 if G is not star else n) == set(G.nodes) - {
            1 if G is not star else n}


def test_small_world_keeps_the_lattice_link_count():
    G = small_world_graph(20, 4, 0.2, seed=1)
    assert G.number_of_edges() == 2 * 20 * 4 // 2 and nx.is_strongly_connected(G)


@pytest.mark.parametrize(("call", "says"), [
    (lambda: erdos_renyi_graph(30, 0.01, seed=1), "is not connected"),
    (lambda: geometric_graph(30, 0.01, seed=1), "is not connected"),
    (lambda: small_world_graph(10, 3, 0.2), "k = 3 must be even"),
    (lambda: star_graph(4, center=9), "center DG 9 does not exist"),
    (lambda: generate(GraphSpec(kind="geometric"), 5), "geometric needs radius"),
])
def test_impossible_graphs_are_refused_in_one_line(call, says):
    with pytest.raises(GraphError) as err:
        call()
    assert says in str(err.value) and "\n" not in str(err.value)


def test_geometric_uses_the_bus_coordinates_in_a_scenario():
    text = ('[run]\nsystem = "chain:6"\nduration = 0.1\n[control]\npins = [1]\n'
            'graph = { kind = "geometric", radius = 1.0 }\n')
    exp = resolve(parse_scenario(text))  # chain buses one unit apart: the path both ways
    assert sorted(exp.graph.edges) == sorted(path_graph(6).edges)


def test_a_scenario_graph_not_connected_is_one_line():
    text = ('[run]\nsystem = "ring:30"\nduration = 0.1\n[control]\npins = [1]\n'
            'graph = { kind = "erdos-renyi", p = 0.01, seed = 2 }\n')
    with pytest.raises(ScenarioError, match=r"^<scenario>: control.graph: erdos-renyi: .* is "
                                            "not connected"):
        resolve(parse_scenario(text))


def test_a_one_way_graph_the_pins_do_not_reach_is_refused():
    text = ('[run]\nsystem = "chain:5"\nduration = 0.1\n[control]\npins = [3]\n'
            'graph = { kind = "path", directed = true }\n')
    with pytest.raises(ScenarioError, match=r"DGs 1, 2 cannot be reached from the pins \[3\]"):
        resolve(parse_scenario(text))


def test_an_unknown_key_of_a_generated_graph_is_named():
    text = ('[run]\nsystem = "ring:8"\n[control]\npins = [1]\n'
            'graph = { kind = "ring", q = 1 }\n')
    with pytest.raises(ScenarioError, match=r"control\.graph"):
        parse_scenario(text)


def test_select_takes_the_same_forms():
    from selector.cli import SelectConfig, main

    spec, n = parse_spec("small-world:20,k=4,p=0.2,seed=1")
    assert sorted(load_graph("small-world:20,k=4,p=0.2,seed=1").edges) == sorted(
        generate(spec, n).edges)
    buf = io.StringIO()
    assert main(SelectConfig("ring:12", m=2, method="degree", json=True), buf) == 0
    assert len(json.loads(buf.getvalue())["pins"]) == 2
    with pytest.raises(GraphError, match="unknown field `q`"):
        load_graph("ring:10,q=1")
