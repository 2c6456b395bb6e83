"""``gridswarm agent``: one DG's secondary controller as a process on the bus.

The agent needs nothing but the run id, its DG number and where the router is: it fetches its
parameters (graph row, gains, pinning, link impairments) from the launcher's queryable
``gs/<run>/control/config``, subscribes to its own measured state and to its in-neighbours'
consensus messages, runs the pure control law of :mod:`agents.control` and publishes its
consensus message and its set points.

Lockstep protocol (the default time mode; the plant is the clock). For tick k:

1. wait until the plant's state of DG i at tick k is here and, from every in-neighbour j that
   is alive and running, the consensus message of tick k - 1 (a wall-clock deadline bounds the
   wait; a miss is recorded and the tick goes on with what is held);
2. take in, in a fixed order, every consensus message that arrived, through the agent's
   :class:`bus.link_intake.Intake` (the code ``gridswarm simulate`` takes messages in with): the
   link model (:mod:`bus.impair`, seeded per run) decides per (link, tick) whether it is dropped,
   delayed by d ticks (held back until tick m + 1 + d) or delivered; a scheduled or live cut
   drops it. Drops and delays are counted, and summarised per link every 10 ms as one Event
   (``drops`` / ``delays`` with the count);
3. the newest value held from each in-neighbour, if at most ``max_age`` ticks old, enters
   :func:`agents.control.step` with the own measurement of tick k;
4. publish the Output of tick k: its set points (what the plant waits for) and its consensus
   value (what the out-neighbours wait for) in one message (:class:`bus.messages.Output`),
   which the recorder writes as the tick's Setpoint and Consensus.

Only the messages the agent needs wake it: its own state, its in-neighbours' consensus, link
commands, the stop command and liveliness changes. The state and the consensus messages (the
per-tick traffic) go into FIFO channels that the controller thread reads itself
(:class:`bus.inbox.Feed`, into the :class:`agents.inbox.AgentInbox` that says when a tick can be
computed), blocked in ``recv()`` on the one it waits for: no Python runs on Zenoh's threads for
them and no second thread is woken (measured about twice as cheap per message as a callback
handing over to the controller thread). The rare ones (link commands, stop, liveliness) are
callbacks; one that matters to a wait wakes the controller thread with a session-local sample
(:class:`bus.wake.Waker`), which also enforces the neighbours' deadline.

Start and end: the agent declares its subscribers, waits for the plant and fetches the set
points in force (its integrators start from them, so the hand-over is continuous), and only
then declares its liveliness token. Before its first message it waits until it has seen the
tokens of everyone it sends to (plant, recorder, out-neighbours): a session declares its
subscribers before its token, so none of them misses the first tick. After its last tick it
stays until the plant says the run is over (its Clock ``end``) or has gone, then publishes its
Stats at once. The agent of a DG that trips stops.
A dropped or delayed own measurement leaves the newest one that is due in use.

The process shell (joining, the config section, signals and the stop command, Events, the final
Stats and the wait until they are recorded) is :class:`bus.process.RoleProcess`; this module
holds what is the agent's own. Several agents in one process (``--dg 1-5``), on one session and
in lockstep stepped by one thread (:meth:`_Agent.step`), are :mod:`agents.host`'s (the CPU time
in an agent's last log line is then its process's).

In ``realtime`` mode the agent computes on every new state (skipping older ones it had no
time for) with the newest neighbour values it holds, and never waits for neighbours; link
delays are then in seconds of wall time.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import TypeVar

import msgspec
import zenoh

from agents import control
from agents.exceptions import AgentError
from agents.inbox import AgentInbox
from bus import keys
from bus import messages as msg
from bus.decoder import Decoder
from bus.exceptions import BusTimeout
from bus.impair import LinkSpec, build_links
from bus.inbox import Feed
from bus.joining import RunConfig, add_join_arguments
from bus.keys import Link
from bus.link_intake import CutStep, Intake, Summary
from bus.process import Counts, RoleProcess, join_section
from bus.realtime import elevate
from bus.session import Mode, guarded, publisher

__all__ = ["AgentRunConfig", "main", "new_agent", "register", "run_agent"]

log = logging.getLogger(__name__)

_ROLE = "agent"


class AgentRunConfig(RunConfig, frozen=True, kw_only=True):
    """Everything one agent needs: its entry in the launcher's ``gs/<run>/control/config``.

    Besides the fields every process has (:class:`bus.joining.RunConfig`: ``run``, ``mode``,
    ``n_ticks``, ``deadline_s``, the wait for its in-neighbours):

    Attributes
    ----------
    n_dg : int
        Number of DGs in the system.
    spec : agents.control.AgentSpec
        The DG: number, in-neighbours, pinned or not, droop gains.
    gains : agents.control.ControlGains
        Shared gains, references and control period ``ts`` [s].
    max_age : int
        A neighbour value older than this many ticks is stale and left out (default 50).
    seed : int
        Seed of the link models.
    edges : list of (int, int)
        Every link ``(j, i)`` of the communication graph (the link entries are matched on it).
    links : list of bus.impair.LinkSpec
        The scenario's ``[[link]]`` entries.
    cuts : list of bus.link_intake.CutStep
        Scheduled cuts and restores (the scenario's ``link_cut`` / ``link_restore`` events).
    """

    n_dg: int
    spec: control.AgentSpec
    gains: control.ControlGains
    max_age: int = 50
    seed: int = 0
    edges: list[tuple[int, int]] = msgspec.field(default_factory=list)
    links: list[LinkSpec] = msgspec.field(default_factory=list)
    cuts: list[CutStep] = msgspec.field(default_factory=list)


def main(run: str, dg: int, connect: str, mode: Mode | None = None, rejoin: bool = False) -> int:
    """Join the run ``run`` as DG ``dg``'s agent, via the router at ``connect``; return 0.

    Parameters
    ----------
    run : str
        Run id.
    dg : int
        DG number (from 1).
    connect : str
        Router endpoint, e.g. ``tcp/127.0.0.1:7447``.
    mode : {"peer", "client"}, optional
        How to join the router (default :data:`bus.session.DEFAULT_MODE`).
    rejoin : bool
        Join a run under way (see :func:`run_agent`).
    """
    with join_section(run, connect, mode, keys.Member.agent(dg),
                      ("agents", str(dg)), AgentRunConfig, AgentError,
                      f"no agent for DG {dg} in this run") as (session, cfg):  # fmt: skip
        run_agent(session, cfg, rejoin=rejoin)
    return 0


def run_agent(session: zenoh.Session, cfg: AgentRunConfig, stop: threading.Event | None = None,
              *, rejoin: bool = False) -> msg.Stats:
    """Run one agent on an open session until the last tick, a stop command or the plant's end.

    With ``rejoin`` the agent joins a run under way (after a crash): it starts from the
    plant's current tick and takes its integrators from the set points in force.
    Returns the Stats it published.
    """
    return new_agent(session, cfg, stop or threading.Event(), rejoin=rejoin).run()


def new_agent(session: zenoh.Session, cfg: AgentRunConfig, stop: threading.Event, *,
              rejoin: bool = False) -> _Agent:
    """One agent on an open session, not yet started: ``.run()`` runs it (see
    :func:`run_agent`), ``.halt(why)`` from any thread stops it (:mod:`agents.host`)."""
    return _Agent(session, cfg, stop, rejoin)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``gridswarm agent``."""
    from agents.host import parse_dgs

    p = subparsers.add_parser("agent", help="one DG's secondary controller on the bus")
    p.add_argument("--dg", type=parse_dgs, required=True, metavar="DGS",
                   help="DG number (from 1); several (3,4,7 or 1-5) host one agent each in this "
                        "process, on one session")  # fmt: skip
    add_join_arguments(p)
    p.add_argument("--rejoin", action="store_true",
                   help="join a run under way (after a crash), from the plant's current tick")
    p.set_defaults(func=_run)


# --------------------------------------------------------------------------------- internals


def _run(args: argparse.Namespace) -> int:
    if len(args.dg) > 1:
        from agents.host import Role, host_agents

        return host_agents(Role(AgentRunConfig, new_agent), args.run, args.dg, args.connect,
                           args.bus_mode, args.rejoin)  # fmt: skip
    return main(args.run, args.dg[0], args.connect, args.bus_mode, args.rejoin)


class _Agent(RoleProcess[AgentRunConfig, AgentInbox]):
    """The agent's state and loop (one per process, or one per thread of a host process)."""

    def __init__(self, session: zenoh.Session, cfg: AgentRunConfig, stop: threading.Event,
                 rejoin: bool = False) -> None:
        lockstep = cfg.mode == "lockstep"
        super().__init__(
            session, cfg, keys.Member.agent(cfg.spec.dg), cfg.gains.ts, stop,
            AgentInbox(cfg.spec.in_neighbours, lockstep),
            Decoder(cfg.run, n_dg=cfg.n_dg, ts=cfg.gains.ts, last=cfg.n_ticks,
                    now=None if rejoin else 0),  # a rejoin learns it
            log)
        self.spec = cfg.spec
        self.gains = cfg.gains
        self.dg = cfg.spec.dg
        self.label = f"agent {self.dg}"
        self.lockstep = lockstep
        self.late: Counter[str] = Counter()  # neighbours missed by the deadline
        links = build_links(cfg.links, cfg.edges, n_dg=cfg.n_dg, seed=cfg.seed, ts=cfg.gains.ts)
        self.intake: Intake[control.Consensus] = Intake(
            self.dg, links, cfg.cuts, ts=cfg.gains.ts, lockstep=self.lockstep)
        self.state: control.ControlState | None = None
        self.rejoin = rejoin
        self.receivers_seen = False
        self.saw_last = False  # the plant's state of the last tick came: the run is at its end
        self.in_force: tuple[float, float] | None = None
        # declared in run(), in the order a receiver needs (subscribers before the token)
        self.feed_state: Feed[msg.State]
        self.feed_c: dict[int, Feed[msg.Output]]
        self.pub_out: zenoh.Publisher
        self.pub_ack: zenoh.Publisher

    # ---- set-up and end (the shell: bus.process.RoleProcess) ------------------------------
    def _declare(self, stack: contextlib.ExitStack[bool | None]) -> None:
        s, run, me = self.session, self.cfg.run, keys.agent_id(self.dg)
        self.pub_out = stack.enter_context(publisher(s, keys.output(run, self.dg)))
        self.pub_ack = stack.enter_context(publisher(s, keys.ack(run, _ROLE, me)))
        self.feed_state = stack.enter_context(
            Feed(s, keys.state(run, self.dg), msg.State, self.decoder, self.inbox.put_state,
                 capacity=_FIFO_CAPACITY))
        self.feed_c = stack.enter_context(
            _Feeds(s, run, self.spec.in_neighbours, self.decoder, self.inbox.put_consensus))

    def _subscribe(self, stack: contextlib.ExitStack[bool | None]) -> None:
        s, run = self.session, self.cfg.run
        stack.enter_context(s.declare_subscriber(keys.link(run), guarded(self._on_link, log)))
        stack.enter_context(s.declare_subscriber(keys.clock(run), guarded(self._on_clock, log)))
        stack.enter_context(s.liveliness().declare_subscriber(
            keys.alive_all(run), guarded(self._on_alive, log), history=True))
        self._prefetch()

    def _work(self) -> str:
        self.begin()
        while not (why := self.step()):
            pass
        self.after(why)
        return why

    def _finish(self) -> None:
        self._summaries(self.intake.flush(self.tick))

    def _counters(self) -> Counts:
        intake = self.intake
        return {"received": dict(intake.received), "dropped": dict(intake.dropped),
                "delayed": dict(intake.delayed), "late": dict(self.late + intake.late)}

    # ---- the per-tick messages (controller thread, from the FIFO feeds) --------------------
    def _drain(self) -> None:
        """Take in everything already queued on the state and consensus channels (no wait)."""
        self.feed_state.drain()
        for feed in self.feed_c.values():
            feed.drain()

    # ---- callbacks (Zenoh thread) ---------------------------------------------------------
    def _on_link(self, sample: zenoh.Sample) -> None:
        m = self.decoder.decode(sample.payload.to_bytes(), msg.LinkCommand,
                                key=str(sample.key_expr))
        if m is not None and m.dst in (keys.ANY, self.dg):  # the links into this DG only
            self.inbox.put_command(m)

    def _on_clock(self, sample: zenoh.Sample) -> None:
        """The plant's Clock ``end``: the run is over, nothing more to compute or wait for."""
        c = self.decoder.decode(sample.payload.to_bytes(), msg.Clock, key=str(sample.key_expr))
        if c is not None and c.phase == "end":
            self.inbox.stop("the plant ended the run")
            self._wake()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            who = keys.member(str(sample.key_expr))
        except ValueError:
            return
        gone = sample.kind == zenoh.SampleKind.DELETE
        self.inbox.set_present(str(sample.key_expr), not gone)
        if who.role == "plant" and gone:
            if self.saw_last or self.tick >= self.cfg.n_ticks - 1:  # its end: nothing more
                self.inbox.stop("the plant is gone")
                self._wake()
            else:  # a lease that ran out on a busy machine looks the same: give it time
                timer = threading.Timer(_PLANT_GRACE_S, self._plant_still_gone)
                timer.daemon = True
                timer.start()
        elif (j := who.dg) is not None and j in self.spec.in_neighbours:
            self.inbox.set_silent(j, gone)
            self._wake()

    def _plant_still_gone(self) -> None:
        if keys.alive(self.cfg.run, "plant", "main") not in self.inbox.present:
            log.warning("agent %d: the plant's token has been gone for %g s at tick %d",
                        self.dg, _PLANT_GRACE_S, self.tick)
            self.inbox.stop("the plant is gone")
            self._wake()

    # ---- the loop (controller thread) -----------------------------------------------------
    # begin(), step() until it says why it ended, after(why): the agent's work, which a process
    # hosting several agents interleaves on one thread in lockstep (agents.host)
    def begin(self) -> None:
        """Before the first tick: rejoin a run under way, realtime scheduling."""
        if self.rejoin:
            self._join_now()
        if not self.lockstep:
            elevate(self.label)  # SCHED_FIFO where permitted (said in one line when not)

    def step(self) -> str:
        """Wait for and compute one tick; return why the work ended ('' to go on)."""
        inbox = self.inbox
        if self.tick >= self.cfg.n_ticks:
            return "last tick"
        inbox.want = self.tick
        late = self._wait(inbox)
        if inbox.stopped:
            return inbox.stopped
        state = inbox.pop_state()
        arrivals = inbox.take_arrivals(state.tick)
        commands = inbox.take_commands()
        if state.tick >= self.cfg.n_ticks:
            self.saw_last = True
            return "last tick"  # realtime: the plant's last state needs no set point
        self.tick = state.tick  # (the decoder follows the ticks it takes in by itself)
        for cmd in commands:
            self._command(cmd)
        if late:
            self._missed(late)
        if state.tripped:
            self._event("stopped", f"DG{self.dg} tripped: its agent stops", dg=self.dg)
            return "tripped"
        self._take_in(arrivals, state.tick)
        self._compute(state)
        self.tick = state.tick + 1
        return ""

    def after(self, why: str) -> None:
        """After the work: stay until the plant ends the run if it was the last tick."""
        if why == "last tick":
            self._linger()

    def _linger(self, timeout: float = 30.0) -> None:
        """After the last tick, stay until the plant is gone (or a stop).

        Closing a session while the plant still waits for the others' last set points was
        seen to hold their delivery back by more than a second; so nobody leaves first.
        """
        with self.inbox.cond:
            self.inbox.cond.wait_for(lambda: bool(self.inbox.stopped), timeout)

    def _wait(self, inbox: AgentInbox) -> list[int]:
        """Wait until tick ``want`` can be computed; return the late neighbours.

        The state itself is waited for without a deadline (the plant is the clock, and the
        agent stops when the plant goes); once it is here, neighbours that are alive but late
        get ``deadline_s`` of wall time, then the tick goes on without them. Blocks in the FIFO
        channel of what is missing (one already queued there returns at once); at the end
        takes in whatever else is queued, so what a tick takes in does not depend on the order
        of the waits.
        """
        waker = self.waker

        def has_state() -> bool:
            return bool(inbox.stopped) or inbox.has_state()

        try:
            while not has_state():
                inbox.wait_one(waker, self.feed_state, has_state)
            if not self.lockstep or inbox.stopped:
                return []
            due = time.monotonic() + self.cfg.deadline_s
            while not inbox.ready():
                j = inbox.missing()[0]
                if not inbox.wait_one(waker, self.feed_c[j], inbox.ready, due):
                    return inbox.missing()
            return []
        finally:
            waker.unblock()
            self._drain()

    def _missed(self, late: list[int]) -> None:
        self.missed += 1
        for j in late:
            link = Link(j, self.dg).name
            self.late[link] += 1
            self._event("late", f"tick {self.tick}: no consensus of tick {self.tick - 1} from "
                        f"DG{j} within {self.cfg.deadline_s:g} s", link=link)

    def _take_in(self, arrivals: list[tuple[float, msg.Consensus]], tick: int) -> None:
        """Summarise the window just closed, then take in what arrived through the intake.

        Arrivals are taken in by (tick, sender), so what they cause comes out in the same
        order in every run.
        """
        self._summaries(self.intake.roll(tick))
        intake = self.intake
        now = tick if self.lockstep else time.monotonic()
        for arrived, c in sorted(arrivals, key=lambda a: (a[1].tick, a[1].dg)):
            value = control.Consensus(e_v=c.e_v, e_w=c.e_w, mp_p=c.mp_p)
            intake.consensus(c.dg, c.tick, value, now=now, arrived=arrived)
        intake.release(now)

    def _summaries(self, summaries: list[Summary]) -> None:
        """Publish the intake's summaries (drops, delays, cut windows) as Events."""
        for sm in summaries:
            self._event(sm.kind, sm.text, link=sm.link, value=sm.value)

    def _await_receivers(self) -> None:
        """Before the first message: wait until every receiver's token is seen here.

        A process declares its subscribers before its liveliness token, and Zenoh keeps the
        order of one session's declarations; so once this session has seen the tokens of the
        plant, the recorder and every out-neighbour, it knows their subscribers too and the
        first messages cannot go to a peer that does not know them yet.
        """
        run = self.cfg.run
        need = {keys.alive(run, "plant", "main")}
        need |= {keys.alive(run, _ROLE, keys.agent_id(i)) for j, i in self.cfg.edges
                 if j == self.dg}
        recorders = keys.alive_all(run, "recorder")[:-1]
        inbox = self.inbox

        def seen() -> bool:
            return need <= inbox.present and any(k.startswith(recorders) for k in inbox.present)

        with inbox.cond:
            if not inbox.cond.wait_for(seen, max(5.0, 5 * self.cfg.deadline_s)):
                log.warning("agent %d: not every receiver is alive: %s", self.dg,
                            sorted(need - inbox.present))
        self.receivers_seen = True

    def _compute(self, state: msg.State) -> None:
        """Run the control law for ``state``'s tick and publish Setpoint and Consensus."""
        k = state.tick
        if not self.receivers_seen:
            self._await_receivers()
        meas = self._measurement(state)
        if meas is None:  # nothing measured yet (the first ones lost): hold the set points
            sp = self._in_force()
            c = None
        else:
            if self.state is None:
                v_n0, omega_n0 = self._in_force_values()
                self.state = control.initial_state(self.spec, meas, v_n0, omega_n0)
            neighbours = control.fresh(self.intake.held, k, self.cfg.max_age)
            self.state, sp = control.step(self.spec, self.gains, self.state, meas, neighbours)
            c = control.share(self.spec, self.gains, meas)
        head = self.head(k)
        if c is None:
            out = msg.Output(**head, dg=self.dg, omega_n=sp.omega_n, v_n=sp.v_n)
        else:
            out = msg.Output(**head, dg=self.dg, omega_n=sp.omega_n, v_n=sp.v_n, e_v=c.e_v,
                             e_w=c.e_w, mp_p=c.mp_p)
        self.pub_out.put(msg.encode(out))
        # counted as what the recorder writes of it: a Setpoint, and a Consensus if any
        self.sent["setpoint"] += 1
        if c is not None:
            self.sent["consensus"] += 1

    def _measurement(self, state: msg.State) -> control.Measurement | None:
        """The own measurement to use at this tick, after the plant -> DG link model.

        A dropped or delayed measurement leaves the newest one that is due in use (a sampled
        controller holding its input); None if there is none yet.
        """
        value = control.Measurement(v_od=state.v_od, omega=state.omega, p=state.p, q=state.q)
        now = state.tick if self.lockstep else time.monotonic()  # arrives now
        return self.intake.measurement(state.tick, value, now=now)

    def _join_now(self) -> None:
        """Rejoin a run under way: start from the plant's current tick (its queryable)."""
        state = self._ask_plant(keys.state(self.cfg.run, self.dg), msg.State, "the current state")
        self.inbox.put_state(state)
        self.tick = state.tick
        log.info("agent %d rejoins at tick %d", self.dg, self.tick)

    def _prefetch(self) -> None:
        """Before declaring the token: wait for the plant, fetch the set points in force.

        So the first tick needs no round trip (it matters in realtime), and a process whose
        token is up is ready to compute.
        """
        plant = keys.alive(self.cfg.run, "plant", "main")
        inbox = self.inbox
        with inbox.cond:
            if not inbox.cond.wait_for(lambda: plant in inbox.present or bool(inbox.stopped),
                                       60.0):  # fmt: skip
                raise BusTimeout(f"the plant of run {self.cfg.run} is not alive after 60 s")
        if inbox.stopped:  # halted while it waited (a hosted agent): its loop ends at once
            return
        self.in_force = self._in_force_values()

    def _in_force_values(self) -> tuple[float, float]:
        """``(V_n, omega_n)`` in force at the plant, from its queryable (for the hand-over)."""
        if self.in_force is not None and not self.rejoin:
            return self.in_force
        key = keys.setpoint(self.cfg.run, self.dg)
        sp = self._ask_plant(key, msg.Setpoint, "the set points in force")
        return sp.v_n, sp.omega_n

    def _ask_plant(self, key: str, tp: type[_Answer], what: str) -> _Answer:
        """The first valid ``tp`` the plant's queryable on ``key`` answers with."""
        for reply in self.session.get(key, timeout=10.0):
            if reply.ok is None:
                continue
            answer = self.decoder.decode(reply.ok.payload.to_bytes(), tp, key=key,
                                         owner=keys.PLANT_MEMBER)
            if answer is not None:
                return answer
        raise BusTimeout(f"the plant did not answer {key} with {what}")

    def _in_force(self) -> control.Setpoint:
        v_n, omega_n = self._in_force_values()
        return control.Setpoint(omega_n=omega_n, v_n=v_n)

    def _command(self, cmd: msg.LinkCommand) -> None:
        """Apply a live command from this tick on: an Event per link it changed, then the
        acknowledgement (:class:`bus.messages.LinkAck`) that ``gridswarm link`` waits for."""
        what = f" {cmd.value:g}" if cmd.value is not None else ""
        changed = self.intake.apply(cmd)
        for name in changed:
            self._event(cmd.action, f"{name}: live {cmd.action}{what}", link=name,
                        value=cmd.value)
        self.pub_ack.put(msg.encode(msg.LinkAck(
            **self.head(), command=cmd.id, action=cmd.action, src=cmd.src, dst=cmd.dst,
            links=changed)))
        self.sent["ack"] += 1


class _Feeds:
    """The in-neighbours' Output feeds (for their consensus values) by DG number, declared and
    undeclared together."""

    def __init__(self, session: zenoh.Session, run: str, dgs: tuple[int, ...], decoder: Decoder,
                 put: Callable[[msg.Output], None]) -> None:  # fmt: skip
        self._feeds = {j: Feed(session, keys.output(run, j), msg.Output, decoder, put,
                               capacity=_FIFO_CAPACITY) for j in dgs}  # fmt: skip

    def __enter__(self) -> dict[int, Feed[msg.Output]]:
        return self._feeds

    def __exit__(self, *exc: object) -> None:
        for feed in self._feeds.values():
            feed.close()


_Answer = TypeVar("_Answer", msg.State, msg.Setpoint)


_PLANT_GRACE_S = 10.0
"""How long an agent goes on after the plant's liveliness token vanished before the last tick.

A token also vanishes when its lease (2 s) runs out on a machine too busy to send keep-alives;
an agent that quit on such a blip would leave the plant holding its set point to the end (one
explanation, not reproduced here, of a long realtime run in which every agent quit at once).
When the plant really ends early, the launcher stops the agents anyway."""

_FIFO_CAPACITY = 1 << 12
"""Samples a per-tick FIFO channel holds (a full one makes the sender's link wait)."""
