"""The recorder as a real process, fed by a real publishing session through a real router.

    publisher (client) --\\                        /--> run.mcap (+ run.rrd)
                          router (bus.router) --> recorder process
    control/stop -------/                        \\--> liveliness gs/<run>/alive/recorder/main

Readiness is the recorder's liveliness token; the end is its exit. No sleeps, free ports only.
"""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import pytest

from bus import keys
from bus import messages as bm
from bus.session import open_session, publisher
from gridswarm.recording.mcap.reader import check_mcap, iter_messages, read_summary
from gridswarm.recording.recover import recover_mcap
from gridswarm.recording.synthetic import RecorderProcess, publish_all, synthetic_messages

pytestmark = pytest.mark.processes

FAST = ["--no-rrd", "--config-timeout-s", "0", "--linger-s", "2"]


@pytest.fixture
def bus(locator):
    """A client session on a fresh router; yields (locator, session)."""
    with open_session(locator, mode="client") as session:
        yield locator, session


def _stop(session, run: str) -> None:
    with publisher(session, keys.stop(run)) as pub:
        pub.put(bm.encode(bm.Control(run=run, tick=0, t=0.0, sender="launcher/main",
                                     action="stop", text="test")))  # fmt: skip


def test_every_message_is_recorded_in_order(bus, tmp_path: Path) -> None:
    locator, session = bus
    msgs = list(synthetic_messages("r1", n_dg=5, n_ticks=400))
    with RecorderProcess(session, "r1", locator, tmp_path, FAST) as rec:
        sent = publish_all(session, msgs)
        _stop(session, "r1")
        code, out, err = rec.wait()
    assert code == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["stopped_by"] == "stop command" and result["gaps"] == {}
    got = [(r.key, r.data) for r in iter_messages(tmp_path / "run.mcap")]
    assert got[:-1] == [(k, bm.encode(m)) for k, m in msgs] and sent == len(msgs)
    assert got[-1][0] == keys.stop("r1")
    summary = read_summary(tmp_path / "run.mcap")
    assert summary.finished and int(summary.recorder["messages"]) == len(msgs) + 1


def test_sigterm_finishes_the_file_and_rrd(bus, tmp_path: Path) -> None:
    locator, session = bus
    args = ["--config-timeout-s", "0"]
    with RecorderProcess(session, "r2", locator, tmp_path, args) as rec:
        n = publish_all(session, synthetic_messages("r2", n_dg=2, n_ticks=100))
        rec.proc.send_signal(signal.SIGTERM)  # some may still be in flight: at most n recorded
        code, out, err = rec.wait()
    assert code == 0, err
    check_mcap(tmp_path / "run.mcap")
    assert json.loads(out.strip().splitlines()[-1])["stopped_by"] == "signal"
    assert 0 < read_summary(tmp_path / "run.mcap").message_count <= n
    assert (tmp_path / "run.rrd").stat().st_size > 0


def test_sigkill_then_recover_loses_at_most_about_a_second(bus, tmp_path: Path) -> None:
    """Publish at 1 kHz pace for 2.5 s, SIGKILL the recorder, recover the file."""
    locator, session = bus
    msgs = list(synthetic_messages("r3", n_dg=3, n_ticks=2500))
    with RecorderProcess(session, "r3", locator, tmp_path, FAST) as rec:
        pubs = {}
        t0 = time.perf_counter()
        killed_tick = None
        try:
            for key, msg in msgs:
                if key not in pubs:
                    pubs[key] = publisher(session, key)
                ahead = t0 + msg.tick * 1e-3 - time.perf_counter()
                if ahead > 0:
                    time.sleep(ahead)  # pacing at 1 kHz, not a readiness wait (noqa: sleep-ok)
                pubs[key].put(bm.encode(msg))
                if msg.tick == 2400 and killed_tick is None:
                    killed_tick = msg.tick
                    rec.kill()
                    break
        finally:
            for pub in pubs.values():
                pub.undeclare()
    with pytest.raises(ValueError, match="unfinished"):
        check_mcap(tmp_path / "run.mcap")
    result = recover_mcap(tmp_path / "run.mcap")
    check_mcap(result.out)
    ticks = [r.msg.tick for r in iter_messages(result.out) if isinstance(r.msg, bm.State)]
    assert ticks and max(ticks) >= killed_tick - 1000 - 200  # flush_s = 1 s plus slack
    assert ticks == sorted(ticks)


def test_gaps_are_reported_not_hidden(bus, tmp_path: Path) -> None:
    """Ticks missing on a per-tick key (lost before the recorder) are counted and said."""
    locator, session = bus
    msgs = [(k, m) for k, m in synthetic_messages("r4", n_dg=1, n_ticks=50)
            if not (isinstance(m, bm.State) and m.tick in (10, 11, 12))]  # fmt: skip
    with RecorderProcess(session, "r4", locator, tmp_path, FAST) as rec:
        publish_all(session, msgs)
        _stop(session, "r4")
        code, out, err = rec.wait()
    assert code == 0, err
    assert json.loads(out.strip().splitlines()[-1])["gaps"] == {keys.state("r4", 1): 3}
    assert "missing" in err
    assert json.loads(read_summary(tmp_path / "run.mcap").recorder["gaps"]) == {
        keys.state("r4", 1): 3}  # fmt: skip


