"""A sweep's results: the journal of its rows, the tables made of them, and its folder's checks.

A finished run is one row (:func:`make_row`: the run's varied values, seed, engine, identity,
folder and error, and every scalar of its report flattened, :func:`flatten_report`), appended to
``results.jsonl`` a line at a time (:func:`append_row`; a torn last line costs that row alone)
and read back by :func:`read_rows`. :func:`current_rows` keeps the latest attempt of each run of
the study, which :func:`write_tables` writes whole or not at all as ``results.parquet`` and
``results.csv``. :func:`check_out` and :func:`check_same_study` refuse an output folder that
is not this study's sweep. The running of the runs is :mod:`gridswarm.sweep.dask_runner`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
from pathlib import Path

from gridswarm.exceptions import StudyError
from gridswarm.files import atomic_file, named, read_input
from gridswarm.sweep.study import Run, Study

__all__ = [
    "JOURNAL",
    "append_row",
    "check_out",
    "check_same_study",
    "current_rows",
    "flatten_report",
    "make_row",
    "read_rows",
    "report_columns",
    "write_tables",
]

log = logging.getLogger(__name__)

JOURNAL = "results.jsonl"
"""The journal of a sweep: one JSON line per finished run, appended as each ends."""
_TABLE_LISTS = {"relay_violations", "events"}  # lists of tables: only their count is a column
_FIXED = ("point", "seed", "engine", "key", "folder", "error")
# what a row of the journal must hold, and of which type
_ROW_FIELDS: dict[str, type | tuple[type, ...]] = {
    "point": int, "seed": int, "engine": str, "key": str, "folder": str, "error": (str, type(None)),
}
# what a sweep's folder holds (anything else: the folder is not a sweep's)
_OWN = frozenset({"study.toml", "runs", "plots", JOURNAL, "results.parquet", "results.csv"})


def read_rows(journal: str | Path) -> list[dict]:
    """The rows of a sweep's ``results.jsonl``; none if there is no journal.

    A line that is not JSON is a row torn by a kill or a full disk, and is skipped; a line that
    is JSON but not a row (``null``, ``[1, 2]``, ``{}``, a row without its fields) is refused.

    Raises
    ------
    StudyError
        ``results.jsonl:LINE: ...`` for the first line that is not a row; the journal is not
        a regular file, or too large.
    """
    path = Path(journal)
    if not path.exists():
        return []
    try:
        data = read_input(path, limit=1 << 30, what="journal")
    except ValueError as exc:
        raise StudyError(str(exc)) from None
    rows = []
    for number, line in enumerate(data.decode(errors="replace").splitlines(), start=1):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if line.strip():
                log.info("%s:%d: a torn row (not JSON), skipped", path, number)
            continue
        except RecursionError:
            row = None
        problem = _not_a_row(row)
        if problem:
            raise StudyError(f"{path}:{number}: not a row of a sweep ({problem}); "
                             "remove or mend that line, then --resume")
        rows.append(row)
    return rows


def flatten_report(report: dict) -> dict:
    """Every scalar of a report as one flat row: nested keys joined by dots.

    Every list gives its length as ``n_<name>``; lists of values (``pins``, ``reference_lost``)
    are also a column of JSON text; of lists of tables (``relay_violations``, ``events``) only
    the count is a column.

    Examples
    --------
    >>> flatten_report({"rate_v": 15.2, "pins": [3], "dg": {"DG1": {"t_settle_v": 0.3}},
    ...                 "relay_violations": [{"dg": "DG1"}], "run": "x"})
    {'rate_v': 15.2, 'pins': '[3]', 'n_pins': 1, 'dg.DG1.t_settle_v': 0.3, 'n_relay_violations': 1}
    """
    row: dict = {}
    for key, value in report.items():
        if key in ("run", "scenario"):
            continue
        _flatten_into(row, key, value)
    return row


def report_columns(report: dict) -> frozenset[str]:
    """The column names :func:`flatten_report` makes of a report."""
    return frozenset(flatten_report(report))


def _flatten_into(row: dict, key: str, value) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten_into(row, f"{key}.{k}", v)
    elif isinstance(value, list):
        if key not in _TABLE_LISTS and all(not isinstance(v, dict | list) for v in value):
            row[key] = json.dumps(value)
        row[f"n_{key}"] = len(value)
    elif value is None or isinstance(value, bool | int | float | str):
        row[key] = value


def make_row(run: Run, engine: str, folder: Path, report: dict, error: str | None) -> dict:
    """The journal's row of one finished (or failed, ``error``) run of the study."""
    row = {
        "point": run.index,
        **{name: _cell(value) for name, value in run.values.items()},
        "seed": run.seed,
        "engine": engine,
        "key": run.key,
        "folder": str(folder),
        "error": error,
    }
    row.update(flatten_report(report))
    row.setdefault("reference_lost", None)
    return row


