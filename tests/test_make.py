"""The Makefile's promises to a new user, run against copies of it.

::

    make chromium  (no chromium)  --not root / no apt-get--> one line: which test is skipped, why
                                  --root--> one line: what it installs beyond the venv, and why
    make clean                    --> recordings/ emptied but for .gitkeep

The real install is not run here (it needs root and the network); a fake ``id`` on a ``PATH``
without chromium or apt-get drives the branches.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAKE = shutil.which("make")

pytestmark = pytest.mark.skipif(MAKE is None, reason="needs make")


def _fake_bin(tmp_path: Path, uid: int) -> Path:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "id").write_text(f"#!/bin/sh\necho {uid}\n")
    (bin_dir / "id").chmod(0o755)
    return bin_dir


def _make(target: str, cwd: Path, path: str | None = None) -> subprocess.CompletedProcess:
    assert MAKE is not None
    env = {"PATH": path} if path is not None else None
    return subprocess.run([MAKE, "-s", "-f", str(ROOT / "Makefile"), target], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=60, check=False)


@pytest.mark.parametrize(("uid", "why"), [(1000, "needs root"), (0, "no apt-get")])
def test_a_chromium_that_cannot_be_installed_names_the_skipped_test(tmp_path, uid, why):
    done = _make("chromium", tmp_path, str(_fake_bin(tmp_path, uid)))
    assert done.returncode == 0, done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and why in lines[0], done.stderr
    test_id = next(w.strip("()") for w in lines[0].split() if "::" in w)
    file, name = test_id.split("::")
    assert f"def {name}(" in (ROOT / file).read_text()  # the test it names exists


def test_make_test_says_what_it_installs_beyond_the_venv():
    assert MAKE is not None
    plan = subprocess.run([MAKE, "-n", "-f", str(ROOT / "Makefile"), "chromium"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60, check=True).stdout
    said = [ln for ln in plan.splitlines() if "installing beyond the venv" in ln]
    assert len(said) == 1 and "chromium" in said[0] and "Foxglove Studio test" in said[0]
    assert plan.index("installing beyond the venv") < plan.index("apt-get update")


def test_make_clean_empties_recordings_but_keeps_gitkeep(tmp_path):
    rec = tmp_path / "recordings"
    (rec / "ring5-20260101-000000-s0" / "logs").mkdir(parents=True)
    for name in (".gitkeep", "ring5-20260101-000000-s0/run.mcap", "stray.txt"):
        (rec / name).write_text("")
    (tmp_path / "keep.txt").write_text("")
    done = _make("clean", tmp_path)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in rec.iterdir()) == [".gitkeep"]
    assert (tmp_path / "keep.txt").exists()
