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

from swarm.options import RunOptions

__all__ = ["Progress", "maybe", "print_report"]


class Progress:
    """A rich progress bar of simulated time and events, only on a terminal."""

    def __init__(self, cfg: RunOptions, n_ticks: int, ts: float, per_tick: int = 0) -> None:
        self.per_tick = per_tick
        show = cfg.progress if cfg.progress is not None else sys.stderr.isatty()
        self.show = bool(show) and not cfg.as_json
        self.n_ticks, self.ts = n_ticks, ts
        self.bar: RichProgress | None = None

    def __enter__(self) -> Progress:
        if self.show:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(
                TextColumn("[bold]swarm"), BarColumn(),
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
    """The report as JSON, or a table of the final values and a line of counts."""
    if as_json:
        sys.stdout.write(json.dumps(report) + "\n")
        return
    from rich.console import Console
    from rich.table import Table

    console = Console()
    if "dg" in report:
        table = Table(title=f"{report['run']}  pins {report['pins']}  ({report.get('mode')})")
        for col in ("DG", "v_od (V)", "omega (rad/s)", "P (W)", "Q (var)"):
            table.add_column(col, justify="right")
        for name, d in report["dg"].items():
            f = d["final"]
            table.add_row(name, f"{f['v_od']:.2f}", f"{f['omega']:.3f}", f"{f['P']:.0f}",
                          f"{f['Q']:.0f}")
        console.print(table)
    m = report["messages"]
    dropped = sum(row["dropped"] for row in m["links"].values())
    console.print(
        f"{m['sent_total']} messages, {dropped} dropped, "
        f"{sum(m['missed'].values())} deadlines missed; "
        f"{report.get('t_end', 0):.3f} s simulated in {report.get('wall_s', 0):.2f} s -> {folder}"
    )
