"""The shell of a role process of a run (the plant, an agent): what every such process does.

A role process joins its run and takes its section of ``gs/<run>/control/config``
(:func:`join_section`, with SIGTERM and SIGHUP stopping it as Ctrl-C does), and then runs in a
:class:`RoleProcess`, which declares, in the order a receiver needs, its event and Stats
publishers, what the role declares for itself, the :class:`bus.wake.Waker`, the stop
subscriber, the role's callbacks and last its liveliness token (a token means the process is
ready). It publishes the role's Events with the one message header (:func:`bus.messages.header`)
and at its end, whatever ended it, its final Stats; then it waits until the recorder has written
them (:func:`bus.liveliness.wait_recorded`) and logs one line with its CPU time.

A role subclasses :class:`RoleProcess` with what is its own: what it declares
(:meth:`RoleProcess._declare`, :meth:`RoleProcess._subscribe`), its work
(:meth:`RoleProcess._work`), its last messages (:meth:`RoleProcess._finish`) and its own
counters in the Stats (:meth:`RoleProcess._counters`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Iterator
from typing import Generic, TypedDict, TypeVar

import msgspec
import zenoh

from bus import keys
from bus import messages as msg
from bus.buslog import LogFilter
from bus.decoder import Decoder
from bus.inbox import Inbox
from bus.joining import ConfigFetch, RunConfig, join_run, since_spawned
from bus.liveliness import wait_recorded
from bus.session import Mode, guarded, publisher
from bus.signals import sigterm_as_interrupt
from bus.wake import Waker

__all__ = ["Counts", "RoleProcess", "join_section", "section"]

C = TypeVar("C", bound=RunConfig)
I = TypeVar("I", bound=Inbox)  # noqa: E741


@contextlib.contextmanager
def join_section(
    run: str, connect: str, mode: Mode | None, member: keys.Member, path: tuple[str, ...],
    tp: type[C], error: type[Exception], missing: str, *, log_filter: LogFilter | None = None,
    fetch: ConfigFetch | None = None,
) -> Iterator[tuple[zenoh.Session, C]]:
    """Join run ``run`` as ``member`` and convert its section ``path`` of the config to ``tp``.

    Within the block SIGTERM and SIGHUP stop the process as Ctrl-C does
    (:func:`bus.signals.sigterm_as_interrupt`); the session is that of
    :func:`bus.joining.join_run`. A config without the section raises ``error`` with
    ``"<config key>: <missing>"``.

    Parameters
    ----------
    run, connect, mode
        As for :func:`bus.joining.join_run`.
    member : bus.keys.Member
        Who joins (its role and id).
    path : tuple of str
        Where the section is in the config document, e.g. ``("agents", "3")``.
    tp : type
        The section's type (a :class:`bus.joining.RunConfig`).
    error : type of Exception
        The role's error for a config without the section.
    missing : str
        What that error says is missing.
    log_filter : logging.Filter, optional
        Which of the process's log records go to the bus as this member's
        (:func:`bus.buslog.log_to_bus`; default all).
    fetch : callable, optional
        How the config is got (:func:`bus.joining.join_run`; default: asked on this session).
    """
    with sigterm_as_interrupt(), join_run(run, connect, mode, member.role, member.id,
                                          log_filter=log_filter, fetch=fetch) as (
            session, doc):  # fmt: skip
        yield session, section(doc, run, path, tp, error, missing)


def section(doc: dict[str, object], run: str, path: tuple[str, ...], tp: type[C],
            error: type[Exception], missing: str) -> C:  # fmt: skip
    """The section ``path`` of the run's config ``doc`` as ``tp`` (see :func:`join_section`)."""
    node: object = doc
    for part in path:
        if not isinstance(node, dict) or part not in node:
            raise error(f"{keys.config(run)}: {missing}")
        node = node[part]
    return msgspec.convert(node, tp)


class Counts(TypedDict, total=False):
    """A role's own counters in its Stats (see :class:`bus.messages.Stats`)."""

    received: dict[str, int]
    dropped: dict[str, int]
    delayed: dict[str, int]
    late: dict[str, int]


