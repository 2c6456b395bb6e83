"""What a realtime run can hold on this machine: the cost of a tick, measured before the run.

Before a realtime run the launcher (:mod:`gridswarm.run.launcher`) times, in its own process and
with nothing else of the run started yet, the Python work of the run's ticks: the plant's tick
(measure, one State per DG encoded, integrate one period, the set points decoded) and every
agent's (its State decoded, :func:`agents.control.step` and :func:`agents.control.share`, its
Setpoint and Consensus encoded, its in-neighbours' decoded), plus the recorder's decode of every
message; for at most :data:`BUDGET_S` of wall time, on the scenario's own plant after its
warm-up, in CPU time (what others run on the machine meanwhile does not count).

Then the bus (:func:`bus_cost`): a few dozen round trips of a State-sized message between two
sessions (in the run's bus mode) through a router, in this process, in well under a second (at
most :data:`BUS_BUDGET_S`); the median's half is the one-way latency of a hop (wall time: the
machine's load now counts there), this process's CPU over them the bus's CPU per message. From it:

- the **critical path** of a tick: the plant's tick plus the slowest agent's plus :data:`HOPS`
  one-way hops (State out, Consensus to the neighbours, Setpoint back): a set point computed
  from the state of tick k must be at the plant by tick k + 1;
- the **CPU of a tick**, the bus's CPU of its messages included, over the CPUs this process may
  use (the eight processes of a run share them).

The larger is the cost of a tick, :attr:`TickCost.floor_s`, and the refusal's line says what it
was made of. It is a lower bound (the wake-ups of eight processes on few CPUs, and whatever
else the machine runs, come on top), so a period at the floor may still miss deadlines, and the
launcher also says, during the run, when more than 1% are missed over a second. A period below
the floor cannot be held at all, and ``gridswarm run`` refuses it (``--force`` runs it anyway),
with the period it could hold and the gains that are stable there with realtime's period of
actuation delay (:func:`stable_gains`).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from bus.session import Mode
    from gridswarm.experiment.scenario import Experiment

__all__ = ["BUDGET_S", "BUS_BUDGET_S", "HOPS", "BusCost", "TickCost", "bus_cost",
           "realtime_cost", "refusal", "stable_gains", "tick_cost"]

log = logging.getLogger(__name__)

BUDGET_S = 1.0
"""Wall seconds the timing of ticks may take once :data:`_MIN_TICKS` are timed (the plant's
warm-up comes on top)."""

_MIN_TICKS = 100
"""Ticks timed at least: the first ones, in the islanding transient, cost the integrator most."""

HOPS = 3
"""One-way bus hops on a tick's critical path: the plant's State out to the agent, its Consensus
to the neighbours (who need it at their next computation) and its Setpoint back to the plant."""

BUS_BUDGET_S = 1.5
"""Wall seconds the bus's round trips may take at most (router and sessions included)."""

_ROUNDS = 40
"""Round trips timed (after :data:`_WARMUP_ROUNDS` untimed ones), unless the budget ends first."""

_WARMUP_ROUNDS = 5


@dataclass(frozen=True)
class TickCost:
    """The measured cost of one tick of a scenario on this machine.

    Attributes
    ----------
    plant_s : float
        The plant's tick [s] (median over the ticks timed).
    agent_s : float
        The slowest agent's tick [s] (median).
    recorder_s : float
        The recorder's decode of one tick's messages [s] (median).
    cpu_s : float
        Every process's work of one tick [s].
    cpus : int
        CPUs this process may run on.
    ticks : int
        Ticks timed.
    bus : BusCost or None
        The bus's cost, measured through a router (:func:`bus_cost`); None: left out.
    messages : int
        Messages one tick sends (states, set points, consensus), each costing the bus's CPU.
    """

    plant_s: float
    agent_s: float
    recorder_s: float
    cpu_s: float
    cpus: int
    ticks: int
    bus: BusCost | None = None
    messages: int = 0

    @property
    def path_s(self) -> float:
        """The critical path of a tick [s]: plant, slowest agent, :data:`HOPS` one-way hops."""
        hops = HOPS * self.bus.one_way_s if self.bus is not None else 0.0
        return self.plant_s + self.agent_s + hops

    @property
    def total_cpu_s(self) -> float:
        """Every process's CPU of a tick, the bus's share of its messages included [s]."""
        per_msg = self.bus.cpu_per_msg_s if self.bus is not None else 0.0
        return self.cpu_s + self.messages * per_msg

    @property
    def floor_s(self) -> float:
        """The shortest period that could be held at all [s]: the critical path or the CPU.

        >>> c = TickCost(plant_s=1e-4, agent_s=5e-5, recorder_s=0, cpu_s=6e-4, cpus=2, ticks=100)
        >>> round(c.floor_s * 1e6), round(dataclasses.replace(
        ...     c, bus=BusCost(one_way_s=2e-4, cpu_per_msg_s=0, rounds=40)).floor_s * 1e6)
        (300, 750)
        """
        return max(self.path_s, self.total_cpu_s / self.cpus)

    def describe(self) -> str:
        """One phrase for people: the floor and what it was made of."""
        bus = ("bus not measured" if self.bus is None else
               f"{HOPS} bus hops of {_ms(self.bus.one_way_s)} (median of {self.bus.rounds} "
               f"round trips through a router)")
        cpu = (f"{_ms(self.total_cpu_s)} of CPU in all" + (
            f" with the bus's {_ms(self.total_cpu_s - self.cpu_s)} for {self.messages} messages"
            if self.bus is not None else ""))
        return (f"a tick costs at least {_ms(self.floor_s)} here (plant {_ms(self.plant_s)} + "
                f"slowest agent {_ms(self.agent_s)} + {bus} = {_ms(self.path_s)} in a row; "
                f"{cpu} on {self.cpus} CPU{'s' if self.cpus > 1 else ''}; "
                f"{self.ticks} ticks timed)")


