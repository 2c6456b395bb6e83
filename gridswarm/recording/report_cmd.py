"""``gridswarm report``: the report of one or several runs, from their MCAP files alone.

``gridswarm report RUN.mcap`` computes what ``report.json`` holds (settling times, rates,
overshoot, sharing error, relay violations, the analysis of every event, the DGs cut off from
the reference, message counts per link) from the recording:
the trajectory from the plant's State messages
(:func:`gridswarm.recording.readback.read_trajectory`), the counters from the Stats messages every
process published at its end (:mod:`gridswarm.experiment.message_counts`), the run's parameters from
the MCAP metadata. ``--json`` prints it as one JSON line; ``--plots DIR`` draws the PNG plots.

``gridswarm report A.mcap B.mcap ...`` puts the runs side by side: one table, one column per
run, and plots with the runs overlaid, which is how pinning choices or a link-failure run and its
baseline are compared. A run folder (``recordings/<run-id>/``) stands for its ``run.mcap``; a
``gridswarm simulate`` run's folder (no recording) for the ``report.json`` it wrote.
"""

from __future__ import annotations

import contextlib
import json
import logging
import sys
from pathlib import Path
from typing import Any

from bus import messages as bm
from gridswarm.exceptions import RecordingError
from gridswarm.experiment.message_counts import message_table
from gridswarm.files import read_input
from gridswarm.recording.mcap.reader import Damage, iter_messages, read_metadata
from gridswarm.recording.mcap.writer import file_decoder
from gridswarm.recording.readback import recorded_stats

__all__ = ["COMPARE_ROWS", "compare_table", "register", "report_from_mcap", "resolve_mcap",
           "run_wall_s", "simulate_report"]  # fmt: skip

log = logging.getLogger(__name__)

COMPARE_ROWS = (
    ("scenario", "scenario"),
    ("pins", "pins"),
    ("t_end", "t_end (s)"),
    ("t_settle_v", "t_settle v (s)"),
    ("t_settle_f", "t_settle f (s)"),
    ("rate_v", "rate v (1/s)"),
    ("rate_f", "rate f (1/s)"),
    ("overshoot_v", "overshoot v (max)"),
    ("overshoot_f", "overshoot f (max)"),
    ("sharing_error", "sharing error (rad/s)"),
    ("relay_violations", "relay violations"),
    ("reference_lost", "reference lost (DGs)"),
    ("dropped", "messages dropped"),
    ("late", "messages late"),
    ("wall_s", "wall (s)"),
)
"""Rows of the comparison table: (report key or derived value, label)."""


def resolve_mcap(path: str | Path) -> Path:
    """``path`` itself, or ``path/run.mcap`` when ``path`` is a run folder."""
    p = Path(path)
    if p.is_dir():
        return p / "run.mcap"
    return p


def report_from_mcap(
    path: str | Path, *, scenario: str | None = None, wall_s: float | None = None
) -> dict:
    """The report of a run, from its MCAP alone (the same function ``report.json`` needs).

    Parameters
    ----------
    path : path-like
        ``run.mcap`` or its folder.
    scenario : str, optional
        Scenario label for the report (default: the recording's metadata).
    wall_s : float, optional
        Wall time of the run (default: the metadata's ``wall_s``, else :func:`run_wall_s`).
    """
    return _report(resolve_mcap(path), scenario, wall_s)[0]


def _report(p: Path, scenario: str | None, wall_s: float | None) -> tuple[dict, Any]:
    from gridswarm.experiment.events import deadlines
    from gridswarm.experiment.metrics import build_report
    from gridswarm.recording.readback import read_trajectory

    meta = read_metadata(p)
    damage = Damage()
    traj = read_trajectory(p, damage=damage)
    checked = file_decoder(meta)  # one full pass: it counts what fails the checks
    stats, launcher_sent = recorded_stats(iter_messages(p, decoder=checked, damage=damage))
    messages = message_table(stats, launcher_sent, meta.n_dg or traj.n_dg)
    if wall_s is None:
        wall_s = meta.wall_s if meta.wall_s is not None else run_wall_s(p, damage=damage)
    report = build_report(
        traj, run=meta.run, scenario=meta.scenario if scenario is None else scenario,
        pins=meta.pins, wall_s=wall_s, messages=messages,
    )  # fmt: skip
    if (late := deadlines(traj.events)) is not None:
        report["deadlines"] = late
    report["recording"] = {
        "rejected": dict(sorted(checked.rejected.items())),
        "reject_reasons": dict(sorted(checked.reasons.items())),
        **damage.to_json(),
        **_recorder_said(p),
    }
    for chunk in sorted(damage.chunks.values(), key=lambda c: c.offset):
        log.warning("%s: damaged %s", p, chunk)
    if checked.rejected:
        log.warning("%s: %d recorded messages fail the checks and are left out: %s", p,
                    sum(checked.rejected.values()), dict(sorted(checked.rejected.items())))
    if meta.mode:
        report["mode"] = meta.mode
    if meta.seed is not None:
        report["seed"] = meta.seed
    return report, traj


def _recorder_said(p: Path) -> dict[str, Any]:
    """The recorder's own account: ticks missing per key before they reached it, its largest
    lag behind the publishers (s), the spells it fell behind, how long its queue was full (s)
    and the members whose final Stats it finished without."""
    from gridswarm.recording.mcap.reader import read_summary

    rec = read_summary(p).recorder
    out: dict[str, Any] = {}
    for name, parse in (("gaps", json.loads), ("max_lag_s", float), ("behind", json.loads),
                        ("blocked_s", float), ("stats_missing", json.loads)):  # fmt: skip
        with contextlib.suppress(ValueError, KeyError):
            out[name] = parse(rec[name])
    return out


