"""The launcher's parameters document, the message table and the ``gridswarm link`` parser.

::

    scenario.toml --load_scenario--> Experiment --build_config--> {plant, agents, metadata}
                                                                    |  served on control/config
                                      PlantRunConfig <--convert-----+-----convert--> AgentRunConfig

No processes: these are the pure parts of the swarm.
"""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from agents.process import AgentRunConfig
from bus import messages as msg
from gridswarm.experiment.message_counts import message_table
from gridswarm.experiment.scenario import load_scenario
from gridswarm.recording.mcap.writer import RunMetadata
from gridswarm.run.link_cmd import Command, parse_command, resolve, router_of
from gridswarm.run.options import build_config
from plant.server import PlantRunConfig

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


@pytest.fixture(scope="module")
def doc():
    exp = load_scenario(SCENARIOS / "ring5_cut23_trip.toml")
    return exp, build_config(exp, "r1", seed=7, mode="lockstep", deadline_s=0.5)


def test_config_is_json_and_every_part_decodes(doc):
    exp, d = doc
    again = json.loads(json.dumps(d))
    plant = msgspec.convert(again["plant"], PlantRunConfig)
    agents = {int(k): msgspec.convert(v, AgentRunConfig) for k, v in again["agents"].items()}
    assert plant.n_ticks == exp.n_ticks and plant.agents == [1, 2, 3, 4, 5]
    assert sorted(agents) == [1, 2, 3, 4, 5]
    for dg, cfg in agents.items():
        assert cfg.spec == exp.agent_spec(dg)
        assert cfg.gains == exp.gains and cfg.seed == 7 and cfg.deadline_s == 0.5
    meta = RunMetadata.from_record(again["metadata"])
    assert meta.pins == exp.pins and meta.seed == 7 and meta.mode == "lockstep"
    assert meta.n_dg == 5 and len(meta.mp) == 5 and (2, 3) in meta.edges
    assert meta == RunMetadata.from_experiment(exp, "r1", seed=7, mode="lockstep")


def test_events_get_the_simulators_ticks_and_link_events_become_cuts(doc):
    exp, d = doc
    plant = msgspec.convert(d["plant"], PlantRunConfig)
    ts = exp.gains.ts
    assert [(e.kind, e.tick) for e in plant.events] == [
        ("link_cut", round(0.3 / ts)), ("link_restore", round(0.9 / ts)),
        ("dg_trip", round(1.0 / ts))]
    cuts = msgspec.convert(d["agents"]["3"], AgentRunConfig).cuts
    assert [(c.src, c.dst, c.cut) for c in cuts] == [(2, 3, True), (2, 3, False)]


def test_secondary_off_starts_no_agents(tmp_path):
    path = tmp_path / "primary.toml"
    path.write_text("[run]\nduration = 0.1\n[control]\nsecondary = false\n")
    d = build_config(load_scenario(path), "r1", seed=0, mode="lockstep")
    assert d["agents"] == {} and d["plant"]["secondary"] is False


def test_message_table_adds_up_per_link():
    plant = msg.Stats(run="r", tick=10, t=0.01, sender="plant/main", role="plant", id="main",
                      sent={"state": 22, "event": 1, "stats": 1}, received={"2->plant": 10},
                      late={"2->plant": 1})
    agent = msg.Stats(run="r", tick=9, t=0.009, sender="agent/dg2", role="agent", id="dg2",
                      sent={"consensus": 10, "setpoint": 10, "event": 3, "stats": 1},
                      received={"1->2": 9, "plant->2": 10}, dropped={"1->2": 3},
                      delayed={"plant->2": 2}, rejected={"agent/dg1": 1, "plant/main": 2})
    one = msg.Stats(run="r", tick=9, t=0.009, sender="agent/dg1", role="agent", id="dg1",
                    sent={"consensus": 10, "setpoint": 10, "stats": 1}, received={"2->1": 9})
    table = message_table([plant, agent, one], launcher_sent=2, n_dg=2)
    links = table["links"]
    assert links["1->2"] == {"sent": 10, "received": 9, "dropped": 3, "delayed": 0, "late": 0,
                             "rejected": 1, "delivered": 6}
    assert links["plant->2"]["rejected"] == 2 and links["2->1"]["rejected"] == 0
    assert table["rejected"] == {"agent/dg1": 1, "plant/main": 2}
    assert links["plant->2"]["sent"] == 11 and links["plant->2"]["delayed"] == 2
    assert links["2->plant"]["late"] == 1 and links["2->1"]["sent"] == 10
    assert table["sent_total"] == 24 + 24 + 21 + 2


@given(st.sampled_from(["loss", "delay"]), st.integers(0, 50), st.integers(1, 50),
       st.floats(0.0, 1.0, allow_nan=False))
def test_parse_command_round_trips(action, src, dst, value):
    assume(src != dst)  # no DG sends to itself
    text = f"{'plant' if src == 0 else src}-{dst}={value!r}"
    assert parse_command(action, text) == Command(action, src, dst, value)


@pytest.mark.parametrize("action, text, problem", [
    ("cut", "2-3=1", "takes no value"),
    ("loss", "2-3=1.5", "probability"),
    ("delay", "2-3=-1", ">= 0"),
    ("cut", "2:3", "FROM-TO"),
    ("cut", "3-3", "FROM-TO"),
    ("cut", "3-plant", "set-point link"),
    ("loss", "2-3=x", "not a number"),
])
def test_parse_command_errors_name_the_option(action, text, problem):
    with pytest.raises(ValueError, match=problem):
        parse_command(action, text)


def test_router_of_reads_the_run_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"router\.json"):
        router_of("r1", tmp_path)
    (tmp_path / "router.json").write_text(json.dumps({"run": "r2", "locator": "tcp/x:1"}))
    with pytest.raises(ValueError, match="not the router file of run 'r1'"):
        router_of("r1", tmp_path)
    (tmp_path / "router.json").write_text(json.dumps({"run": "r1", "locator": "tcp/x:1"}))
    assert router_of("r1", tmp_path) == "tcp/x:1"


def test_link_is_aimed_by_run_id_folder_or_dir_alone(tmp_path, monkeypatch):
    """``gridswarm link`` finds a run by its folder (router.json names the run) or its id."""
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "router.json").write_text(json.dumps({"run": "r1", "locator": "tcp/x:1"}))
    assert resolve(str(folder)) == ("r1", "tcp/x:1")
    assert resolve(None, folder) == ("r1", "tcp/x:1")
    assert resolve("r1", folder) == ("r1", "tcp/x:1")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "recordings").mkdir()
    (folder).rename(tmp_path / "recordings" / "r1")
    assert resolve("r1") == ("r1", "tcp/x:1")  # recordings/<run> by default
    with pytest.raises(ValueError, match="not the router file of run 'r2'"):
        resolve("r2", tmp_path / "recordings" / "r1")
    with pytest.raises(ValueError, match="no such run folder"):
        resolve("recordings/nothing")
    with pytest.raises(ValueError, match="give the run's folder once"):
        resolve("recordings/r1", "recordings/r1")
    with pytest.raises(ValueError, match="which run"):
        resolve(None)

