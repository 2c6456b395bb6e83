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
import subprocess
import sys
from pathlib import Path

import pytest

from bus import keys
from bus import messages as bm
from bus.router import RouterProcess
from bus.session import open_session, publisher
from gridswarm.recording.mcap.reader import iter_messages, read_summary
from gridswarm.recording.synthetic import RecorderProcess, publish_all, synthetic_messages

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


STREAM_MINUTES = 6
STREAM_GROWTH_BOUND_KB = 12_000
"""Allowed growth of the recorder's ``.rrd`` side from minute 1 to minute 6 (when it streamed
``run.rrd`` as it recorded, the Rerun SDK's index of every chunk written: 34 000 KiB, measured)."""
BUILD_GROWTH_BOUND_KB = 12_000
"""Allowed growth of the peak of ``run.rrd`` written from the MCAP, 2 000 ticks to 24 000."""

_STREAM_DRIVER = """
import json, sys
from pathlib import Path
from gridswarm.recording.mcap.writer import RunMetadata
from gridswarm.recording.recorder import RecorderConfig, _rrd_stream
from gridswarm.recording.synthetic import synthetic_messages
from gridswarm.recording.rrd.writer import preload
from gridswarm.recording.rrd.series import RrdCollector

def rss_kb():
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])

out, minutes = Path(sys.argv[1]), float(sys.argv[2])
edges = ((1, 2), (2, 1), (2, 3), (3, 2), (3, 4), (4, 3), (4, 5), (5, 4))
meta = RunMetadata(run="mem-stream", n_dg=5, pins=(1,), edges=edges, ts=5e-3)
preload()
collector, samples = RrdCollector(), {}
with _rrd_stream(RecorderConfig(run=meta.run, connect=(), out=out), meta) as stream:
    ticks = int(minutes * 60 * 200)
    for n, (_, msg) in enumerate(synthetic_messages(meta.run, n_ticks=ticks, ts=5e-3)):
        collector.feed(n, msg)
        k = getattr(msg, "tick", 0)
        if type(msg).__name__ == "Clock" and k and k % 100 == 0:  # every simulated half second
            stream.push(collector.drain(meta))
            if stream.active:
                stream._rec.flush()  # as a recorder that keeps up: nothing waits in the sink
            if k % 12_000 == 0:
                samples[k // 12_000] = rss_kb()
    stream.push(collector.drain(meta))
    stream.finish(collector.drain(meta))
print(json.dumps(samples))
"""

_BUILD_DRIVER = """
import resource, sys
from pathlib import Path
from gridswarm.recording.synthetic import write_synthetic
from gridswarm.recording.rrd.check import verify_rrd
from gridswarm.recording.rrd.writer import preload, rrd_from_mcap
out, n = Path(sys.argv[1]), int(sys.argv[2])
preload()
write_synthetic(out / "run.mcap", n_ticks=n, ts=5e-3)
verify_rrd(rrd_from_mcap(out / "run.mcap", out / "run.rrd"))
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def _driver(script: str, *args: object) -> str:
    proc = subprocess.run([sys.executable, "-c", script, *map(str, args)], capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip().splitlines()[-1]


def test_what_the_recorder_sends_to_rerun_while_recording_does_not_grow(tmp_path: Path) -> None:
    """The recorder's ``.rrd`` side fed six simulated minutes of a 200 Hz run, in a fresh process.

    ::

        synthetic run, 5 DGs, 72 000 ticks --RrdCollector--> the recorder's RrdStream (no viewer)
        a batch every simulated half second (as the recorder, every half second of wall time)
        resident memory at the end of minute 1 and of minute 6

    The Rerun SDK keeps an index entry of every chunk a file sink writes until the file closes
    (about 30 chunks a batch here); the recorder used to write
    ``run.rrd`` that way while it recorded.
    """
    samples = json.loads(_driver(_STREAM_DRIVER, tmp_path, STREAM_MINUTES))
    rss = {int(k): v for k, v in samples.items()}
    assert rss[STREAM_MINUTES] - rss[1] < STREAM_GROWTH_BOUND_KB, rss


def test_run_rrd_written_from_the_mcap_streams_in_batches(tmp_path: Path) -> None:
    """``run.rrd`` from a finished MCAP: the peak does not follow the length of the run.

    ::

        synthetic MCAP, 5 DGs, 2 000 | 24 000 ticks --rrd_from_mcap--> run.rrd, peak RSS of each
    """
    (tmp_path / "short").mkdir(), (tmp_path / "long").mkdir()
    short = int(_driver(_BUILD_DRIVER, tmp_path / "short", 2_000))
    long = int(_driver(_BUILD_DRIVER, tmp_path / "long", 24_000))
    assert long - short < BUILD_GROWTH_BOUND_KB, (short, long)


_HOLD_DRIVER = """
import json, sys
from pathlib import Path
import zenoh
from bus import keys
from bus import messages as bm
from bus.session import open_session
from gridswarm.recording.receiver import FIFO_SAMPLES, SampleQueue

def rss_kb():
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])

locator, n, warm = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
run = "inbox-mem"
payload = bm.encode(bm.Event(run=run, tick=0, t=0.0, sender="test/pub", kind="start",
                             text="x" * 200))
with (open_session(locator, mode="client") as tx, open_session(locator, mode="client") as rx,
      rx.declare_subscriber(keys.all(run), zenoh.handlers.FifoChannel(FIFO_SAMPLES)) as sub,
      SampleQueue(sub, n + warm) as inbox,
      tx.declare_publisher(keys.event(run, "test", "pub"), express=True,
                           congestion_control=zenoh.CongestionControl.BLOCK) as pub):
    for _ in range(warm):  # every thread and pool of both sessions in use before the first count
        pub.put(payload)
    held = [inbox.recv(60.0) for _ in range(warm)]
    before = rss_kb()
    for _ in range(n):
        pub.put(payload)
    got = [inbox.recv(60.0) for _ in range(n)]  # held here, as they wait in the recorder
    growth = rss_kb() - before
    ok = all(item is not None and item[2] == payload for item in held + got)
print(json.dumps({"growth_kb": growth, "all_received": ok}))
"""


def test_messages_waiting_for_the_writer_do_not_hold_their_receive_buffers(bus) -> None:
    """Messages that arrive one per batch and wait for the recorder's writer cost about their size.

    ::

        publisher (express: one message per batch) --> router --> FIFO --> queue (copies)
        in a fresh process: 500 messages to warm up, then 5 000 held as the queue hands them
        on; resident memory before and after the 5 000

    A Zenoh sample keeps alive the receive buffer it came in; the recorder used to queue the
    samples themselves (65,536 of them), about 8 KiB each when they come one per batch
    (measured: 83 MB for 10 000), which is how its memory followed its backlog in the soak.
    Measured in a process of its own: in the test runner's, the resident size also moved with
    what earlier tests had left in its heap (15 MB once in a whole-suite run).
    """
    locator, _ = bus
    n = 5_000
    done = json.loads(_driver(_HOLD_DRIVER, locator, n, 500))
    assert done["all_received"]
    assert done["growth_kb"] < 2 * n, f"{done['growth_kb']} KiB for {n} messages"  # < 2 KiB each
