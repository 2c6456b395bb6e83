"""Liveliness of the processes of a run: each declares a token, and others watch the tokens.

A process is ready when its token (:func:`bus.keys.alive`) is present, and gone when it vanishes
(it is undeclared, its session closes, or a lease after the process dies).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable

import zenoh

from bus.exceptions import BusTimeout

__all__ = ["AliveWatcher", "declare_alive", "wait_alive"]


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
