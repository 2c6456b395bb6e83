"""``gridswarm sweep``: every run of a study on Dask, one row per run, tables and plots.

A study (:mod:`swarm.study`) expands into runs; each run is a task on a Dask cluster (by default
a ``LocalCluster`` with one worker process per core, or an existing cluster named by
``--scheduler``). With the ``simulate`` engine a task runs :func:`swarm.simulate.simulate` and
builds the report in the worker; with the ``swarm`` engine it runs a whole ``gridswarm run`` as a
child process (recorded MCAP and ``.rrd`` in the run's folder), one at a time per machine.

Output, under ``recordings/<study-id>/`` (or ``--out``)::

    study.toml                the study file as it was run
    runs/<run>/               scenario.toml (the resolved scenario), report.json (+ recording)
    results.jsonl             one line per finished run, appended as each ends (the journal)
    results.parquet, .csv     the journal as tables: varied values, seed, every scalar metric
    plots/*.png               each metric against each varied key path (median, min-max band)

``--resume`` skips runs already in the journal (a run's identity is the content hash of its
resolved scenario and the engine); Ctrl-C keeps every finished row and writes the tables.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm.exceptions import LaunchError, StudyError, UsageError
from swarm.paths import RECORDINGS
from swarm.scenario import Experiment
from swarm.study import Run, Study, load_study

__all__ = [
    "ENGINES",
    "SweepOptions",
    "flatten_report",
    "main",
    "read_rows",
    "register",
    "report_columns",
    "run_one",
]

log = logging.getLogger(__name__)

ENGINES = ("simulate", "swarm")
"""``simulate``: one process, no bus (fast); ``swarm``: a full ``gridswarm run`` per point."""

JOURNAL = "results.jsonl"
_LOCK = Path(tempfile.gettempdir()) / "gridswarm-swarm-engine.lock"
_TABLE_LISTS = {"relay_violations", "events"}  # lists of tables: only their count is a column
_FIXED = ("point", "seed", "engine", "key", "folder", "error")


@dataclass(frozen=True)
class SweepOptions:
    """Options of ``gridswarm sweep`` (each also a command-line flag).

    Attributes
    ----------
    study : str or Path
        The study TOML file.
    engine : {"simulate", "swarm"}
        How each run is made (default ``simulate``).
    jobs : int or None
        Worker processes of the local cluster (default: one per core; 1 for ``swarm``).
    scheduler : str or None
        Address of an existing Dask scheduler (``tcp://HOST:PORT``) instead of a local cluster.
    out : str or Path or None
        Output folder (default ``recordings/<study-id>``).
    resume : bool
        Go on with a sweep already in ``out``: skip the runs it has finished.
    as_json : bool
        Print the summary as one JSON line.
    progress : bool or None
        Show a progress bar (default: when stderr is a terminal).
    """

    study: str | Path
    engine: str = "simulate"
    jobs: int | None = None
    scheduler: str | None = None
    out: str | Path | None = None
    resume: bool = False
    as_json: bool = False
    progress: bool | None = None


def main(cfg: SweepOptions) -> dict:
    """Run a study; return the summary (rows are in ``results.parquet`` / ``.csv``).

    Raises
    ------
    StudyError
        The study file or an option is wrong (nothing has run).
    LaunchError
        The Dask scheduler cannot be reached.
    KeyboardInterrupt
        On Ctrl-C, after every finished row is written to the tables.
    """
    if cfg.engine not in ENGINES:
        raise UsageError(f"--engine {cfg.engine!r}: expected one of {', '.join(ENGINES)}")
    if cfg.jobs is not None and cfg.jobs < 1:
        raise UsageError(f"--jobs {cfg.jobs}: expected at least 1")
    if cfg.scheduler is not None and "://" not in cfg.scheduler:
        raise UsageError(f"--scheduler {cfg.scheduler!r}: expected an address like tcp://HOST:PORT")
    study = load_study(cfg.study, metric_columns=_base_columns)
    out = Path(cfg.out) if cfg.out is not None else RECORDINGS / study.name
    journal = out / JOURNAL
    if journal.exists() and not cfg.resume:
        raise StudyError(f"{out}: already holds a sweep; --resume goes on with it")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(study.path, out / "study.toml")
    done = {(r["key"], r["engine"]) for r in read_rows(journal) if not r.get("error")}
    todo = [r for r in study.runs if (r.key, cfg.engine) not in done]
    t0 = time.perf_counter()
    failed = 0
    try:
        failed = _run_all(cfg, study, todo, out)
    finally:
        rows = _current_rows(study, read_rows(journal))
        _write_tables(rows, out)
        _plot(study, rows, out)
    summary = {
        "study": study.name,
        "engine": cfg.engine,
        "out": str(out),
        "runs": len(study.runs),
        "ran": len(todo) - failed,
        "skipped": len(study.runs) - len(todo),
        "failed": failed,
        "wall_s": time.perf_counter() - t0,
        "results": str(out / "results.parquet"),
    }
    _print(summary, study, rows, cfg.as_json)
    return summary


def run_one(engine: str, text: str, folder: str) -> dict:
    """Make one run in this process (a Dask task); return its report.

    ``simulate``: the scenario text through the loader, :func:`swarm.simulate.simulate` and the
    report, in memory (nothing written: the client writes the run's folder). ``swarm``: writes
    ``scenario.toml`` in ``folder`` and runs ``gridswarm run`` on it as a child process, one at
    a time on this machine (a file lock), which records there.
    """
    if engine == "simulate":
        return _simulate(text, folder)
    return _swarm(text, Path(folder))


def read_rows(journal: str | Path) -> list[dict]:
    """The rows of a sweep's ``results.jsonl`` (a torn last line, from a kill, is skipped)."""
    rows = []
    with contextlib.suppress(FileNotFoundError), open(journal) as fh:
        for line in fh:
            with contextlib.suppress(json.JSONDecodeError):
                rows.append(json.loads(line))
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


def register(subparsers) -> None:
    """Add ``gridswarm sweep``."""
    p = subparsers.add_parser("sweep", help="run a study (a grid of scenarios) on Dask")
    p.add_argument("study", help="study TOML file")
    p.add_argument("--engine", choices=ENGINES, default="simulate",
                   help="simulate (one process, no bus; default) or swarm (gridswarm run)")
    p.add_argument("--jobs", type=int, help="local worker processes (default: one per core)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="submit to an existing Dask scheduler instead of a local cluster")
    p.add_argument("--out", help="output folder (default recordings/<study-id>)")
    p.add_argument("--resume", action="store_true", help="skip the runs already finished")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cli)


# --------------------------------------------------------------------------------- internals


def _cli(args) -> int:
    main(SweepOptions(
        study=args.study, engine=args.engine, jobs=args.jobs, scheduler=args.scheduler,
        out=args.out, resume=args.resume, as_json=args.json,
        progress=False if args.no_progress else None,
    ))
    return 0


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


def _base_columns(exp: Experiment) -> frozenset[str]:
    """The columns of a report of ``exp``: those of its report over two control periods."""
    import msgspec

    from swarm.scenario import resolve

    run = msgspec.structs.replace(exp.scenario.run, duration=2 * exp.gains.ts, warmup=0.0)
    short = resolve(msgspec.structs.replace(exp.scenario, run=run, event=[]), exp.text)
    return report_columns(_report(short, "-", "-"))


def _simulate(text: str, folder: str) -> dict:
    from swarm.scenario import parse_scenario, resolve

    exp = resolve(parse_scenario(text, "scenario.toml"), text)
    return _report(exp, Path(folder).name, str(Path(folder) / "scenario.toml"))


def _report(exp: Experiment, run: str, scenario: str) -> dict:
    """:func:`swarm.simulate.simulate` of ``exp`` and the report ``gridswarm simulate`` writes."""
    from swarm.simulate import sim_report, simulate

    return sim_report(exp, simulate(exp), run=run, scenario=scenario)


def _swarm(text: str, folder: Path) -> dict:
    with _machine_lock():
        if folder.exists():
            shutil.rmtree(folder)  # what an unfinished earlier attempt left
        folder.mkdir(parents=True)
        scenario = folder / "scenario.toml"
        scenario.write_text(text)
        argv = [sys.executable, "-m", "swarm.cli", "run", str(scenario), "--out", str(folder),
                "--json", "--no-progress"]
        with open(folder / "sweep-run.log", "wb") as err:
            proc = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=err, check=False,
                                  preexec_fn=_die_with_parent, env=_child_env())
        if proc.returncode != 0:
            tail = (folder / "sweep-run.log").read_text(errors="replace").strip().splitlines()
            raise RuntimeError(f"gridswarm run exited {proc.returncode}: "
                               f"{tail[-1] if tail else 'no output'}")
        return json.loads((folder / "report.json").read_text())


def _child_env() -> dict[str, str]:
    return {**os.environ, "OPENBLAS_NUM_THREADS": "1"}


def _die_with_parent() -> None:
    """In the child: SIGTERM when the worker that started it dies (Linux; else nothing)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG


@contextlib.contextmanager
def _machine_lock(path: Path | None = None) -> Iterator[None]:
    """One swarm at a time on this machine, whatever the number of Dask workers here.

    The lock file is removed by its holder before it lets go, so none is left behind; a waiter
    that then gets the lock of a file no longer at ``path`` opens ``path`` again.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     with _machine_lock(Path(d) / "x.lock"):
    ...         held = (Path(d) / "x.lock").exists()
    ...     held, sorted(Path(d).iterdir())
    (True, [])
    """
    path = _LOCK if path is None else path
    while True:
        with open(path, "a") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                mine = os.fstat(fh.fileno())
                try:
                    now = os.stat(path)
                except FileNotFoundError:
                    continue  # its holder removed it while we waited: take the new one
                if (now.st_dev, now.st_ino) != (mine.st_dev, mine.st_ino):
                    continue
                try:
                    yield
                finally:
                    path.unlink(missing_ok=True)
                return
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)


def _run_all(cfg: SweepOptions, study: Study, todo: list[Run], out: Path) -> int:
    """Submit every run, journal each as it ends; return how many failed."""
    if not todo:
        return 0
    from dask.distributed import as_completed

    failed = 0
    with _client(cfg, len(todo)) as client, _progress(cfg, len(todo)) as advance:
        futures = {}
        for run in todo:
            folder = out / "runs" / _folder_name(run, cfg.engine)
            if cfg.engine == "simulate":
                folder.mkdir(parents=True, exist_ok=True)
                (folder / "scenario.toml").write_text(run.text)
            fut = client.submit(run_one, cfg.engine, run.text, str(folder.resolve()),
                                key=f"gridswarm-{cfg.engine}-{run.key}", pure=False)
            futures[fut] = (run, folder)
        try:
            for fut in as_completed(futures):
                run, folder = futures[fut]
                try:
                    report, error = fut.result(), None
                except Exception as exc:  # a failed run is a row, not the end
                    report, error = {}, f"{type(exc).__name__}: {exc}"
                    failed += 1
                    log.warning("run %s failed: %s", folder.name, error)
                if report and not (folder / "report.json").exists():
                    _write_atomic(folder / "report.json", json.dumps(report, indent=2) + "\n")
                _journal(out / JOURNAL, _row(run, cfg.engine, folder, report, error))
                advance()
        finally:
            client.cancel(list(futures))
    return failed


@contextlib.contextmanager
def _client(cfg: SweepOptions, n_todo: int):
    import dask
    from dask.distributed import Client, LocalCluster

    quiet = max(logging.WARNING, logging.getLogger().getEffectiveLevel())
    logging.getLogger("distributed").setLevel(quiet)  # its INFO lines are not the user's
    with contextlib.ExitStack() as stack:
        if cfg.scheduler is not None:
            try:
                client = stack.enter_context(Client(cfg.scheduler, timeout="20s"))
            except (OSError, TimeoutError) as exc:
                raise LaunchError(f"--scheduler {cfg.scheduler}: cannot connect: {exc}") from None
        else:
            default = 1 if cfg.engine == "swarm" else os.cpu_count() or 1
            n = max(1, min(cfg.jobs or default, n_todo))
            # the workers' sampling profiler takes the GIL every 10 ms from a pure-Python task
            stack.enter_context(dask.config.set({"distributed.worker.profile.enabled": False}))
            cluster = stack.enter_context(LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=":0", silence_logs=quiet,
            ))
            client = stack.enter_context(Client(cluster))
        yield client


@contextlib.contextmanager
def _progress(cfg: SweepOptions, total: int):
    show = sys.stderr.isatty() if cfg.progress is None else cfg.progress
    if not show:
        count = [0]

        def advance() -> None:
            count[0] += 1
            log.info("%d/%d runs done", count[0], total)

        yield advance
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    with Progress(*columns, console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task(f"sweep ({cfg.engine})", total=total)
        yield lambda: bar.advance(task)


def _folder_name(run: Run, engine: str) -> str:
    return run.folder_name if engine == "simulate" else f"{run.folder_name}-{engine}"


def _row(run: Run, engine: str, folder: Path, report: dict, error: str | None) -> dict:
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


def _journal(path: Path, row: dict) -> None:
    with open(path, "a") as fh:
        fh.write(json.dumps(row) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def _current_rows(study: Study, rows: list[dict]) -> list[dict]:
    """The journal's rows of this study's runs, in study order (latest attempt of each)."""
    order = {run.key: k for k, run in enumerate(study.runs)}
    latest: dict[tuple[str, str], dict] = {}
    for row in rows:
        if row.get("key") in order:
            prev = latest.get((row["key"], row["engine"]))
            if prev is None or prev.get("error") or not row.get("error"):
                latest[row["key"], row["engine"]] = row
    return sorted(latest.values(), key=lambda r: (order[r["key"]], r["engine"]))


def _write_tables(rows: list[dict], out: Path) -> None:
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
    tmp = out / ".results.tmp"
    pq.write_table(table, tmp)
    os.replace(tmp, out / "results.parquet")
    pacsv.write_csv(table, tmp)
    os.replace(tmp, out / "results.csv")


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


def _plot(study: Study, rows: list[dict], out: Path) -> None:
    from swarm.studyplots import plot_study

    ok = [row for row in rows if not row.get("error")]
    if ok and study.varied:
        plot_study(ok, study.axes, study.metrics, out / "plots")


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _print(summary: dict, study: Study, rows: list[dict], as_json: bool) -> None:
    if as_json:
        sys.stdout.write(json.dumps(summary) + "\n")
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"study {study.name} ({summary['engine']}): median over seeds")
    for col in (*study.varied, "runs", *study.metrics):
        table.add_column(col, justify="right")
    by_point: dict[int, list[dict]] = {}
    for row in rows:
        if not row.get("error"):
            by_point.setdefault(row["point"], []).append(row)
    for group in by_point.values():
        medians = []
        for metric in study.metrics:
            vals = [v for r in group if isinstance(v := r.get(metric), int | float)]
            medians.append(f"{np.median(vals):.4g}" if vals else "-")
        table.add_row(*(str(group[0].get(v)) for v in study.varied), str(len(group)), *medians)
    console = Console()
    console.print(table)
    console.print(
        f"{summary['runs']} runs: {summary['ran']} run now, {summary['skipped']} already done, "
        f"{summary['failed']} failed, in {summary['wall_s']:.1f} s -> {summary['out']}"
    )
