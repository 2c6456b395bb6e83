"""A receiver's intake: held values, delays, cuts, counters and the per-window summaries.

::

    DG j --consensus (tick m)--> [ CutStep? LinkModel j->i ] --> Intake of DG i --> held[j]
    plant --state (tick k)-----> [ LinkModel plant->i ]      --> Intake of DG i --> measurement

No bus: these are the decisions every agent process and ``gridswarm simulate`` make per message.
"""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.impair import Burst, LinkSpec, build_links
from bus.link_intake import CutStep, Intake
from bus.messages import LinkCommand

TS = 1e-3
RING = [(1, 2), (2, 3), (3, 1), (3, 2)]


def intake(*specs: LinkSpec, cuts=(), seed=0, lockstep=True, dst=2) -> Intake:
    links = build_links(list(specs), RING, n_dg=3, seed=seed, ts=TS)
    return Intake(dst, links, cuts, ts=TS, lockstep=lockstep)


def feed(box: Intake, ticks: range, src: int = 1) -> list[tuple[int, object]]:
    """Send sender ``src``'s value ``m`` of every tick m, taken in at m + 1; the held trace."""
    held = []
    for k in ticks:
        box.roll(k)
        if k > 0:
            box.consensus(src, k - 1, f"v{k - 1}", now=k)
        box.release(k)
        held.append(box.held.get(src))
    return held


def test_an_unimpaired_link_delivers_the_previous_tick():
    box = intake()
    assert feed(box, range(4)) == [None, (0, "v0"), (1, "v1"), (2, "v2")]
    assert box.received["1->2"] == 3 and not box.dropped and not box.delayed


def test_a_delay_of_two_ticks_holds_each_value_back_two_ticks():
    box = intake(LinkSpec(src=1, dst=2, delay=0.002))
    trace = feed(box, range(6))
    assert trace == [None, None, None, (0, "v0"), (1, "v1"), (2, "v2")]
    assert box.delayed["1->2"] == 5


def test_a_lossy_link_drops_and_counts_and_holds_the_last_value():
    box = intake(LinkSpec(src=1, dst=2, loss=0.5), seed=3)
    trace = feed(box, range(1, 201))
    dropped = box.dropped["1->2"]
    assert 60 < dropped < 140
    assert box.received["1->2"] == 200  # ticks 1..200 take in the samples 0..199
    kept = [h for h in trace if h is not None]
    assert all(a[0] <= b[0] for a, b in itertools.pairwise(kept))  # never goes back


def test_same_seed_same_intake_other_seed_other():
    spec = LinkSpec(src=1, dst=2, loss=0.3, burst=Burst(p_gb=0.05, p_bg=0.3))
    a, b, c = (feed(intake(spec, seed=s), range(300)) for s in (1, 1, 2))
    assert a == b != c


def test_a_scheduled_cut_drops_the_values_sampled_after_it_until_the_restore():
    cuts = [CutStep(tick=5, src=1, dst=2, cut=True), CutStep(tick=9, src=1, dst=2, cut=False),
            CutStep(tick=2, src=3, dst=1, cut=True)]  # another receiver's: ignored here
    box = intake(cuts=cuts)
    trace = feed(box, range(13))
    assert [h[0] if h else None for h in trace] == [None, 0, 1, 2, 3, 4, 5, 5, 5, 5, 5, 10, 11]
    assert box.dropped["1->2"] == 4  # samples 6, 7, 8, 9


def test_a_dropped_measurement_leaves_the_last_one_in_use():
    box = intake(LinkSpec(src="plant", dst=2, cut=[(0.002, 0.004)]))
    got = [box.measurement(k, f"m{k}", now=k) for k in range(6)]
    assert got == ["m0", "m1", "m1", "m1", "m4", "m5"]
    assert box.dropped["plant->2"] == 2 and box.received["plant->2"] == 6


def test_nothing_measured_yet_is_none():
    box = intake(LinkSpec(src="plant", dst=2, loss=1.0))
    assert box.measurement(0, "m0", now=0) is None