class RoleProcess(Generic[C, I]):
    """A role process's shell: its declarations, events, stop, and its end.

    Parameters
    ----------
    session : zenoh.Session
        The process's open session.
    cfg : bus.joining.RunConfig
        The process's section of the config.
    member : bus.keys.Member
        Who it is (role and id: its keys and the ``sender`` of its messages).
    ts : float
        The control period [s] (``t = tick * ts`` in its messages' header).
    stop : threading.Event
        Set by someone else to stop the process.
    inbox : bus.inbox.Inbox
        What its loop waits on (the role's subclass).
    decoder : bus.decoder.Decoder
        The process's decoder.
    logger : logging.Logger
        The role's logger (callbacks' errors and the last line go there).

    Attributes
    ----------
    me : str
        The ``sender`` of its messages.
    tick : int
        The tick the process is at (the header of its events and Stats).
    sent : collections.Counter
        Messages published, per kind.
    missed : int
        Wall-clock deadlines missed.
    """

    label = "process"
    """How the last log line names the process."""

    def __init__(self, session: zenoh.Session, cfg: C, member: keys.Member, ts: float,
                 stop: threading.Event, inbox: I, decoder: Decoder, logger: logging.Logger
                 ) -> None:  # fmt: skip
        self.session = session
        self.cfg = cfg
        self.member = member
        self.me = msg.sender(member.role, member.id)
        self.ts = ts
        self.stop_event = stop
        self.inbox = inbox
        self.decoder = decoder
        self.log = logger
        self.tick = 0
        self.sent: Counter[str] = Counter()
        self.missed = 0
        # declared in run()
        self.waker: Waker
        self.pub_ev: zenoh.Publisher
        self.pub_stats: zenoh.Publisher

    # ---- what a role adds -----------------------------------------------------------------
    def _declare(self, stack: contextlib.ExitStack[bool | None]) -> None:
        """Declare the role's publishers and FIFO feeds (before the waker) into ``stack``."""

    def _subscribe(self, stack: contextlib.ExitStack[bool | None]) -> None:
        """Declare the role's callbacks and queryables (after the waker, before the token)."""

    def _work(self) -> str:
        """The role's work, once its token is up; return why it ended."""
        raise NotImplementedError

    def _finish(self) -> None:
        """The role's last messages before its Stats (also after an error)."""

    def _counters(self) -> Counts:
        """The role's own counters in its Stats."""
        return {}

    # ---- the shell ------------------------------------------------------------------------
    def run(self) -> msg.Stats:
        """Declare everything, do the work, publish the final Stats; return them."""
        with contextlib.ExitStack() as stack:
            self.open(stack)
            why = "interrupted"
            try:
                why = self._work()
            finally:
                stats = self.publish_final()
                self.confirm(why)
        return stats

    def open(self, stack: contextlib.ExitStack[bool | None]) -> None:
        """Declare everything into ``stack``, the liveliness token last (:meth:`run`'s first
        part; a process hosting several drives them itself, :mod:`agents.host`)."""
        s, run, m = self.session, self.cfg.run, self.member
        self.pub_ev = stack.enter_context(publisher(s, keys.event(run, m.role, m.id)))
        self.pub_stats = stack.enter_context(publisher(s, keys.stats(run, m.role, m.id)))
        self._declare(stack)
        self.waker = stack.enter_context(
            Waker(s, period=min(0.05, self.cfg.deadline_s / 5), stop=self.stop_event))
        stack.enter_context(s.declare_subscriber(keys.stop(run), guarded(self._on_stop, self.log)))
        self._subscribe(stack)
        stack.enter_context(s.liveliness().declare_token(keys.alive(run, m.role, m.id)))
        self.log.info("%s ready, %.2f s after the start", self.label, since_spawned())

    def publish_final(self) -> msg.Stats:
        """The role's last messages, then its final Stats (whatever ended the work)."""
        self._finish()
        stats = self._stats()
        self.pub_stats.put(msg.encode(stats))
        return stats

    def confirm(self, why: str) -> None:
        """Wait until the recorder has written the Stats; log the last line."""
        recorded = wait_recorded(self.session, self.cfg.run, self.member)
        self.log.warning("%s done (%s) at tick %d, %.2f s of CPU; final counters %s",
                         self.label, why, self.tick, time.process_time(), recorded)

    def halt(self, why: str) -> None:
        """Stop it from any thread: its wait ends at its next look, its Stats still go out.

        What a signal does to a process that runs one role; a process that hosts several
        (:mod:`agents.host`) halts each this way.
        """
        self.stop_event.set()
        self.inbox.stop(why)

    def head(self, tick: int | None = None) -> msg.Header:
        """The header of this process's message of ``tick`` (default: the current one)."""
        return msg.header(self.cfg.run, self.tick if tick is None else tick, self.ts, self.me)

    def _wake(self) -> None:
        self.waker.wake()

    def _on_stop(self, sample: zenoh.Sample) -> None:
        if self.inbox.stop_on(sample, self.decoder):
            self._wake()

    def _event(self, kind: str, text: str, *, dg: int | None = None, link: str | None = None,
               value: float | None = None) -> None:
        """Publish an Event of the current tick (a non-finite ``value`` is left out)."""
        if value is not None and not math.isfinite(value):
            value = None
        ev = msg.Event(**self.head(), kind=kind, dg=dg, link=link, value=value, text=text)
        self.pub_ev.put(msg.encode(ev))
        self.sent["event"] += 1

    def _stats(self) -> msg.Stats:
        self.sent["stats"] += 1
        return msg.Stats(**self.head(), role=self.member.role, id=self.member.id,
                         sent=dict(self.sent), rejected=dict(self.decoder.rejected),
                         missed=self.missed, **self._counters())
