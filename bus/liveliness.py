"""Liveliness of the processes of a run: each declares a token, and others watch the tokens.

A process is ready when its token (:func:`bus.keys.alive`) is present, and gone when it vanishes
(it is undeclared, its session closes, or a lease after the process dies).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable

import zenoh

from bus import keys
from bus.exceptions import BusTimeout

__all__ = ["RECORDED_TIMEOUT_S", "AliveWatcher", "declare_alive", "wait_alive", "wait_recorded"]

RECORDED_TIMEOUT_S = 10.0
"""How long a process waits at its end for the recorder to confirm its final Stats [s]."""


def declare_alive(session: zenoh.Session, key: str) -> zenoh.LivelinessToken:
    """Declare this process's liveliness token on ``key`` (e.g. :func:`bus.keys.alive`).

    Use the token in a ``with`` block; it vanishes when undeclared, when the session closes, or
    a lease after the process dies.
    """
    return session.liveliness().declare_token(key)


class AliveWatcher:
    """Track the liveliness tokens present under a key expression.

    Declares a liveliness subscriber (with history, so tokens that exist already are reported)
    and keeps the set of present keys; :meth:`wait` blocks until expected keys are present, and
    :attr:`lost` lists those that went away. Use in a ``with`` block.

    Parameters
    ----------
    session : zenoh.Session
        The session to watch on.
    key_expr : str
        e.g. :func:`bus.keys.alive_all`.
    on_change : callable, optional
        Called as ``on_change(key, present)`` on a zenoh thread for every appearance (True) or
        disappearance (False); keep it short.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        on_change: Callable[[str, bool], None] | None = None,
    ) -> None:
        self.key_expr = key_expr
        self.present: set[str] = set()
        self.lost: set[str] = set()
        self._on_change = on_change
        self._cond = threading.Condition()
        self._closed = False
        self._sub = session.liveliness().declare_subscriber(key_expr, self._sample, history=True)

    def __enter__(self) -> AliveWatcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare the subscriber (idempotent)."""
        if not self._closed:
            self._closed = True
            self._sub.undeclare()

    def wait(self, expected: Iterable[str], timeout: float) -> None:
        """Block until every key in ``expected`` is present; raise BusTimeout naming the missing.

        Parameters
        ----------
        expected : iterable of str
            Full token keys, e.g. ``[keys.alive(run, "agent", keys.agent_id(i)) for i in ...]``.
        timeout : float
            Seconds.
        """
        want = set(expected)
        deadline = time.monotonic() + timeout
        with self._cond:
            while not want <= self.present:
                left = deadline - time.monotonic()
                if left <= 0:
                    missing = ", ".join(sorted(want - self.present))
                    raise BusTimeout(f"not alive after {timeout:g} s: {missing}")
                self._cond.wait(left)

    def wait_gone(self, keys: Iterable[str], timeout: float) -> None:
        """Block until none of ``keys`` is present; raise BusTimeout naming those still there."""
        want = set(keys)
        deadline = time.monotonic() + timeout
        with self._cond:
            while want & self.present:
                left = deadline - time.monotonic()
                if left <= 0:
                    still = ", ".join(sorted(want & self.present))
                    raise BusTimeout(f"still alive after {timeout:g} s: {still}")
                self._cond.wait(left)

    def _sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        here = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            if here:
                self.present.add(key)
                self.lost.discard(key)
            elif key in self.present:
                self.present.discard(key)
                self.lost.add(key)
            self._cond.notify_all()
        if self._on_change is not None:
            self._on_change(key, here)


def wait_alive(
    session: zenoh.Session, key_expr: str, expected: Iterable[str], timeout: float
) -> None:
    """Wait until every liveliness key in ``expected`` (matching ``key_expr``) is present.

    Raises :class:`~bus.exceptions.BusTimeout` (a TimeoutError) naming the missing ones.
    """
    with AliveWatcher(session, key_expr) as watcher:
        watcher.wait(expected, timeout)


def wait_recorded(
    session: zenoh.Session, run: str, member: keys.Member, timeout: float = RECORDED_TIMEOUT_S
) -> str:
    """After publishing its final Stats: wait until the recorder has written them.

    The recorder declares :func:`bus.keys.recorded` for each Stats it writes. A process that
    closed its session at once could lose its last messages in the session's buffers while the
    recorder lags behind (the publishers wait for it), so it waits for that token, for as long
    as some recorder is alive, at most ``timeout`` s. Returns what happened, for the process's
    last log line: ``"recorded"``, ``"no recorder"`` or ``"not confirmed in <timeout> s"``.
    """
    try:
        return _wait_recorded(session, run, member, timeout)
    except zenoh.ZError as exc:  # the session is closing: nothing to wait on
        return f"not confirmed ({exc})"


def _wait_recorded(session: zenoh.Session, run: str, member: keys.Member, timeout: float) -> str:
    done = threading.Event()
    ack = keys.recorded(run, member.role, member.id)
    recorders = keys.alive_all(run, "recorder")

    def changed(key: str, present: bool) -> None:
        done.set()

    with AliveWatcher(session, ack, changed) as acks, \
            AliveWatcher(session, recorders, changed) as alive:  # fmt: skip
        deadline = time.monotonic() + timeout
        seen = False
        for reply in session.liveliness().get(recorders, timeout=min(timeout, 2.0)):
            seen = seen or reply.ok is not None
        while True:
            if ack in acks.present:
                return "recorded"
            if not alive.present and (alive.lost or not seen):
                return "no recorder"
            left = deadline - time.monotonic()
            if left <= 0:
                return f"not confirmed in {timeout:g} s"
            done.wait(left)
            done.clear()
