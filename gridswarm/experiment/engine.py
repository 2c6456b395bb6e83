"""The in-process engine: the plant and every agent's control law in one process, no bus.

Its command is ``gridswarm simulate`` (:mod:`gridswarm.run.simulate`). It is the fast engine for
studies and the reference that a swarm run is compared against: the same plant code, the same
control law (:mod:`agents.control`), the same events (:func:`plant.events.apply`) and the same
intake of messages through the link models (:class:`bus.link_intake.Intake`: every ``[[link]]``
delay, loss, burst and cut window and every scheduled ``link_cut`` / ``link_restore``, from the same
seeded random streams), with each agent using its own measurement of this period and its neighbours'
consensus values of the previous period. A lockstep ``gridswarm run`` of the same scenario and seed
computes the same numbers and counts the same messages. Only what needs a bus is the swarm's alone:
live ``gridswarm link`` commands, deadlines and wall-clock (realtime) delays.

Per control period k (t_k = k ts), the order every implementation keeps:

1. measure every DG at t_k;
2. each running agent takes in its in-neighbours' consensus values of tick k - 1 and its own
   measurement through its intake, computes, and shares its consensus value of tick k;
3. the set points are applied, then the events due at t_k (first tick with t_k >= t_event);
4. the plant integrates to t_{k+1}.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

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
from agents.control_batch import Batch, Lean, batch
from bus.keys import PLANT, Link, Member
from bus.link_intake import Intake
from bus.messages import Event, Stats, header
from gridswarm.experiment.metrics import (
    Trajectory,
    build_report,
)
from gridswarm.experiment.scenario import Experiment
from plant import events as plant_events
from plant.events import PlantEvent
from plant.exceptions import DivergedError

if TYPE_CHECKING:
    from plant.envelope import Divergence

__all__ = ["SimResult", "sim_report", "simulate"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimResult:
    """What a simulation produced: the trajectory (tick 0 = islanding), the set points sent
    (shape (K, N), rad/s and V), the wall time spent after the warm-up, and the Stats the
    swarm's agents and plant would publish (their message counters). ``diverged``: where the
    run left the plant's physical envelope (:class:`plant.envelope.Divergence`; the trajectory
    then ends at the last tick measured before it), None if it did not."""

    traj: Trajectory
    omega_n: np.ndarray
    v_n: np.ndarray
    wall_s: float
    stats: list[Stats] = field(default_factory=list)
    diverged: Divergence | None = None


def simulate(
    exp: Experiment,
    progress: Callable[[int, int], None] | None = None,
    plant_options: dict | None = None,
    seed: int | None = None,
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
    seed : int, optional
        Seed of the link models (default the scenario's ``run.seed``; ``gridswarm run --seed``).

    Returns
    -------
    SimResult
        A run that diverges ends at the tick it did (:attr:`SimResult.diverged`), with an
        Event ``diverged`` among its events (:func:`plant.events.diverged`).
    """
    from plant.model import Simulator

    run = exp.scenario.run
    sim = Simulator(exp.system, model=exp.scenario.plant.model, **(plant_options or {}))
    sim.initialise(initial=run.initial, warmup=run.warmup)
    t0 = time.perf_counter()
    n, n_ticks, gains = exp.n_dg, exp.n_ticks, exp.gains
    omega_n, v_n = (np.array(a, dtype=float) for a in sim.nominal_setpoints())
    agents = _Agents(exp, seed, omega_n, v_n)
    due: dict[int, list[PlantEvent]] = {}
    for ev in exp.plant_events():
        due.setdefault(ev.tick, []).append(ev)
    rows = {k: np.empty((n_ticks + 1, n)) for k in ("v_od", "omega", "p", "q", "wn", "vn")}
    rows_m = [(key, rows[key]) for key in ("v_od", "omega", "p", "q")]
    tripped = np.zeros((n_ticks + 1, n), dtype=bool)
    records: list[Event] = []
    secondary = exp.scenario.control.secondary
    k_end = n_ticks
    try:
        for k in range(n_ticks + 1):
            m = sim.measure()
            for key, row in rows_m:
                row[k] = getattr(m, key)
            tripped[k] = m.tripped
            if k == n_ticks:
                rows["wn"][k], rows["vn"][k] = omega_n, v_n
                break
            if secondary:
                omega_n, v_n = agents.tick(k, m, records)
                sim.set_setpoints(omega_n, v_n)
            rows["wn"][k], rows["vn"][k] = omega_n, v_n
            for ev in due.get(k, ()):
                records.append(plant_events.apply(sim, ev, header("", k, gains.ts, _PLANT)))
            sim.advance(gains.ts)
            if progress is not None and k % 50 == 0:
                progress(k, n_ticks)
    except DivergedError as exc:  # what was measured up to tick k stays, as the swarm records it
        head = header("", k + 1, gains.ts, _PLANT)
        records.append(plant_events.diverged(exc.divergence, head))
        k_end = k
        rows = {key: row[: k + 1] for key, row in rows.items()}
        tripped = tripped[: k + 1]
    if secondary:
        agents.finish(k_end, records)
    wall = time.perf_counter() - t0
    traj = Trajectory(
        t=np.arange(k_end + 1) * gains.ts,
        v_od=rows["v_od"], omega=rows["omega"], p=rows["p"], q=rows["q"],
        mp=np.array([s.mp for s in agents.specs]), v_ref=gains.v_ref,
        omega_ref=gains.omega_ref, tripped=tripped if tripped.any() else None,
        events=tuple(sorted(records, key=lambda e: e.tick)),
        edges=tuple(sorted((int(j), int(i)) for j, i in exp.edges)),
    )
    messages = agents.stats(k_end) if secondary else []
    return SimResult(traj=traj, omega_n=rows["wn"], v_n=rows["vn"], wall_s=wall, stats=messages,
                     diverged=sim.diverged)


