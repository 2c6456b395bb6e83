"""Outputs on a full or read-only disk, and an output that is its own input.

    simulate --out | replay --to-rrd | recover -o | report --plots   (run: test_run_full_disk)
        |
        +-- small_disk (256 KiB tmpfs, filled)  -> one line "PATH: no space left on device
        |                                          (ENOSPC)", exit 2, no file under its name,
        |                                          no .part left, the folder usable again
        +-- readonly_disk (tmpfs, ro)           -> one line "PATH: read-only file system
        |                                          (EROFS)", exit 2
        +-- replay X.mcap --to-rrd X.mcap --force, recover X -o X --force
                                                -> refused before anything is written, the
                                                   source byte for byte as it was

The disks are real mounts (root only; skipped otherwise, saying why).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from gridswarm.cli import main as gridswarm
from gridswarm.recording.synthetic import write_synthetic
from gridswarm.run_folders import run_dir

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = str(ROOT / "scenarios" / "bidram4_pin1.toml")


def _cli(*argv: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "gridswarm.cli", *argv], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT, env=env)


def _fill(disk: Path, leave: int = 8192) -> None:
    st = os.statvfs(disk)
    (disk / "fill").write_bytes(b"\0" * max(0, st.f_bavail * st.f_frsize - leave))


def _one_line(proc: subprocess.CompletedProcess, cause: str) -> str:
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1, proc.stderr  # no traceback, no writer's log lines
    assert cause in proc.stderr and "Traceback" not in proc.stderr
    return proc.stderr


@pytest.fixture(scope="module")
def mcap(tmp_path_factory) -> Path:
    return write_synthetic(tmp_path_factory.mktemp("rec") / "run.mcap", "r1", n_dg=2,
                           n_ticks=400)


def test_simulate_on_a_full_disk_leaves_nothing_that_reads_as_a_run(small_disk):
    """It left a 4096-byte report.json (invalid JSON) and empty PNGs, then refused the folder."""
    out = small_disk / "run"
    err = _one_line(_cli("simulate", SCENARIO, "--out", str(out)),
                    "no space left on device (ENOSPC)")
    assert str(out) in err
    assert sorted(p.name for p in out.iterdir()) == []  # no report, no image, no .part
    assert run_dir("again", out) == out  # not "already holds a run"


def test_simulate_on_a_nearly_full_disk_names_the_file(small_disk):
    out = small_disk / "run"
    out.mkdir()
    _fill(small_disk, leave=40_000)  # room for a plot or two, not for everything
    err = _one_line(_cli("simulate", SCENARIO, "--out", str(out)),
                    "no space left on device (ENOSPC)")
    assert f"{out}{os.sep}" in err  # the file that did not fit
    assert sorted(p.name for p in out.iterdir()) == []


def test_simulate_on_a_read_only_disk(readonly_disk):
    err = _one_line(_cli("simulate", SCENARIO, "--out", str(readonly_disk / "run")),
                    "read-only file system (EROFS)")
    assert str(readonly_disk / "run") in err


def test_replay_to_rrd_never_over_its_source(mcap, tmp_path):
    """``replay X.mcap --to-rrd X.mcap --force`` destroyed the recording."""
    before = mcap.read_bytes()
    alias = tmp_path / "alias.mcap"
    os.link(mcap, alias)  # the same file under another name
    for out in (str(mcap), str(mcap.parent / ".." / mcap.parent.name / "run.mcap"), str(alias)):
        err = _one_line(_cli("replay", str(mcap), "--to-rrd", out, "--force"),
                        "is the input")
        assert out in err
    assert mcap.read_bytes() == before
    assert sorted(p.name for p in mcap.parent.iterdir()) == ["run.mcap"]


def test_replay_to_rrd_on_a_full_disk(mcap, small_disk):
    _fill(small_disk)
    out = small_disk / "run.rrd"
    err = _one_line(_cli("replay", str(mcap), "--to-rrd", str(out)),
                    "no space left on device (ENOSPC)")
    assert str(out) in err
    assert sorted(p.name for p in small_disk.iterdir()) == ["fill"]


def test_replay_to_rrd_on_a_read_only_disk(mcap, readonly_disk):
    out = readonly_disk / "run" / "run.rrd"
    err = _one_line(_cli("replay", str(mcap), "--to-rrd", str(out)),
                    "read-only file system (EROFS)")
    assert str(out) in err


def _cut(mcap: Path, tmp_path: Path) -> Path:
    data = mcap.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    return cut


def test_recover_on_a_full_disk_leaves_no_part(mcap, tmp_path, small_disk, capsys):
    """It left ``<out>.part`` behind, after an OSError traceback."""
    cut = _cut(mcap, tmp_path)
    _fill(small_disk)
    out = small_disk / "fixed.mcap"
    code = gridswarm(["recover", str(cut), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert f"{out}: no space left on device (ENOSPC)" in err
    assert sorted(p.name for p in small_disk.iterdir()) == ["fill"]


def test_recover_on_a_read_only_disk(mcap, tmp_path, readonly_disk, capsys):
    code = gridswarm(["recover", str(_cut(mcap, tmp_path)), "-o",
                      str(readonly_disk / "run" / "fixed.mcap")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "read-only file system (EROFS)" in err


def test_recover_never_over_its_source(mcap, tmp_path, capsys):
    cut = _cut(mcap, tmp_path)
    before = cut.read_bytes()
    code = gridswarm(["recover", str(cut), "-o", str(cut), "--force"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "is the input" in err
    assert cut.read_bytes() == before


def test_report_plots_on_a_full_disk(mcap, small_disk, capsys):
    _fill(small_disk, leave=40_000)
    code = gridswarm(["report", str(mcap), "--plots", str(small_disk / "plots")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "no space left on device (ENOSPC)" in err
    assert list((small_disk / "plots").iterdir()) == []  # all the panels or none


def test_report_plots_on_a_read_only_disk(mcap, readonly_disk, capsys):
    code = gridswarm(["report", str(mcap), "--plots", str(readonly_disk / "run")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "read-only file system (EROFS)" in err
    assert str(readonly_disk / "run") in err
