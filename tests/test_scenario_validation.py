"""Scenario files are validated before anything starts.

::

    scenario.toml --decode--> typed structs --resolve--> Experiment (system, graph, pins, gains)
         |                        |                          |
      not TOML              unknown key, wrong type,    pin / bus / DG that does not exist,
                            negative duration, ts <= 0   event after the end

Every bad file is one ScenarioError line naming the file and the key; through the CLI it is one
stderr line and exit code 2, with no traceback.
"""

from __future__ import annotations

import pytest

from gridswarm.cli import main as cli
from gridswarm.exceptions import ScenarioError
from gridswarm.experiment.scenario import load_scenario

GOOD = """
[run]
system = "ring5"
duration = 0.5
[control]
pins = [3]
"""

BAD = {
    "unknown key": ("[run]\nsystem = 'ring5'\nspeed = 3\n[control]\npins=[3]", "run"),
    "wrong type": ("[run]\nduration = 'long'\n[control]\npins=[3]", "run.duration"),
    "negative duration": ("[run]\nduration = -1.0\n[control]\npins=[3]", "run.duration"),
    "zero ts": ("[run]\nts = 0.0\n[control]\npins=[3]", "run.ts"),
    "pin not a DG": ("[control]\npins = [9]", "control.pins[0]"),
    "no pins": ("[control]\npins = []", "control.pins"),
    "unknown system": ("[run]\nsystem = 'moon'\n[control]\npins=[1]", "moon"),
    "load on missing bus": ("[control]\npins=[1]\n[[load]]\nbus = 8\nr = 3.0\nl = 0.01", "load"),
    "event after end": (
        "[run]\nduration = 0.5\n[control]\npins=[1]\n"
        "[[event]]\nt = 0.9\nkind = 'load_on'\nbus = 3\np = 1e3\nq = 1e2",
        "event[0].t",
    ),
    "event on missing bus": (
        "[control]\npins=[1]\n[[event]]\nt = 0.1\nkind = 'load_on'\nbus = 6\np = 1e3\nq = 0.0",
        "event[0].bus",
    ),
    "trip of missing DG": ("[control]\npins=[1]\n[[event]]\nt = 0.1\nkind = 'dg_trip'\ndg = 0",
                           "event[0].dg"),
    "cut of a link not in the graph": (
        "[control]\npins=[1]\n[[event]]\nt = 0.1\nkind = 'link_cut'\nfrom = 5\nto = 1",
        "event[0]",
    ),
    "pins and select": ("[control]\npins=[1]\nselect = {method = 'paper', m = 1}", "control"),
    "not toml": ("[run\nsystem=", "TOML"),
    "infinite duration": ("[run]\nduration = inf\n[control]\npins=[3]", "run.duration"),
    "infinite reference": ("[control]\npins=[3]\nv_ref = inf", "control.v_ref"),
    "ts above duration": ("[run]\nduration = 0.01\nts = 0.1\n[control]\npins=[3]", "run.ts"),
    "negative load step": (
        "[control]\npins=[1]\n[[event]]\nt = 0.1\nkind = 'load_on'\nbus = 3\np = -1e9\nq = 0.0",
        "event[0].p",
    ),
    "load off where none is": (
        "[control]\npins=[1]\n[[event]]\nt = 0.1\nkind = 'load_off'\nbus = 2", "event[0].bus"
    ),
    "loss above one": ("[control]\npins=[1]\n[[link]]\nfrom = 2\nto = 3\nloss = 1.5", "link[0]"),
    "link not in graph": ("[control]\npins=[1]\n[[link]]\nfrom = 5\nto = 1\nloss = 0.1",
                          "link[0]"),
    # limits that protect the user: days of wall time, or a seed the generators cannot take
    "2e12 ticks": ("[run]\nduration = 1e9\n[control]\npins=[3]", "run.duration"),
    "long warm-up": ("[run]\nduration = 1.0\nwarmup = 1e6\n[control]\npins=[3]", "run.duration"),
    "ts of 1 ns": ("[run]\nduration = 1e-3\nts = 1e-9\n[control]\npins=[3]", "run.ts"),
    "seed of 1e23": ("[run]\nseed = 100000000000000000000000\n[control]\npins=[3]", "run.seed"),
    "seed of 2^63": ("[run]\nseed = 9223372036854775808\n[control]\npins=[3]", "run.seed"),
}
LIMITS = ("2e12 ticks", "long warm-up", "ts of 1 ns")


def _write(tmp_path, text: str):
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def test_good_scenario_resolves(tmp_path):
    exp = load_scenario(_write(tmp_path, GOOD))
    assert exp.pins == (3,)
    assert exp.n_dg == 5
    assert exp.n_ticks == round(0.5 / exp.gains.ts)
    assert exp.agent_spec(5).in_neighbours == (1, 4)
    assert exp.agent_spec(3).pinned and not exp.agent_spec(2).pinned


def test_select_resolves_through_the_selector(tmp_path):
    exp = load_scenario(_write(tmp_path, "[control]\nselect = {method = 'paper', rate = 20.0}"))
    assert exp.pins in {(1, 3), (2, 4)}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenario_names_file_and_key(tmp_path, case):
    text, key = BAD[case]
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message
    assert key in message
    assert "\n" not in message


@pytest.mark.parametrize("case", LIMITS)
def test_force_lifts_the_limits(tmp_path, case):
    exp = load_scenario(_write(tmp_path, BAD[case][0]), force=True)
    assert exp.n_ticks >= 1


def test_largest_seed_is_taken(tmp_path):
    exp = load_scenario(_write(tmp_path, "[run]\nseed = 9223372036854775807\n[control]\npins=[3]"))
    assert exp.scenario.run.seed == 2**63 - 1


@pytest.mark.parametrize("case", ["wrong type", "pin not a DG", "not toml", "ts of 1 ns",
                                  "seed of 1e23"])
def test_cli_prints_one_line_and_exits_2(tmp_path, capsys, case):
    path = _write(tmp_path, BAD[case][0])
    assert cli(["simulate", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "Traceback" not in err
    assert not (tmp_path / "out" / "report.json").exists()


def test_missing_file_is_one_line(tmp_path, capsys):
    assert cli(["simulate", str(tmp_path / "nope.toml")]) == 2
    err = capsys.readouterr().err
    assert "no such scenario file" in err and err.count("\n") == 1


@pytest.mark.parametrize(("text", "key", "kinds"), [
    ("[control]\npins=[1]\n[[event]]\nt = 0.1\nkind = 'cut'\nfrom = 1\nto = 2", "event[0].kind",
     {"load_on", "load_off", "dg_trip", "link_cut", "link_restore"}),
    ("[run]\nmode = 'fast'\n[control]\npins=[3]", "run.mode", {"lockstep", "realtime"}),
    ("[run]\ninitial = 'warm'\n[control]\npins=[3]", "run.initial", {"rest", "steady"}),
])  # fmt: skip
def test_a_value_not_among_the_choices_lists_them(tmp_path, text, key, kinds):
    with pytest.raises(ScenarioError) as info:
        load_scenario(_write(tmp_path, text))
    message = str(info.value)
    assert key in message and "\n" not in message
    _, sep, listed = message.partition("expected one of ")
    assert sep and set(listed.split(", ")) == kinds, message
