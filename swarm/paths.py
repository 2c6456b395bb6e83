"""Where runs land: ``recordings/<run-id>/`` with ``run.mcap``, ``run.rrd``, ``report.json``."""

from __future__ import annotations

import re
import time
from pathlib import Path

__all__ = ["RECORDINGS", "ROUTER_FILE", "RUN_FILES", "new_run_id", "run_dir"]

RECORDINGS = Path("recordings")
"""Default folder of runs, relative to the working directory."""
ROUTER_FILE = "router.json"
"""File in a run's folder that tells ``gridswarm link`` where the run's router is."""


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


RUN_FILES = ("run.mcap", "run.rrd", "report.json", ROUTER_FILE, "logs")
"""What a run writes into its folder: a folder holding any of them holds a run."""


def run_dir(run_id: str, out: str | Path | None = None, *, force: bool | None = None) -> Path:
    """The folder of a new run: ``out`` if given, else ``recordings/<run-id>``; created if missing.

    A folder that already holds a run (any of :data:`RUN_FILES`) is refused before anything is
    written into it, unless ``force`` (None: the command has no ``--force``).

    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> _ = (d / "report.json").write_text("{}")
    >>> run_dir("r", d)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    FileExistsError: ...: already holds a run (report.json); choose another folder
    >>> run_dir("r", d, force=True) == d
    True
    """
    path = Path(out) if out is not None else RECORDINGS / run_id
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{path}: exists and is not a folder")
    if not force and (taken := [name for name in RUN_FILES if (path / name).exists()]):
        hint = "choose another folder" + (" or use --force" if force is False else "")
        raise FileExistsError(f"{path}: already holds a run ({', '.join(taken)}); {hint}")
    path.mkdir(parents=True, exist_ok=True)
    return path
