"""``gridswarm ls`` and ``gridswarm info``: what runs there are, and what one recording holds.

``gridswarm ls [recordings/]`` lists every run folder (a swarm run's, with a ``run.mcap``; a
``simulate`` run's, with a ``report.json`` alone) and every sweep folder (``study.toml`` and
its ``results.*``): the scenario, the run id's start time and seed (two runs of a scenario
differ there), the mode (lockstep, realtime, simulate, sweep), pins, the time reached (a
sweep: its rows), settling times (from ``report.json`` when there is one), size on disk, and a
status: ``ok``, ``interrupted`` (ended before the scenario's duration), ``diverged``,
``degraded`` (more than 1% of its deadlines missed) or ``damaged`` (a recording to repair, or
files that are not ours), each but ``ok`` explained on a line under the table. ``gridswarm info
RUN.mcap`` prints the channels with their
message counts, schemas and receive lag (``log_time - publish_time``: from the publisher's
Zenoh timestamp to the moment the recorder took the sample in, median and 99th percentile), the
time range, the attachments and the run metadata; ``--json`` for both gives the same as JSON.
"""

from __future__ import annotations

import json
import logging
import re
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from gridswarm.exceptions import RecordingError
from gridswarm.files import read_input
from gridswarm.recording.mcap.reader import RecordingSummary, iter_messages, read_summary

__all__ = ["info_dict", "list_runs", "receive_lags", "register"]

log = logging.getLogger(__name__)


STATUSES = ("ok", "interrupted", "diverged", "degraded", "damaged")
"""What ``gridswarm ls`` says of a run: finished as asked; ended before the scenario's duration;
left the physical envelope (``report.json``'s ``diverged``); more than :data:`DEGRADED_PCT` % of
its deadlines missed (``report.json``'s ``deadlines``); its files not a finished run of ours."""
DEGRADED_PCT = 1.0
"""Share of missed deadlines (%) above which a realtime run is ``degraded``."""
MODES = ("lockstep", "realtime", "simulate", "sweep")
"""How a listed folder was made: a swarm run in either time mode, ``gridswarm simulate``, or a
``gridswarm sweep``."""


def list_runs(root: str | Path = "recordings") -> list[dict[str, Any]]:
    """One entry per run or sweep folder under ``root`` (sorted by name), ``root`` itself included.

    A swarm run's folder holds ``run.mcap``; a ``simulate`` run's, ``report.json`` alone; a
    sweep's, ``study.toml`` and its ``results.*`` tables.

    Keys: ``run``, ``path``, ``mode`` (:data:`MODES`), ``scenario``, ``pins``, ``duration`` (the
    scenario's, s), ``t_end`` (the time reached, s), ``t_settle_v``, ``t_settle_f``, ``size``
    (bytes of the folder's files), ``finished`` (False: the MCAP needs ``gridswarm recover``),
    ``status`` (:data:`STATUSES`), ``note`` (what the status is about, or None), ``error`` (a
    file that is not ours or damaged, else None), ``rows`` and ``failed`` (a sweep's tables).
    """
    base = Path(root)
    if not base.exists():
        raise RecordingError(f"{base}: no such folder")
    if not base.is_dir():
        raise RecordingError(f"{base}: not a folder")
    folders = [d for d in sorted({base, *(c for c in base.iterdir() if c.is_dir())})
               if _kind_of(d) is not None]  # fmt: skip
    return [_entry(folder) for folder in folders]


def receive_lags(path: str | Path) -> dict[str, dict[str, float]]:
    """Per channel topic, ``log_time - publish_time`` of its messages: ``p50_us``, ``p99_us``.

    The time from the publisher's Zenoh timestamp to the moment the recorder took the sample in.
    """
    from bus import keys

    lags: dict[str, list[int]] = defaultdict(list)
    for rec in iter_messages(path, decode=False):
        lags[keys.topic(rec.key)].append(rec.log_time - rec.publish_time)
    out = {}
    for topic, values in sorted(lags.items()):
        p50, p99 = np.percentile(np.array(values, dtype=np.float64), [50, 99]) / 1e3
        out[topic] = {"p50_us": round(float(p50), 1), "p99_us": round(float(p99), 1)}
    return out


