"""A lockstep swarm run without impairments computes what ``gridswarm simulate`` computes.

::

    launcher --start/stop--> router <--- recorder (run.mcap)
                               |
           plant --state k--> agent i --setpoint k--> plant
                              agent j --consensus k--> agent i (used at k + 1)

Same plant code, same control law, JSON floats round-trip: the trajectories read back from the
MCAP equal the in-process simulation to the last digit (a scheduled cut of link 3 -> 4 included),
and every message the processes say they sent is in the file.
"""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from gridswarm.experiment.engine import simulate
from gridswarm.experiment.scenario import load_scenario
from gridswarm.recording.mcap.reader import iter_messages, read_summary
from gridswarm.recording.readback import read_trajectory

pytestmark = pytest.mark.processes

EVENTS = """
[[event]]
t = 0.05
kind = "link_cut"
from = 3
to = 4

[[event]]
t = 0.1
kind = "link_restore"
from = 3
to = 4
"""


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory, run_swarm, fast_ring5):
    """One lockstep run of the 5-bus swarm; yields (scenario path, run folder, report)."""
    root = tmp_path_factory.mktemp("lockstep")
    scenario = fast_ring5(root / "ring5_short.toml", duration=0.2, warmup=0.05, extra=EVENTS)
    done = run_swarm(scenario, root / "run", "--seed", "3")
    yield scenario, done.out, done.report


def test_trajectories_equal_simulate_to_the_last_digit(lockstep_run):
    scenario, out, report = lockstep_run
    reference = simulate(load_scenario(scenario)).traj
    recorded = read_trajectory(out / "run.mcap")
    np.testing.assert_array_equal(recorded.t, reference.t)
    for name in ("v_od", "omega", "p", "q"):
        np.testing.assert_array_equal(getattr(recorded, name), getattr(reference, name),
                                      err_msg=name)
    assert report["t_end"] == pytest.approx(0.2)
    assert set(report["dg"]) == {f"DG{i}" for i in range(1, 6)}


def test_every_message_sent_is_in_the_mcap(lockstep_run):
    _, out, report = lockstep_run
    summary = read_summary(out / "run.mcap")
    assert summary.message_count == report["messages"]["sent_total"]
    sent = report["messages"]["sent"]
    assert sent["state"] == 5 * 201 and sent["setpoint"] == 5 * 200
    assert summary.per_kind["consensus"] == sent["consensus"] == 5 * 200


def test_no_deadline_missed_and_only_the_cut_link_dropped(lockstep_run):
    _, out, report = lockstep_run
    m = report["messages"]
    assert sum(m["missed"].values()) == 0
    links = m["links"]
    # the 5-bus graph: 1<->2<->3<->4 both ways, 1->5, 4->5
    assert {k for k in links if "plant" not in k} == {
        "1->2", "2->1", "2->3", "3->2", "3->4", "4->3", "1->5", "4->5"}
    for name, row in links.items():
        assert row["late"] == 0, name
        assert row["dropped"] == (50 if name == "3->4" else 0), name
    assert links["2->3"]["sent"] == 200
    assert links["2->3"]["delivered"] == 199  # the last tick's value is never needed
    assert links["3->4"]["delivered"] == 149  # cut at tick 50: ticks 51..100 dropped
    assert links["3->plant"]["received"] == 200
    records = [r.msg for r in iter_messages(out / "run.mcap", kinds=["event"])]
    events = Counter(ev.kind for ev in records)
    # end: the launcher's; the 50 drops are summarised once per 10 ms (ticks 52..101 take
    # in the values of ticks 51..100: windows 50, 60, ..., 100)
    assert events == {"cut": 1, "restore": 1, "drops": 6, "end": 1}
    assert sum(ev.value for ev in records if ev.kind == "drops") == 50


def test_report_written_next_to_the_recording(lockstep_run):
    _, out, report = lockstep_run
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk["messages"] == report["messages"]
    assert not (out / "router.json").exists()  # it names the router only while the run goes on
