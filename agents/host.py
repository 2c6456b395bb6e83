"""Several agents in one OS process: ``gridswarm agent --dg 1-5`` (``gridswarm run
--agents-per-process K``).

The process opens one Zenoh session, and each hosted agent is on it what a process of one agent
is (:func:`agents.process.main`): its own liveliness token, publishers and subscribers, its own
config section, decoder and link models, its log records on the bus under its own name. The
agents of one process talk to each other only through the bus (a sample from one hosted agent to
another is delivered by the session to the other's subscriber as it is to any peer's, and goes
to the recorder as any other), so what is recorded does not depend on how the agents are hosted;
but there is one Zenoh runtime per process rather than one per agent.

Lockstep: one thread serves every hosted agent, tick by tick in DG order (each agent's
``step()``: wait for its own state and its in-neighbours' consensus of the last tick, compute,
publish). No hosted agent needs anything of the current tick from another (an agent waits for
its neighbours' consensus of the tick before, published by all in the round before), so the
round never waits on itself, and there are no K threads contending for the interpreter.
Realtime: one thread per agent (each computes on every new state as soon as it can).

An agent whose work ends before the others' (it tripped, it failed, a stop) publishes its Stats
and undeclares its token at once, so its neighbours stop waiting for it; one whose decoder
rejects a bad message goes on as a lone agent does, and so do the others.

Signals: SIGTERM, SIGHUP or Ctrl-C halt every hosted agent (:meth:`bus.process.RoleProcess.halt`:
each publishes its final Stats and waits until they are recorded, as a one-agent process does
when signalled), then the process exits as a signalled one (143 for SIGTERM). An agent that
fails halts the others and the process exits with its error: the launcher sees one process end,
names its DGs, and with ``--restart`` starts it again with ``--rejoin`` for all of them (the plant
holds their last set points meanwhile).

Log records: those emitted while the host works for an agent go to the bus as that agent's;
the others (Zenoh's callbacks, timers, this process's main thread) as the first hosted agent's.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Generic, Protocol, TypeVar

import msgspec
import zenoh

from agents.exceptions import AgentError
from bus import keys
from bus import messages as msg
from bus.buslog import LogFilter, log_to_bus
from bus.joining import RunConfig, fetch_config, since_spawned
from bus.process import section
from bus.session import DEFAULT_MODE, Mode, open_session
from bus.signals import sigterm_as_interrupt

__all__ = ["AgentFactory", "Hosted", "Role", "host_agents", "parse_dgs", "thread_name"]

log = logging.getLogger(__name__)

_PREFIX = "agent-dg"

_CONFIG_TIMEOUT_S = 15.0
"""How long the process asks for the run's config (as :func:`bus.joining.join_run`)."""

_HALT_WAIT_S = 60.0
"""How long the process waits for its halted agents (each waits at most
:data:`bus.liveliness.RECORDED_TIMEOUT_S` for its Stats to be recorded)."""


def parse_dgs(text: str) -> tuple[int, ...]:
    """The DGs of ``--dg``: ``3``, ``3,4,7`` or ``1-5`` (ranges and lists mixed), in order.

    >>> parse_dgs("3"), parse_dgs("1-3,7")
    ((3,), (1, 2, 3, 7))
    >>> parse_dgs("2,2")
    Traceback (most recent call last):
    ...
    argparse.ArgumentTypeError: DG 2 given twice
    """
    dgs: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            first, last = int(lo), int(hi if sep else lo)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r}: expected DG numbers such as 3, 3,4,7 or 1-5") from None
        if first < 1 or last < first:
            raise argparse.ArgumentTypeError(f"{part.strip()!r}: expected DGs from 1, low-high")
        for dg in range(first, last + 1):
            if dg in dgs:
                raise argparse.ArgumentTypeError(f"DG {dg} given twice")
            dgs.append(dg)
    return tuple(dgs)


def thread_name(dg: int) -> str:
    """The name of the thread that runs DG ``dg``'s agent in a host process."""
    return f"{_PREFIX}{dg}"


