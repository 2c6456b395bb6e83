"""``gridswarm simulate``: the plant and every agent's control law in one process, no bus.

It is the fast reference that a swarm run is compared against: the same plant code and the same
control law (:mod:`agents.control`), with each agent using its own measurement of this period and
its neighbours' consensus values of the previous period, as on a real network without delay.
Scheduled link cuts are honoured (a cut link delivers nothing); random impairments (``[[link]]``
delay and loss) need the bus and are applied only by ``gridswarm run``.

Per control period k (t_k = k ts), the order every implementation keeps:

1. measure every DG at t_k;
2. each running agent computes from its measurement and the neighbour values it holds, and
   shares its consensus value of tick k (which its neighbours use from tick k + 1);
3. the set points are applied, then the events due at t_k (first tick with t_k >= t_event);
4. the plant integrates to t_{k+1}.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.control import (
    Consensus,
    ControlState,
    Measurement,
    fresh,
    initial_state,
    share,
    step,
)
from swarm.paths import new_run_id, run_dir
from swarm.report import Trajectory, build_report
from swarm.scenario import Experiment, load_scenario

__all__ = ["SimResult", "event_ticks", "main", "register", "simulate"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimResult:
    """What a simulation produced: the trajectory (tick 0 = islanding), the set points sent
    (shape (K, N), rad/s and V) and the wall time spent after the warm-up."""

    traj: Trajectory
    omega_n: np.ndarray
    v_n: np.ndarray
    wall_s: float


def event_ticks(exp: Experiment) -> dict[int, list]:
    """Scenario events grouped by the tick at which they are applied (first t_k >= t)."""
    ts = exp.gains.ts
    due: dict[int, list] = {}
    for ev in sorted(exp.scenario.event, key=lambda e: e.t):
        due.setdefault(math.ceil(ev.t / ts - 1e-9), []).append(ev)
    return due


def simulate(
    exp: Experiment,
    progress: Callable[[int, int], None] | None = None,
    plant_options: dict | None = None,
) -> SimResult:
    """Run one experiment in this process.

    Parameters
    ----------
    exp : Experiment
        A resolved scenario.
    progress : callable, optional
        Called as ``progress(tick, n_ticks)`` every 50 ticks.
    plant_options : dict, optional
        Keyword arguments for :class:`plant.model.Simulator` (e.g. ``integrator="radau"`` for
        the reference integrator).

    Returns
    -------
    SimResult
    """
    from plant.model import Simulator

    run = exp.scenario.run
    sim = Simulator(exp.system, model=exp.scenario.plant.model, **(plant_options or {}))
    sim.initialise(initial=run.initial, warmup=run.warmup)
    t0 = time.perf_counter()
    n, n_ticks, gains = exp.n_dg, exp.n_ticks, exp.gains
    specs = [exp.agent_spec(i + 1) for i in range(n)]
    omega_n, v_n = (np.array(a, dtype=float) for a in sim.nominal_setpoints())
    max_age = exp.max_age
    due = event_ticks(exp)
    cut: set[tuple[int, int]] = set()
    held: list[dict[int, tuple[int, Consensus]]] = [{} for _ in range(n)]
    states: list[ControlState | None] = [None] * n
    rows = {k: np.empty((n_ticks + 1, n)) for k in ("v_od", "omega", "p", "q", "wn", "vn")}
    rows_m = [(key, rows[key]) for key in ("v_od", "omega", "p", "q")]
    tripped = np.zeros((n_ticks + 1, n), dtype=bool)
    log_events: list[tuple[float, str]] = []
    secondary = exp.scenario.control.secondary
    w_list, v_list = omega_n.tolist(), v_n.tolist()
    agents = list(enumerate(specs))
    for k in range(n_ticks + 1):
        m = sim.measure()
        for key, row in rows_m:
            row[k] = getattr(m, key)
        tripped[k] = m.tripped
        if k == n_ticks:
            rows["wn"][k], rows["vn"][k] = omega_n, v_n
            break
        if secondary:
            shared = {}
            down = m.tripped.tolist()
            v_od, omega, p, q = m.v_od.tolist(), m.omega.tolist(), m.p.tolist(), m.q.tolist()
            for i, spec in agents:
                if down[i]:
                    continue
                meas = Measurement(v_od[i], omega[i], p[i], q[i])
                if states[i] is None:
                    states[i] = initial_state(spec, meas, v_list[i], w_list[i])
                states[i], sp = step(spec, gains, states[i], meas, fresh(held[i], k, max_age))
                w_list[i], v_list[i] = sp.omega_n, sp.v_n
                shared[spec.dg] = share(spec, gains, meas)
            _deliver(shared, specs, held, cut, k)
            omega_n, v_n = np.array(w_list), np.array(v_list)
            sim.set_setpoints(omega_n, v_n)
        rows["wn"][k], rows["vn"][k] = omega_n, v_n
        for ev in due.get(k, ()):
            log_events.append((k * gains.ts, _apply(sim, ev, cut)))
        sim.advance(gains.ts)
        if progress is not None and k % 50 == 0:
            progress(k, n_ticks)
    wall = time.perf_counter() - t0
    traj = Trajectory(
        t=np.arange(n_ticks + 1) * gains.ts,
        v_od=rows["v_od"], omega=rows["omega"], p=rows["p"], q=rows["q"],
        mp=np.array([s.mp for s in specs]), v_ref=gains.v_ref, omega_ref=gains.omega_ref,
        tripped=tripped if tripped.any() else None, events=tuple(log_events),
    )
    return SimResult(traj=traj, omega_n=rows["wn"], v_n=rows["vn"], wall_s=wall)


def _deliver(shared, specs, held, cut, tick: int) -> None:
    """Hand tick ``tick``'s consensus values to every out-neighbour over links not cut."""
    for i, spec in enumerate(specs):
        got = held[i]
        for j in spec.in_neighbours:
            if j in shared and (not cut or (j, spec.dg) not in cut):
                got[j] = (tick, shared[j])


