"""The command line's error contract, in process.

    user error (bad input, missing file) --main--> one line on stderr, exit code 2
    anything else (a bug)                --main--> the exception propagates (a traceback)
    a sub-command                        --main--> only its own module imported
    output into a pipe closed early      --main--> no traceback, nothing on stderr (``| head``)
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from swarm import cli


def test_a_missing_file_is_one_line_and_exit_2(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path / "nothing.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gridswarm report: error: ") and err.count("\n") == 1


@pytest.mark.parametrize("bug", [KeyError("a bug"), ValueError("a bug"), OSError("a bug")])
def test_a_programming_error_is_not_swallowed(monkeypatch, bug):
    """Plain built-in errors are bugs, not the user's: they are not turned into one line (an
    ``OSError`` with no ``errno`` is raised by code, not by the operating system)."""
    from swarm import inspect

    def broken(args):
        raise bug

    monkeypatch.setattr(inspect, "_run_ls", broken)
    with pytest.raises(type(bug), match="a bug"):
        cli.main(["ls"])


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES])
def test_an_error_of_the_operating_system_is_one_line_naming_path_and_cause(monkeypatch, capsys,
                                                                            code):
    """A full or read-only disk is the machine's state, not a bug: one line, exit code 2."""
    from swarm import inspect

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


@pytest.mark.processes  # a fresh interpreter, to see what it imports
def test_a_child_role_imports_only_its_own_command():
    code = ("import sys; from swarm import cli; cli.build_parser('plant'); "
            "print(' '.join(m for m in ('selector', 'swarm.launcher', 'swarm.recorder', "
            "'agents.process', 'scipy', 'networkx') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == ""


@pytest.mark.processes  # a fresh interpreter whose stdout is a pipe nobody reads
@pytest.mark.parametrize("argv", [["info"], ["info", "--json"], ["ls"], ["ls", "--json"],
                                  ["report"]])  # fmt: skip
def test_a_reader_that_goes_away_is_no_traceback(tmp_path, argv):
    """``gridswarm info RUN | head``: the reader closes the pipe before the command writes."""
    import os

    from swarm.recordings import write_synthetic

    write_synthetic(tmp_path / "r" / "run.mcap", "r", n_dg=2, n_ticks=20)
    target = tmp_path if argv[0] == "ls" else tmp_path / "r"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    with subprocess.Popen([sys.executable, "-m", "swarm.cli", *argv, str(target)], env=env,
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
