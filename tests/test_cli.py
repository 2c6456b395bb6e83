"""The command line's error contract, in process.

    user error (bad input, missing file) --main--> one line on stderr, exit code 2
    anything else (a bug)                --main--> the exception propagates (a traceback)
    a sub-command                        --main--> only its own module imported
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys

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
