"""``gridswarm plant``: the plant simulator as a process on the bus; the clock of a lockstep run.

The server fetches its parameters from the launcher's queryable ``gs/<run>/control/config``,
builds the :class:`plant.model.Simulator` (with the warm-up), declares its liveliness token,
waits for ``control/start`` and then runs the ticks. Per tick k (lockstep, the default):

1. measure every DG at t_k and publish one State per DG (``gs/<run>/plant/dg<i>/state``);
2. wait for the Setpoint of tick k of every running DG whose agent is alive, up to a wall-clock
   deadline; a DG whose set point does not come holds its last one (counted, and summarised
   per DG every 10 ms as one Event ``missed_deadline`` with the count);
3. apply the set points, then the scenario events due at t_k (first tick with t_k >= t_event);
4. integrate to t_{k+1}.

That is the order of :func:`gridswarm.experiment.engine.simulate`, so a lockstep run without
impairments computes the same numbers. In ``realtime`` mode tick k starts at wall time t_start + k
ts and never waits: at its start the newest set point of every DG is applied (one computed from the
state of tick k - 1 acts over [t_k, t_{k+1}), a period of actuation delay as on a real
controller); a DG whose newest set point is older missed its deadline and is held. A tick that
starts more than a period late is an overrun and the schedule slips. The lateness of tick starts
(jitter), the overruns and the misses are reported at the end (an Event ``timing``).

The server also answers queries: ``gs/<run>/plant/dg<i>/state`` with the newest State of DG i,
``gs/<run>/agent/dg<i>/setpoint`` with the set point in force (an agent that starts or restarts
takes its integrators from it, so the hand-over is continuous).

At the end it publishes Clock ``end`` and its Stats, then exits. A run that leaves the plant's
physical envelope (:meth:`plant.model.Simulator.advance` raises
:class:`~plant.exceptions.DivergedError`) ends there: the plant publishes an Event ``diverged``
(:func:`plant.events.diverged`, the record ``simulate`` keeps) before them and exits with
code 3.

The process shell (joining, the config section, signals and the stop command, Events, the final
Stats and the wait until they are recorded) is :class:`bus.process.RoleProcess`; this module
holds what is the plant's own.

The set points (the per-tick traffic) go into one FIFO channel that the loop reads itself
(a :class:`bus.inbox.Feed`):
no Python runs on Zenoh's threads for them, and the loop is woken by the channel only while it
waits. The rare messages (start, stop, liveliness) are callbacks; one that matters to a wait
wakes the loop with a session-local sample (:class:`bus.wake.Waker`), which also enforces
the deadline.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import threading
import time
from collections import Counter
from typing import TYPE_CHECKING, Literal

import msgspec
import numpy as np
import zenoh

from bus import keys
from bus import messages as msg
from bus.decoder import Decoder
from bus.inbox import Feed, Inbox
from bus.joining import RunConfig, add_join_arguments
from bus.link_intake import Summary, Windows
from bus.process import Counts, RoleProcess, join_section
from bus.realtime import elevate, sleep_until
from bus.session import Mode, guarded, publisher
from plant import events as plant_events
from plant.events import PlantEvent
from plant.exceptions import DivergedError, ModelError
from plant.params import LoadSpec, PlantConfig
from plant.systems import System

if TYPE_CHECKING:
    from plant.model import Measurement

__all__ = ["PlantRunConfig", "main", "register", "serve"]

log = logging.getLogger(__name__)


class PlantRunConfig(RunConfig, frozen=True, kw_only=True):
    """The plant server's parameters: its section of the launcher's ``gs/<run>/control/config``.

    Besides the fields every process has (:class:`bus.joining.RunConfig`: ``run``, ``mode``,
    ``n_ticks``, ``deadline_s``, the wait for the set points of a tick):

    Attributes
    ----------
    system : str
        The scenario's ``run.system``: a built-in name, a family (``ring:20``) or a system file.
    resolved : System or None
        The electrical system the launcher resolved from the scenario, every override applied
        (a system file need not exist on the plant's host); when None the plant builds it from
        ``system`` (a built-in or a family), ``plant`` and ``load``.
    plant : PlantConfig
        The scenario's ``[plant]`` table.
    load : list of LoadSpec or None
        The scenario's ``[[load]]`` entries (None: the system's own loads).
    initial : {"rest", "steady"}
        How the state before islanding is reached.
    warmup : float
        Warm-up before islanding [s].
    ts : float
        Control period [s].
    secondary : bool
        Whether the agents send set points (False: primary droop only, nothing is waited for).
    agents : list of int
        The DGs that have an agent process.
    events : list of plant.events.PlantEvent
        Scheduled events.
    clock_every : int
        Publish a Clock ``tick`` message every this many ticks (default 10; 0 = never).
    """

    system: str
    resolved: System | None = None
    plant: PlantConfig = msgspec.field(default_factory=PlantConfig)
    load: list[LoadSpec] | None = None
    initial: Literal["rest", "steady"] = "rest"
    warmup: float = 1.0
    ts: float = 1e-3
    secondary: bool = True
    agents: list[int] = msgspec.field(default_factory=list)
    events: list[PlantEvent] = msgspec.field(default_factory=list)
    clock_every: int = 10


def main(run: str, connect: str, mode: Mode | None = None) -> int:
    """Serve the plant of run ``run`` via the router at ``connect``; return 0 at the end, 3
    (:attr:`plant.exceptions.DivergedError.exit_code`) if the run diverged.

    Parameters
    ----------
    run : str
        Run id.
    connect : str
        Router endpoint, e.g. ``tcp/127.0.0.1:7447``.
    mode : {"peer", "client"}, optional
        How to join the router (default :data:`bus.session.DEFAULT_MODE`).
    """
    with join_section(run, connect, mode, keys.PLANT_MEMBER, ("plant",), PlantRunConfig,
                      ModelError, "no plant section in the configuration") as (session, cfg):
        server = _Server(session, cfg, threading.Event())
        server.run()
    return DivergedError.exit_code if server.diverged else 0


def serve(session: zenoh.Session, cfg: PlantRunConfig, stop: threading.Event | None = None
          ) -> msg.Stats:
    """Run the plant on an open session: initialise, wait for start, run every tick.

    Returns the Stats it published.
    """
    server = _Server(session, cfg, stop or threading.Event())
    return server.run()


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``gridswarm plant``."""
    p = subparsers.add_parser("plant", help="the plant simulator on the bus (the run's clock)")
    add_join_arguments(p)
    p.set_defaults(func=_run)


