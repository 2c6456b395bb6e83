"""Shared fixtures. Fixtures that start anything yield it and always tear it down.

::

    launch         SwarmRun(scenario, out, *flags): ``gridswarm run`` as a child, ended on exit
    run_swarm      run_swarm(scenario, out, *flags) -> Finished: one whole run, to its end
    fast_ring5     fast_ring5(path, duration=...) -> path: the quick 5-bus scenario file
    run_processes  the processes of a run (from /proc), and an end to any a failed test left
    locator        a fresh router (bus.router) as a child; yields where to connect
    wait_for_line  wait_for_line(proc, text, timeout): read a child's stderr up to a line
    small_disk     a 256 KiB tmpfs (a disk that fills); unmounted at the end; root only
    readonly_disk  a read-only tmpfs; unmounted at the end; root only
"""

import os

# small matrices: threaded OpenBLAS only costs here (see gridswarm/cli.py)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import contextlib
import json
import re
import select
import selectors
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

FAST_RING5 = """
[run]
system = "ring5"
duration = {duration}
warmup = {warmup}
initial = "steady"
ts = 1e-3
security = {security}

[control]
pins = [3]
c_v = 40.0
c_w = 40.0
c_p = 40.0
"""
"""The paper's 5-bus ring, DG3 pinned, at gains (c = 40) that converge at ts = 1 ms from the
droop steady state: few integrator steps, so a swarm run of it is quick."""


def _fast_ring5(path: Path, *, duration: float = 0.1, warmup: float = 0.0,
                security: bool = False, extra: str = "") -> Path:  # fmt: skip
    path.write_text(FAST_RING5.format(duration=duration, warmup=warmup,
                                      security=str(security).lower()) + extra)  # fmt: skip
    return path


@pytest.fixture(scope="session")
def fast_ring5():
    """``fast_ring5(path, duration=0.1, warmup=0.0, security=False, extra="")``: write
    :data:`FAST_RING5` (plus ``extra`` TOML) to ``path``; returns the path."""
    return _fast_ring5


class SwarmRun:
    """``gridswarm [FLAGS] run SCENARIO --out OUT --json`` as a child process; always ended.

    ``with SwarmRun(scenario, out, "--seed", "2") as proc: stdout, stderr = proc.communicate()``;
    ``flags`` go before ``run`` (e.g. ``("-v",)``), ``text=False`` gives bytes.
    """

    def __init__(self, scenario: Path, out: Path, *extra: str, flags: tuple[str, ...] = (),
                 text: bool = True) -> None:  # fmt: skip
        self.argv = [sys.executable, "-m", "gridswarm.cli", *flags, "run", str(scenario), "--out",
                     str(out), "--json", "--no-progress", *extra]  # fmt: skip
        self.text = text

    def __enter__(self) -> subprocess.Popen:
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=self.text, cwd=ROOT,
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


@dataclass(frozen=True)
class Finished:
    """A ``gridswarm run`` that has ended: its exit code, output and run folder."""

    returncode: int
    stdout: str
    stderr: str
    out: Path

    @property
    def report(self) -> dict:
        """The report the run printed (``--json``: its last line)."""
        assert self.returncode == 0, self.stderr
        return json.loads(self.stdout.splitlines()[-1])


class RunProcesses:
    """The OS processes of a run, found through ``/proc`` by the run id on their command line."""

    @staticmethod
    def of(run: str) -> list[int]:
        """Pids whose command line names the run (the run's children), zombies left out."""
        found = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                cmd = (entry / "cmdline").read_bytes().split(b"\0")
                status = (entry / "stat").read_text().split()[2]
            except OSError:
                continue
            if run.encode() in cmd and status != "Z":
                found.append(int(entry.name))
        return found

    @staticmethod
    def running(pid: int) -> bool:
        """True while ``pid`` exists and is not a zombie."""
        try:
            return (Path("/proc") / str(pid) / "stat").read_text().split()[2] != "Z"
        except OSError:
            return False

    @classmethod
    def wait_gone(cls, run: str, router_pid: int, timeout: float) -> None:
        """Wait until every process of the run has ended (through a pidfd each: they are not
        our children, so they cannot be waited for, but their pidfds become readable when they
        end); fail if one is still running at the deadline."""
        deadline = time.monotonic() + timeout
        for pid in [*cls.of(run), router_pid]:
            try:
                fd = os.pidfd_open(pid)
            except ProcessLookupError:
                continue  # gone already
            try:
                left = max(0.0, deadline - time.monotonic())
                ready, _, _ = select.select([fd], [], [], left)
                assert ready or not cls.running(pid), f"process {pid} of run {run} still running"
            finally:
                os.close(fd)

    @classmethod
    def end_leftovers(cls, out: Path) -> None:
        """Teardown: end any process of the run in ``out`` that is still there (a failed
        test's).

        The router and the recorder name the run's folder on their command lines; the recorder
        also names the run, which every other process of it does.
        """
        pids = set(cls.of(str(out)))
        for pid in list(pids):
            with contextlib.suppress(OSError, ValueError):
                cmd = (Path("/proc") / str(pid) / "cmdline").read_bytes().decode().split("\0")
                if "--run" in cmd:
                    pids |= set(cls.of(cmd[cmd.index("--run") + 1]))
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