def host_agents(role: Role[C], run: str, dgs: Sequence[int], connect: str,
                mode: Mode | None = None, rejoin: bool = False) -> int:  # fmt: skip
    """Run the agents of ``dgs`` in this process, on one session; return 0.

    ``role`` is what an agent is (:func:`agents.process.main` gives its own: the config type
    and the factory, so that this module needs nothing of the agent's inside). Returns when
    every one has ended (as :func:`agents.process.main` does for one). Raises the first agent's
    error after halting the others, and KeyboardInterrupt (a signal) after every agent has
    published its Stats.
    """
    keys.check_run(run)
    _prepare_types(role.config)
    with sigterm_as_interrupt(), contextlib.ExitStack() as stack:
        session = stack.enter_context(open_session(connect, mode=mode or DEFAULT_MODE))
        for i, dg in enumerate(dgs):
            member = keys.Member.agent(dg)
            stack.enter_context(log_to_bus(session, run, member.role, member.id,
                                           log_filter=_own_records(dg, i == 0)))  # fmt: skip
        doc = fetch_config(session, run, _CONFIG_TIMEOUT_S)
        slots = [_Slot(dg, section(doc, run, ("agents", str(dg)), role.config, AgentError,
                                   f"no agent for DG {dg} in this run")) for dg in dgs]  # fmt: skip
        host: _Host[C] = _Host(role, session, rejoin, slots)
        log.info("hosting %d agents on one session, %.2f s after the start", len(dgs),
                 since_spawned())  # fmt: skip
        host.start()
        try:
            host.wait(None)
        except KeyboardInterrupt as stop:
            host.halt(f"stopped by {stop.args[0] if stop.args else 'Ctrl-C'}")
            host.wait(_HALT_WAIT_S)
            raise
    if host.error is not None:
        raise host.error
    return 0


C = TypeVar("C", bound=RunConfig)
C_in = TypeVar("C_in", bound=RunConfig, contravariant=True)


class Hosted(Protocol):
    """What a host drives of an agent (:class:`bus.process.RoleProcess` and the agent's own
    ``begin`` / ``step`` / ``after``, :mod:`agents.process`)."""

    lockstep: bool

    def open(self, stack: contextlib.ExitStack[bool | None]) -> None: ...
    def begin(self) -> None: ...
    def step(self) -> str: ...
    def after(self, why: str) -> None: ...
    def publish_final(self) -> msg.Stats: ...
    def confirm(self, why: str) -> None: ...
    def halt(self, why: str) -> None: ...


class AgentFactory(Protocol[C_in]):
    """Makes one agent on an open session (:func:`agents.process.new_agent`)."""

    def __call__(self, session: zenoh.Session, cfg: C_in, stop: threading.Event, *,
                 rejoin: bool = False) -> Hosted: ...  # fmt: skip


@dataclass(frozen=True)
class Role(Generic[C]):
    """What a hosted agent is: its config section's type and the factory of one agent."""

    config: type[C]
    new: AgentFactory[C]


@dataclass
class _Slot:
    """One hosted agent: its DG and section, the agent and its declarations once made."""

    dg: int
    cfg: RunConfig
    agent: Hosted | None = None
    stack: contextlib.ExitStack[bool | None] = field(default_factory=contextlib.ExitStack)
    why: str = ""


