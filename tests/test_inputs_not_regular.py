"""A device or a fifo where a scenario or a graph file is expected: refused, never read.

    gridswarm simulate | modes  /dev/zero | FIFO        -> one line, exit 2
    gridswarm select /dev/zero | FIFO [--model loop]    -> one line, exit 2

``/dev/zero`` was read to the end of memory (24 GB, or a MemoryError traceback under a limit);
a fifo would block the command forever. Only regular files of bounded size are read
(:func:`gridswarm.files.read_input`); each command runs as a child under a generous timeout.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

COMMANDS = {
    "simulate": ["simulate", "{}"],
    "modes": ["modes", "{}", "--no-limits"],
    "select": ["select", "{}", "--m", "1"],
    "select-loop": ["select", "{}", "--model", "loop", "--m", "1"],
}


@pytest.fixture
def fifo(tmp_path) -> Path:
    path = tmp_path / "scenario.toml"
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize("where", ["/dev/zero", "fifo"])
def test_only_regular_files_are_read(command, where, fifo):
    path = str(fifo) if where == "fifo" else where
    argv = [a.replace("{}", path) for a in COMMANDS[command]]
    proc = subprocess.run([sys.executable, "-m", "gridswarm.cli", *argv], capture_output=True,
                          text=True, timeout=120, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "not a regular file" in proc.stderr
    assert path in proc.stderr and proc.stdout == ""