@dataclass(frozen=True)
class BusCost:
    """The measured cost of the bus on this machine (:func:`bus_cost`).

    Attributes
    ----------
    one_way_s : float
        Half the median round trip of a small message between two sessions [s].
    cpu_per_msg_s : float
        CPU of this process per message sent and received (both ends' Zenoh work) [s].
    rounds : int
        Round trips timed.
    """

    one_way_s: float
    cpu_per_msg_s: float
    rounds: int


def tick_cost(exp: Experiment, budget_s: float = BUDGET_S) -> TickCost:
    """Time the run's ticks in this process (see the module docstring).

    Parameters
    ----------
    exp : Experiment
        The scenario.
    budget_s : float
        Wall seconds the ticks may take (at least :data:`_MIN_TICKS` are timed).
    """
    import numpy as np

    from agents import control
    from bus import messages as msg
    from bus.decoder import Decoder
    from plant.exceptions import DivergedError
    from plant.model import Simulator

    run_cfg = exp.scenario.run
    sim = Simulator(exp.system, model=exp.scenario.plant.model)
    sim.initialise(initial=run_cfg.initial, warmup=run_cfg.warmup)
    n, g = exp.n_dg, exp.gains
    secondary = exp.scenario.control.secondary
    specs = [exp.agent_spec(dg) for dg in range(1, n + 1)] if secondary else []
    omega_n, v_n = (np.array(x, dtype=float) for x in sim.nominal_setpoints())
    states: list[control.ControlState | None] = [None] * n
    held: dict[int, control.Consensus] = {}
    c_payloads: dict[int, bytes] = {}
    dec = Decoder("calibration", n_dg=n, ts=g.ts, now=0)
    plant_t, agent_t, rec_t = [], [], []
    t_end = time.perf_counter() + budget_s
    clock = time.thread_time  # CPU time: the cost, not the wait for a CPU others use now
    k, gone = 0, False
    while not gone and (k < _MIN_TICKS or (time.perf_counter() < t_end and k < exp.n_ticks)):
        dec.now = k
        t0 = clock()
        m = sim.measure()
        cols = [np.asarray(getattr(m, f), dtype=float).tolist()
                for f in ("v_od", "v_oq", "omega", "p", "q", "i_od", "i_oq")]
        head = msg.header("calibration", k, g.ts, "plant/main")
        payloads = [msg.encode(msg.State(**head, dg=i + 1, v_od=c[0], v_oq=c[1],
                                         omega=c[2], p=c[3], q=c[4], i_od=c[5], i_oq=c[6]))
                    for i, c in enumerate(zip(*cols, strict=True))]
        t1 = clock()
        worst, sent = 0.0, list(payloads)
        for spec in specs:
            a0 = clock()
            st = dec.decode(payloads[spec.dg - 1], msg.State)
            if st is None:  # cannot be: the plant's own encoding
                raise RuntimeError(f"calibration: DG{spec.dg}'s state does not decode")
            for j in spec.in_neighbours:  # the in-neighbours' consensus of the last tick
                if j in c_payloads:
                    dec.decode(c_payloads[j], msg.Consensus)
            neighbours = {j: held[j] for j in spec.in_neighbours if j in held}
            meas = control.Measurement(v_od=st.v_od, omega=st.omega, p=st.p, q=st.q)
            i = spec.dg - 1
            state = states[i] or control.initial_state(spec, meas, float(v_n[i]),
                                                          float(omega_n[i]))
            states[i], sp = control.step(spec, g, state, meas, neighbours)
            c = control.share(spec, g, meas)
            held[spec.dg] = c
            omega_n[i], v_n[i] = sp.omega_n, sp.v_n
            own = msg.header("calibration", k, g.ts, f"agent/dg{spec.dg}")
            sent.append(msg.encode(msg.Setpoint(**own, dg=spec.dg, omega_n=sp.omega_n,
                                                v_n=sp.v_n)))
            c_payloads[spec.dg] = msg.encode(msg.Consensus(
                **own, dg=spec.dg, e_v=c.e_v, e_w=c.e_w, mp_p=c.mp_p))
            sent.append(c_payloads[spec.dg])
            worst = max(worst, clock() - a0)
        t2 = clock()
        for payload in sent[n::2]:  # the plant decodes the set points
            dec.decode(payload, msg.Setpoint)
        if secondary:
            sim.set_setpoints(omega_n.copy(), v_n.copy())
        try:
            sim.advance(g.ts)
        except DivergedError:  # the run leaves the envelope here: the ticks so far are its cost
            gone = True
        t3 = clock()
        for i, payload in enumerate(sent):  # the recorder decodes everything
            tp = msg.State if i < n else msg.Setpoint if (i - n) % 2 == 0 else msg.Consensus
            dec.decode(payload, tp)
        t4 = clock()
        plant_t.append((t1 - t0) + (t3 - t2))
        agent_t.append(worst)
        rec_t.append(t4 - t3)
        k += 1
    med = lambda xs: float(np.median(xs))  # noqa: E731
    cpu = med(np.add(plant_t, rec_t)) + med(agent_t) * len(specs)
    return TickCost(plant_s=med(plant_t), agent_s=med(agent_t), recorder_s=med(rec_t),
                    cpu_s=cpu, cpus=_cpus(), ticks=k, messages=n + 2 * len(specs))