def test_existing_recording_is_not_overwritten(bus, tmp_path: Path) -> None:
    import subprocess
    import sys

    locator, _ = bus
    (tmp_path / "run.mcap").write_bytes(b"precious")
    done = subprocess.run(
        [sys.executable, "-m", "gridswarm.cli", "recorder", "--run", "r5", "--connect", locator,
         "--out", str(tmp_path), "--config-timeout-s", "0"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2 and "already exists" in done.stderr
    assert done.stderr.count("\n") == 1
    assert (tmp_path / "run.mcap").read_bytes() == b"precious"


def _port_open(port: int) -> bool:
    import socket

    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _viewer_rows(saved: Path) -> int:
    """Rows of DG1's voltage in a file a Rerun server is streaming to (-1: none readable yet)."""
    import warnings

    from rerun.chunk import RrdReader

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a stream saved by the server has no footer yet
            chunks = list(RrdReader(saved).stream())
    except Exception:  # not there yet, or its last chunk half written
        return -1
    return sum(c.num_rows for c in chunks if c.entity_path == "/voltage/dg1" and not c.is_static)


def test_live_viewer_gets_the_run_while_it_is_recorded(bus, tmp_path: Path) -> None:
    """A Rerun gRPC server that saves what it receives stands in for the viewer."""
    import subprocess

    import rerun_cli

    from bus.session import free_port

    exe = str(Path(rerun_cli.__file__).parent / "rerun")  # the binary, not its Python wrapper
    port = free_port()
    saved = tmp_path / "viewer.rrd"
    server = subprocess.Popen([exe, "--serve-grpc", "--port", str(port), "--save", str(saved)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        deadline = time.monotonic() + 30
        while not _port_open(port):
            assert server.poll() is None and time.monotonic() < deadline, "no rerun server"
            time.sleep(0.05)  # the rerun binary gives no readiness signal (noqa: sleep-ok)
        locator, session = bus
        args = [*FAST, "--viewer", f"127.0.0.1:{port}"]
        with RecorderProcess(session, "r6", locator, tmp_path / "out", args) as rec:
            publish_all(session, synthetic_messages("r6", n_dg=2, n_ticks=300))
            _stop(session, "r6")
            code, _, err = rec.wait()
        assert code == 0, err
        state = keys.state("r6", 1)
        recorded = sum(r.key == state for r in iter_messages(tmp_path / "out" / "run.mcap"))
        assert recorded == 301
        # The server writes what it has received as it goes, and may still be taking in the
        # last batch when the recorder has gone: wait for the file to catch up, then stop it.
        deadline = time.monotonic() + 20
        while (rows := _viewer_rows(saved)) < recorded and time.monotonic() < deadline:
            time.sleep(0.05)  # no signal but the file itself (noqa: sleep-ok)
    finally:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(20)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
    assert rows == recorded == _viewer_rows(saved)
    assert not (tmp_path / "out" / "run.rrd").exists()  # --no-rrd: the viewer only


def test_receive_time_is_read_as_each_sample_arrives(bus) -> None:
    """The recorder's inbox stamps samples as they come while its writer is not taking them."""
    import zenoh

    from gridswarm.recording.receiver import SampleQueue as _Inbox

    locator, session = bus
    spacing_ns, n = 5_000_000, 20
    key = keys.event("lag", "test", "pub")
    with open_session(locator, mode="client") as listener, \
            listener.declare_subscriber("gs/lag/**", zenoh.handlers.FifoChannel(64)) as sub, \
            _Inbox(sub, 1024) as inbox, publisher(session, key) as pub:  # fmt: skip
        for k in range(n):
            pub.put(bm.encode(bm.Event(run="lag", tick=k, t=0.0, sender="test/pub",
                                       kind="start")))  # fmt: skip
            time.sleep(spacing_ns / 1e9)  # paces the publisher (noqa: sleep-ok)
        deadline = time.monotonic() + 10
        got = []
        while len(got) < n and time.monotonic() < deadline:
            item = inbox.try_recv()  # taken only now, long after the first arrived
            if item is None:
                time.sleep(0.001)  # the last samples have no signal (noqa: sleep-ok)
                continue
            got.append(item)
    assert len(got) == n
    stamps = [t for t, _, _, _ in got]
    pubs = [p for _, _, _, p in got]
    assert all(t >= p for t, p in zip(stamps, pubs, strict=True))
    # stamped at arrival: spread like the publishing, not bunched at the moment of taking
    assert stamps[-1] - stamps[0] > 0.5 * (n - 1) * spacing_ns