class _Host(Generic[C]):
    """The agents of one process, the threads that drive them and what stops them together."""

    def __init__(self, role: Role[C], session: zenoh.Session, rejoin: bool,
                 slots: list[_Slot]) -> None:  # fmt: skip
        self.role = role
        self.session = session
        self.rejoin = rejoin
        self.slots = slots
        self.lock = threading.Lock()
        self.halted = ""
        self.error: BaseException | None = None
        self.threads: list[threading.Thread] = []

    def start(self) -> None:
        """One thread for every agent in lockstep, one per agent in realtime."""
        lockstep = all(s.cfg.mode == "lockstep" for s in self.slots)
        groups = [self.slots] if lockstep else [[s] for s in self.slots]
        for group in groups:
            name = "agents-host" if len(group) > 1 else thread_name(group[0].dg)
            thread = threading.Thread(target=self._drive, args=(group,), name=name, daemon=True)
            self.threads.append(thread)
            thread.start()

    def wait(self, timeout: float | None) -> None:
        """Until every driving thread has ended (or ``timeout`` s; a signal meanwhile is
        raised unless halting already)."""
        due = None if timeout is None else time.monotonic() + timeout
        for thread in self.threads:
            while thread.is_alive():
                if due is not None and time.monotonic() > due:
                    log.warning("the hosted agents have not ended %g s after the halt", timeout)
                    return
                try:
                    thread.join(0.5)  # a signal interrupts the wait
                except KeyboardInterrupt:
                    if not self.halted:
                        raise

    def halt(self, why: str) -> None:
        """Halt every agent (any thread); those not made yet are not."""
        with self.lock:
            self.halted = self.halted or why
            agents = [s.agent for s in self.slots if s.agent is not None]
        for agent in agents:
            agent.halt(why)

    # ---- one driving thread ---------------------------------------------------------------
    def _drive(self, group: list[_Slot]) -> None:
        """Open the group's agents, step them round by round until each has ended, end them."""
        # each waits for the plant and asks it for the set points in force: together
        opened = _together(self._open, group, "open")
        live = [slot for slot, ok in zip(group, opened, strict=True) if ok]
        done: list[_Slot] = []
        while live:
            for slot in list(live):
                with _working_for(slot.dg):
                    why = self._guard(slot, _step)
                if why:
                    slot.why = why
                    live.remove(slot)
                    if why == "last tick":
                        done.append(slot)  # ended together with the others, below
                    else:
                        self._end([slot])  # its neighbours stop waiting for it at once
        self._end(done)

    def _open(self, slot: _Slot) -> bool:
        """Make the agent, declare its keys and token, begin its work; whether it runs."""
        with _working_for(slot.dg):
            try:
                agent = self.role.new(self.session, slot.cfg, threading.Event(),  # type: ignore[arg-type]
                                      rejoin=self.rejoin)  # fmt: skip
                with self.lock:
                    if self.halted:
                        return False
                    slot.agent = agent
                agent.open(slot.stack)
                log.info("DG%d's agent has joined, %.2f s after the start", slot.dg,
                         since_spawned())  # fmt: skip
            except BaseException as exc:
                self._failed(slot.dg, exc)
                slot.stack.close()
                slot.agent = None
                return False
            slot.why = self._guard(slot, _begin)
            if slot.why:
                self._end([slot])
                return False
            return True

    def _guard(self, slot: _Slot, call: Callable[[Hosted, str], str]) -> str:
        """``call(agent, why it ended)``; an error halts the others and ends this agent."""
        assert slot.agent is not None
        try:
            return call(slot.agent, slot.why)
        except BaseException as exc:
            self._failed(slot.dg, exc)
            return f"failed: {exc}"

    def _end(self, slots: list[_Slot]) -> None:
        """What ends each agent's work, together: its linger, Stats, confirmation, keys."""
        for slot in slots:
            with _working_for(slot.dg):
                self._guard(slot, _after)
        for slot in slots:
            with _working_for(slot.dg):
                self._guard(slot, _publish)
        # each waits for the recorder to confirm its Stats (a liveliness query and token,
        # some 0.2 s on a loaded machine): together, not one after the other
        _together(self._confirm, slots, "confirm")
        for slot in slots:
            with _working_for(slot.dg):
                slot.stack.close()

    def _confirm(self, slot: _Slot) -> bool:
        with _working_for(slot.dg):
            self._guard(slot, _confirm)
        return True

    def _failed(self, dg: int, exc: BaseException) -> None:
        log.error("DG%d's agent failed: %s; halting the other agents of this process", dg, exc)
        with self.lock:
            self.error = self.error or exc
        self.halt(f"DG{dg}'s agent in the same process failed")


def _together(call: Callable[[_Slot], bool], slots: list[_Slot], what: str) -> list[bool]:
    """``call(slot)`` for every slot, each on a thread of its own (on this one if only one);
    their results in order. ``call`` handles its errors (:meth:`_Host._guard`)."""
    if len(slots) == 1:
        return [call(slots[0])]
    done = [False] * len(slots)

    def one(i: int) -> None:
        done[i] = call(slots[i])

    threads = [threading.Thread(target=one, args=(i,), name=f"{what}-dg{slot.dg}", daemon=True)
               for i, slot in enumerate(slots)]  # fmt: skip
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return done


def _step(agent: Hosted, why: str) -> str:
    return agent.step()


def _begin(agent: Hosted, why: str) -> str:
    agent.begin()
    return ""


def _after(agent: Hosted, why: str) -> str:
    agent.after(why)
    return ""


def _publish(agent: Hosted, why: str) -> str:
    agent.publish_final()
    return ""


def _confirm(agent: Hosted, why: str) -> str:
    agent.confirm(why)
    return ""


_working = threading.local()
"""On a driving thread, ``dg``: the hosted agent it works for (its log records are that
agent's)."""


@contextlib.contextmanager
def _working_for(dg: int) -> Iterator[None]:
    _working.dg = dg
    try:
        yield
    finally:
        _working.dg = None


def _prepare_types(config: type[RunConfig]) -> None:
    """Build msgspec's decoding info of every type the agents decode, once, on this thread.

    msgspec builds a type's info on its first use; several threads doing so at once crashed
    the process (a segmentation fault in ``typing`` evaluation, msgspec 0.22 on Python 3.11,
    seen when five agents converted their config sections together).
    """
    for tp in (config, *msg.TYPES.values()):
        msgspec.json.Decoder(tp)


def _own_records(dg: int, first: bool) -> LogFilter:
    """The log records that go to the bus as DG ``dg``'s: those emitted while a driving
    thread works for it, and (``first``) those emitted while none does."""

    def passes(record: logging.LogRecord) -> bool:
        working = getattr(_working, "dg", None)
        return working == dg or (first and working is None)

    return passes