def realtime_cost(exp: Experiment, bus_mode: str | None = None) -> TickCost:
    """:func:`tick_cost` with the bus's cost (:func:`bus_cost` in the run's ``bus_mode``)."""
    from bus.session import DEFAULT_MODE

    mode: Mode = "client" if bus_mode == "client" else DEFAULT_MODE
    return dataclasses.replace(tick_cost(exp), bus=bus_cost(mode))


def bus_cost(mode: Mode = "peer", budget_s: float = BUS_BUDGET_S) -> BusCost | None:
    """Time round trips of a small message through a router of this process's own.

    A router (in this process: the run's is not up yet, and no child may start after a Zenoh
    thread with Python to run before its exec) and two sessions joining it in ``mode``, as the
    plant and the agents do; one publishes a ping of a State's size, the other's subscriber
    publishes it back. :data:`_ROUNDS` round trips are timed after :data:`_WARMUP_ROUNDS`
    (the first ones wait for the subscriptions to meet), all within ``budget_s`` of wall time;
    this process's CPU over the timed ones (both sessions, and the router's forwarding) is the
    bus's CPU per message. None when fewer than 3 came back (logged): the bus is left out.

    Parameters
    ----------
    mode : {"peer", "client"}
        How the two sessions join (the run's bus mode).
    budget_s : float
        Wall seconds it may take at most.
    """
    import statistics
    import threading

    import zenoh

    from bus.exceptions import BusError
    from bus.session import open_session, router_locators

    deadline = time.perf_counter() + budget_s
    back = threading.Event()
    times: list[float] = []
    payload = bytes(200)
    try:
        with open_session(mode="router") as router:
            connect = router_locators(router, timeout=budget_s)[0]
            with (open_session(connect, mode=mode, credentials=None) as a,
                  open_session(connect, mode=mode, credentials=None) as b,
                  b.declare_publisher("gs-calibration/pong") as pong,
                  b.declare_subscriber("gs-calibration/ping", lambda s: pong.put(s.payload)),
                  a.declare_subscriber("gs-calibration/pong", lambda s: back.set()),
                  a.declare_publisher("gs-calibration/ping") as ping):  # fmt: skip
                cpu0, warm = 0.0, 0
                while len(times) < _ROUNDS and (left := deadline - time.perf_counter()) > 0:
                    back.clear()
                    t0 = time.perf_counter()
                    ping.put(payload)
                    if not back.wait(min(0.2, left)):
                        continue  # not matched yet, or lost
                    if warm < _WARMUP_ROUNDS:
                        warm += 1
                        cpu0 = time.process_time()
                        continue
                    times.append(time.perf_counter() - t0)
                cpu = time.process_time() - cpu0
    except (BusError, OSError, zenoh.ZError) as exc:
        log.warning("realtime: the bus could not be timed (%s); it is left out", exc)
        return None
    if len(times) < 3:
        log.warning("realtime: %d round trips came back in %g s; the bus is left out",
                    len(times), budget_s)
        return None
    return BusCost(one_way_s=statistics.median(times) / 2,
                   cpu_per_msg_s=cpu / (2 * len(times)), rounds=len(times))


