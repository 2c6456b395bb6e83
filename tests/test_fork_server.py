"""The fork server keeps a child's guarantees: its handle, its exit code, its log, its end.

::

    test (a launcher)  --request--> fork server (python -m gridswarm.run.zygote)
         ^  pidfd, exit code  <---        | fork
         |                                v
         +--- SIGTERM / SIGKILL ------> child (python -m bus.router / gridswarm.cli ...)

    launcher SIGKILLed => fork server ends (PDEATHSIG, and its socket reads EOF)
                       => child ends (PDEATHSIG from the single-threaded server)

Each child is a :class:`gridswarm.run.children.Child` with the fork server as its spawner, as
the launcher makes them: it shows in ``ps`` with its own command line, its output goes to its
own log, its exit code (or the signal that ended it) comes back through its handle, and it
ends when the process that started the server is killed.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from gridswarm.run.children import Child, read_line
from gridswarm.run.forkserver import DISABLE_ENV, Forked, fork_server

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[1]
ROUTER = [sys.executable, "-m", "bus.router"]


@pytest.fixture
def spawner():
    """A fork server for the test, ended after it."""
    with fork_server() as server:
        assert server is not None, "no fork server on this machine"
        yield server


@pytest.fixture
def children():
    """Children started by the test, each stopped (and reaped) after it."""
    started: list[Child] = []
    yield started
    for child in started:
        child.stop(10.0)


def _cmdline(pid: int) -> list[str]:
    return (Path("/proc") / str(pid) / "cmdline").read_bytes().decode().rstrip("\0").split("\0")


def _ends_within(pid: int, timeout: float) -> bool:
    """True if process ``pid`` (not our child) ends within ``timeout`` s (or is gone)."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    try:
        return bool(select.select([fd], [], [], timeout)[0])
    finally:
        os.close(fd)


def test_a_forked_router_is_a_process_of_its_own_with_its_command_line_and_exit_code(
    tmp_path, spawner, children
):
    router = Child("router", [*ROUTER, "--run-file", str(tmp_path / "router.json")],
                   tmp_path / "logs" / "router.log", "router", spawner=spawner)  # fmt: skip
    children.append(router)
    router.start(stdout_pipe=True)
    assert isinstance(router.proc, Forked)  # from the server, not a fresh interpreter
    assert read_line(router.proc, 60.0).startswith("READY tcp/")
    assert router.pid not in (os.getpid(), spawner.proc.pid)
    assert _cmdline(router.pid) == router.argv  # what ps shows: the command it runs
    assert os.getsid(router.pid) == router.pid  # its own session, as start_new_session gives
    router.signal(signal.SIGTERM)
    assert router.wait(60.0) and router.returncode == 0
    assert "router stopped (SIGTERM)" in router.log_path.read_text()


def test_exit_codes_come_back_through_the_handle(tmp_path, spawner, children):
    """A command's own code (2: one line for a bad input), and a signal's (negative)."""
    info = Child("info", [sys.executable, "-m", "gridswarm.cli", "info",
                          str(tmp_path / "missing.mcap")], tmp_path / "info.log", "info",
                 spawner=spawner)  # fmt: skip
    killed = Child("router", list(ROUTER), tmp_path / "router.log", "router", spawner=spawner)
    children += [info, killed]
    info.start()
    killed.start(stdout_pipe=True)
    assert isinstance(info.proc, Forked) and isinstance(killed.proc, Forked)
    assert info.wait(60.0) and info.returncode == 2
    [line] = info.log_path.read_text().splitlines()
    assert "missing.mcap" in line
    assert read_line(killed.proc, 60.0).startswith("READY")
    killed.signal(signal.SIGKILL)
    assert killed.wait(60.0) and killed.returncode == -signal.SIGKILL


_LAUNCHER = """
import sys
from pathlib import Path
from gridswarm.run.children import Child, read_line
from gridswarm.run.forkserver import fork_server

with fork_server() as server:
    child = Child("router", [sys.executable, "-m", "bus.router"], Path(sys.argv[1]), "router",
                  spawner=server)
    child.start(stdout_pipe=True)
    read_line(child.proc, 60.0)
    print(type(child.proc).__name__, server.proc.pid, child.pid, flush=True)
    sys.stdin.read()  # until the test kills this process (or closes its stdin)
"""


def test_a_child_forked_by_the_server_ends_when_its_launcher_is_killed(tmp_path):
    """SIGKILL leaves the launcher no chance to stop anything: the kernel and the server's
    socket end the chain (a child that outlived it would keep running for ever)."""
    script = tmp_path / "launcher.py"
    script.write_text(textwrap.dedent(_LAUNCHER))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop(DISABLE_ENV, None)
    launcher = subprocess.Popen([sys.executable, str(script), str(tmp_path / "router.log")],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                env=env)  # fmt: skip
    try:
        ready, _, _ = select.select([launcher.stdout], [], [], 120)
        assert ready, "the launcher did not start its child"
        kind, server, child = launcher.stdout.readline().split()
        assert kind == "Forked"
        launcher.kill()
        launcher.wait(60)
        assert _ends_within(int(server), 60), "the fork server outlived its launcher"
        assert _ends_within(int(child), 60), "the forked child outlived its launcher"
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
        launcher.stdin.close()
        launcher.stdout.close()


def test_without_the_server_children_start_the_ordinary_way(tmp_path, monkeypatch, children):
    monkeypatch.setenv(DISABLE_ENV, "0")
    with fork_server() as server:
        assert server is None
        child = Child("router", list(ROUTER), tmp_path / "router.log", "router", spawner=server)
        children.append(child)
        child.start(stdout_pipe=True)
        assert isinstance(child.proc, subprocess.Popen)
        assert read_line(child.proc, 60.0).startswith("READY")
