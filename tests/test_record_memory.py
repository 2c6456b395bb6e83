"""The recorder's memory does not grow with the length of the run.

    synthetic run, K ticks --publisher--> router --> recorder process (--capacity 2048)
                                                      |--> run.mcap
                                                      `--> run.rrd, streamed in batches
    peak RSS (the recorder's own getrusage) at K = 2000 and at K = 14000

The recorder used to keep every State and Setpoint of a run in Python lists for the ``.rrd``
(about 209 bytes a message, measured): the longer run below would then need about 25 MB more
than the short one. Streaming the ``.rrd`` in batches keeps the difference small; the queue of
samples waiting for the recorder is bounded by ``--capacity``.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bus import keys
from bus import messages as bm
from bus.router import RouterProcess
from bus.session import open_session, publisher
from swarm.mcapread import iter_messages, read_summary
from swarm.recordings import RecorderProcess, publish_all, synthetic_messages

pytestmark = [pytest.mark.processes, pytest.mark.slow]

N_DG = 5
GROWTH_BOUND_KB = 12_000
"""Allowed growth of the peak between the two runs (the old lists: about 25 000 KiB)."""


@pytest.fixture(scope="module")
def bus():
    with RouterProcess() as router, open_session(router.locator, mode="client") as session:
        yield router.locator, session


def _record(bus, out: Path, run: str, n_ticks: int) -> dict:
    locator, session = bus
    args = ["--config-timeout-s", "0", "--linger-s", "2", "--capacity", "2048"]
    with RecorderProcess(session, run, locator, out, args) as rec:
        sent = publish_all(session, synthetic_messages(run, n_dg=N_DG, n_ticks=n_ticks))
        with publisher(session, keys.stop(run)) as pub:
            pub.put(bm.encode(bm.Control(run=run, tick=0, t=0.0, sender="launcher/main",
                                         action="stop", text="test")))  # fmt: skip
        code, stdout, stderr = rec.wait(timeout=600)
    assert code == 0, stderr
    result = json.loads(stdout.strip().splitlines()[-1])
    own = sum(r.key.startswith(f"gs/{run}/event/recorder/")  # its own 'behind' notes
              for r in iter_messages(out / "run.mcap", kinds=["event"]))  # fmt: skip
    assert read_summary(out / "run.mcap").message_count == sent + 1 + own  # all, and stop
    assert (out / "run.rrd").stat().st_size > 0 and result["rrd"]
    return result


def test_peak_memory_does_not_grow_with_the_run(bus, tmp_path: Path) -> None:
    short = _record(bus, tmp_path / "short", "mem-short", 2_000)
    long = _record(bus, tmp_path / "long", "mem-long", 14_000)
    growth = long["max_rss_kb"] - short["max_rss_kb"]
    assert growth < GROWTH_BOUND_KB, (short["max_rss_kb"], long["max_rss_kb"])


def test_messages_waiting_for_the_writer_do_not_hold_their_receive_buffers(bus) -> None:
    """Messages that arrive one per batch and wait for the recorder's writer cost about their size.

    ::

        publisher (express: one message per batch) --> router --> FIFO --> inbox (copies)
        5 000 messages held as the inbox hands them on; resident memory before and after

    A Zenoh sample keeps alive the receive buffer it came in; the recorder used to queue the
    samples themselves (65,536 of them), about 8 KiB each when they come one per batch
    (measured: 83 MB for 10 000), which is how its memory followed its backlog in the soak.
    """
    import zenoh

    from swarm.recorder_loop import FIFO_SAMPLES, Inbox

    locator, session = bus
    n, run = 5_000, "inbox-mem"
    payload = bm.encode(bm.Event(run=run, tick=0, t=0.0, sender="test/pub", kind="start",
                                 text="x" * 200))  # fmt: skip
    with (open_session(locator, mode="client") as rx,
          rx.declare_subscriber(keys.all(run), zenoh.handlers.FifoChannel(FIFO_SAMPLES)) as sub,
          Inbox(sub, n) as inbox,
          session.declare_publisher(keys.event(run, "test", "pub"), express=True,
                                    congestion_control=zenoh.CongestionControl.BLOCK) as pub):
        before = _rss_kb()
        for _ in range(n):
            pub.put(payload)
        got = [inbox.recv(60.0) for _ in range(n)]  # held here, as they wait in the recorder
        growth = _rss_kb() - before
    assert growth < 2 * n, f"{growth} KiB for {n} messages"  # < 2 KiB each (was about 8)
    assert all(item is not None and item[2] == payload for item in got)


def _rss_kb() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS in /proc/self/status")