def stable_gains(exp: Experiment, ts: float, act_ticks: int = 1) -> dict[str, float] | None:
    """Gains ``c_v``, ``c_w``, ``c_p`` (the scenario's, scaled down alike) stable at ``ts``.

    With ``act_ticks`` of actuation delay (1: realtime). The scenario's own gains if they are
    stable there; else the largest common scale found by bisection, with a margin of 10%;
    None when no scale down to 1/1000 is stable (or the loop cannot be linearised).
    """
    from gridswarm.analysis.limits import spectral_radius
    from gridswarm.analysis.sampled_loop import MARGINAL, operating_point
    from gridswarm.exceptions import ScenarioError

    try:
        point = operating_point(exp)
    except ScenarioError as exc:
        log.info("no gains: %s", exc)
        return None
    g0 = exp.gains

    def ok(scale: float) -> bool:
        gains = dataclasses.replace(g0, ts=ts, c_v=g0.c_v * scale, c_w=g0.c_w * scale,
                                    c_p=g0.c_p * scale)
        return spectral_radius(exp, point, gains=gains, act_ticks=act_ticks) < 1 + MARGINAL

    if ok(1.0):
        return {"c_v": g0.c_v, "c_w": g0.c_w, "c_p": g0.c_p}
    lo, hi = 1e-3, 1.0
    if not ok(lo):
        return None
    while hi / lo > 1.02:
        mid = (lo * hi) ** 0.5
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    s = 0.9 * lo
    return {"c_v": g0.c_v * s, "c_w": g0.c_w * s, "c_p": g0.c_p * s}


def refusal(exp: Experiment, cost: TickCost) -> str | None:
    """The line that refuses the scenario's period, or None when it is not below the floor."""
    ts = exp.gains.ts
    if ts >= cost.floor_s:
        return None
    hold = _round_up(cost.floor_s)
    gains = stable_gains(exp, hold) if exp.scenario.control.secondary else None
    if gains is None:
        there = ""
    elif gains == {"c_v": exp.gains.c_v, "c_w": exp.gains.c_w, "c_p": exp.gains.c_p}:
        there = "; the scenario's gains are stable there"
    else:
        there = "; stable there with realtime's delay: " + ", ".join(
            f"{k} = {v:.3g}" for k, v in gains.items())
    return (f"realtime: this machine cannot hold ts = {_ms(ts)}: {cost.describe()}; it could "
            f"hold ts = {_ms(hold)} at best{there} (--force runs it anyway)")


def _round_up(x: float) -> float:
    """``x`` rounded up to 2 significant digits.

    >>> _round_up(0.0012345), _round_up(0.05)
    (0.0013, 0.05)
    """
    import math

    e = math.floor(math.log10(x)) - 1
    return float(f"{math.ceil(round(x / 10.0**e, 9)) * 10.0**e:.2g}")


def _cpus() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _ms(x: float) -> str:
    return f"{x * 1e3:.3g} ms"


class MissWatch:
    """During a realtime run: says at once (one line) when a second misses more than 1%.

    Fed with the plant's ``missed_deadline`` events (a count per DG and 10 ms of simulated
    time); :meth:`add` returns the warning the first time a second of simulated time has missed
    more than :data:`LIMIT` of its set points, then at most once every :data:`QUIET_S` of
    simulated time (not a flood).

    >>> w = MissWatch(n_agents=5, ts=1e-3)
    >>> w.add(0.30, 20) is None, w.add(0.31, 40).split(" (")[1]
    (True, '60 of 5000 so far): this machine does not hold ts = 1 ms')
    >>> w.add(0.5, 100) is None
    True
    """

    LIMIT = 0.01
    QUIET_S = 10

    def __init__(self, n_agents: int, ts: float) -> None:
        self.per_s = n_agents / ts
        self.ts = ts
        self.counts: dict[int, float] = {}
        self.warned: int | None = None

    def add(self, t: float, n: float) -> str | None:
        """Count ``n`` missed set points at simulated time ``t``; the warning, if it is due."""
        sec = int(t)
        self.counts[sec] = got = self.counts.get(sec, 0.0) + n
        if got <= self.LIMIT * self.per_s or not self.per_s:
            return None
        if self.warned is not None and sec < self.warned + self.QUIET_S:
            return None
        self.warned = sec
        return (f"realtime: over 1% of the set points of second {sec} of simulated time missed "
                f"their tick ({got:.0f} of {self.per_s:.0f} so far): this machine does not hold "
                f"ts = {_ms(self.ts)}")
