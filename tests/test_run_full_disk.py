"""``gridswarm run`` into a folder on a disk that fills during the run, or is read-only.

    router, plant, agents --bus--> recorder --> OUT/run.mcap   (OUT on a 256 KiB tmpfs)
                                      |
                                  ENOSPC: it exits; a standby in its place would die the same

The run ends with one error line naming the segment being written and the cause (the disk is
full), exit code 2; what was recorded stays in ``run.mcap``. It used to fail over into
``run.1.mcap``, ``run.2.mcap`` ... and end with "run.3.mcap: empty file", naming a
``run.2.mcap`` that was not there.
"""

from __future__ import annotations

import re

import pytest

pytestmark = [pytest.mark.processes, pytest.mark.slow]


def _error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("gridswarm run: error:")]


def test_run_on_a_disk_that_fills(tmp_path, small_disk, fast_ring5, run_swarm):
    scenario = fast_ring5(tmp_path / "ring5.toml", duration=3.0)
    out = small_disk / "run"
    done = run_swarm(scenario, out)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and "empty file" not in done.stderr
    errors = _error_lines(done.stderr)
    assert len(errors) == 1, done.stderr
    assert f"{out / 'run.mcap'}: no space left on device (ENOSPC)" in errors[0]
    for name in set(re.findall(r"run\.\d+\.mcap", done.stderr)):  # every file named is there
        assert (out / name).exists(), f"{name} named but not there:\n{done.stderr}"
    assert (out / "run.mcap").stat().st_size > 0  # what was recorded is kept
    assert not (out / "report.json").exists()


def test_run_on_a_read_only_disk(tmp_path, readonly_disk, fast_ring5, run_swarm):
    scenario = fast_ring5(tmp_path / "ring5.toml")
    done = run_swarm(scenario, readonly_disk / "run")
    assert done.returncode == 2, done.stderr
    errors = _error_lines(done.stderr)
    assert len(errors) == 1 and "read-only file system (EROFS)" in errors[0], done.stderr
    assert str(readonly_disk / "run") in errors[0]
    assert "Traceback" not in done.stderr
