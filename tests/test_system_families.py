"""Built-in families in a scenario: ``system = "chain:N"`` and ``"ring:N"``.

::

    chain:4   bus1 - bus2 - bus3 - bus4          graph: DG1 <-> DG2 <-> DG3 <-> DG4
    ring:5    bus1 - bus2 - ... - bus5 - bus1    graph: the same ring, both ways

A family has the parameters :func:`plant.systems.chain` / :func:`plant.systems.ring` generate and
a default communication graph of the same topology, every link both ways; N outside its range,
or not a number, is one line naming the key.
"""

from __future__ import annotations

import pytest

from gridswarm.exceptions import ScenarioError
from gridswarm.experiment.scenario import parse_scenario, resolve
from plant.systems import chain, ring


def _exp(system: str, pins: str = "[1]", extra: str = ""):
    text = f'[run]\nsystem = "{system}"\nduration = 0.1\n[control]\npins = {pins}\n{extra}'
    return resolve(parse_scenario(text))


@pytest.mark.parametrize(("kind", "n"), [("chain", 2), ("chain", 7), ("ring", 3), ("ring", 12)])
def test_family_has_the_generated_parameters_and_the_same_graph_both_ways(kind, n):
    exp = _exp(f"{kind}:{n}")
    built = (chain if kind == "chain" else ring)(n)
    assert exp.system.dgs == built.dgs and exp.system.lines == built.lines
    assert exp.system.loads == built.loads and exp.n_dg == n
    electrical = {frozenset((ln.from_bus, ln.to_bus)) for ln in built.lines}
    assert {frozenset(e) for e in exp.graph.edges} == electrical
    assert all(exp.graph.has_edge(i, j) for j, i in exp.graph.edges)  # both ways


def test_the_largest_family_loads():
    assert _exp("chain:1000", pins="[1, 500]").n_dg == 1000


@pytest.mark.parametrize(("system", "says"), [
    ("chain:1", "'chain:1': N must be an integer in 2..1000"),
    ("ring:1001", "'ring:1001': N must be an integer in 3..1000"),
    ("ring:x", "'ring:x': N must be an integer in 3..1000"),
    ("ring:2", "a ring needs 3 buses"),
    ("chain10", "unknown system 'chain10'; valid: bidram4, ring5, chain:N"),
])
def test_a_family_out_of_range_is_one_line_naming_the_key(system, says):
    with pytest.raises(ScenarioError) as err:
        _exp(system)
    text = str(err.value)
    assert "run.system" in text and says in text and "\n" not in text


def test_pins_are_checked_against_n():
    with pytest.raises(ScenarioError, match=r"control.pins\[1\]: DG 7 does not exist .*1..6"):
        _exp("ring:6", pins="[1, 7]")


def test_a_ten_dg_edge_list_fits_chain10(tmp_path):
    edges = tmp_path / "g.txt"
    edges.write_text("".join(f"{i} {i + 1}\n{i + 1} {i}\n" for i in range(1, 10)))
    path = tmp_path / "s.toml"
    path.write_text(f'[run]\nsystem = "chain:10"\n[control]\npins = [1]\ngraph = "{edges}"\n')
    from gridswarm.experiment.scenario import load_scenario

    assert load_scenario(path).graph.number_of_edges() == 18