def info_dict(summary: RecordingSummary,
              lags: dict[str, dict[str, float]] | None = None) -> dict[str, Any]:
    """``gridswarm info`` as a JSON-ready dict (``lags``: :func:`receive_lags`)."""
    lags = lags or {}
    meta = summary.metadata
    return {
        "path": str(summary.path),
        "size": summary.size,
        "finished": summary.finished,
        "messages": summary.message_count,
        "chunks": summary.chunk_count,
        "start_ns": summary.start_ns,
        "end_ns": summary.end_ns,
        "duration_s": summary.duration_s,
        "channels": {
            topic: {"messages": n, "schema": summary.schemas.get(topic, ""),
                    **({"lag_us": lags[_short(topic)]} if _short(topic) in lags else {})}
            for topic, n in summary.channels.items()
        },
        "attachments": list(summary.attachments),
        "metadata": meta.to_record(),
        "recorder": summary.recorder,
    }


def register(subparsers: Any) -> None:
    """Add ``gridswarm ls`` and ``gridswarm info``."""
    p = subparsers.add_parser("ls", help="list recorded runs")
    p.add_argument("root", nargs="?", default="recordings", type=Path,
                   help="folder of runs (default recordings/)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_run_ls)
    q = subparsers.add_parser("info", help="channels, counts, time range and metadata of an MCAP")
    q.add_argument("mcap", type=Path, help="a run.mcap (or its folder)")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=_run_info)


# ---------------------------------------------------------------------------------------------


def _short(topic: str) -> str:
    """A channel's topic as :func:`receive_lags` names it (older files have whole keys)."""
    from bus import keys

    return keys.topic(topic)


def _size(folder: Path) -> int:
    return sum(f.stat().st_size for f in folder.iterdir() if f.is_file())


def _kind_of(folder: Path) -> str | None:
    """``"swarm"``, ``"simulate"`` or ``"sweep"``: what made ``folder``; None: not a run's."""
    if (folder / "run.mcap").exists():
        return "swarm"
    if (folder / "study.toml").exists() and any(folder.glob("results.*")):
        return "sweep"
    if (folder / "report.json").exists():
        return "simulate"
    return None


def _entry(folder: Path) -> dict[str, Any]:
    entry: dict[str, Any] = {
        "run": folder.name, "path": str(folder), "mode": None, "scenario": "", "pins": [],
        "duration": None, "t_end": None, "t_settle_v": None, "t_settle_f": None,
        "ts": None, "size": _size(folder), "finished": False, "status": "damaged", "note": None,
        "error": None,
    }  # fmt: skip
    kind = _kind_of(folder)
    if kind == "sweep":
        return _sweep_entry(folder, entry)
    report = _read_report(folder / "report.json")
    if kind == "swarm":
        _mcap_entry(folder / "run.mcap", entry)
    elif isinstance(report, dict) and "mode" not in report:
        entry.update(mode="simulate", finished=True, run=str(report.get("run") or folder.name))
    else:  # a swarm run's report without its recording
        entry["error"] = "run.mcap: no such file"
    if isinstance(report, dict):
        entry.update({k: report[k] for k in ("t_settle_v", "t_settle_f", "t_end")
                      if report.get(k) is not None})  # fmt: skip
        entry["duration"] = entry["duration"] or report.get("duration")
        entry["mode"] = entry["mode"] or report.get("mode")
        entry["scenario"] = entry["scenario"] or report.get("scenario", "")
        entry["pins"] = entry["pins"] or report.get("pins", [])
    elif report is not None:
        entry["error"] = entry["error"] or f"report.json: {report}"
    entry["status"], entry["note"] = _status(entry, report if isinstance(report, dict) else {})
    return entry


def _read_report(path: Path) -> dict | str | None:
    """The run's ``report.json`` as a dict; what is wrong with it (str); None if absent."""
    if not path.exists():
        return None
    try:
        doc = json.loads(read_input(path, what="report"))
    except (OSError, ValueError) as exc:
        return str(exc).replace(f"{path}: ", "") if isinstance(exc, ValueError) else exc.strerror
    return doc if isinstance(doc, dict) else "not a report (a JSON object)"


