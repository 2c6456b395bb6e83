"""``gridswarm simulate``: run a scenario in the in-process engine
(:mod:`gridswarm.experiment.engine`) and write its report, plots and ``.rrd``.
"""


from __future__ import annotations

import contextlib
import json
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from gridswarm.experiment.events import diverged_line, event_label, exit_code
from gridswarm.run.options import parse_seed
from gridswarm.run_folders import new_run_id, run_dir

if TYPE_CHECKING:
    from gridswarm.experiment.engine import SimResult, sim_report, simulate
    from gridswarm.experiment.scenario import Experiment
    from gridswarm.recording.rrd.aside import RrdAside

__all__ = ["SimResult", "main", "print_summary", "register", "sim_report", "simulate"]

log = logging.getLogger(__name__)

_ENGINE = ("SimResult", "sim_report", "simulate")
"""Names of :mod:`gridswarm.experiment.engine` also found here, imported when first asked for
(the engine, its plant and scipy are imported by :func:`main` after the ``.rrd`` writer's child
has started)."""


def __getattr__(name: str) -> object:
    if name in _ENGINE:
        from gridswarm.experiment import engine

        return getattr(engine, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main(
    scenario: str | Path,
    out: str | Path | None = None,
    as_json: bool = False,
    viewer: str | None = None,
    force: bool = False,
    seed: int | None = None,
    plots: bool = False,
) -> dict:
    """Simulate a scenario file and write ``report.json``, ``run.rrd`` and, with ``plots``,
    the four PNGs (:func:`gridswarm.experiment.plots.plot_runs`; matplotlib is imported only then).

    ``seed`` overrides the scenario's ``run.seed`` (the link models' random streams), as
    ``gridswarm run --seed`` does. Returns the report (:func:`sim_report`).

    Unless this process has imported the Rerun SDK already, ``run.rrd`` is written by a child
    started first (:class:`gridswarm.recording.rrd.aside.RrdAside`): its import of the SDK runs
    while this process loads the scenario and simulates, and its write while the report (and
    the plots) are made; the command waits for it and fails with its error.
    """
    with contextlib.ExitStack() as stack:
        aside = None
        if "rerun" not in sys.modules:
            from gridswarm.recording.rrd.aside import RrdAside

            aside = stack.enter_context(RrdAside(logging.getLogger().getEffectiveLevel()))
        from gridswarm.experiment.engine import sim_report
        from gridswarm.experiment.scenario import load_scenario

        exp = load_scenario(scenario, force=force)
        if exp.scenario.run.mode == "realtime":
            log.warning("%s: simulate runs in lockstep; the realtime mode (wall-clock delays, "
                        "deadlines) needs gridswarm run", scenario)
        seed = exp.scenario.run.seed if seed is None else seed
        run_id = new_run_id(exp.scenario.run.name or Path(scenario).stem, seed)
        folder = run_dir(run_id, out, force=force)
        if aside is not None:
            aside.open(run_id, folder / "run.rrd", viewer=viewer, edges=exp.edges,
                       pins=exp.pins)
        result = _with_progress(exp, seed)
        if aside is not None:
            from gridswarm.recording.rrd.series import simulation_input

            aside.send(simulation_input(exp, result, run_id))
        report = sim_report(exp, result, run=run_id, scenario=str(scenario), seed=seed)
        _write_run(folder, exp, result, report, viewer, plots, aside)
    if as_json:
        sys.stdout.write(json.dumps(report) + "\n")
    else:
        print_summary(report, folder)
    if report.get("diverged"):
        sys.stderr.write(diverged_line(report["diverged"]) + "\n")
    return report


def _write_run(folder: Path, exp: Experiment, result: SimResult, report: dict,
               viewer: str | None, plots: bool = False, aside: RrdAside | None = None) -> None:
    """Plots (when asked), ``run.rrd`` (from ``aside``, sent its data already, when given),
    then ``report.json`` (what marks a folder as holding a run), each written whole or not at
    all; on an error (a full or read-only disk) the files this call wrote are removed again,
    so the folder never looks like a finished run."""
    from gridswarm.files import write_atomic

    written: list[Path] = []
    try:
        if plots:
            from gridswarm.experiment.plots import plot_runs

            written += plot_runs([(report["run"], result.traj)], folder)
        if aside is not None:
            written.append(aside.result())
        else:
            from gridswarm.recording.rrd import writer as rrd

            written.append(rrd.write_simulation(exp, result, folder / "run.rrd", report["run"],
                                                viewer=viewer))
        write_atomic(folder / "report.json", json.dumps(report, indent=2) + "\n")
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        raise


def _with_progress(exp: Experiment, seed: int | None = None) -> SimResult:
    from gridswarm.experiment.engine import simulate

    if not sys.stderr.isatty():
        return simulate(exp, seed=seed)
    from rich.progress import Progress

    with Progress(transient=True) as bar:
        task = bar.add_task("simulating", total=exp.n_ticks)
        result = simulate(exp, progress=lambda k, total: bar.update(task, completed=k),
                          seed=seed)
    return result


def print_summary(report: dict, folder: Path) -> None:
    """What ``gridswarm simulate`` and ``gridswarm run`` print at the end: the final values and
    settling times per DG, the settling times, rates, sharing error and relay violations, the
    message counts (a swarm run's), one line per event and the DGs cut off from the reference.
    """
    from rich.console import Console
    from rich.table import Table

    mode = f"  ({report['mode']})" if report.get("mode") else ""
    table = Table(title=f"{report['run']}  pins {report['pins']}{mode}")
    for col in ("DG", "v_od (V)", "omega (rad/s)", "P (W)", "Q (var)", "t_s,v", "t_s,f"):
        table.add_column(col, justify="right")
    for name, d in report["dg"].items():
        f = d["final"]
        table.add_row(
            name, f"{f['v_od']:.2f}", f"{f['omega']:.3f}", f"{f['P']:.0f}", f"{f['Q']:.0f}",
            _fmt(d["t_settle_v"]), _fmt(d["t_settle_f"]),
        )
    console = Console()
    console.print(table)
    console.print(
        f"settling v {_fmt(report['t_settle_v'])} s, f {_fmt(report['t_settle_f'])} s; "
        f"rate v {_fmt(report['rate_v'])}, f {_fmt(report['rate_f'])} 1/s; "
        f"sharing error {report['sharing_error']:.3g} rad/s; "
        f"relay violations {len(report['relay_violations'])}; "
        f"{report['t_end']:.2f} s simulated in {report['wall_s']:.2f} s -> {folder}"
    )
    m = report.get("messages") or {}
    if "sent_total" in m:
        dropped = sum(row.get("dropped", 0) for row in m.get("links", {}).values())
        console.print(f"{m['sent_total']} messages, {dropped} dropped, "
                      f"{sum(m.get('missed', {}).values())} deadlines missed")
    for ev in report["events"]:
        live = "" if "confirmed" not in ev else (
            f" (live, by {', '.join(ev['confirmed'])})" if ev["confirmed"] else
            " (live, confirmed by no member)")  # fmt: skip
        console.print(
            f"  t = {ev['t']:.3f} s {event_label(ev)}{live}: "
            f"settles v {_fmt(ev['settle_v'])} s, "
            f"f {_fmt(ev['settle_f'])} s"
        )
    if report["reference_lost"]:
        console.print(f"  reference lost: DG {', '.join(map(str, report['reference_lost']))}")


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def register(subparsers) -> None:
    """Add ``gridswarm simulate``."""
    p = subparsers.add_parser("simulate", help="plant + control law in one process, no bus")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", help="output folder (default recordings/<run-id>)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument(
        "--viewer", nargs="?", const="spawn", metavar="ADDR",
        help="also stream to a Rerun viewer at ADDR (alone: spawn a local one)",
    )
    p.add_argument("--force", action="store_true",
                   help="write over a run already in --out; accept more than 1e8 ticks or a ts "
                        "below 1 us")  # fmt: skip
    p.add_argument("--seed", type=parse_seed, default=None,
                   help="seed of the link models (default: the scenario's run.seed)")
    p.add_argument("--plots", action="store_true",
                   help="also draw voltage.png, frequency.png, active_power.png and "
                        "reactive_power.png in the run's folder")  # fmt: skip
    p.set_defaults(func=lambda a: exit_code(main(a.scenario, a.out, a.json, a.viewer, a.force,
                                                 a.seed, a.plots)))

