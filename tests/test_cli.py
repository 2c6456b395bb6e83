"""The command line's error contract, in process.

    user error (bad input, missing file) --main--> one line on stderr, exit code 2
    anything else (a bug)                --main--> the exception propagates (a traceback)
    a sub-command                        --main--> only its own module imported
    output into a pipe closed early      --main--> no traceback, nothing on stderr (``| head``)
    a command that draws nothing         --main--> neither matplotlib nor rerun imported
        (agent, plant: in a real run; select GRAPHFILE, ls, info, link: each a fresh interpreter)
    simulate of the paper's case (5 DGs) --main--> no matplotlib, rerun, pyarrow (its .rrd is
        its child's), no sparse solvers (scipy.sparse.linalg, scipy.linalg: dense plant), no
        networkx (a built-in graph is its links)
"""

from __future__ import annotations

import errno
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from gridswarm import cli

DRAWING = ("matplotlib", "rerun")
"""What a command that draws nothing (no plot, no .rrd) must not import: a second each."""


def test_a_missing_file_is_one_line_and_exit_2(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path / "nothing.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gridswarm report: error: ") and err.count("\n") == 1


@pytest.mark.parametrize("bug", [KeyError("a bug"), ValueError("a bug"), OSError("a bug")])
def test_a_programming_error_is_not_swallowed(monkeypatch, bug):
    """Plain built-in errors are bugs, not the user's: they are not turned into one line (an
    ``OSError`` with no ``errno`` is raised by code, not by the operating system)."""
    from gridswarm.recording import listing as inspect

    def broken(args):
        raise bug

    monkeypatch.setattr(inspect, "_run_ls", broken)
    with pytest.raises(type(bug), match="a bug"):
        cli.main(["ls"])


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES])
def test_an_error_of_the_operating_system_is_one_line_naming_path_and_cause(monkeypatch, capsys,
                                                                            code):
    """A full or read-only disk is the machine's state, not a bug: one line, exit code 2."""
    from gridswarm.recording import listing as inspect

    def refused(args):
        raise OSError(code, os.strerror(code), "/mnt/out/report.json")

    monkeypatch.setattr(inspect, "_run_ls", refused)
    assert cli.main(["ls"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "/mnt/out/report.json" in err
    assert errno.errorcode[code] in err and os.strerror(code).lower() in err


def test_every_root_is_a_builtin_error_the_cli_knows():
    for module, name in cli.USER_ERROR_ROOTS.items():
        __import__(module)
        root = getattr(sys.modules[module], name)
        assert root in cli.user_errors() and issubclass(root, Exception)


def _fresh(code: str, *argv: str) -> subprocess.CompletedProcess:
    """``python -c CODE ARGV...`` in a fresh interpreter (nothing imported yet), within 120 s."""
    return subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                          timeout=120, check=False)  # fmt: skip


@pytest.mark.processes  # a fresh interpreter, to see what it imports
def test_a_child_role_imports_only_its_own_command():
    code = ("import sys; from gridswarm import cli; cli.build_parser('plant'); "
            "print(' '.join(m for m in ('selector', 'gridswarm.run.launcher', "
            "'gridswarm.recording.recorder', "
            "'agents.process', 'scipy', 'networkx') if m in sys.modules))")
    done = _fresh(code)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == ""


@pytest.mark.processes  # a fresh interpreter whose stdout is a pipe nobody reads
@pytest.mark.parametrize("argv", [["info"], ["info", "--json"], ["ls"], ["ls", "--json"],
                                  ["report"]])  # fmt: skip
def test_a_reader_that_goes_away_is_no_traceback(tmp_path, argv):
    """``gridswarm info RUN | head``: the reader closes the pipe before the command writes."""
    import os

    from gridswarm.recording.synthetic import write_synthetic

    write_synthetic(tmp_path / "r" / "run.mcap", "r", n_dg=2, n_ticks=20)
    target = tmp_path if argv[0] == "ls" else tmp_path / "r"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    with subprocess.Popen([sys.executable, "-m", "gridswarm.cli", *argv, str(target)], env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE) as proc:
        assert proc.stdout is not None and proc.stderr is not None
        proc.stdout.close()  # before the child has written anything: every write fails
        try:
            _, err = proc.communicate(timeout=60)
        finally:
            proc.kill()
    assert b"Traceback" not in err and b"BrokenPipe" not in err, err.decode()
    assert err == b"", err.decode()
    assert proc.returncode in (0, 1)


def _command_imports(*argv: str, watch: tuple[str, ...] = DRAWING
                     ) -> tuple[subprocess.CompletedProcess, list[str]]:  # fmt: skip
    """Run ``gridswarm ARGV`` in a fresh interpreter; return it and which of ``watch`` (default
    :data:`DRAWING`) were in ``sys.modules`` when it exited."""
    code = ("import atexit, sys; from gridswarm import cli; "
            f"atexit.register(lambda: print('IMPORTED', *[m for m in {watch!r} "
            "if m in sys.modules])); sys.exit(cli.main(sys.argv[1:]))")
    done = _fresh(code, *argv)
    line = [ln for ln in done.stdout.splitlines() if ln.startswith("IMPORTED")]
    assert line, f"no exit line: {done.stdout[-300:]} {done.stderr[-300:]}"
    return done, line[-1].split()[1:]


def _imported_in_log(path: Path) -> list[str]:
    """Which of :data:`DRAWING` a process imported, from its ``-X importtime`` lines."""
    text = path.read_text(errors="replace")
    assert "import time:" in text, f"{path}: no import times (PYTHONPROFILEIMPORTTIME not seen)"
    return [m for m in DRAWING if re.search(rf"^import time:.*\| {m}$", text, re.M)]


@pytest.mark.processes  # a whole run: its agents and plant, then ls and info of its recording
def test_commands_that_draw_nothing_import_neither_matplotlib_nor_rerun(
        run_swarm, fast_ring5, tmp_path, monkeypatch, locator):  # fmt: skip
    from bus import keys
    from bus.liveliness import declare_alive
    from bus.session import open_session

    monkeypatch.setenv("PYTHONPROFILEIMPORTTIME", "1")  # every process of the run says
    # a forked child inherits its modules and says nothing: fresh interpreters here, and what
    # the fork server preloads is checked by the test below
    monkeypatch.setenv("GRIDSWARM_FORK_SERVER", "0")
    done = run_swarm(fast_ring5(tmp_path / "tiny.toml", duration=0.01), tmp_path / "runs" / "a")
    report = done.report
    logs = done.out / "logs"
    for child in ("plant", *(f"agent-dg{dg}" for dg in range(1, 6))):
        assert _imported_in_log(logs / f"{child}.log") == [], child
    assert _imported_in_log(logs / "recorder.log") == ["rerun"]  # the check can see one
    monkeypatch.delenv("PYTHONPROFILEIMPORTTIME")

    ls, imported = _command_imports("ls", str(tmp_path / "runs"), "--json")
    assert ls.returncode == 0 and report["run"] in ls.stdout and imported == [], ls.stderr
    info, imported = _command_imports("info", str(done.out / "run.mcap"), "--json")
    assert info.returncode == 0 and "plant/main" in info.stdout and imported == [], info.stderr

    graph = tmp_path / "ring.txt"
    graph.write_text("1 2\n2 3\n3 4\n4 5\n5 1\n")
    select, imported = _command_imports("select", str(graph), "--m", "1", "--json")
    assert select.returncode == 0 and '"pins"' in select.stdout and imported == [], select.stderr

    run = "imports-link"  # a stand-in agent's token on a real router: link sends to it, waits
    # for a confirmation that this stand-in never gives, and ends (exit 1, naming it)
    with open_session(locator, mode="client") as session, \
            declare_alive(session, keys.alive(run, "agent", keys.agent_id(2))):  # fmt: skip
        link, imported = _command_imports("link", run, "--connect", locator, "--cut", "1-2")
    assert link.returncode == 1 and "no answer in time" in link.stderr, link.stderr
    assert imported == [], link.stderr


SIMULATE_SPARES = ("matplotlib", "rerun", "pyarrow", "scipy.sparse.linalg", "scipy.linalg",
                   "networkx")  # fmt: skip
"""What ``gridswarm simulate`` of a small (dense) case on a built-in graph leaves to others: the
plots (asked for with ``--plots``), the ``.rrd`` (written by its child,
:mod:`gridswarm.recording.rrd.aside`), the sparse solvers (only above
:data:`plant._dq.DENSE_MAX` states) and networkx (for graphs generated or analysed)."""


@pytest.mark.processes  # a fresh interpreter, and the child that writes its .rrd
def test_simulate_of_the_paper_case_imports_no_drawing_no_sparse_solver_no_networkx(tmp_path):
    scenario = Path(__file__).resolve().parents[1] / "scenarios" / "ring5_pin3.toml"
    done, imported = _command_imports("simulate", str(scenario), "--out", str(tmp_path / "s"),
                                      "--json", watch=SIMULATE_SPARES)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert imported == [], done.stderr
    assert (tmp_path / "s" / "run.rrd").stat().st_size > 0  # written all the same, by the child


@pytest.mark.processes  # a fresh interpreter, to see what the fork server's modules import
def test_what_the_fork_server_preloads_imports_neither_matplotlib_nor_rerun():
    from gridswarm.run import zygote

    watch = [*DRAWING, "pyarrow"]
    code = ("import importlib, sys; from gridswarm.run import zygote; "
            "[importlib.import_module(m) for m in zygote.PRELOAD]; "
            f"print('IMPORTED', *[m for m in {watch!r} if m in sys.modules])")
    done = _fresh(code)
    line = [ln for ln in done.stdout.splitlines() if ln.startswith("IMPORTED")]
    assert line, f"no line: {done.stdout[-300:]} {done.stderr[-300:]}"
    assert line[-1].split()[1:] == []
    # every module a child is forked with is one the server preloads
    for argv in (["python", "-m", "bus.router"], ["python", "-m", "gridswarm.cli", "agent"],
                 ["python", "-m", "gridswarm.cli", "plant"],
                 ["python", "-m", "gridswarm.cli", "recorder"]):  # fmt: skip
        assert set(zygote.needs(argv)) <= set(zygote.PRELOAD), argv
