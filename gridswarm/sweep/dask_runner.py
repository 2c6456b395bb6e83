"""``gridswarm sweep``: every run of a study, here or on Dask, one row per run, tables, plots.

A study (:mod:`gridswarm.sweep.study`) expands into runs. Where they go is
:mod:`gridswarm.sweep.cluster`: by default the first runs here, timed, and the rest here too when
a local cluster would cost more than it saves (said in one line), else on a ``LocalCluster`` of
one forked, warm worker per core started in a thread while runs go on here; ``--jobs 1`` this
process alone, ``--jobs J`` a local cluster of J workers, ``--scheduler`` an existing cluster.
With the ``simulate`` engine a run is :func:`gridswarm.experiment.engine.simulate` and its report,
made where the run goes; with the ``swarm`` engine (always on Dask, one worker by default) a
whole ``gridswarm run`` as a child process (recorded MCAP and ``.rrd`` in the run's folder), one
at a time per machine.

Output, under ``recordings/<study-id>/`` (or ``--out``)::

    study.toml                the study file as it was run
    runs/<run>/               scenario.toml (the resolved scenario), report.json (+ recording)
    results.jsonl             one line per finished run, appended as each ends (the journal)
    results.parquet, .csv     the journal as tables: varied values, seed, every scalar metric
    plots/*.png               with --plots: each metric against each varied key path

``--resume`` skips runs already in the journal (a run's identity is the content hash of its
resolved scenario and the engine); Ctrl-C keeps every finished row and writes the tables. The
journal, the rows and the tables are :mod:`gridswarm.sweep.results`.

What a sweep will not do: write into a folder that holds anything but a sweep (a ``simulate``
run, a working directory), resume into a sweep of another study (one whose finished rows are
not runs of this one: its tables would lose them), read a journal line that is JSON but not a
row (refused naming the line), start more local workers than cores (unless ``--force``) or
than runs. Every file but the journal is written whole or not at all
(:func:`gridswarm.files.write_atomic`); the journal is appended a line at a time, each append on a
line of its own, so a torn last line (a kill, a full disk) costs that row alone.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import json
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gridswarm.exceptions import LaunchError, UsageError
from gridswarm.experiment.scenario import Experiment
from gridswarm.files import read_input, write_atomic
from gridswarm.run_folders import RECORDINGS
from gridswarm.sweep.cluster import (
    START_TIMEOUT_S,
    BackgroundCluster,
    client_for,
    cores,
    n_workers,
    worth_a_cluster,
)
from gridswarm.sweep.results import (
    JOURNAL,
    append_row,
    check_out,
    check_same_study,
    current_rows,
    make_row,
    read_rows,
    report_columns,
    write_tables,
)
from gridswarm.sweep.study import Run, Study, load_study

__all__ = [
    "ENGINES",
    "SweepOptions",
    "main",
    "n_workers",
    "register",
    "run_one",
]

log = logging.getLogger(__name__)

ENGINES = ("simulate", "swarm")
"""``simulate``: one process, no bus (fast); ``swarm``: a full ``gridswarm run`` per point."""

_LOCK = Path(tempfile.gettempdir()) / "gridswarm-swarm-engine.lock"
_SCHEMES = ("tcp", "tls", "ws", "wss")
_ADDRESS = re.compile(
    r"^(?P<scheme>[a-z]+)://(?P<host>[^\s:/\[\]]+|\[[0-9a-fA-F:]+\])(?::(?P<port>\d{1,5}))?$"
)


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
    force : bool
        Start as many local workers as ``jobs`` asks even beyond the cores.
    plots : bool
        Also draw ``plots/*.png`` (each metric against each varied key path), once at the end.
    """

    study: str | Path
    engine: str = "simulate"
    jobs: int | None = None
    scheduler: str | None = None
    out: str | Path | None = None
    resume: bool = False
    as_json: bool = False
    progress: bool | None = None
    force: bool = False
    plots: bool = False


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
    if cfg.scheduler is not None:
        check_scheduler(cfg.scheduler)
    study = load_study(cfg.study, metric_columns=_base_columns)
    out = Path(cfg.out) if cfg.out is not None else RECORDINGS / study.name
    journal = out / JOURNAL
    check_out(out, study, cfg.resume)
    old_rows = read_rows(journal)  # refuses a line that is not a row, before anything is written
    check_same_study(out, study, old_rows)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    text = read_input(study.path, what="study file")
    if not (out / "study.toml").exists() or (out / "study.toml").read_bytes() != text:
        write_atomic(out / "study.toml", text)
    done = {(r["key"], r["engine"]) for r in old_rows if not r["error"]}
    todo = [r for r in study.runs if (r.key, cfg.engine) not in done]
    t0 = time.perf_counter()
    try:
        _run_all(cfg, todo, out)
    finally:
        rows = current_rows(study, read_rows(journal))
        write_tables(rows, out)
        if cfg.plots:
            _plot(study, rows, out)
    skipped = len(study.runs) - len(todo)
    failed = sum(1 for r in rows if r["error"])
    summary = {
        "study": study.name,
        "engine": cfg.engine,
        "out": str(out),
        "runs": len(study.runs),
        "ran": len(rows) - failed - skipped,
        "skipped": skipped,
        "failed": failed,
        "rows": len(rows),
        "wall_s": time.perf_counter() - t0,
        "results": str(out / "results.parquet"),
    }
    _print(summary, study, rows, cfg.as_json)
    return summary