def _mcap_entry(mcap: Path, entry: dict[str, Any]) -> None:
    """What the recording's metadata and summary say: the run, its scenario and time mode."""
    try:
        summary = read_summary(mcap)
    except RecordingError as exc:
        text = str(exc).replace(f"{mcap}: ", "")
        entry["error"] = "unfinished: gridswarm recover" if text.startswith("unfinished") else text
        return
    meta = summary.metadata
    entry.update(run=meta.run, scenario=meta.scenario, pins=list(meta.pins), mode=meta.mode,
                 duration=meta.duration, ts=meta.ts, finished=summary.finished)  # fmt: skip
    states = [n for topic, n in summary.channels.items() if _short(topic).endswith("/state")
              and _short(topic).startswith("plant/")]  # fmt: skip
    if states and meta.ts:
        entry["t_end"] = round((max(states) - 1) * meta.ts, 9)  # ticks 0..k recorded
    if not summary.finished:
        entry["error"] = "not finished by its recorder (recovered?)"


def _status(entry: dict[str, Any], report: dict) -> tuple[str, str | None]:
    """:data:`STATUSES` and the note that says why, from the entry and its report."""
    if entry["error"]:
        return "damaged", entry["error"]
    if isinstance(div := report.get("diverged"), dict):
        what = " ".join(str(div[k]) for k in ("dg", "quantity") if div.get(k) is not None)
        return "diverged", f"diverged at t = {_fmt(div.get('t'), ' s')}" + (
            f": {what}" if what else "")
    t_end, duration = entry["t_end"], entry["duration"]
    short = (isinstance(t_end, float | int) and isinstance(duration, float | int)
             and t_end < duration - 0.5 * (entry.get("ts") or 0.0) - 1e-9)  # fmt: skip
    if report.get("partial") or short:
        return "interrupted", f"ended at t = {_fmt(t_end, ' s')} of {_fmt(duration, ' s')}"
    deadlines = report.get("deadlines")
    if isinstance(deadlines, dict) and isinstance(pct := deadlines.get("missed_pct"),
                                                  float | int) and pct > DEGRADED_PCT:
        return "degraded", (f"{pct:.3g}% of deadlines missed ({deadlines.get('missed')} of "
                            f"{deadlines.get('total')})")
    return "ok", None


def _sweep_entry(folder: Path, entry: dict[str, Any]) -> dict[str, Any]:
    """A sweep's folder: its study's name, the rows of its table and how many failed."""
    import csv
    import tomllib

    entry.update(mode="sweep", finished=True, status="ok", size=_tree_size(folder))
    try:
        study = tomllib.loads(read_input(folder / "study.toml", what="study").decode())
        entry["scenario"] = str(study.get("name") or folder.name)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        entry.update(status="damaged", error=f"study.toml: {exc}", note=f"study.toml: {exc}")
    table = folder / "results.csv"
    try:
        with table.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, csv.Error) as exc:
        entry.update(status="damaged", error=f"results.csv: {exc}", note=f"results.csv: {exc}")
        return entry
    entry["rows"] = len(rows)
    entry["failed"] = sum(1 for r in rows if r.get("error"))
    if entry["failed"]:
        entry["note"] = f"{entry['failed']} of {len(rows)} runs failed"
    return entry


def _tree_size(folder: Path) -> int:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())


def _fmt(value: Any, unit: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3g}{unit}"
    return f"{value}{unit}"


def _human(n: int) -> str:
    size = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{n} B"


_STAMPED = re.compile(r"(?P<stem>.+)-(?P<stamp>\d{8}-\d{6})-s(?P<seed>\d+)")


def _id_cells(entry: dict[str, Any]) -> tuple[str, str]:
    """The listing's ``scenario`` and ``started, seed`` cells of a run: the run id's time stamp
    and seed are always shown whole (two runs of a scenario differ there); the scenario may wrap.

    >>> _id_cells({"run": "ring5_pin3-20261219-201241-s7"})
    ('ring5_pin3', '20261219-201241 s7')
    >>> _id_cells({"run": "loss", "scenario": "loss"})
    ('loss', '-')
    """
    m = _STAMPED.fullmatch(str(entry["run"]))
    if m is None:
        return str(entry["run"]), "-"
    return m["stem"], f"{m['stamp']} s{m['seed']}"