# --------------------------------------------------------------------------------- internals


def _run(args: argparse.Namespace) -> int:
    return main(args.run, args.connect, args.bus_mode)


class _Inbox(Inbox):
    """Set points of the tick waited for, put in by the loop from its FIFO channel.

    The loop waits until every expected set point of tick ``want`` is in, a stop, or a change
    of the agents alive (``alive``, ``started``, ``stopped`` and ``recorders`` are set by
    callbacks under ``cond``).
    """

    def __init__(self) -> None:
        super().__init__()
        self.want = -1
        self.expected: set[int] = set()
        self.got: dict[int, msg.Output] = {}
        self.late: Counter[int] = Counter()
        self.received: Counter[int] = Counter()
        self.newest: dict[int, msg.Output] = {}
        self.started = False
        self.alive: set[int] = set()
        self.recorders: set[str] = set()

    def complete(self) -> bool:
        """Whether the wait for tick ``want``'s set points is over (called with the lock held)."""
        return bool(self.stopped) or self.expected <= (self.got.keys() | (self.expected
                                                                         - self.alive))

    def put(self, sp: msg.Output) -> None:
        """Take in one agent's output, its set points (the loop's thread)."""
        self.received[sp.dg] += 1
        old = self.newest.get(sp.dg)
        if old is None or sp.tick > old.tick:
            self.newest[sp.dg] = sp
        if sp.tick == self.want:
            self.got[sp.dg] = sp
        elif sp.tick < self.want:
            self.late[sp.dg] += 1
        # a set point from the future cannot be: the tick's state has not been sent

    def set_alive(self, dg: int, alive: bool) -> None:
        """Note DG ``dg``'s agent as alive or gone (a callback)."""
        with self.cond:
            (self.alive.add if alive else self.alive.discard)(dg)
            if self.complete():
                self.cond.notify()

    def set_recorder(self, key: str, here: bool) -> None:
        """Note a recorder's token that came or went (a callback)."""
        with self.cond:
            (self.recorders.add if here else self.recorders.discard)(key)
            self.cond.notify()

    def start(self) -> None:
        """The start command came (a callback)."""
        with self.cond:
            self.started = True
            self.cond.notify()