def test_a_value_taken_in_after_its_tick_is_late():
    box = intake()
    box.consensus(1, 2, "old", now=5)
    assert box.late["1->2"] == 1


def test_realtime_delays_are_wall_seconds_after_arrival():
    box = intake(LinkSpec(src=1, dst=2, delay=0.5), lockstep=False)
    box.consensus(1, 0, "x", now=100.0, arrived=100.0)
    box.release(100.4)
    assert box.held == {}
    box.release(100.5)
    assert box.held == {1: (0, "x")}


def test_a_live_cut_drops_until_the_restore():
    box = intake()
    assert box.apply(LinkCommand(run="r", tick=0, t=0.0, sender="operator/x", action="cut",
                                 src=1, dst=2)) == ["1->2"]
    feed(box, range(5))
    assert box.dropped["1->2"] == 4
    summary = box.flush(5)
    assert [(s.kind, s.link, s.value) for s in summary] == [("drops", "1->2", 4.0)]
    assert "live cut" in summary[0].text


def test_summaries_come_once_per_link_and_window():
    box = intake(LinkSpec(src=1, dst=2, loss=0.5), LinkSpec(src=3, dst=2, delay=0.001))
    summaries = []
    for k in range(35):
        summaries += box.roll(k)
        if k:
            box.consensus(1, k - 1, k, now=k)
            box.consensus(3, k - 1, k, now=k)
        box.release(k)
    summaries += box.flush(35)
    windows = [(s.kind, s.link) for s in summaries]
    assert windows.count(("delays", "3->2")) == 4  # ticks 0-9, 10-19, 20-29, 30-34
    assert len(set(windows)) == 2 and windows.count(("drops", "1->2")) <= 4
    assert sum(s.value for s in summaries if s.kind == "drops") == box.dropped["1->2"]
    assert sum(s.value for s in summaries if s.kind == "delays") == box.delayed["3->2"] == 34


def test_cut_windows_are_announced_where_they_start_and_end():
    box = intake(LinkSpec(src=1, dst=2, cut=[(0.005, 0.012)]))
    notes = {k: [(s.kind, s.link) for s in box.roll(k) if s.kind in ("cut", "restore")]
             for k in range(20)}
    assert {k: v for k, v in notes.items() if v} == {5: [("cut", "1->2")],
                                                     12: [("restore", "1->2")]}


@settings(max_examples=40, deadline=None)
@given(loss=st.floats(0.0, 1.0), seed=st.integers(0, 2**32), n=st.integers(1, 120),
       delay=st.sampled_from([0.0, 0.001, 0.003]))
def test_summaries_add_up_to_the_counters(loss, seed, n, delay):
    box = intake(LinkSpec(src=1, dst=2, loss=loss, delay=delay), seed=seed)
    summaries = []
    for k in range(n):
        summaries += box.roll(k)
        if k:
            box.consensus(1, k - 1, k, now=k)
        box.release(k)
    summaries += box.flush(n)
    dropped = sum(s.value for s in summaries if s.kind == "drops")
    delayed = sum(s.value for s in summaries if s.kind == "delays")
    assert dropped == box.dropped["1->2"]
    assert delayed == box.delayed["1->2"]
    assert dropped + (box.received["1->2"] - dropped) == box.received["1->2"] == n - 1
    assert all(s.value > 0 for s in summaries)


@pytest.mark.parametrize("dst", [1, 3])
def test_only_the_links_into_the_receiver_count(dst):
    box = intake(LinkSpec(src="*", dst="*", loss=1.0), dst=dst)
    assert {k[1] for k in box.links} == {dst}


def test_realtime_measurements_are_used_when_they_arrive():
    box = intake(lockstep=False)
    assert [box.measurement(k, f"m{k}", now=10.0 + k * 1e-3) for k in range(3)] == [
        "m0", "m1", "m2"]
    late = intake(LinkSpec(src="plant", dst=2, delay=0.0015), lockstep=False)
    assert late.measurement(0, "m0", now=1.0) is None
    assert late.measurement(1, "m1", now=1.001) is None
    assert late.measurement(2, "m2", now=1.002) == "m0"  # 1.5 ms after it came