def run_one(engine: str, text: str, folder: str) -> dict:
    """Make one run in this process (a Dask task); return its report.

    ``simulate``: the scenario text through the loader, :func:`gridswarm.experiment.engine.simulate`
    and the report, in memory (nothing written: the client writes the run's folder). ``swarm``:
    writes ``scenario.toml`` in ``folder`` and runs ``gridswarm run`` on it as a child process, one
    at a time on this machine (a file lock), which records there.
    """
    if engine == "simulate":
        return _simulate(text, folder)
    return _swarm(text, Path(folder))


def check_scheduler(address: str) -> str:
    """``address`` if it reads as a Dask scheduler's (``tcp://HOST:PORT``); else a one-line
    :class:`~gridswarm.exceptions.UsageError`.

    >>> check_scheduler("tcp://127.0.0.1:8786")
    'tcp://127.0.0.1:8786'
    >>> check_scheduler("foo://bar")
    Traceback (most recent call last):
    ...
    gridswarm.exceptions.UsageError: --scheduler 'foo://bar': unknown protocol 'foo' (expected tcp://HOST:PORT)
    """
    m = _ADDRESS.match(address)
    scheme = address.partition("://")[0] if "://" in address else None
    if scheme is not None and scheme not in _SCHEMES:
        raise UsageError(f"--scheduler {address!r}: unknown protocol {scheme!r} "
                         "(expected tcp://HOST:PORT)")
    if m is None or (m["port"] is not None and not 0 < int(m["port"]) < 65536):
        raise UsageError(f"--scheduler {address!r}: expected an address like tcp://HOST:PORT")
    return address


def register(subparsers) -> None:
    """Add ``gridswarm sweep``."""
    p = subparsers.add_parser("sweep", help="run a study (a grid of scenarios) on Dask")
    p.add_argument("study", help="study TOML file")
    p.add_argument("--engine", choices=ENGINES, default="simulate",
                   help="simulate (one process, no bus; default) or swarm (gridswarm run)")
    p.add_argument("--jobs", type=int,
                   help="local worker processes (1: this process; default: one per core, or "
                        "this process alone when a cluster would cost more than it saves)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="submit to an existing Dask scheduler instead of a local cluster")
    p.add_argument("--out", help="output folder (default recordings/<study-id>)")
    p.add_argument("--resume", action="store_true", help="skip the runs already finished")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true",
                   help="start --jobs local workers even beyond the cores")
    p.add_argument("--plots", action="store_true",
                   help="also draw plots/*.png: each metric against each varied key path")
    p.set_defaults(func=_cli)


# --------------------------------------------------------------------------------- internals


def _cli(args) -> int:
    main(SweepOptions(
        study=args.study, engine=args.engine, jobs=args.jobs, scheduler=args.scheduler,
        out=args.out, resume=args.resume, as_json=args.json,
        progress=False if args.no_progress else None, force=args.force, plots=args.plots,
    ))
    return 0


def _base_columns(exp: Experiment) -> frozenset[str]:
    """The columns of a report of ``exp``: those of its report over two control periods."""
    import msgspec

    from gridswarm.experiment.scenario import resolve

    run = msgspec.structs.replace(exp.scenario.run, duration=2 * exp.gains.ts, warmup=0.0)
    short = resolve(msgspec.structs.replace(exp.scenario, run=run, event=[]), exp.text)
    return report_columns(_report(short, "-", "-"))


def _simulate(text: str, folder: str) -> dict:
    from gridswarm.experiment.scenario import parse_scenario, resolve

    exp = resolve(parse_scenario(text, "scenario.toml"), text)
    return _report(exp, Path(folder).name, str(Path(folder) / "scenario.toml"))


def _report(exp: Experiment, run: str, scenario: str) -> dict:
    """:func:`gridswarm.experiment.engine.simulate` of ``exp`` and the report ``gridswarm simulate``
    writes."""
    from gridswarm.experiment.engine import sim_report, simulate

    return sim_report(exp, simulate(exp), run=run, scenario=scenario)


