"""Several agents in one OS process: ``gridswarm agent --dg 1-5`` (``gridswarm run
--agents-per-process K``).

Each hosted agent is what a process of one agent is (:func:`agents.process.main`): its own Zenoh
session, so its own liveliness token, publishers and subscribers and its log records on the bus
under its own name; its own config section, decoder and link models; its own thread. The agents
of one process talk to each other only through the bus (a sample from one session to another of
the same process goes through Zenoh as to any other peer), so what is recorded does not depend on
how the agents are hosted. Nothing is shared but the interpreter: an agent waits for its
in-neighbours' consensus of the last tick on its own thread, blocked in a FIFO receive with the
GIL released, so a neighbour in the same process computes meanwhile as it would elsewhere; no
agent ever waits on another's thread.

One session per agent rather than one per process: a shared session would need the agents'
keys and tokens multiplexed on it (and its FIFO channels shared between threads), for a saving
that was small against the interpreter and the imports a process costs (``bench/scale.py``).

Signals: SIGTERM, SIGHUP or Ctrl-C halt every hosted agent (:meth:`bus.process.RoleProcess.halt`:
each publishes its final Stats and waits until they are recorded, as a one-agent process does
when signalled), then the process exits as a signalled one (143 for SIGTERM). An agent that
fails halts the others and the process exits with its error: the launcher sees one process end,
names its DGs, and with ``--restart`` starts it again with ``--rejoin`` for all of them (the plant
holds their last set points meanwhile).

Log records: those of an agent's own thread go to the bus as that agent's; those of any other
thread (Zenoh's callbacks, timers, this process's main thread) as the first hosted agent's.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import msgspec
import zenoh

from agents.exceptions import AgentError
from bus import keys
from bus import messages as msg
from bus.buslog import LogFilter
from bus.joining import RunConfig, fetch_config, since_spawned
from bus.process import RoleProcess, join_section
from bus.session import Mode
from bus.signals import sigterm_as_interrupt

__all__ = ["AgentFactory", "Role", "host_agents", "parse_dgs", "thread_name"]

log = logging.getLogger(__name__)

_PREFIX = "agent-dg"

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
    """Run the agents of ``dgs`` in this process, each on its own session and thread; return 0.

    ``role`` is what an agent is (:func:`agents.process.main` gives its own: the config type
    and the factory, so that this module needs nothing of the agent's inside). Returns when
    every one has ended (as :func:`agents.process.main` does for one). Raises the first agent's
    error after halting the others, and KeyboardInterrupt (a signal) after every agent has
    published its Stats.
    """
    host: _Host[C] = _Host(role, run, connect, mode, rejoin, tuple(dgs))
    _prepare_types(role.config)
    log.info("hosting %d agents, %.2f s after the start", len(dgs), since_spawned())
    with sigterm_as_interrupt():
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


class AgentFactory(Protocol[C_in]):
    """Makes one agent on an open session (:func:`agents.process.new_agent`)."""

    def __call__(self, session: zenoh.Session, cfg: C_in, stop: threading.Event, *,
                 rejoin: bool = False) -> RoleProcess: ...  # fmt: skip


@dataclass(frozen=True)
class Role(Generic[C]):
    """What a hosted agent is: its config section's type and the factory of one agent."""

    config: type[C]
    new: AgentFactory[C]


@dataclass
class _Slot:
    """One hosted agent: its DG, its thread, the agent once it has joined."""

    dg: int
    thread: threading.Thread | None = None
    agent: RoleProcess | None = None


class _Host(Generic[C]):
    """The agents of one process and what stops them together."""

    def __init__(self, role: Role[C], run: str, connect: str, mode: Mode | None,
                 rejoin: bool, dgs: tuple[int, ...]) -> None:  # fmt: skip
        self.role = role
        self.run, self.connect, self.mode, self.rejoin = run, connect, mode, rejoin
        self.slots = [_Slot(dg) for dg in dgs]
        self.lock = threading.Lock()
        self.halted = ""
        self.error: BaseException | None = None
        self.config_lock = threading.Lock()
        self.doc: dict[str, object] | None = None

    def start(self) -> None:
        for i, slot in enumerate(self.slots):
            slot.thread = threading.Thread(target=self._serve, args=(slot, i == 0),
                                           name=thread_name(slot.dg), daemon=True)  # fmt: skip
            slot.thread.start()

    def wait(self, timeout: float | None) -> None:
        """Until every agent's thread has ended (or ``timeout`` s; a signal meanwhile is
        raised unless halting already)."""
        due = None if timeout is None else time.monotonic() + timeout
        for slot in self.slots:
            while slot.thread is not None and slot.thread.is_alive():
                if due is not None and time.monotonic() > due:
                    log.warning("DG%d's agent has not ended %g s after the halt", slot.dg,
                                timeout)
                    return
                try:
                    slot.thread.join(0.5)  # a signal interrupts the wait
                except KeyboardInterrupt:
                    if not self.halted:
                        raise

    def halt(self, why: str) -> None:
        """Halt every agent (any thread); those still joining do not start."""
        with self.lock:
            self.halted = self.halted or why
            agents = [s.agent for s in self.slots if s.agent is not None]
        for agent in agents:
            agent.halt(why)

    def _config(self, session: zenoh.Session, run: str, timeout: float) -> dict[str, object]:
        """The run's config, asked for once by the first agent that needs it (it holds every
        agent's section, some 4 kB per agent at N = 100: asked and decoded once per process
        rather than once per agent)."""
        with self.config_lock:
            if self.doc is None:
                self.doc = fetch_config(session, run, timeout)
            return self.doc

    def _serve(self, slot: _Slot, first: bool) -> None:
        """One agent's thread: join, run, end (what :func:`agents.process.main` does)."""
        dg = slot.dg
        try:
            with join_section(self.run, self.connect, self.mode, keys.Member.agent(dg),
                              ("agents", str(dg)), self.role.config, AgentError,
                              f"no agent for DG {dg} in this run",
                              log_filter=_own_records(dg, first),
                              fetch=self._config) as (session, cfg):  # fmt: skip
                log.info("DG%d's agent has joined, %.2f s after the start", dg, since_spawned())
                agent = self.role.new(session, cfg, threading.Event(), rejoin=self.rejoin)
                with self.lock:
                    if self.halted:
                        return
                    slot.agent = agent
                agent.run()
        except BaseException as exc:  # handed to the main thread, raised there
            log.error("DG%d's agent failed: %s; halting the other agents of this process",
                      dg, exc)  # fmt: skip
            with self.lock:
                self.error = self.error or exc
            self.halt(f"DG{dg}'s agent in the same process failed")


def _prepare_types(config: type[RunConfig]) -> None:
    """Build msgspec's decoding info of every type the agents decode, once, on this thread.

    msgspec builds a type's info on its first use; several threads doing so at once crashed
    the process (a segmentation fault in ``typing`` evaluation, msgspec 0.22 on Python 3.11,
    seen when five agents converted their config sections together).
    """
    for tp in (config, *msg.TYPES.values()):
        msgspec.json.Decoder(tp)


def _own_records(dg: int, first: bool) -> LogFilter:
    """The log records that go to the bus as DG ``dg``'s: its thread's, and (``first``) those
    of threads that are no hosted agent's."""
    mine = thread_name(dg)

    def passes(record: logging.LogRecord) -> bool:
        name = record.threadName or ""
        return name == mine or (first and not name.startswith(_PREFIX))

    return passes
