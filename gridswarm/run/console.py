"""What ``gridswarm run`` shows a person: a progress bar while it runs, a table at the end.

:class:`Progress` is a rich progress bar of simulated time, messages and events, shown only on
a terminal (and not with ``--json``); :func:`print_report` prints the final values per DG and
the message counts, or the report as JSON. :class:`maybe` enters a context only when asked.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rich.progress import Progress as RichProgress

from gridswarm.run.options import RunOptions

__all__ = ["Progress", "maybe", "print_report"]


class Progress:
    """A rich progress bar of simulated time and events, only on a terminal; it starts with
    the run id (what ``gridswarm link`` takes)."""

    def __init__(self, cfg: RunOptions, n_ticks: int, ts: float, per_tick: int = 0,
                 run: str = "swarm") -> None:  # fmt: skip
        self.per_tick = per_tick
        self.run = run
        show = cfg.progress if cfg.progress is not None else sys.stderr.isatty()
        self.show = bool(show) and not cfg.as_json
        self.n_ticks, self.ts = n_ticks, ts
        self.bar: RichProgress | None = None

    def __enter__(self) -> Progress:
        if self.show:
            from rich.markup import escape
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(
                TextColumn(f"[bold]{escape(self.run)}"), BarColumn(),
                TextColumn("{task.fields[sim]:.3f} s simulated"),
                TextColumn("~{task.fields[msgs]} messages"),
                TextColumn("{task.fields[events]} events"), TimeElapsedColumn(),
                transient=True,
            )
            self.bar.__enter__()
            self.task = self.bar.add_task("run", total=self.n_ticks, sim=0.0, msgs=0, events=0)
        return self

    def update(self, tick: int, events: int) -> None:
        """Show ``tick``; messages are estimated as the tick's share of the run's total."""
        if self.bar is not None:
            self.bar.update(self.task, completed=tick, sim=tick * self.ts,
                            msgs=tick * self.per_tick, events=events)

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)


class maybe:
    """``with _maybe(flag, make)``: enter ``make()`` only when ``flag`` is true."""

    def __init__(self, flag: bool, make: Callable[[], Any]) -> None:
        self.obj = make() if flag else None

    def __enter__(self) -> Any:
        return self.obj.__enter__() if self.obj is not None else None

    def __exit__(self, *exc: object) -> None:
        if self.obj is not None:
            self.obj.__exit__(*exc)


def print_report(report: dict, folder: Path, as_json: bool) -> None:
    """The report as JSON, or what ``gridswarm simulate`` prints
    (:func:`gridswarm.run.simulate.print_summary`); a report without a trajectory (a run that ended
    before its recording could be read) gives its message counts only."""
    if as_json:
        sys.stdout.write(json.dumps(report) + "\n")
        return
    if "dg" in report:
        from gridswarm.run.simulate import print_summary

        print_summary(report, folder)
        return
    from rich.console import Console

    m = report["messages"]
    dropped = sum(row["dropped"] for row in m["links"].values())
    Console().print(f"{report['run']}: {m['sent_total']} messages, {dropped} dropped, "
                    f"{sum(m['missed'].values())} deadlines missed (no recording to report "
                    f"from) -> {folder}")
