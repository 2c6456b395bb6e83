"""Shared fixtures. Fixtures that start anything yield it and always tear it down."""

import os

# small matrices: threaded OpenBLAS only costs here (see swarm/cli.py)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


class SwarmRun:
    """``gridswarm run SCENARIO --out OUT --json`` as a child process; always ended on exit.

    ``with SwarmRun(scenario, out, "--seed", "2") as proc: stdout, stderr = proc.communicate()``
    """

    def __init__(self, scenario: Path, out: Path, *extra: str) -> None:
        self.argv = [sys.executable, "-m", "swarm.cli", "run", str(scenario), "--out", str(out),
                     "--json", "--no-progress", *extra]

    def __enter__(self) -> subprocess.Popen:
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, cwd=ROOT,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        return self.proc

    def __exit__(self, *exc: object) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.communicate()


@pytest.fixture(scope="session")
def launch():
    """The :class:`SwarmRun` context manager, for tests that start whole swarm runs."""
    return SwarmRun


def _wait_for_line(proc: subprocess.Popen, text: str | bytes, timeout: float) -> str | bytes:
    """Read the child's stderr until a line contains ``text``; return it (fail on end/timeout).

    Reads the file descriptor itself (no buffered readline, which could hold a line back from
    ``select``) and leaves the rest for ``communicate``, within one deadline for the whole wait.
    """
    want = text.encode() if isinstance(text, str) else text
    fd = proc.stderr.fileno()
    deadline = time.monotonic() + timeout
    buf = b""
    with selectors.DefaultSelector() as sel:
        sel.register(fd, selectors.EVENT_READ)
        while True:
            *lines, buf = buf.split(b"\n")
            for line in lines:
                if want in line:
                    return line.decode() if isinstance(text, str) else line
            left = deadline - time.monotonic()
            assert left > 0 and sel.select(left), f"no {text!r} within {timeout} s"
            chunk = os.read(fd, 65536)
            assert chunk, "the launcher ended before it got going"
            buf += chunk


@pytest.fixture(scope="session")
def wait_for_line():
    """``wait_for_line(proc, text, timeout)``: read a child's stderr up to a line with text."""
    return _wait_for_line


CHECK = ROOT / "viewers" / "check"


def _foxglove_check(path: Path) -> dict:
    """Foxglove Studio's channel parser on ``path`` (``viewers/check/check.mjs``): its report."""
    import json

    done = subprocess.run(["node", str(CHECK / "check.mjs"), str(path)], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode in (0, 1), f"check.mjs failed: {done.stderr[-2000:]}"
    return json.loads(done.stdout)


@pytest.fixture(scope="session")
def foxglove_check():
    """``foxglove_check(mcap_path)``: the Foxglove-side report of every channel of a recording.

    Installs the checker's locked npm packages first if ``make foxglove-check`` has not.
    """
    stamp = CHECK / "node_modules" / ".installed"
    lock = CHECK / "package-lock.json"
    if not stamp.exists() or stamp.stat().st_mtime < lock.stat().st_mtime:
        subprocess.run(["npm", "ci", "--no-audit", "--no-fund", "--loglevel=error"], cwd=CHECK,
                       check=True, capture_output=True, timeout=600)  # fmt: skip
        stamp.touch()
    return _foxglove_check


@pytest.fixture(scope="session")
def foxglove_schema(foxglove_check):
    """``foxglove_schema("foxglove.Log")``: that schema as Foxglove publishes it (npm)."""
    import json

    def get(name: str) -> dict:
        done = subprocess.run(["node", str(CHECK / "schema.mjs"), name], capture_output=True,
                              text=True, timeout=60, check=True)  # fmt: skip
        return json.loads(done.stdout)

    return get