def _time_cell(entry: dict[str, Any]) -> str:
    if entry["mode"] == "sweep":
        return f"{entry.get('rows', 0)} rows"
    t_end = entry["t_end"]  # the time reached: an interrupted run's note gives the duration
    return _fmt(t_end if t_end is not None else entry["duration"])


def _short_size(n: int) -> str:
    """A size in at most 5 characters.

    >>> _short_size(512), _short_size(41_900), _short_size(6_400_000), _short_size(3 << 30)
    ('512B', '41K', '6.1M', '3.0G')
    """
    size = float(n)
    for unit in ("B", "K", "M", "G"):
        if size < 1000 or unit == "G":
            return f"{size:.0f}{unit}" if unit in "BK" or size >= 10 else f"{size:.1f}{unit}"
        size /= 1024
    return f"{n}B"


def _run_ls(args: Any) -> int:
    runs = list_runs(args.root)
    if args.json:
        sys.stdout.write(json.dumps(runs) + "\n")
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"runs in {args.root}", box=None, pad_edge=False, padding=(0, 1, 0, 0),
                  header_style="bold")  # fmt: skip
    table.add_column("scenario", overflow="fold", min_width=8, ratio=1)
    table.add_column("started, seed", no_wrap=True)
    table.add_column("mode", no_wrap=True)
    table.add_column("pins", justify="right", overflow="fold", max_width=7)
    table.add_column("t (s)", justify="right", no_wrap=True)
    table.add_column("t_s,v", justify="right", no_wrap=True)
    table.add_column("t_s,f", justify="right", no_wrap=True)
    table.add_column("size", justify="right", no_wrap=True)
    table.add_column("status", no_wrap=True)
    for r in runs:
        table.add_row(
            *_id_cells(r), r["mode"] or "-", ",".join(map(str, r["pins"])) or "-",
            _time_cell(r), _fmt(r["t_settle_v"]), _fmt(r["t_settle_f"]), _short_size(r["size"]),
            r["status"],
        )  # fmt: skip
    console = Console()
    console.print(table)
    for r in runs:
        if r["note"]:
            console.print(f"{Path(r['path']).name}: {r['status']}: {r['note']}",
                          highlight=False, soft_wrap=True)  # fmt: skip
    if not runs:
        sys.stdout.write(f"no runs in {args.root}\n")
    return 0


def _run_info(args: Any) -> int:
    if args.mcap.is_dir() and _kind_of(args.mcap) == "simulate":
        raise RecordingError(f"{args.mcap}: a simulate run, which records no run.mcap; its "
                             f"report: gridswarm report {args.mcap}")  # fmt: skip
    path = args.mcap / "run.mcap" if args.mcap.is_dir() else args.mcap
    summary = read_summary(path)
    lags = receive_lags(path)
    doc = info_dict(summary, lags)
    if args.json:
        sys.stdout.write(json.dumps(doc) + "\n")
        return 0
    out = sys.stdout
    out.write(f"{summary.path}  {_human(summary.size)}  "
              f"{'finished' if summary.finished else 'NOT finished (recovered?)'}\n")  # fmt: skip
    out.write(f"messages {summary.message_count} in {summary.chunk_count} chunks, "
              f"{summary.duration_s:.3f} s from {summary.start_ns} ns\n")  # fmt: skip
    out.write(f"run {summary.metadata.run}; channels (receive lag log_time - publish_time, "
              "p50 / p99):\n")  # fmt: skip
    width = max((len(t) for t in summary.channels), default=10)
    for topic, n in summary.channels.items():
        lag = lags.get(_short(topic))
        text = f"{lag['p50_us'] / 1e3:8.3f} / {lag['p99_us'] / 1e3:8.3f} ms" if lag else ""
        out.write(f"  {topic:<{width}}  {n:>8}  "
                  f"{summary.schemas.get(topic, '(no schema)'):<22}  {text}\n")  # fmt: skip
    if summary.attachments:
        out.write("attachments: " + ", ".join(summary.attachments) + "\n")
    out.write("metadata:\n")
    for k, v in doc["metadata"].items():
        text = v if len(v) <= 100 else v[:97] + "..."
        out.write(f"  {k}: {text}\n")
    if summary.recorder:
        out.write("recorder: " + ", ".join(f"{k}={v}" for k, v in summary.recorder.items()
                                            if k != "per_kind") + "\n")  # fmt: skip
    return 0
