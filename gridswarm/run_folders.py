"""Where runs land: ``recordings/<run-id>/`` with ``run.mcap``, ``run.rrd``, ``report.json``."""

from __future__ import annotations

import re
import time
from pathlib import Path

__all__ = ["PLOT_FILES", "RECORDINGS", "ROUTER_FILE", "RUN_FILES", "new_run_id", "run_dir",
           "run_files"]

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
PLOT_FILES = ("voltage.png", "frequency.png", "active_power.png", "reactive_power.png")
"""The plots ``gridswarm simulate`` draws into its run folder
(:data:`gridswarm.experiment.plots.PANELS`)."""
_SEGMENT = re.compile(r"run\.[0-9]+\.mcap")  # a recorder's segment after a failover


def run_files(path: Path) -> tuple[list[str], list[str]]:
    """The entries of folder ``path`` a run wrote, and those it did not (sorted names).

    A run's: :data:`RUN_FILES`, :data:`PLOT_FILES`, recorder segments ``run.<n>.mcap``, and the
    ``.part`` files of any of them that a killed writer left.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     for name in ("run.mcap", "run.1.mcap", "report.json.part", "notes.txt"):
    ...         _ = (Path(tmp) / name).write_text("")
    ...     run_files(Path(tmp))
    (['report.json.part', 'run.1.mcap', 'run.mcap'], ['notes.txt'])
    """
    ours: list[str] = []
    other: list[str] = []
    for entry in sorted(path.iterdir()) if path.is_dir() else ():
        name = entry.name.removesuffix(".part")
        mine = name in RUN_FILES or name in PLOT_FILES or _SEGMENT.fullmatch(name) is not None
        (ours if mine else other).append(entry.name)
    return ours, other


def run_dir(run_id: str, out: str | Path | None = None, *, force: bool | None = None) -> Path:
    """The folder of a new run: ``out`` if given, else ``recordings/<run-id>``; created if missing.

    A folder that already holds a run (any of :data:`RUN_FILES`) is refused before anything is
    written into it, unless ``force`` (None: the command has no ``--force``): then the earlier
    run's files are removed first, so nothing of it is mixed into the new one. A folder that
    holds anything a run does not write (:func:`run_files`) is never written over, ``force`` or
    not: it is not a run's folder.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     d = Path(tmp)
    ...     _ = (d / "report.json").write_text("{}")
    ...     _ = (d / "run.rrd").write_text("")
    ...     run_dir("r", d, force=True) == d, sorted(p.name for p in d.iterdir())
    (True, [])
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     _ = (Path(tmp) / "report.json").write_text("{}")
    ...     run_dir("r", tmp)
    Traceback (most recent call last):
    ...
    FileExistsError: ...: already holds a run (report.json); choose another folder
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     _ = (Path(tmp) / "report.json").write_text("{}")
    ...     _ = (Path(tmp) / "study.toml").write_text("")
    ...     run_dir("r", tmp, force=True)
    Traceback (most recent call last):
    ...
    FileExistsError: ...: holds study.toml besides a run's files; not written over, even with...
    """
    path = Path(out) if out is not None else RECORDINGS / run_id
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{path}: exists and is not a folder")
    if taken := [name for name in RUN_FILES if (path / name).exists()]:
        if not force:
            hint = "choose another folder" + (" or use --force" if force is False else "")
            raise FileExistsError(f"{path}: already holds a run ({', '.join(taken)}); {hint}")
        ours, other = run_files(path)
        if (pid := _live_launcher(path)) is not None:
            raise FileExistsError(f"{path}: a run is still writing into it (launcher pid {pid}, "
                                  f"see {ROUTER_FILE}); not written over, even with --force")
        if other:
            shown = ", ".join(other[:3]) + (f" and {len(other) - 3} more" if len(other) > 3 else "")
            raise FileExistsError(f"{path}: holds {shown} besides a run's files; not written "
                                  "over, even with --force")
        for name in ours:
            _remove(path / name)
    path.mkdir(parents=True, exist_ok=True)
    return path


def _live_launcher(path: Path) -> int | None:
    """The pid of the live launcher that ``path/router.json`` names, else None."""
    import json
    import os

    try:
        pid = json.loads((path / ROUTER_FILE).read_text()).get("launcher_pid")
    except (OSError, ValueError, AttributeError):
        return None
    if not isinstance(pid, int) or pid <= 0 or pid == os.getpid():
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        return pid
    return pid


def _remove(entry: Path) -> None:
    import shutil

    if entry.is_dir() and not entry.is_symlink():
        shutil.rmtree(entry)
    else:
        entry.unlink(missing_ok=True)
