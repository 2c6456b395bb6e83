"""Link impairments in a lockstep swarm run: seeded, counted, and what simulate computes.

::

    agent 2 --consensus--> [ 30% Bernoulli loss ]    --> agent 3
    agent 1 --consensus--> [ delay 2 ms = 2 ticks ]  --> agent 2
    agent 4 --consensus--> [ Gilbert-Elliott bursts ] --> agent 5
    plant  --state-------> [ 5% loss ]               --> agent 5    (the last value is used)

Two runs with the same seed record the same message contents (run id aside); another seed
records others. The run completes; drops and delays are counted per link and summarised in the
event log once per link and 10 ms (never one event per message), and the report's counts are
those summaries'. ``gridswarm simulate`` of the same scenario and seed computes the same
trajectory to the last digit, the same per-link counts and the same event records.
"""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from gridswarm.experiment.engine import simulate
from gridswarm.experiment.message_counts import message_table
from gridswarm.experiment.scenario import load_scenario
from gridswarm.recording.mcap.reader import iter_messages, read_summary
from gridswarm.recording.readback import read_trajectory
from gridswarm.run.simulate import main

pytestmark = pytest.mark.processes

LINKS = """
[[link]]
from = 2
to = 3
loss = 0.3

[[link]]
from = 1
to = 2
delay = 0.002

[[link]]
from = 4
to = 5
burst = { p_gb = 0.05, p_bg = 0.3 }

[[link]]
from = "plant"
to = 5
loss = 0.05
"""


@pytest.fixture(scope="module")
def runs(tmp_path_factory, run_swarm, fast_ring5):
    """Three runs of the impaired scenario: seeds 1, 1 and 2; yields {name: (folder, report)}."""
    root = tmp_path_factory.mktemp("impair")
    scenario = fast_ring5(root / "ring5_lossy.toml", duration=0.2, warmup=0.05, extra=LINKS)
    out = {}
    for name, seed in (("a", 1), ("b", 1), ("c", 2)):
        done = run_swarm(scenario, root / name, "--seed", str(seed))
        out[name] = (done.out, done.report)
    yield out


def test_same_seed_same_messages_other_seed_differs(runs, recorded_contents):
    a, b, c = (recorded_contents(*runs[k]) for k in "abc")
    assert a == b
    assert a != c
    assert sum(a.values()) == sum(b.values())


def test_thirty_percent_loss_completes_and_drops_are_summarised(runs):
    folder, report = runs["a"]
    assert report["t_end"] == pytest.approx(0.2)
    events = [r.msg for r in iter_messages(folder / "run.mcap", kinds=["event"])]
    drops = [ev for ev in events if ev.kind == "drops"]
    on_23 = [ev for ev in drops if ev.link == "2->3"]
    assert 0.15 < sum(ev.value for ev in on_23) / 199 < 0.45
    assert {ev.link for ev in drops} == {"2->3", "4->5", "plant->5"}
    assert all(ev.sender == "agent/dg3" for ev in on_23)
    # one summary per link and 10 ms window at most: 20 windows in 0.2 s
    per_link = Counter((ev.kind, ev.link) for ev in events if ev.kind in ("drops", "delays"))
    assert max(per_link.values()) <= 20
    assert per_link["delays", "1->2"] == 20
    assert not [ev for ev in events if ev.kind in ("drop", "delay")]


def test_report_counts_match_the_file(runs):
    folder, report = runs["a"]
    links = report["messages"]["links"]
    counted: Counter = Counter()
    for r in iter_messages(folder / "run.mcap", kinds=["event"]):
        if r.msg.kind in ("drops", "delays"):
            counted[r.msg.kind, r.msg.link] += r.msg.value
    for link in ("2->3", "plant->5", "1->2", "4->5"):
        assert links[link]["dropped"] == counted["drops", link]
        assert links[link]["delayed"] == counted["delays", link]
    assert links["1->2"]["delayed"] == links["1->2"]["received"] > 0
    assert links["2->3"]["delivered"] == links["2->3"]["received"] - links["2->3"]["dropped"]
    assert read_summary(folder / "run.mcap").message_count == report["messages"]["sent_total"]


def test_lockstep_run_equals_simulate_with_the_same_seed(runs):
    scenario = runs["a"][0].parent / "ring5_lossy.toml"
    exp = load_scenario(scenario)
    for name, seed in (("a", 1), ("c", 2)):
        folder, report = runs[name]
        missed = report["messages"]["missed"]
        assert not any(missed.values()), f"deadlines missed (an overloaded machine?): {missed}"
        sim = simulate(exp, seed=seed)
        swarm = read_trajectory(folder / "run.mcap")
        for field in ("v_od", "omega", "p", "q"):
            np.testing.assert_array_equal(getattr(swarm, field), getattr(sim.traj, field))
        assert message_table(sim.stats, n_dg=exp.n_dg)["links"] == report["messages"]["links"]
        assert _records(sim.traj.events) == _records(swarm.events)
    other = simulate(exp, seed=2).traj
    assert not np.array_equal(other.v_od, simulate(exp, seed=1).traj.v_od)
    assert runs["a"][1]["messages"]["links"] != runs["c"][1]["messages"]["links"]


def test_simulate_cli_reports_the_swarms_counts(runs, tmp_path):
    folder, report = runs["a"]
    out = tmp_path / "sim"
    main(folder.parent / "ring5_lossy.toml", out=out, seed=1)
    sim = json.loads((out / "report.json").read_text())
    assert sim["messages"]["links"] == report["messages"]["links"]
    for key in ("t_settle_v", "t_settle_f", "reference_lost", "reference_error", "events"):
        assert sim[key] == report[key], key
    assert sum(row["dropped"] for row in sim["messages"]["links"].values()) > 50


def _records(events) -> list:
    """Event records as comparable tuples (the launcher's own notes left out)."""
    return sorted((e.tick, e.sender, e.kind, e.dg, e.link, e.value, e.text) for e in events
                  if not e.sender.startswith("launcher/"))
