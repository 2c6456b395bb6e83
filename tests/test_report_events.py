"""The report's per-event analysis, ``reference_lost`` and ``reference_error``.

::

    deviation
      |\\              |\\
      | \\__  islanding |  \\___  event at t1: settle = last time outside 1% of its own peak
      +-----------------+--------------------------------> t
      0                 t1

A synthetic trajectory with known exponential transients checks the numbers; the shipped
scenarios (through ``simulate``) check that a load step gets its own settling time, that a
tripped DG leaves the metrics from its trip on, and that the islanding transient is the
top-level one.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bus import messages as bm
from gridswarm.experiment.engine import simulate
from gridswarm.experiment.events import event_label
from gridswarm.experiment.metrics import Trajectory, build_report, reference_lost
from gridswarm.experiment.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
RING5 = ((1, 2), (2, 1), (2, 3), (3, 2), (3, 4), (4, 3), (1, 5), (4, 5))


def _synthetic(tripped=None, events=()) -> Trajectory:
    t = np.round(np.arange(1001) * 1e-3, 12)
    dev = np.where(t <= 0.5, 5.0 * np.exp(-10 * t), 2.0 * np.exp(-20 * (t - 0.5)))
    v = 380.0 + np.column_stack([dev, 0.5 * dev])
    w = np.full_like(v, 2 * math.pi * 50)
    return Trajectory(t=t, v_od=v, omega=w, p=np.zeros_like(v), q=np.zeros_like(v),
                      mp=np.ones(2), tripped=tripped, events=tuple(events),
                      edges=((1, 2), (2, 1)))


def _event(tick: int, kind: str, **kw) -> bm.Event:
    return bm.Event(run="r", tick=tick, t=tick * 1e-3, sender="plant/main", kind=kind, **kw)


def test_each_event_is_measured_from_its_own_time():
    load = _event(500, "load", value=1000.0, text="load_on at bus 1")
    report = build_report(_synthetic(events=[load]), run="r", scenario="s", pins=[1], wall_s=1)
    island, step = report["events"]
    assert (island["kind"], island["t"], step["kind"], step["t"]) == ("islanding", 0.0,
                                                                      "load", 0.5)
    # islanding: 1% of 5 V is reached at ln(100)/10 = 0.4605 s (sampled every ms)
    assert island["settle_v"] == pytest.approx(math.log(100) / 10, abs=1e-3)
    assert report["t_settle_v"] == island["settle_v"]
    # the step peaks at 2 V: 1% of it after ln(100)/20 s
    assert step["settle_v"] == pytest.approx(math.log(100) / 20, abs=1e-3)
    assert step["rate_v"] == pytest.approx(20.0, rel=0.01)
    assert step["per_dg"]["DG1"]["max_dev_v"] == pytest.approx(2.0 * math.exp(-0.02))
    assert step["per_dg"]["DG2"]["max_dev_v"] == pytest.approx(math.exp(-0.02))
    assert step["value"] == 1000.0 and step["text"] == "load_on at bus 1"


def test_a_transient_still_outside_at_the_next_event_never_settled():
    early = _event(100, "load")
    report = build_report(_synthetic(events=[early]), run="r", scenario="s", pins=[1],
                          wall_s=1)
    assert report["events"][0]["settle_v"] is None  # cut short at 0.1 s
    assert report["t_settle_v"] is None


def test_a_tripped_dg_is_left_out_from_its_trip_on():
    tripped = np.zeros((1001, 2), dtype=bool)
    tripped[501:, 1] = True
    trip = _event(500, "trip", dg=2, text="DG2 tripped")
    report = build_report(_synthetic(tripped, [trip]), run="r", scenario="s", pins=[1],
                          wall_s=1)
    assert sorted(report["events"][1]["per_dg"]) == ["DG1"]
    assert report["reference_error"]["DG2"] is None
    assert report["reference_lost"] == []


def test_reference_lost_follows_the_cuts_in_force_at_the_end():
    x = np.zeros((1, 5))
    traj = Trajectory(t=np.zeros(1), v_od=x, omega=x, p=x, q=x, mp=np.ones(5), edges=RING5)
    cut = [_event(0, "cut", link="1->5"), _event(0, "cut", link="4->5")]
    assert reference_lost(traj, [3]) == []
    assert reference_lost(Trajectory(**{**traj.__dict__, "events": tuple(cut)}), [3]) == [5]
    restored = (*cut, _event(1, "restore", link="4->5"))
    assert reference_lost(Trajectory(**{**traj.__dict__, "events": restored}), [3]) == []
    # nothing reaches DG3 any more: pinned, it still reaches everyone; pinned elsewhere, DG3
    # and DG4 (which only DG3 reaches) are lost
    cut2 = [_event(0, "cut", link="2->3"), _event(0, "cut", link="4->3")]
    assert reference_lost(Trajectory(**{**traj.__dict__, "events": tuple(cut2)}), [3]) == []
    assert reference_lost(Trajectory(**{**traj.__dict__, "events": tuple(cut2)}), [1]) == [3, 4]


def _sim_report(name: str) -> dict:
    exp = load_scenario(SCENARIOS / name)
    res = simulate(exp)
    return build_report(res.traj, run=name, scenario=name, pins=exp.pins, wall_s=res.wall_s)


def test_a_load_step_settles_and_the_islanding_is_the_top_level(capsys):
    load, plain = _sim_report("ring5_case2_load.toml"), _sim_report("ring5_pin3.toml")
    assert [e["kind"] for e in load["events"]] == ["islanding", "load", "load"]
    # the event lines say which load event each is
    assert [event_label(e) for e in load["events"]] == ["islanding", "load_on bus 3",
                                                        "load_off bus 3"]
    from gridswarm.run.simulate import print_summary

    print_summary(load, Path("out"))
    lines = [ln.strip() for ln in capsys.readouterr().out.splitlines() if "t = " in ln]
    assert [ln.split(":")[0] for ln in lines] == ["t = 0.000 s islanding",
                                                  "t = 0.600 s load_on bus 3",
                                                  "t = 1.200 s load_off bus 3"]
    step = load["events"][1]
    assert step["t"] == pytest.approx(0.6) and 0.0 < step["settle_f"] < 0.6
    assert step["settle_v"] is not None and step["rate_f"] > 5.0
    # before the step the run is ring5_pin3: the same islanding transient
    assert load["t_settle_v"] == plain["t_settle_v"] == load["events"][0]["settle_v"]
    assert load["t_settle_f"] == plain["t_settle_f"] is not None


def test_cut_and_trip_scenario():
    report = _sim_report("ring5_cut23_trip.toml")
    kinds = [(e["kind"], e.get("link", e.get("dg"))) for e in report["events"]]
    assert kinds == [("islanding", None), ("cut", "2->3"), ("restore", "2->3"), ("trip", 5)]
    trip = report["events"][-1]
    assert "DG5" not in trip["per_dg"] and len(trip["per_dg"]) == 4
    assert all(d["max_dev_v"] > 1.0 for d in trip["per_dg"].values())  # the others feel it
    assert report["reference_error"]["DG5"] is None
    assert report["reference_lost"] == []
    assert max(e["v"] for e in report["reference_error"].values() if e) < 0.05


def test_live_commands_are_events_confirmed_or_not():
    """A live cut applied at tick 500 is one event there (the agent's own Event of it is not
    counted again), with who applied it; a restore nobody applied is listed at the tick it was
    sent and does not cut the cut's window short."""
    from dataclasses import replace

    cut = bm.LinkCommand(run="r", tick=498, t=0.498, sender="link/cli", action="cut", src=2,
                         dst=1, id="a-0")
    ack = bm.LinkAck(run="r", tick=500, t=0.5, sender="agent/dg1", command="a-0",
                     action="cut", src=2, dst=1, links=["2->1"])
    applied = bm.Event(run="r", tick=500, t=0.5, sender="agent/dg1", kind="cut", link="2->1",
                       text="2->1: live cut")
    late = bm.LinkCommand(run="r", tick=700, t=0.7, sender="link/cli", action="restore", src=2,
                          dst=1, id="b-0")
    traj = replace(_synthetic(events=[applied]), commands=(cut, late), acks=(ack,))
    report = build_report(traj, run="r", scenario="s", pins=[1], wall_s=1)
    island, live_cut, restore = report["events"]
    assert island["kind"] == "islanding"
    assert (live_cut["kind"], live_cut["tick"], live_cut["sent_tick"]) == ("cut", 500, 498)
    assert live_cut["confirmed"] == {"agent/dg1": 500} and live_cut["links"] == ["2->1"]
    assert (restore["kind"], restore["tick"], restore["confirmed"]) == ("restore", 700, {})
    assert live_cut["t_next"] is None  # the restore changed nothing: the cut's window goes on
    assert live_cut["settle_v"] == pytest.approx(math.log(100) / 20, abs=1e-3)