def _apply(sim, ev, cut: set[tuple[int, int]]) -> str:
    """Apply one scenario event; return its log text."""
    if ev.kind == "link_cut":
        cut.add((ev.src, ev.dst))
        return f"link {ev.src}->{ev.dst} cut"
    if ev.kind == "link_restore":
        cut.discard((ev.src, ev.dst))
        return f"link {ev.src}->{ev.dst} restored"
    if ev.kind == "dg_trip":
        sim.apply_event("dg_trip", dg=ev.dg)
        return f"DG{ev.dg} tripped"
    fields = {k: getattr(ev, k) for k in ("p", "q", "r", "l") if getattr(ev, k) is not None}
    sim.apply_event(ev.kind, bus=ev.bus, **fields)
    what = ", ".join(f"{k}={v:g}" for k, v in fields.items())
    return f"{ev.kind} at bus {ev.bus}" + (f" ({what})" if what else "")


def main(
    scenario: str | Path,
    out: str | Path | None = None,
    as_json: bool = False,
    viewer: str | None = None,
    force: bool = False,
) -> dict:
    """Simulate a scenario file and write ``report.json``, plots and ``run.rrd``.

    Returns the report.
    """
    exp = load_scenario(scenario)
    run_id = new_run_id(exp.scenario.run.name or Path(scenario).stem, exp.scenario.run.seed)
    folder = run_dir(run_id, out, force=force)
    result = _with_progress(exp)
    report = build_report(
        result.traj, run=run_id, scenario=str(scenario), pins=exp.pins, wall_s=result.wall_s
    )
    (folder / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    from swarm.plots import plot_runs

    plot_runs([(run_id, result.traj)], folder)
    from swarm import rrd

    rrd.write_simulation(exp, result, folder / "run.rrd", run_id, viewer=viewer)
    if as_json:
        sys.stdout.write(json.dumps(report) + "\n")
    else:
        _summary(report, folder)
    return report


def _with_progress(exp: Experiment) -> SimResult:
    if not sys.stderr.isatty():
        return simulate(exp)
    from rich.progress import Progress

    with Progress(transient=True) as bar:
        task = bar.add_task("simulating", total=exp.n_ticks)
        result = simulate(exp, progress=lambda k, total: bar.update(task, completed=k))
    return result


def _summary(report: dict, folder: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{report['run']}  pins {report['pins']}")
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
    p.add_argument("--force", action="store_true", help="write over a run already in --out")
    p.set_defaults(func=lambda a: (main(a.scenario, a.out, a.json, a.viewer, a.force), 0)[1])
