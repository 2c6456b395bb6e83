"""The launcher under an unlucky operator: SIGTERM, SIGKILL, an --out that holds a run.

::

    gridswarm run --SIGTERM--> every child stopped, MCAP finished => exit 143, router.json gone
    gridswarm run --SIGKILL--> the children die with it (their parent-death signal); the router
                               deletes router.json as it goes => nothing left claiming a run
    gridswarm run --out OLD  => one line, exit 2, every file of OLD byte for byte as it was

SIGTERM once exited 130 like Ctrl-C; a killed launcher left router.json behind; --out on an
existing run was refused only after its router.json and logs were overwritten.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from swarm.cli import main as cli
from swarm.mcapio import check_mcap

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[1]

SCENARIO = """
[run]
system = "ring5"
duration = 30.0
warmup = 0.05
initial = "steady"
ts = 1e-3
[control]
pins = [3]
c_v = 40.0
c_w = 40.0
c_p = 40.0
"""


@pytest.fixture
def launch(tmp_path):
    """Start ``gridswarm -v run`` of a long scenario; yields (process, out folder)."""
    scenario = tmp_path / "long.toml"
    scenario.write_text(SCENARIO)
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "swarm.cli", "-v", "run", str(scenario), "--out", str(out),
            "--json", "--no-progress"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        yield proc, out
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=60)
        for pid in _processes_of(out):
            os.kill(pid, signal.SIGKILL)


def _ticking(proc, out: Path, wait_for_line) -> dict:
    """Wait until the plant ticks (its log says so); return router.json."""
    wait_for_line(proc, b"router at", timeout=60)
    info = json.loads((out / "router.json").read_text())
    wait_for_line(proc, b"started", timeout=120)
    return info


def test_sigterm_exits_143_and_removes_router_json(launch, wait_for_line) -> None:
    proc, out = launch
    _ticking(proc, out, wait_for_line)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err[-2000:]
    assert b"interrupted (SIGTERM)" in err
    assert not (out / "router.json").exists()
    assert _processes_of(out) == []
    check_mcap(out / "run.mcap")


def test_sigkill_leaves_nothing_running_and_no_router_json(launch, wait_for_line) -> None:
    proc, out = launch
    info = _ticking(proc, out, wait_for_line)
    proc.kill()
    proc.wait(timeout=30)
    _wait_gone(out, info["pid"])
    assert not (out / "router.json").exists()


def test_out_on_an_existing_run_changes_nothing(tmp_path, capsys) -> None:
    old = tmp_path / "old"
    (old / "logs").mkdir(parents=True)
    for name, data in (("run.mcap", b"\x89MCAP0\r\n..."), ("report.json", b"{}\n"),
                       ("router.json", b'{"run": "x"}\n'), ("logs/plant.log", b"old\n")):
        (old / name).write_bytes(data)
    before = _digests(old)
    scenario = tmp_path / "s.toml"
    scenario.write_text(SCENARIO.replace("duration = 30.0", "duration = 0.1"))
    assert cli(["run", str(scenario), "--out", str(old), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "already holds a run" in err
    assert _digests(old) == before


@pytest.mark.parametrize("text, key", [("ts = 1e-3\nduration = 1e9", "run.duration"),
                                       ("ts = 1e-9\nduration = 1e-3", "run.ts")])
def test_run_refuses_what_would_run_for_days(tmp_path, capsys, text, key) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text(f"[run]\n{text}\n[control]\npins = [3]\n")
    assert cli(["run", str(scenario), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and key in err and "--force" in err
    assert not (tmp_path / "o").exists()
    with pytest.raises(SystemExit, match="2"):  # argparse's own exit, one line
        cli(["run", str(scenario), "--seed", str(2**63), "--no-progress"])
    assert "seeds are integers in 0..9223372036854775807" in capsys.readouterr().err


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}  # fmt: skip


def _processes_of(out: Path) -> list[int]:
    """Pids whose command line names the run's folder or run id (the run's children)."""
    needles = [str(out).encode()]
    with contextlib.suppress(OSError, ValueError, KeyError):
        needles.append(json.loads((out / "router.json").read_text())["run"].encode())
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes()
            state = (entry / "stat").read_text().split()[2]
        except OSError:
            continue
        if state != "Z" and any(n in cmd for n in needles):
            found.append(int(entry.name))
    return found


def _wait_gone(out: Path, router_pid: int, timeout: float = 60.0) -> None:
    """Wait until the router and every child of the run have exited (by pid, no sleeping)."""
    import time

    deadline = time.monotonic() + timeout
    pids = set(_processes_of(out)) | {router_pid}
    for pid in pids:
        while _running(pid):
            assert time.monotonic() < deadline, f"process {pid} still running"
            try:
                os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG)  # not our child: fails
            except ChildProcessError:
                _pidfd_wait(pid, deadline - time.monotonic())


def _pidfd_wait(pid: int, timeout: float) -> None:
    import select

    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return
    try:
        select.select([fd], [], [], max(0.0, timeout))
    finally:
        os.close(fd)


def _running(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().split()[2] != "Z"
    except OSError:
        return False
