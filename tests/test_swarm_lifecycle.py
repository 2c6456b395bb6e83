"""Starting and stopping a swarm: Ctrl-C, signals, a bad scenario, a child that cannot start.

::

    gridswarm run --SIGINT-->  launcher --SIGTERM--> plant, agents (Stats published)
                                        --stop-----> recorder (run.mcap finished)
                                        --SIGTERM--> router (router.json removed)
    => exit 130 (SIGTERM: 143, SIGHUP: 129), no process of the run left, the MCAP readable

    gridswarm run --SIGKILL--> launcher gone; every child gets SIGTERM from the kernel
    => no process of the run left, no router.json claiming a live run

With ``--restart`` a killed agent is restarted and rejoins from the plant's current tick while
the plant holds its last set point. A bad scenario exits 2 with one line before anything
starts, and so does ``--out`` naming a folder that holds a run (whose files stay as they were);
a child that fails to start (here the router, whose port is taken) exits 2 with one line
naming it, and nothing of the run is left running.
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from bus import keys, security
from bus import messages as bm
from bus.decoder import Decoder
from bus.session import open_session
from gridswarm.recording.mcap.reader import check_mcap, iter_messages

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(params=[30.0])
def launcher(tmp_path, request, launch, fast_ring5, run_processes):
    """Start ``gridswarm -v run`` of a long scenario; yields (process, out folder).

    The param is a duration, or a tuple (duration, *flags); a flag "secured" sets
    ``[run] security = true`` instead of being passed on. The process's output is bytes.
    """
    duration, *extra = request.param if isinstance(request.param, tuple) else (request.param,)
    secured = "secured" in extra
    extra = [e for e in extra if e != "secured"]
    scenario = fast_ring5(tmp_path / "long.toml", duration=duration, warmup=0.05,
                          security=secured)  # fmt: skip
    out = tmp_path / "run"
    try:
        with launch(scenario, out, *extra, flags=("-v",), text=False) as proc:
            yield proc, out
    finally:
        run_processes.end_leftovers(out)


def test_live_cut_then_sigint_stops_everything_and_leaves_a_readable_mcap(
    launcher, wait_for_line, run_processes
):
    proc, out = launcher
    wait_for_line(proc, b"router at", timeout=60)
    info = json.loads((out / "router.json").read_text())
    with _Watch(info["run"], info["locator"]) as watch:
        assert watch.ticking.wait(120), "the run did not start ticking"
        link = subprocess.run(
            [sys.executable, "-m", "gridswarm.cli", "link", info["run"], "--cut", "2-3",
             "--dir", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=60)
        assert link.returncode == 0, link.stderr
        assert watch.live_cut.wait(60), "the agent did not apply the live cut"
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=120)
    assert proc.returncode == 130
    assert run_processes.of(info["run"]) == []
    assert not run_processes.running(info["pid"])  # the router
    check_mcap(out / "run.mcap")
    kinds = {rec.key.rsplit("/", 1)[-1] for rec in iter_messages(out / "run.mcap")}
    assert {"state", "setpoint", "consensus", "link", "stop"} <= kinds
    texts = [r.msg.text for r in iter_messages(out / "run.mcap", kinds=["event"])]
    assert any("2->3" in t and "live cut" in t for t in texts)


@pytest.mark.parametrize("launcher", [(30.0, "secured")], indirect=True)
def test_secured_run_takes_live_commands_from_the_operator_only(
    launcher, wait_for_line, run_processes
):
    """The operator's credentials (named by the launcher) cut a link; SIGHUP stops the run, and
    the credentials are gone, and never were in the run's folder."""
    proc, out = launcher
    env_file, operator, who = _operator(proc, wait_for_line)
    wait_for_line(proc, b"router at", timeout=60)
    info = json.loads((out / "router.json").read_text())
    with _Watch(info["run"], info["locator"], who) as watch:
        assert watch.ticking.wait(120), "the run did not start ticking"
        link = subprocess.run(
            [sys.executable, "-m", "gridswarm.cli", "link", info["run"], "--cut", "2-3",
             "--dir", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=60,
            env={**os.environ, **operator})  # fmt: skip
        assert link.returncode == 0, link.stderr
        assert watch.live_cut.wait(60), "the agent did not apply the live cut"
    proc.send_signal(signal.SIGHUP)  # the terminal went away: stops like Ctrl-C
    proc.wait(timeout=120)
    assert proc.returncode == 128 + signal.SIGHUP
    assert run_processes.of(info["run"]) == []
    assert not env_file.parent.exists()
    password = operator[security.ENV_PASSWORD].encode()
    assert not [p for p in out.rglob("*") if p.is_file() and password in p.read_bytes()]


def _operator(proc, wait_for_line) -> tuple[Path, dict[str, str], security.Credentials]:
    """A secured run's operator credentials, from the file the launcher names on stderr."""
    line = wait_for_line(proc, b"secured run", timeout=60).decode()
    env_file = Path(line.split(" in ", 1)[1].split(" (deleted")[0])
    operator = dict(shlex.split(ln)[0].split("=", 1) for ln in env_file.read_text().splitlines())
    assert set(operator) == {security.ENV_USER, security.ENV_PASSWORD}
    who = security.Credentials(operator[security.ENV_USER], operator[security.ENV_PASSWORD])
    return env_file, operator, who


# long enough that a restarted agent (a fresh interpreter importing numpy, scipy and zenoh on a
# loaded 2-core machine: seconds) rejoins before the plant's last tick; on a secured run its
# rejoin queries to the plant pass the router's access list
@pytest.mark.parametrize("launcher", [(6.0, "--restart"), (6.0, "--restart", "secured")],
                         indirect=True, ids=["open", "secured"])  # fmt: skip
def test_killed_agent_is_restarted_and_rejoins(
    launcher, wait_for_line, run_processes
):
    proc, out = launcher
    secured = b"security = true" in (out.parent / "long.toml").read_bytes()
    who = _operator(proc, wait_for_line)[2] if secured else None
    wait_for_line(proc, b"router at", timeout=60)
    info = json.loads((out / "router.json").read_text())
    with _Watch(info["run"], info["locator"], who) as watch:
        assert watch.ticking.wait(120), "the run did not start ticking"
    [pid] = [p for p in run_processes.of(info["run"]) if _is_agent(p, 2)]
    os.kill(pid, signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 0, stderr
    assert b"restarting it" in stderr
    report = json.loads(stdout.splitlines()[-1])
    assert report["t_end"] == pytest.approx(6.0)
    assert report["messages"]["missed"]["plant/main"] > 0  # held while DG2 was away
    assert "rejoins at tick" in (out / "logs" / "agent-dg2.log").read_text()
    assert run_processes.of(info["run"]) == []


def test_bad_scenario_exits_2_with_one_line_and_starts_nothing(tmp_path, run_swarm):
    bad = tmp_path / "bad.toml"
    bad.write_text("[run]\nts = -1\n")
    out = tmp_path / "run"
    done = run_swarm(bad, out, timeout=120)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "run.ts" in lines[0] and "Traceback" not in done.stderr
    assert not out.exists()


def test_child_that_cannot_start_gives_one_line_and_leaves_nothing(tmp_path, run_swarm,
                                                                  fast_ring5, run_processes):
    scenario = fast_ring5(tmp_path / "short.toml", warmup=0.05)
    out = tmp_path / "run"
    with socket.socket() as taken:  # the router cannot listen on a port already in use
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = run_swarm(scenario, out, "--listen", f"tcp/127.0.0.1:{port}", timeout=180)
    assert done.returncode == 2, done.stderr
    first, *lines = done.stderr.strip().splitlines()  # the run id comes first, always
    assert first.startswith("gridswarm run: short-") and str(out) in first, done.stderr
    assert len(lines) == 1 and "router did not start" in lines[0], done.stderr
    assert "Traceback" not in done.stderr
    assert run_processes.of(str(out)) == [] and not (out / "router.json").exists()


def test_out_on_a_folder_holding_a_run_changes_nothing_in_it(tmp_path, run_swarm, fast_ring5):
    scenario = fast_ring5(tmp_path / "short.toml", warmup=0.05)
    out = tmp_path / "run"
    (out / "logs").mkdir(parents=True)
    files = {"run.mcap": b"an earlier run", "router.json": b'{"run": "old"}',
             "logs/plant.log": b"what the plant said", "report.json": b"{}"}  # fmt: skip
    for name, data in files.items():
        (out / name).write_bytes(data)
    done = run_swarm(scenario, out, timeout=120)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "already holds a run" in lines[0], done.stderr
    assert {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()} == set(files)
    assert all((out / name).read_bytes() == data for name, data in files.items())


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["term", "kill"])
def test_a_stopped_launcher_leaves_no_process_and_no_router_file(
    launcher, wait_for_line, run_processes, sig
):
    proc, out = launcher
    wait_for_line(proc, b"router at", timeout=60)
    info = json.loads((out / "router.json").read_text())
    with _Watch(info["run"], info["locator"]) as watch:
        assert watch.ticking.wait(120), "the run did not start ticking"
    proc.send_signal(sig)
    proc.wait(timeout=120)
    assert proc.returncode == (143 if sig == signal.SIGTERM else -signal.SIGKILL)
    # after a SIGKILL the kernel tells the children (they asked for a signal at their parent's end)
    run_processes.wait_gone(info["run"], info["pid"], timeout=60)
    assert not (out / "router.json").exists()
    if sig == signal.SIGTERM:
        check_mcap(out / "run.mcap")


class _Watch:
    """Join a run's router; set ``ticking`` at the plant's first Clock tick and ``live_cut``
    at the first summary of messages dropped by a live cut."""

    def __init__(self, run: str, locator: str, credentials=None) -> None:
        self.run, self.locator, self.credentials = run, locator, credentials
        self.ticking, self.live_cut = threading.Event(), threading.Event()
        self.decoder = Decoder(run)

    def __enter__(self) -> _Watch:
        self._session = open_session(self.locator, mode="client", credentials=self.credentials)
        session = self._session.__enter__()
        self._subs = [session.declare_subscriber(keys.clock(self.run), self._on_clock),
                      session.declare_subscriber(keys.event_all(self.run), self._on_event)]
        return self

    def __exit__(self, *exc: object) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._session.__exit__(None, None, None)

    def _on_clock(self, sample) -> None:
        c = self.decoder.decode(sample.payload.to_bytes(), bm.Clock)
        if c is not None and c.phase == "tick":
            self.ticking.set()

    def _on_event(self, sample) -> None:
        ev = self.decoder.decode(sample.payload.to_bytes(), bm.Event)
        if ev is not None and ev.kind == "drops" and "live cut" in ev.text:
            self.live_cut.set()


def _is_agent(pid: int, dg: int) -> bool:
    try:
        cmd = (Path("/proc") / str(pid) / "cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    return b"agent" in cmd and b"--dg" in cmd and cmd[cmd.index(b"--dg") + 1] == str(dg).encode()
