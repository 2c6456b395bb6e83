"""``gridswarm ls`` and ``gridswarm info``: what runs there are, and what one recording holds.

``gridswarm ls [recordings/]`` lists every run folder (one with a ``run.mcap``): scenario, pins,
simulated duration, settling times (from its ``report.json`` when there is one), size on disk,
and whether the MCAP was finished. ``gridswarm info RUN.mcap`` prints the channels with their
message counts, schemas and receive lag (``log_time - publish_time``: from the publisher's
Zenoh timestamp to the moment the recorder took the sample in, median and 99th percentile), the
time range, the attachments and the run metadata; ``--json`` for both gives the same as JSON.
"""

from __future__ import annotations

import json
import logging
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from swarm.exceptions import RecordingError
from swarm.mcapread import RecordingSummary, check_mcap, iter_messages, read_metadata, read_summary

__all__ = ["info_dict", "list_runs", "receive_lags", "register"]

log = logging.getLogger(__name__)


def list_runs(root: str | Path = "recordings") -> list[dict[str, Any]]:
    """One entry per run folder under ``root`` (sorted by name), ``root`` itself included.

    Keys: ``run``, ``path``, ``scenario``, ``pins``, ``duration``, ``t_settle_v``,
    ``t_settle_f``, ``size`` (bytes of the folder's files), ``finished`` (False: the MCAP needs
    ``gridswarm recover``), ``error`` (a file that is not ours or damaged, else None).
    """
    base = Path(root)
    if not base.exists():
        raise RecordingError(f"{base}: no such folder")
    if not base.is_dir():
        raise RecordingError(f"{base}: not a folder")
    folders = sorted({m.parent for m in base.glob("*/run.mcap")} | (
        {base} if (base / "run.mcap").exists() else set()))  # fmt: skip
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


def _entry(folder: Path) -> dict[str, Any]:
    mcap = folder / "run.mcap"
    entry: dict[str, Any] = {
        "run": folder.name, "path": str(folder), "scenario": "", "pins": [], "duration": None,
        "t_settle_v": None, "t_settle_f": None, "size": _size(folder), "finished": False,
        "error": None,
    }  # fmt: skip
    try:
        check_mcap(mcap)
        meta = read_metadata(mcap)
        entry.update(run=meta.run, scenario=meta.scenario, pins=list(meta.pins),
                     duration=meta.duration, finished=True)  # fmt: skip
    except RecordingError as exc:
        text = str(exc).replace(f"{mcap}: ", "")
        entry["error"] = "unfinished: gridswarm recover" if text.startswith("unfinished") else text
    report = folder / "report.json"
    if report.exists():
        try:
            doc = json.loads(report.read_text())
            entry.update({k: doc.get(k) for k in ("t_settle_v", "t_settle_f")})
            entry["duration"] = entry["duration"] or doc.get("t_end")
            entry["scenario"] = entry["scenario"] or doc.get("scenario", "")
            entry["pins"] = entry["pins"] or doc.get("pins", [])
        except (OSError, ValueError):
            pass
    return entry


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


def _run_ls(args: Any) -> int:
    runs = list_runs(args.root)
    if args.json:
        sys.stdout.write(json.dumps(runs) + "\n")
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"runs in {args.root}")
    for col in ("run", "scenario", "pins", "duration", "t_s,v", "t_s,f", "size", "state"):
        table.add_column(col, justify="left" if col in ("run", "scenario", "state") else "right")
    for r in runs:
        state = "ok" if r["finished"] else (r["error"] or "unfinished")
        table.add_row(
            r["run"], str(r["scenario"]), ",".join(map(str, r["pins"])) or "-",
            _fmt(r["duration"], " s"), _fmt(r["t_settle_v"]), _fmt(r["t_settle_f"]),
            _human(r["size"]), state,
        )  # fmt: skip
    Console().print(table)
    if not runs:
        sys.stdout.write(f"no runs in {args.root}\n")
    return 0


def _run_info(args: Any) -> int:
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
