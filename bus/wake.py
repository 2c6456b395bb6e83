"""Waking a thread blocked in a FIFO subscriber's ``recv()``: at a deadline or on request.

Receiving from a FIFO channel in a blocking loop is the cheapest way to take messages in (no
Python on Zenoh's threads); :class:`Waker` is how such a loop still notices deadlines and flags.
"""

from __future__ import annotations

import threading
import time

import zenoh

__all__ = ["Waker", "wake"]


def wake(session: zenoh.Session, key: str) -> None:
    """Wake this process's own thread blocked in a FIFO subscriber's ``recv()`` on ``key``.

    A session-local DELETE sample on ``key``: it reaches only this session's subscribers (never
    the network or the recorder), so a thread that waits on one FIFO channel (the cheapest way to
    receive: no Python on Zenoh's threads) can be told to look at its flags again. The receiver
    treats any DELETE sample as "look again" (our publishers only put).
    """
    session.delete(key, allowed_destination=zenoh.Locality.SESSION_LOCAL)


class Waker:
    """Wake a thread blocked in a FIFO ``recv()`` when its deadline passes or on request.

    The waiting thread announces what it waits on with :meth:`block` (a key and a deadline in
    :func:`time.monotonic` seconds, or None for no deadline) and clears it with :meth:`unblock`;
    any thread may call :meth:`wake` (e.g. a liveliness callback after a change that matters).
    A helper thread (one per process for every open waker) looks every ``period`` seconds
    whether the deadline has passed or ``stop`` is set, and then wakes the waiter (see
    :func:`wake`). No per-message or per-tick work: the
    helper sleeps unless a wait runs long. A spurious wake is harmless by design (the waiter
    re-checks its condition). Use in a ``with`` block.

    Parameters
    ----------
    session : zenoh.Session
        The session whose subscriber is waited on.
    period : float
        How often the helper looks [s] (a deadline is honoured within this).
    stop : threading.Event, optional
        When set, :attr:`stopped` becomes True and the waiter is woken.

    Examples
    --------
    >>> from bus.session import open_session, router_locators
    >>> with open_session(mode="router") as router:
    ...     [loc] = router_locators(router)
    ...     with open_session(loc, mode="client") as s, s.declare_subscriber("w/k") as sub:
    ...         with Waker(s, period=0.01) as waker:
    ...             waker.block("w/k", time.monotonic() + 0.02)
    ...             sample = sub.recv()  # woken by the helper after the deadline
    ...             late = waker.overdue()
    ...             waker.unblock()
    ...             sample.kind == zenoh.SampleKind.DELETE, late
    (True, True)
    """

    def __init__(
        self, session: zenoh.Session, period: float = 0.05, stop: threading.Event | None = None
    ) -> None:
        self.session = session
        self.period = float(period)
        self.stop = stop
        self.key: str | None = None
        self.due: float | None = None

    def __enter__(self) -> Waker:
        _HELPER.add(self)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """No more looks (idempotent): once it returns, the helper wakes nobody through it."""
        _HELPER.remove(self)

    @property
    def stopped(self) -> bool:
        """Whether the ``stop`` event is set."""
        return self.stop is not None and self.stop.is_set()

    def block(self, key: str, due: float | None = None) -> None:
        """Announce a wait on ``key`` until ``due`` (monotonic seconds; None: no deadline).

        Call it before the last check of the condition waited for, then ``recv()``: a change
        made by another thread after that check finds the key set and wakes the waiter.
        """
        self.due = due
        self.key = key

    def unblock(self) -> None:
        """The wait is over."""
        self.key = None
        self.due = None

    def overdue(self) -> bool:
        """Whether the deadline of the last :meth:`block` has passed."""
        return self.due is not None and time.monotonic() >= self.due

    def wake(self) -> None:
        """Wake the waiter now, if one waits."""
        key = self.key
        if key is not None:
            wake(self.session, key)

    def _look(self) -> None:
        if self.stopped or self.overdue():
            self.wake()


class _Helper:
    """The one thread of a process that looks at every open :class:`Waker` (every shortest
    ``period`` of them); it ends when none is open and starts again with the next.

    One thread, not one per waker: a process hosting 25 agents (:mod:`agents.host`) had 25
    helpers waking 20 times a second each, every wake-up a hand-over of the interpreter to and
    from the thread that computes the ticks (``bench/scale.py``: about 0.3 ms of CPU per agent
    and tick at N = 100 went away with them).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()  # held while looking: close() waits for a look under way
        self._wakers: list[Waker] = []
        self._thread: threading.Thread | None = None

    def add(self, waker: Waker) -> None:
        with self._lock:
            self._wakers.append(waker)
            if self._thread is None:
                self._thread = threading.Thread(target=self._watch, name="waker", daemon=True)
                self._thread.start()

    def remove(self, waker: Waker) -> None:
        with self._lock:
            if waker in self._wakers:
                self._wakers.remove(waker)

    def _watch(self) -> None:
        while True:
            with self._lock:
                if not self._wakers:
                    self._thread = None
                    return
                period = min(w.period for w in self._wakers)
            time.sleep(period)
            with self._lock:
                for waker in self._wakers:
                    try:
                        waker._look()
                    except zenoh.ZError:  # its session is closing
                        continue


_HELPER = _Helper()
