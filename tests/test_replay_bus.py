"""Replay of a recording onto a real router, consumed by a subscriber as if live.

    run.mcap --replay (this process)--> router (bus.router) --> subscriber (FIFO, this process)
    run.mcap --gridswarm replay (child, own router)--> prints where it listens

The replayer waits for the subscriber to match before sending; nothing here sleeps.
"""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh

from bus.session import open_session
from gridswarm.recording.mcap.reader import iter_messages
from gridswarm.recording.replay import ReplayConfig, main
from gridswarm.recording.synthetic import write_synthetic

pytestmark = pytest.mark.processes


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A 1 s recording (1001 ticks of 2 DGs at 1 ms)."""
    return write_synthetic(tmp_path_factory.mktemp("replay") / "run.mcap", "r1", n_dg=2,
                           n_ticks=1000)  # fmt: skip


def _collect(session, key_expr: str, n: int, run) -> list[tuple[str, bytes]]:
    """Subscribe, call ``run()``, and wait (on an event, at most 30 s) for ``n`` samples."""
    got: list[tuple[str, bytes]] = []
    enough = threading.Event()

    def take(sample: zenoh.Sample) -> None:
        got.append((str(sample.key_expr), sample.payload.to_bytes()))
        if len(got) >= n:
            enough.set()

    with session.declare_subscriber(key_expr, take):
        result = run()
        enough.wait(30)
    return list(got), result


def test_speed_0_delivers_every_message_in_order(recording: Path, locator: str) -> None:
    expected = [(r.key, r.data) for r in iter_messages(recording, decode=False)]
    with open_session(locator, mode="client") as session:
        got, result = _collect(session, "gs/r1/**", len(expected), lambda: main(
            ReplayConfig(recording, speed=0, connect=(locator,), wait_s=10)))  # fmt: skip
    assert result.sent == len(expected)
    assert got == expected


def test_new_prefix(recording: Path, locator: str) -> None:
    expected = [(r.key.replace("gs/r1", "gs/again"), r.data)
                for r in iter_messages(recording, decode=False)]  # fmt: skip
    with open_session(locator, mode="client") as session:
        got, _ = _collect(session, "gs/again/**", len(expected), lambda: main(
            ReplayConfig(recording, speed=0, prefix="gs/again", connect=(locator,), wait_s=10)))
    assert got == expected


def test_speed_1_takes_about_the_recorded_time(recording: Path, locator: str) -> None:
    with open_session(locator, mode="client") as session:
        n = sum(1 for _ in iter_messages(recording, decode=False))
        got, result = _collect(session, "gs/r1/**", n, lambda: main(
            ReplayConfig(recording, speed=1, connect=(locator,), wait_s=10)))  # fmt: skip
    assert len(got) == n
    assert result.recorded_s == pytest.approx(1.0, abs=0.01)
    assert 0.8 <= result.wall_s <= 3.0


def test_cli_starts_its_own_router_and_says_where(recording: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "gridswarm.cli", "replay", str(recording), "--speed", "0",
         "--wait-s", "0"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("router listening on tcp/127.0.0.1:")
    n = sum(1 for _ in iter_messages(recording, decode=False))
    assert lines[-1].startswith(f"replayed {n} messages on 8 keys")


def test_negative_speed_is_refused(recording: Path, capsys) -> None:
    from gridswarm.cli import main as cli

    assert cli(["replay", str(recording), "--speed", "-1"]) == 2
    assert "--speed" in capsys.readouterr().err