class _Server(RoleProcess[PlantRunConfig, _Inbox]):
    """The plant process's state and loop."""

    label = "plant"

    def __init__(self, session: zenoh.Session, cfg: PlantRunConfig, stop: threading.Event
                 ) -> None:  # fmt: skip
        super().__init__(session, cfg, keys.PLANT_MEMBER, cfg.ts, stop, _Inbox(),
                         Decoder(cfg.run, ts=cfg.ts, now=0, last=cfg.n_ticks),  # n_dg: later
                         log)
        self.due = 0  # set points waited for or taken (missed ones included)
        self.misses = Windows(cfg.ts)  # missed set points, summarised per DG and 10 ms
        self.diverged = False
        # tick start lateness [s], one slot per tick, allocated once: a list grew with the run
        # (7 MB over a 10-minute realtime soak)
        self.jitter = np.empty(cfg.n_ticks + 1)
        self.n_jitter = 0
        self.overruns = 0
        self.slip = 0.0
        self.latest: dict[int, bytes] = {}  # dg -> encoded newest State
        self.lock = threading.Lock()
        # declared in run(), in the order a receiver needs (subscribers before the token)
        self.feed_sp: Feed[msg.Output]
        self.pub_clock: zenoh.Publisher
        self.pubs: list[zenoh.Publisher]

    # ---- set-up and end (the shell: bus.process.RoleProcess) ------------------------------
    def _declare(self, stack: contextlib.ExitStack[bool | None]) -> None:
        from plant.model import Simulator
        from plant.systems import build_system

        cfg, s = self.cfg, self.session
        system = (cfg.resolved if cfg.resolved is not None
                  else build_system(cfg.system, cfg.plant, cfg.load))
        self.n = len(system.dgs)
        self.decoder.n_dg = self.n
        self.sim = Simulator(system, model=cfg.plant.model)
        self.sim.initialise(initial=cfg.initial, warmup=cfg.warmup)
        omega_n, v_n = self.sim.nominal_setpoints()
        self.omega_n = np.array(omega_n, dtype=float)
        self.v_n = np.array(v_n, dtype=float)
        self._remember_states(self.sim.measure(), np.asarray(self.sim.tripped, dtype=bool))
        run = cfg.run
        self.pubs = [stack.enter_context(publisher(s, keys.state(run, i + 1)))
                     for i in range(self.n)]
        self.pub_clock = stack.enter_context(publisher(s, keys.clock(run)))
        self.feed_sp = stack.enter_context(
            Feed(s, keys.output_all(run), msg.Output, self.decoder, self.inbox.put,
                 capacity=_FIFO_CAPACITY, wake_key=keys.output(run, 1)))

    def _subscribe(self, stack: contextlib.ExitStack[bool | None]) -> None:
        s, run = self.session, self.cfg.run
        stack.enter_context(s.declare_subscriber(keys.start(run), guarded(self._on_start, log)))
        stack.enter_context(
            s.declare_queryable(keys.state_all(run), guarded(self._on_state_query, log)))
        stack.enter_context(
            s.declare_queryable(keys.setpoint_all(run), guarded(self._on_sp_query, log)))
        stack.enter_context(s.liveliness().declare_subscriber(
            keys.alive_all(run), guarded(self._on_alive, log), history=True))

    def _work(self) -> str:
        return self._wait_start() or self._loop()

    def _finish(self) -> None:
        self._missed(self.misses.flush(self.tick))
        self._clock("end")
        self._timing()

    def _counters(self) -> Counts:
        def by_link(counts: dict[int, int]) -> dict[str, int]:
            return {keys.Link(dg, keys.PLANT).name: n for dg, n in sorted(counts.items())}

        return {"received": by_link(self.inbox.received), "late": by_link(self.inbox.late)}

    # ---- callbacks (Zenoh thread) ---------------------------------------------------------
    def _on_start(self, sample: zenoh.Sample) -> None:
        m = self.decoder.decode(sample.payload.to_bytes(), msg.Control, key=str(sample.key_expr))
        if m is not None and m.action == "start":
            self.inbox.start()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        here = sample.kind == zenoh.SampleKind.PUT
        role, _ = keys.member(key)
        parsed = keys.parse(key)
        if role == "agent" and parsed.dg is not None:
            self.inbox.set_alive(parsed.dg, here)
            self._wake()
        elif role == "recorder":
            self.inbox.set_recorder(key, here)

    def _on_state_query(self, query: zenoh.Query) -> None:
        with self.lock:
            latest = dict(self.latest)
        for dg, payload in sorted(latest.items()):
            key = keys.state(self.cfg.run, dg)
            if query.key_expr.intersects(key):
                query.reply(key, payload, encoding="application/json")

    def _on_sp_query(self, query: zenoh.Query) -> None:
        with self.lock:
            omega_n, v_n, tick = self.omega_n.copy(), self.v_n.copy(), self.tick
        for i in range(self.n):
            key = keys.setpoint(self.cfg.run, i + 1)
            if query.key_expr.intersects(key):
                sp = msg.Setpoint(**self.head(tick), dg=i + 1, omega_n=float(omega_n[i]),
                                  v_n=float(v_n[i]))
                query.reply(key, msg.encode(sp), encoding="application/json")

    # ---- the loop -------------------------------------------------------------------------
    def _wait_start(self) -> str:
        """Block until the start command (or a stop); return '' to go on, else why not."""
        inbox = self.inbox
        with inbox.cond:
            while not (inbox.started or inbox.stopped):
                inbox.cond.wait(1.0)
                if self.stop_event.is_set():
                    inbox.stopped = "stopped"
            if inbox.stopped:
                return inbox.stopped
            # every receiver's token seen here => its subscribers are known here too (Zenoh
            # keeps the order of a session's declarations), so no first state is lost
            agents = set(self.cfg.agents)

            def seen() -> bool:
                return agents <= inbox.alive and bool(inbox.recorders)

            if not inbox.cond.wait_for(seen, max(5.0, 5 * self.cfg.deadline_s)):
                log.warning("plant: not every receiver is alive: agents %s, recorder %s",
                            sorted(agents - inbox.alive), bool(inbox.recorders))
        self._clock("start")
        return ""

    def _loop(self) -> str:
        cfg = self.cfg
        due: dict[int, list[PlantEvent]] = {}
        for ev in cfg.events:
            due.setdefault(ev.tick, []).append(ev)
        realtime = self._realtime()
        t_start = time.perf_counter()
        for k in range(cfg.n_ticks + 1):
            self.tick = self.decoder.now = k  # far-future / far-past ticks: rejected
            self._missed(self.misses.roll(k))
            if realtime:
                t_start += self._pace(t_start + k * cfg.ts)
                if cfg.secondary and k > 0:
                    self._take_newest(k)
            m = self.sim.measure()
            tripped = np.asarray(self.sim.tripped, dtype=bool)
            expect = self._expect(tripped) if cfg.secondary and k < cfg.n_ticks else set()
            with self.inbox.cond:  # open the inbox for tick k before the states go out
                self.inbox.expected, self.inbox.got = expect, {}
                self.inbox.want = -1 if realtime else k  # realtime: nothing is waited for
            self._publish_states(k, m, tripped)
            if k == cfg.n_ticks:
                break
            if cfg.secondary and not realtime:
                why = self._collect(k)
                if why:
                    return why
                self.sim.set_setpoints(self.omega_n.copy(), self.v_n.copy())
            for ev in due.get(k, ()):
                self._apply(ev)
            try:
                self.sim.advance(cfg.ts)
            except DivergedError as exc:
                self._diverged(exc)
                return "diverged"
            if cfg.clock_every and k % cfg.clock_every == 0 and k:
                self._clock("tick")
            if self.stop_event.is_set() or self.inbox.stopped:
                return self.inbox.stopped or "stopped"
        self.tick = cfg.n_ticks
        return "last tick"

    def _realtime(self) -> bool:
        """Whether the run is realtime; if so, SCHED_FIFO where permitted (a line when not)."""
        if self.cfg.mode != "realtime":
            return False
        elevate(self.label)
        return True

    def _diverged(self, exc: DivergedError) -> None:
        """The run left the envelope integrating tick ``self.tick``: say so, as simulate does."""
        self.diverged = True
        head = self.head(self.tick + 1)
        self.pub_ev.put(msg.encode(plant_events.diverged(exc.divergence, head)))
        self.sent["event"] += 1
        log.warning("plant: %s", exc)

    def _expect(self, tripped: np.ndarray) -> set[int]:
        return {dg for dg in self.cfg.agents if not tripped[dg - 1]}

    def _collect(self, k: int) -> str:
        """Lockstep: wait for tick k's set points (up to the deadline), hold the missing."""
        inbox, waker = self.inbox, self.waker
        due = time.monotonic() + self.cfg.deadline_s
        self.feed_sp.drain()
        try:
            while not inbox.complete():
                if not inbox.wait_one(waker, self.feed_sp, inbox.complete, due):
                    break
        finally:
            waker.unblock()
        if inbox.stopped:
            return inbox.stopped
        with inbox.cond:
            got, missing = dict(inbox.got), sorted(inbox.expected - inbox.got.keys())
            inbox.want = k + 1  # from now on, set points of tick k are late
        self._hold(k, got, missing)
        return ""

    def _take_newest(self, k: int) -> None:
        """Realtime, at the start of tick k: apply the newest set point of every DG.

        A set point computed from the state of tick k - 1 acts over [t_k, t_{k+1}) (one period
        of actuation delay, as on a real controller); a DG whose newest is older missed it.
        """
        inbox = self.inbox
        self.feed_sp.drain()
        with inbox.cond:
            expected = set(inbox.expected)
            newest = dict(inbox.newest)
        got = {dg: sp for dg, sp in newest.items() if dg in expected}
        missing = sorted(dg for dg in expected if dg not in got or got[dg].tick < k - 1)
        self._hold(k - 1, got, missing)
        self.sim.set_setpoints(self.omega_n.copy(), self.v_n.copy())

    def _hold(self, k: int, got: dict[int, msg.Output], missing: list[int]) -> None:
        self.due += len(got.keys() | set(missing))
        with self.lock:
            for dg, sp in got.items():
                self.omega_n[dg - 1], self.v_n[dg - 1] = sp.omega_n, sp.v_n
        for dg in missing:
            self.missed += 1
            self.misses.add("missed", keys.Link(dg, keys.PLANT).name, "the last one held")

    def _missed(self, summaries: list[Summary]) -> None:
        """Publish the missed set points of a window: one Event per DG that missed any."""
        for sm in summaries:
            dg = keys.Link.parse(sm.link).src
            self._event("missed_deadline", sm.text, dg=dg, link=sm.link, value=sm.value)

    def _pace(self, target: float) -> float:
        """Realtime: wait until ``target`` (perf_counter seconds); record the lateness.

        A tick that starts more than a period late is an overrun: the schedule slips by the
        lateness (returned) instead of running the next ticks back to back to catch up, so
        every tick still lasts about ``ts`` of wall time.
        """
        late = sleep_until(target)  # a sleep, then a spin for the last few hundred us
        if self.n_jitter < len(self.jitter):  # overruns too: they are the late tail
            self.jitter[self.n_jitter] = late
            self.n_jitter += 1
        if late > self.cfg.ts:
            self.overruns += 1
            self.slip += late
            return late
        return 0.0

    def _publish_states(self, k: int, m: Measurement, tripped: np.ndarray) -> None:
        payloads = self._remember_states(m, tripped, k)
        for pub, payload in zip(self.pubs, payloads, strict=True):
            pub.put(payload)
        self.sent["state"] += self.n

    def _remember_states(self, m: Measurement, tripped: np.ndarray, k: int = 0) -> list[bytes]:
        head, state, encode = self.head(k), msg.State, msg.encode
        columns = zip(  # Python floats and bools, one call per column (not per element)
            _floats(m.v_od), _floats(m.v_oq), _floats(m.omega), _floats(m.p), _floats(m.q),
            _floats(m.i_od), _floats(m.i_oq), np.asarray(tripped, dtype=bool).tolist(),
            strict=True,
        )
        payloads = [
            encode(state(**head, dg=i, v_od=v_od, v_oq=v_oq, omega=omega, p=p, q=q, i_od=i_od,
                         i_oq=i_oq, tripped=trip))
            for i, (v_od, v_oq, omega, p, q, i_od, i_oq, trip) in enumerate(columns, start=1)
        ]
        with self.lock:
            self.latest = dict(enumerate(payloads, start=1))
        return payloads

    def _apply(self, ev: PlantEvent) -> None:
        """Apply one scenario event (:func:`plant.events.apply`, as ``simulate``); publish it."""
        self.pub_ev.put(msg.encode(plant_events.apply(self.sim, ev, self.head())))
        self.sent["event"] += 1

    def _deadlines(self, p50: float, p99: float) -> None:
        """Realtime: the Event ``deadlines`` (value: % of set points missed; text: the JSON
        that ``report.json`` carries as ``deadlines``)."""
        pct = 100.0 * self.missed / self.due if self.due else 0.0
        doc = {"missed": self.missed, "total": self.due, "missed_pct": round(pct, 4),
               "late_p50_ms": round(p50 * 1e3, 6), "late_p99_ms": round(p99 * 1e3, 6)}
        self._event("deadlines", json.dumps(doc), value=pct)

    def _clock(self, phase: Literal["start", "tick", "end"]) -> None:
        c = msg.Clock(**self.head(), phase=phase)
        self.pub_clock.put(msg.encode(c))
        self.sent["clock"] += 1

    def _timing(self) -> None:
        """Realtime, at the end: the Events ``timing`` and ``deadlines``."""
        if self.n_jitter or self.overruns:
            j = self.jitter[: self.n_jitter] if self.n_jitter else np.zeros(1)
            p50, p99, worst = np.percentile(j, 50), np.percentile(j, 99), j.max()
            n = self.n_jitter
            self._event("timing", f"tick start lateness p50 {p50 * 1e6:.0f} us, p99 "
                        f"{p99 * 1e6:.0f} us, max {worst * 1e6:.0f} us; {self.overruns} of {n} "
                        f"ticks overran (schedule slipped {self.slip:.3f} s); {self.missed} set "
                        "points missed", value=float(p99))
            self._deadlines(float(p50), float(p99))


def _floats(values: np.ndarray) -> list[float]:
    """A column of the measurement as Python floats (the same doubles as ``float(v[i])``)."""
    return np.asarray(values, dtype=float).tolist()


_FIFO_CAPACITY = 1 << 14
"""Set points the FIFO channel holds (a full one makes the senders' links wait)."""