@pytest.fixture(scope="session")
def run_processes() -> type[RunProcesses]:
    """:class:`RunProcesses`: ``of(run)``, ``running(pid)``, ``wait_gone(run, router_pid,
    timeout)``, ``end_leftovers(out)``."""
    return RunProcesses


@pytest.fixture(scope="session")
def run_swarm() -> Iterator:
    """``run_swarm(scenario, out, *flags, timeout=240) -> Finished``: one run to its end.

    The child is ended if the wait times out, and at the end of the session anything a run
    left behind is ended too.
    """
    started: list[Path] = []

    def run(scenario: Path, out: Path, *extra: str, timeout: float = 240.0) -> Finished:
        started.append(Path(out))
        with SwarmRun(scenario, out, *extra) as proc:
            stdout, stderr = proc.communicate(timeout=timeout)
        return Finished(proc.returncode, stdout, stderr, Path(out))

    yield run
    for out in started:
        RunProcesses.end_leftovers(out)


@pytest.fixture
def locator() -> Iterator[str]:
    """A fresh embedded router (``python -m bus.router``) on a free port; yields its locator."""
    from bus.router import RouterProcess

    with RouterProcess() as router:
        yield router.locator


def _recorded_contents(folder: Path, report: dict) -> Counter:
    """Every recorded (key, payload) of a run with its run id blanked out, as a multiset.

    The launcher's closing event carries the run's wall time, and the processes' log records
    their wall-clock times and CPU figures: what a rerun cannot repeat is left out.
    """
    from bus import keys
    from gridswarm.recording.mcap.reader import iter_messages

    run = re.escape(report["run"])
    found: Counter = Counter()
    for rec in iter_messages(folder / "run.mcap", decode=False):
        if b'"sender":"launcher/main"' in rec.data and b'"kind":"end"' in rec.data:
            continue
        if keys.parse(rec.key).kind == "log":
            continue
        key = re.sub(run, "RUN", rec.key)
        found[key, re.sub(run.encode(), b"RUN", rec.data)] += 1
    return found


@pytest.fixture(scope="session")
def recorded_contents():
    """:func:`_recorded_contents`: what two runs must share to count as the same recording."""
    return _recorded_contents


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


def _mount(point: Path, options: str) -> None:
    """``mount -t tmpfs -o OPTIONS tmpfs POINT``, or skip the test saying why it cannot."""
    point.mkdir()
    try:
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(point)],
                              capture_output=True, text=True, timeout=30)  # fmt: skip
    except FileNotFoundError:
        pytest.skip("no mount command: the full and read-only disk tests need one (and root)")
    if done.returncode != 0:
        why = " ".join(done.stderr.split()) or f"exit code {done.returncode}"
        pytest.skip(f"cannot mount a tmpfs ({why}): the full and read-only disk tests need root")


def _umount(point: Path) -> None:
    subprocess.run(["umount", str(point)], capture_output=True, timeout=30)
    if os.path.ismount(point):  # still busy (a child a failed test left): detach it
        subprocess.run(["umount", "-l", str(point)], capture_output=True, timeout=30)


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 256 KiB tmpfs mounted at ``tmp_path/small``: a disk that fills (ENOSPC) within a run.

    Needs root (``mount``); skipped with the reason otherwise. Always unmounted at the end.
    """
    point = tmp_path / "small"
    _mount(point, "size=256k")
    try:
        yield point
    finally:
        _umount(point)


@pytest.fixture
def readonly_disk(tmp_path: Path) -> Iterator[Path]:
    """A read-only tmpfs at ``tmp_path/ro`` holding an empty folder ``run`` (EROFS on any write).

    Mounted writable, the folder made, then remounted read-only. Needs root; skipped with the
    reason otherwise. Always unmounted at the end.
    """
    point = tmp_path / "ro"
    _mount(point, "size=64k")
    try:
        (point / "run").mkdir()
        done = subprocess.run(["mount", "-o", "remount,ro", str(point)], capture_output=True,
                              text=True, timeout=30)  # fmt: skip
        if done.returncode != 0:
            pytest.skip(f"cannot remount read-only: {' '.join(done.stderr.split())}")
        yield point
    finally:
        _umount(point)