_PLANT = str(Member("plant", "main"))


class _Agents:
    """Every DG's agent as the swarm runs it, minus the bus: an intake and the control law each.

    Per tick each running agent closes its summary window, takes in its in-neighbours'
    consensus values of the previous tick and its own measurement through its
    :class:`bus.link_intake.Intake` (the agent process's code), then computes; an agent whose
    measurement has never come through holds the set points in force and shares nothing, and
    one whose DG has tripped stops (as the agent process does).

    With no link impaired and no link event (the usual study point), nothing is ever dropped,
    delayed or late: every agent then holds its measurement of this tick and its in-neighbours'
    values of the last tick they shared, and the law runs over every DG at once
    (:class:`agents.control_batch.Batch`, equal to :func:`agents.control.step` to the last
    digit); the intakes' counts follow from the ticks each agent ran (:meth:`_batch_counts`).
    ``batched = False`` runs every scenario agent by agent (the tests compare the two).
    """

    batched = True

    def __init__(self, exp: Experiment, seed: int | None, omega_n0: np.ndarray,
                 v_n0: np.ndarray) -> None:  # fmt: skip
        n, ts = exp.n_dg, exp.gains.ts
        self.gains, self.max_age = exp.gains, exp.max_age
        self.specs = [exp.agent_spec(i + 1) for i in range(n)]
        links, cuts = exp.links(seed), exp.cut_steps()
        self.intakes: list[Intake[Consensus]] = [Intake(i + 1, links, cuts, ts=ts)
                                                 for i in range(n)]
        self.states: list[ControlState | None] = [None] * n
        self.stopped = [False] * n
        self.end = [0] * n  # tick at which each agent stopped
        self.shared: dict[int, Consensus] = {}
        self.setpoints, self.consensus = [0] * n, [0] * n  # messages each agent sent
        self.w_list, self.v_list = omega_n0.tolist(), v_n0.tolist()
        self.batch: Batch | Lean | None = None
        if self.batched and not cuts and not any(m.impaired for m in links.values()):
            self.batch = batch(self.specs, exp.gains, exp.max_age)
            self.batch.start(np.zeros(n), v_n0, omega_n0)
            self._down = np.zeros(n, dtype=bool)
            self._ticks = 0  # ticks the batch ran

    def tick(self, k: int, m, records: list[Event]) -> tuple[np.ndarray, np.ndarray]:
        """Tick ``k``: every running agent computes; returns the set points ``(omega_n, V_n)``."""
        if self.batch is not None:
            return self._tick_batch(k, m)
        self._tick_each(k, m, self.w_list, self.v_list, records)
        return np.array(self.w_list), np.array(self.v_list)

    def _tick_batch(self, k: int, m) -> tuple[np.ndarray, np.ndarray]:
        b, down = self.batch, self._down
        assert b is not None
        if k == 0:  # agents.control.initial_state at the first measurement
            b.start(m.q, b.v_n, b.omega_n)
        running = None
        if down.any() or m.tripped.any():
            for i in np.flatnonzero(m.tripped & ~down).tolist():  # stops, summarising nothing
                self.stopped[i], self.end[i] = True, k
            np.logical_or(down, m.tripped, out=down)
            running = ~down
        b.step(k, m.v_od, m.omega, m.p, m.q, running)
        self._ticks += 1
        return b.omega_n, b.v_n

    def _tick_each(self, k: int, m, w_list: list[float], v_list: list[float],
                   records: list[Event]) -> None:  # fmt: skip
        """Tick ``k`` agent by agent, through the intakes; the set points change in place."""
        gains, shared, prev = self.gains, {}, self.shared
        down = m.tripped.tolist()
        v_od, omega, p, q = m.v_od.tolist(), m.omega.tolist(), m.p.tolist(), m.q.tolist()
        for i, spec in enumerate(self.specs):
            if self.stopped[i]:
                continue
            intake = self.intakes[i]
            if down[i]:  # the agent sees its DG tripped and stops
                self.stopped[i], self.end[i] = True, k
                self._summaries(i, intake.flush(k), k, records)
                continue
            if summaries := intake.roll(k):
                self._summaries(i, summaries, k, records)
            for j in spec.in_neighbours:
                if j in prev:
                    intake.consensus(j, k - 1, prev[j], now=k)
            intake.release(k)
            meas = intake.measurement(k, Measurement(v_od[i], omega[i], p[i], q[i]), now=k)
            self.setpoints[i] += 1
            if meas is None:  # nothing measured yet: the set points in force are held
                continue
            state = self.states[i]
            if state is None:
                state = initial_state(spec, meas, v_list[i], w_list[i])
            neighbours = fresh(intake.held, k, self.max_age)
            self.states[i], sp = step(spec, gains, state, meas, neighbours)
            w_list[i], v_list[i] = sp.omega_n, sp.v_n
            shared[spec.dg] = share(spec, gains, meas)
            self.consensus[i] += 1
        self.shared = shared

    def finish(self, n_ticks: int, records: list[Event]) -> None:
        """After the last tick: the agents still running summarise their open window."""
        for i, intake in enumerate(self.intakes):
            if not self.stopped[i]:
                self.end[i] = n_ticks
                self._summaries(i, intake.flush(n_ticks), n_ticks, records)

    def stats(self, n_ticks: int) -> list[Stats]:
        """The Stats the swarm's agents and plant would publish (for the ``messages`` table)."""
        if self.batch is not None:
            self._batch_counts()
        ts, out = self.gains.ts, []
        set_points = {}
        for i, intake in enumerate(self.intakes):
            me = Member.agent(i + 1)
            out.append(Stats(
                **header("", self.end[i], ts, str(me)), role=me.role, id=me.id,
                sent={"consensus": self.consensus[i], "setpoint": self.setpoints[i]},
                received=dict(intake.received),
                dropped=dict(intake.dropped), delayed=dict(intake.delayed),
                late=dict(intake.late),
            ))
            set_points[Link(i + 1, PLANT).name] = self.setpoints[i]
        n = len(self.specs)
        out.append(Stats(**header("", n_ticks, ts, _PLANT), role="plant", id="main",
                         sent={"state": n * (n_ticks + 1)}, received=set_points))
        return out

    def _batch_counts(self) -> None:
        """The counts of a batch run, as the intakes would have made them.

        Agent i ran ticks ``0 .. r_i - 1`` (``r_i`` its stop tick, or every tick run): it sent
        ``r_i`` set points and consensus values and took in ``r_i`` measurements, and from
        in-neighbour j the values of ticks ``0 .. r_j - 1`` at ticks ``1 .. r_i - 1``, one tick
        after each was shared: ``min(r_i - 1, r_j)``. Keys in the order an intake first counts
        them (the measurement at tick 0, then the neighbours at tick 1, in spec order).
        """
        ran = [self.end[i] if self.stopped[i] else self._ticks for i in range(len(self.specs))]
        for i, (spec, intake) in enumerate(zip(self.specs, self.intakes, strict=True)):
            self.setpoints[i] = self.consensus[i] = ran[i]
            intake.received.clear()
            if ran[i]:
                intake.received[intake.name(PLANT)] = ran[i]
            for j in spec.in_neighbours:
                if (count := min(ran[i] - 1, ran[j - 1])) > 0:
                    intake.received[intake.name(j)] = count

    def _summaries(self, i: int, summaries: list, k: int, records: list[Event]) -> None:
        if not summaries:
            return
        sender = str(Member.agent(i + 1))
        for sm in summaries:
            records.append(Event(**header("", k, self.gains.ts, sender), kind=sm.kind,
                                 link=sm.link, value=sm.value, text=sm.text))


def sim_report(exp: Experiment, result: SimResult, *, run: str, scenario: str,
               seed: int | None = None) -> dict:
    """The report of a simulation: :func:`gridswarm.experiment.metrics.build_report`, the seed, and
    the per-link ``messages`` counts (``links``) a lockstep swarm run of the same scenario and
    seed reports.
    """
    from gridswarm.experiment.message_counts import message_table

    messages = {"links": message_table(result.stats, n_dg=exp.n_dg)["links"]}
    report = build_report(result.traj, run=run, scenario=scenario, pins=exp.pins,
                          wall_s=result.wall_s, messages=messages)
    report["seed"] = exp.scenario.run.seed if seed is None else seed
    return report