def run_wall_s(path: str | Path, *, damage: Damage | None = None) -> float:
    """Wall seconds the run took, from its recording.

    The launcher's own measure when it recorded one (an ``end`` Event from ``launcher/...`` whose
    ``value`` is the wall time, s); else from the start command to the plant's ``end`` clock, by
    receive time; else the span of the State messages.
    """
    start = end = None
    first_state = last_state = None
    kinds = ("control/start", "clock", "state", "event")
    for rec in iter_messages(resolve_mcap(path), kinds=kinds, damage=damage):
        msg = rec.msg
        if (isinstance(msg, bm.Event) and msg.kind == "end" and msg.value is not None
                and msg.sender.startswith("launcher/")):  # fmt: skip
            return float(msg.value)
        if isinstance(msg, bm.Control) and msg.action == "start" and start is None:
            start = rec.log_time
        elif isinstance(msg, bm.Clock) and msg.phase == "end":
            end = rec.log_time
        elif isinstance(msg, bm.State):
            first_state = rec.log_time if first_state is None else first_state
            last_state = rec.log_time
    if start is not None and end is not None and end >= start:
        return (end - start) / 1e9
    if first_state is not None and last_state is not None:
        return (last_state - first_state) / 1e9
    return 0.0


def compare_table(reports: list[dict]) -> list[list[str]]:
    """Rows ``[label, run 1, run 2, ...]`` of the side-by-side table (first row: run ids).

    Examples
    --------
    >>> rows = compare_table([{"run": "a", "t_settle_v": 0.5, "pins": [3]}])
    >>> rows[0], rows[2]
    (['run', 'a'], ['pins', '3'])
    """
    rows = [["run", *[str(r.get("run", "?")) for r in reports]]]
    for key, label in COMPARE_ROWS:
        rows.append([label, *[_cell(r, key) for r in reports]])
    return rows


def register(subparsers: Any) -> None:
    """Add ``gridswarm report``."""
    p = subparsers.add_parser(
        "report", help="report of one or more runs from their MCAP files (table, JSON, plots)",
        description=__doc__.splitlines()[0],
    )  # fmt: skip
    p.add_argument("mcap", nargs="+", type=Path, help="run.mcap files or run folders")
    p.add_argument("--json", action="store_true", help="print JSON (one report, or a list)")
    p.add_argument("--plots", type=Path, metavar="DIR", help="write PNG plots into DIR")
    p.set_defaults(func=_run)


# ---------------------------------------------------------------------------------------------


def _cell(report: dict, key: str) -> str:
    if key in ("overshoot_v", "overshoot_f"):
        values = [d.get(key) for d in report.get("dg", {}).values() if d.get(key) is not None]
        return f"{max(values):.3g}" if values else "-"
    if key in ("dropped", "late"):
        links = (report.get("messages") or {}).get("links", {})
        return str(sum(int(row.get(key, 0)) for row in links.values())) if links else "-"
    value = report.get(key)
    if value is None:
        return "-"
    if key in ("pins", "reference_lost"):
        return ",".join(str(x) for x in value) or "-"
    if key == "relay_violations":
        return str(len(value))
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def simulate_report(path: str | Path) -> dict | None:
    """The ``report.json`` of a ``gridswarm simulate`` run folder (no ``run.mcap``; a report
    without a ``mode``), or None if ``path`` is not one. :class:`RecordingError` if its report
    cannot be read."""
    folder = Path(path)
    if folder.name == "report.json":
        folder = folder.parent
    report_path = folder / "report.json"
    if not folder.is_dir() or (folder / "run.mcap").exists() or not report_path.exists():
        return None
    try:
        doc = json.loads(read_input(report_path, what="report"))
    except ValueError as exc:
        raise RecordingError(f"{report_path}: not a readable report ({exc})") from None
    if not isinstance(doc, dict) or "run" not in doc or "mode" in doc:
        raise RecordingError(f"{folder}: holds a report.json but no run.mcap, and it is not a "
                             "simulate run's report")
    return doc


def _run(args: Any) -> int:
    reports, trajs = [], []
    for given in args.mcap:
        simulated = simulate_report(given)
        if simulated is not None:  # computed when it ran: there is no recording to read
            reports.append(simulated)
            if args.plots is not None:
                log.warning("%s: a simulate run, without a recording to plot: its plots are in "
                            "its folder", given)  # fmt: skip
            continue
        report, traj = _report(resolve_mcap(given), None, None)
        reports.append(report)
        trajs.append((report["run"], traj))
    if args.plots is not None and trajs:
        from gridswarm.experiment.plots import plot_runs

        written = plot_runs(trajs, args.plots)
        log.info("wrote %s", ", ".join(str(w) for w in written))
    if args.json:
        doc = reports[0] if len(reports) == 1 else reports
        sys.stdout.write(json.dumps(doc) + "\n")
        return 0
    _print_table(compare_table(reports))
    if args.plots is not None:
        sys.stdout.write(f"plots in {args.plots}\n")
    return 0


def _print_table(rows: list[list[str]]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="gridswarm report")
    for k, head in enumerate(rows[0]):
        table.add_column(head, justify="left" if k == 0 else "right")
    for row in rows[1:]:
        table.add_row(*row)
    Console().print(table)