def _swarm(text: str, folder: Path) -> dict:
    with _machine_lock():
        if folder.exists():
            shutil.rmtree(folder)  # what an unfinished earlier attempt left
        folder.mkdir(parents=True)
        scenario = folder / "scenario.toml"
        write_atomic(scenario, text)
        argv = [sys.executable, "-m", "gridswarm.cli", "run", str(scenario), "--out", str(folder),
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


def _run_all(cfg: SweepOptions, todo: list[Run], out: Path) -> None:
    """Make every run of ``todo`` (here or on Dask, :mod:`gridswarm.sweep.cluster`) and journal
    each as it ends."""
    if not todo:
        return
    with _progress(cfg, len(todo)) as advance:
        finish = _Finisher(cfg.engine, out, advance)
        if cfg.engine == "simulate" and cfg.scheduler is None and cfg.jobs == 1:
            for run in todo:
                finish.here(run)
            return
        if cfg.scheduler is not None or cfg.jobs is not None or cfg.engine != "simulate":
            workers = n_workers(cfg.jobs, cfg.engine, len(todo), force=cfg.force)
            with client_for(cfg.scheduler, workers) as client:
                _on_dask(client, cfg, todo, finish)
            return
        _auto(cfg, todo, finish)


def _auto(cfg: SweepOptions, todo: list[Run], finish: _Finisher) -> None:
    """The first run here, timed; the rest here too if a local cluster would cost more than it
    saves, else on one started in a thread (runs go on here until it is up). Said in one line."""
    rest = list(todo)
    t0 = time.perf_counter()
    finish.here(rest.pop(0))
    each = time.perf_counter() - t0
    workers = n_workers(None, cfg.engine, len(rest))
    if not rest:
        return
    if not worth_a_cluster(each * len(rest), workers):
        why = "one core here" if cores() < 2 else "a cluster would cost more than it saves"
        _say(f"{len(todo)} runs: in process ({each:.2g} s a run; {why})")
        while rest:
            finish.here(rest.pop(0))
        return
    _say(f"{len(todo)} runs: on {workers} local Dask workers ({each:.2g} s a run)")
    with BackgroundCluster(workers) as starting:
        while rest and not starting.ready():
            finish.here(rest.pop(0))
        if not rest:
            return
        try:
            client = starting.client(START_TIMEOUT_S)
        except LaunchError as exc:  # the runs can still be made here
            _say(f"{exc}; the other {len(rest)} runs in process")
            while rest:
                finish.here(rest.pop(0))
            return
        _on_dask(client, cfg, rest, finish)


def _say(line: str) -> None:
    sys.stderr.write(f"gridswarm sweep: {line}\n")
    sys.stderr.flush()


class _Finisher:
    """Writes a finished run's report and journal row, and counts it."""

    def __init__(self, engine: str, out: Path, advance: Callable[[], None]) -> None:
        self.engine, self.out, self.advance = engine, out, advance

    def folder(self, run: Run) -> Path:
        """The run's folder (with its ``scenario.toml`` for the simulate engine)."""
        folder = self.out / "runs" / _folder_name(run, self.engine)
        if self.engine == "simulate":
            folder.mkdir(parents=True, exist_ok=True)
            write_atomic(folder / "scenario.toml", run.text)
        return folder

    def here(self, run: Run) -> None:
        """Make ``run`` in this process."""
        folder = self.folder(run)
        try:
            report, error = run_one(self.engine, run.text, str(folder.resolve())), None
        except Exception as exc:  # a failed run is a row, not the end
            report, error = {}, f"{type(exc).__name__}: {exc}"
        self.done(run, folder, report, error)

    def done(self, run: Run, folder: Path, report: dict, error: str | None) -> None:
        if error is not None:
            log.warning("run %s failed: %s", folder.name, error)
        if report and not (folder / "report.json").exists():
            write_atomic(folder / "report.json", json.dumps(report, indent=2) + "\n")
        append_row(self.out / JOURNAL, make_row(run, self.engine, folder, report, error))
        self.advance()


def _import_tables() -> None:
    with contextlib.suppress(ImportError):
        import pyarrow.csv
        import pyarrow.parquet  # noqa: F401


def _on_dask(client, cfg: SweepOptions, todo: list[Run], finish: _Finisher) -> None:
    """Submit every run of ``todo`` to ``client``; journal each as it ends."""
    from dask.distributed import as_completed

    futures = {}
    for run in todo:
        folder = finish.folder(run)
        fut = client.submit(run_one, cfg.engine, run.text, str(folder.resolve()),
                            key=f"gridswarm-{cfg.engine}-{run.key}", pure=False)
        futures[fut] = (run, folder)
    # this process waits on the workers: the tables' import now, not after the last run
    threading.Thread(target=_import_tables, name="sweep-import-tables", daemon=True).start()
    try:
        for fut in as_completed(futures):
            run, folder = futures[fut]
            try:
                report, error = fut.result(), None
            except Exception as exc:  # a failed run is a row, not the end
                report, error = {}, f"{type(exc).__name__}: {exc}"
            finish.done(run, folder, report, error)
    except KeyboardInterrupt:
        # the local workers end with the cluster: what they would say of it is noise
        logging.getLogger("distributed").setLevel(logging.CRITICAL)
        if cfg.scheduler is not None:
            client.cancel(list(futures))
        raise
    except BaseException:
        client.cancel(list(futures))
        raise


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


def _plot(study: Study, rows: list[dict], out: Path) -> None:
    from gridswarm.sweep.plots import plot_study

    ok = [row for row in rows if not row.get("error")]
    if ok and study.varied:
        plot_study(ok, study.axes, study.metrics, out / "plots")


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
