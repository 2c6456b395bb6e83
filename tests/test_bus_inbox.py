"""A process's inbox: what a tick waits for, and the one wait step on a FIFO feed.

::

    publisher --State/Consensus--> [ FIFO ] --Feed.recv (loop thread)--> AgentInbox.ready()
    callback (liveliness, stop) --under Inbox.cond--> Inbox + Waker.wake --> the wait looks again

The agent's rules (lockstep: its own state of tick k and the consensus of tick k - 1 from every
live in-neighbour; realtime: any new state) need no bus; the wait step runs on a real router.
"""

from __future__ import annotations

import threading
import time

import pytest

from agents.inbox import AgentInbox
from bus import keys
from bus.decoder import Decoder
from bus.inbox import Feed, Inbox
from bus.messages import Consensus, State, encode
from bus.session import open_session, publisher
from bus.wake import Waker

RUN = "inbox"
TS = 1e-3


def state(tick: int, dg: int = 1) -> State:
    return State(run=RUN, tick=tick, t=tick * TS, sender="plant/main", dg=dg, v_od=380.0,
                 v_oq=0.0, omega=314.0, p=0.0, q=0.0, i_od=0.0, i_oq=0.0)  # fmt: skip


def consensus(tick: int, dg: int) -> Consensus:
    return Consensus(run=RUN, tick=tick, t=tick * TS, sender=f"agent/dg{dg}", dg=dg, e_v=0.0,
                     e_w=0.0, mp_p=0.0)  # fmt: skip


def test_lockstep_waits_for_every_live_neighbour_of_the_previous_tick():
    inbox = AgentInbox(in_neighbours=(2, 3), lockstep=True)
    inbox.want = 5
    assert not inbox.ready()  # no state yet
    inbox.put_state(state(5))
    assert inbox.missing() == [2, 3]
    inbox.put_consensus(consensus(4, 2))
    assert inbox.missing() == [3] and not inbox.ready()
    inbox.set_silent(3, True)  # DG3's token went: not waited for
    assert inbox.ready()
    inbox.set_silent(3, False)
    inbox.put_consensus(consensus(5, 3))  # one tick ahead counts as arrived ...
    assert inbox.ready()
    taken = inbox.take_arrivals(5)  # ... but is kept for the next tick
    assert [(c.dg, c.tick) for _, c in taken] == [(2, 4)]
    assert [(c.dg, c.tick) for _, c in inbox.arrivals] == [(3, 5)]


def test_tick_zero_needs_only_the_state_and_a_stop_ends_every_wait():
    inbox = AgentInbox(in_neighbours=(2,), lockstep=True)
    inbox.put_state(state(0))
    assert inbox.ready() and inbox.pop_state().tick == 0
    inbox.want = 1
    assert not inbox.ready()
    inbox.stop("stop command")
    inbox.stop("a second reason")
    assert inbox.ready() and inbox.stopped == "stop command"


def test_realtime_computes_on_the_newest_state_and_skips_older_ones():
    inbox = AgentInbox(in_neighbours=(2,), lockstep=False)
    inbox.want = 3
    inbox.put_state(state(2))  # older than what was computed: dropped
    assert not inbox.ready()
    for k in (3, 5, 4):
        inbox.put_state(state(k))
    assert inbox.ready()  # no neighbour is waited for
    assert inbox.pop_state().tick == 5 and not inbox.states


@pytest.mark.processes
def test_the_wait_step_takes_samples_and_a_callback_ends_it(locator):
    """Feed.recv blocks in the loop thread; a stop from another thread wakes it (no sample)."""
    key = keys.state(RUN, 1)
    inbox = AgentInbox(in_neighbours=(), lockstep=True)
    decoder = Decoder(RUN, n_dg=1, ts=TS)
    with (
        open_session(locator, mode="client") as s,
        publisher(s, key) as pub,
        Feed(s, key, State, decoder, inbox.put_state, capacity=16) as feed,
        Waker(s, period=0.01) as waker,
    ):
        pub.put(b'{"not": "a state"}')  # counted by the decoder, never put in
        pub.put(encode(state(0)))

        def has_state() -> bool:
            return bool(inbox.stopped) or inbox.has_state()

        steps = 0
        try:
            while not has_state():  # tick 0: the bad payload, then the state
                assert inbox.wait_one(waker, feed, has_state)
                steps += 1
            assert inbox.pop_state().tick == 0 and steps == 2
            assert sum(decoder.rejected.values()) == 1
            inbox.want = 1  # nothing more comes: only the stop ends this wait
            stopper = threading.Timer(0.2, lambda: (inbox.stop("stop command"), waker.wake()))
            stopper.start()
            while not has_state():
                assert inbox.wait_one(waker, feed, has_state)
        finally:
            waker.unblock()
        stopper.join()
        assert inbox.stopped == "stop command" and not inbox.states


@pytest.mark.processes
def test_the_wait_step_says_when_its_deadline_passed(locator):
    key = keys.consensus(RUN, 2)
    inbox = Inbox()
    decoder = Decoder(RUN, n_dg=2, ts=TS)
    with (
        open_session(locator, mode="client") as s,
        Feed(s, key, Consensus, decoder, lambda c: None, capacity=16) as feed,
        Waker(s, period=0.01) as waker,
    ):
        start = time.monotonic()
        due = start + 0.1
        results = []
        try:
            while not results or results[-1]:
                results.append(inbox.wait_one(waker, feed, lambda: False, due))
        finally:
            waker.unblock()
        assert results[-1] is False and time.monotonic() >= due
        assert not inbox.stopped
