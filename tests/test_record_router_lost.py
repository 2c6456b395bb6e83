"""A recorder whose router goes away ends by itself, says why, and leaves a finished file.

::

    router --> recorder (--linger-s 1)      a member publishes 50 ticks and its Stats (the
                                            recorder confirms it), then the router is ended
                                            (SIGTERM) before any stop command
    => the recorder exits on its own (no stop can come), stopped_by "router lost",
       run.mcap finished with every message sent before and the time of the loss

    router --> recorder, frozen (SIGSTOP)   a member floods it; after 5 s the router closes the
                                            recorder's session and the member's puts return;
                                            thawed (SIGCONT), then a stop command
    => the recorder says it lost its router and ends; the file is finished and names the loss

A router closes the session of a receiver that holds up a blocking message for longer than its
``wait_before_close`` (5 s by default). A recorder starved of CPU for that long lost its router
that way: it stopped receiving in the middle of a run (the publishers, no longer held up, went
on) and waited for ever for a stop command that could no longer reach it. The lost router is
what it now watches for, whatever closed the session.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bus import keys
from bus import messages as bm
from bus.liveliness import wait_alive, wait_recorded
from bus.router import RouterProcess
from bus.session import open_session, publisher
from gridswarm.recording.mcap.reader import read_summary
from gridswarm.recording.synthetic import RecorderProcess, publish_all, synthetic_messages

pytestmark = [pytest.mark.processes, pytest.mark.slow]

RUN = "lost"
PLANT = keys.Member("plant", "main")


def test_a_recorder_without_its_router_ends_and_says_why(tmp_path: Path) -> None:
    args = ["--config-timeout-s", "0", "--linger-s", "1", "--no-rrd"]
    with RouterProcess() as router, open_session(router.locator, mode="client") as session, \
            RecorderProcess(session, RUN, router.locator, tmp_path, args) as rec:  # fmt: skip
        with open_session(router.locator, mode="client") as member:
            wait_alive(member, keys.alive_all(RUN, "recorder"),
                       [keys.alive(RUN, "recorder", "main")], 30.0)  # fmt: skip
            sent = publish_all(member, synthetic_messages(RUN, n_dg=2, n_ticks=50))
            with publisher(member, keys.stats(RUN, PLANT.role, PLANT.id)) as pub:
                pub.put(bm.encode(bm.Stats(run=RUN, tick=50, t=0.05, sender=str(PLANT),
                                           role=PLANT.role, id=PLANT.id)))  # fmt: skip
            assert wait_recorded(member, RUN, PLANT, timeout=60.0) == "recorded"  # all is in
        router.stop()
        code, stdout, stderr = rec.wait(timeout=120)  # fails the test if it never ends
    assert code == 0, stderr
    result = json.loads(stdout.strip().splitlines()[-1])
    assert result["stopped_by"] == "router lost"
    assert "lost its router" in stderr
    summary = read_summary(tmp_path / "run.mcap")
    assert summary.finished
    assert summary.message_count == sent + 1  # and the Stats
    assert len(json.loads(summary.recorder["router_lost"])) == 1


def test_a_recorder_held_up_past_the_routers_patience_says_what_it_lost(tmp_path: Path) -> None:
    """The recorder is frozen (SIGSTOP) while a member floods it; the router closes its session
    after ``wait_before_close`` (5 s) and the member's puts return; once thawed (SIGCONT) the
    recorder says it lost its router and ends (with the stop command, or by itself) with a
    finished file that names the loss."""
    import os
    import signal
    import threading

    args = ["--config-timeout-s", "0", "--linger-s", "2", "--no-rrd"]
    run = "held"
    with RouterProcess() as router, open_session(router.locator, mode="client") as session, \
            RecorderProcess(session, run, router.locator, tmp_path, args) as rec:  # fmt: skip
        assert rec.proc is not None
        with open_session(router.locator, mode="client") as member:
            wait_alive(member, keys.alive_all(run, "recorder"),
                       [keys.alive(run, "recorder", "main")], 30.0)  # fmt: skip
            os.kill(rec.proc.pid, signal.SIGSTOP)
            try:
                flood = threading.Thread(target=publish_all, daemon=True, args=(
                    member, synthetic_messages(run, n_dg=5, n_ticks=5_000)))  # fmt: skip
                flood.start()
                flood.join(120)  # returns once the router has let go of the frozen recorder
                assert not flood.is_alive()
            finally:
                os.kill(rec.proc.pid, signal.SIGCONT)
            with publisher(member, keys.stop(run)) as pub:
                pub.put(bm.encode(bm.Control(run=run, tick=0, t=0.0, sender="launcher/main",
                                             action="stop", text="test")))  # fmt: skip
            code, _, stderr = rec.wait(timeout=120)  # fails the test if it never ends
    assert code == 0, stderr
    assert "lost its router" in stderr
    summary = read_summary(tmp_path / "run.mcap")
    assert summary.finished
    assert len(json.loads(summary.recorder["router_lost"])) >= 1
