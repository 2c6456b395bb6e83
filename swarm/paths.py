"""Where runs land: ``recordings/<run-id>/`` with ``run.mcap``, ``run.rrd``, ``report.json``."""

from __future__ import annotations

import re
import time
from pathlib import Path

__all__ = ["RECORDINGS", "ROUTER_FILE", "RUN_FILES", "check_free", "new_run_id", "run_dir"]

RECORDINGS = Path("recordings")
"""Default folder of runs, relative to the working directory."""
ROUTER_FILE = "router.json"
"""File in a run's folder that tells ``gridswarm link`` where the run's router is (while the
run goes on: the router deletes it when it ends)."""
RUN_FILES = ("run.mcap", "run.rrd", "report.json", ROUTER_FILE, "logs")
"""What a run writes into its folder; any of them there means the folder holds a run."""


def check_free(path: Path | None) -> None:
    """Refuse a folder that already holds a run (FileExistsError), before anything is written.

    >>> check_free(None)  # a new recordings/<run-id> folder: always free
    """
    if path is None or not path.exists():
        return
    if not path.is_dir():
        raise NotADirectoryError(f"{path}: exists and is not a folder")
    taken = [name for name in RUN_FILES if (path / name).exists()]
    taken += sorted(p.name for p in path.glob("run.*.mcap"))
    if taken:
        raise FileExistsError(f"{path}: already holds a run ({', '.join(taken)}); nothing was "
                              "written; choose another --out")


def new_run_id(stem: str, seed: int, now: float | None = None) -> str:
    """A run id that sorts by start time and is safe as a Zenoh key chunk and a folder name.

    Examples
    --------
    >>> new_run_id("ring5 pin3", 7, now=0.0)
    'ring5_pin3-19700101-000000-s7'
    """
    clean = re.sub(r"[^A-Za-z0-9_.-]+", "_", stem).strip("_.") or "run"
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(time.time() if now is None else now))
    return f"{clean[:40]}-{stamp}-s{seed}"


def run_dir(run_id: str, out: str | Path | None = None) -> Path:
    """The folder of a run: ``out`` if given, else ``recordings/<run-id>``; created if missing."""
    path = Path(out) if out is not None else RECORDINGS / run_id
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{path}: exists and is not a folder")
    path.mkdir(parents=True, exist_ok=True)
    return path