def _cell(value):
    """A varied value as a table cell: scalars as they are, lists and tables as JSON text."""
    if isinstance(value, list | dict):
        return json.dumps(value, sort_keys=True)
    return value


def append_row(path: Path, row: dict) -> None:
    """Append ``row`` as one line, on a line of its own (after a torn last line too)."""
    try:
        with open(path, "ab+") as fh:
            torn = fh.tell() > 0 and (fh.seek(-1, os.SEEK_END), fh.read(1))[1] != b"\n"
            fh.write((b"\n" if torn else b"") + json.dumps(row).encode() + b"\n")
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:  # a full disk: the line may be torn, the next append mends that
        raise named(exc, path) from exc


def _not_a_row(row: object) -> str | None:
    """What makes ``row`` (a decoded journal line) not a row of a sweep; None if it is one."""
    if not isinstance(row, dict):
        return f"{type(row).__name__ if row is not None else 'null'}, not an object"
    for name, kind in _ROW_FIELDS.items():
        if name not in row:
            return f"no {name!r}"
        value = row[name]
        if not isinstance(value, kind) or isinstance(value, bool):
            return f"{name!r} is {json.dumps(value)[:40]}"
    return None


def check_out(out: Path, study: Study, resume: bool) -> None:
    """Refuse an output folder that is a file, holds anything but a sweep, or holds a sweep
    without ``--resume``."""
    if out.exists() and not out.is_dir():
        raise StudyError(f"--out {out}: is a file, not a folder")
    if (out / JOURNAL).exists() and not resume:
        raise StudyError(f"{out}: already holds a sweep; --resume goes on with it")
    if out.is_dir():
        foreign = sorted(p.name for p in out.iterdir() if p.name not in _OWN
                         and not p.name.endswith(".part"))
        if "report.json" in foreign or "run.mcap" in foreign:
            raise StudyError(f"{out}: holds a run (report.json), not a sweep; "
                             "give an empty or a new --out")
        if foreign:
            shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
            raise StudyError(f"{out}: holds files that are not a sweep's ({shown}); "
                             "give an empty or a new --out")


def check_same_study(out: Path, study: Study, rows: list[dict]) -> None:
    """Refuse to go on with a sweep of another study: one with finished rows that are not runs
    of ``study`` (its tables would lose them)."""
    keys = {run.key for run in study.runs}
    foreign = [r for r in rows if r["key"] not in keys]
    if foreign:
        raise StudyError(
            f"--resume: {out} holds a sweep of another study: {len(foreign)} of its "
            f"{len(rows)} rows are not runs of {study.path} (a changed study or base); "
            "give another --out"
        )


def current_rows(study: Study, rows: list[dict]) -> list[dict]:
    """The journal's rows of this study's runs, in study order (latest attempt of each)."""
    order = {run.key: k for k, run in enumerate(study.runs)}
    latest: dict[tuple[str, str], dict] = {}
    for row in rows:
        if row.get("key") in order:
            prev = latest.get((row["key"], row["engine"]))
            if prev is None or prev.get("error") or not row.get("error"):
                latest[row["key"], row["engine"]] = row
    return sorted(latest.values(), key=lambda r: (order[r["key"]], r["engine"]))


def write_tables(rows: list[dict], out: Path) -> None:
    """``results.parquet`` and ``results.csv`` of ``rows`` in ``out``, each whole or absent."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    names = list(dict.fromkeys(name for row in rows for name in row))
    for fixed in reversed(_FIXED):
        if fixed in names:
            names.remove(fixed)
        names.insert(0, fixed)
    columns = {name: [_plain(row.get(name)) for row in rows] for name in names}
    table = pa.table({name: _array(values) for name, values in columns.items()})
    tables = (out / "results.parquet", out / "results.csv")
    try:
        with atomic_file(tables[0]) as fh:
            pq.write_table(table, fh)
        with atomic_file(tables[1]) as fh:
            pacsv.write_csv(table, fh)
    except OSError:
        # tables of an earlier state would read as complete: the journal holds every row,
        # and --resume writes them again
        for path in tables:
            with contextlib.suppress(OSError):
                path.unlink(missing_ok=True)
        raise


def _plain(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _array(values: list):
    import pyarrow as pa

    try:
        return pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed kinds in one column: text
        return pa.array([None if v is None else json.dumps(v) for v in values])
