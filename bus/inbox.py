"""A process's inbox: what its loop waits for, filled by its own FIFO channels and by callbacks.

A process of the run (the plant, an agent) has one loop thread that waits for the messages of a
tick. The per-tick messages (states, consensus, set points) come on FIFO channels, each a
:class:`Feed` that the loop thread reads and decodes itself: no Python runs on Zenoh's threads
for them and no second thread is woken. The rare ones (liveliness changes, the stop command,
link commands) come in Zenoh callbacks, which change the :class:`Inbox` under its lock
(:attr:`Inbox.cond`) and wake the loop with a :class:`bus.wake.Waker`. :meth:`Inbox.wait_one`
is the one step of every such wait: announce the wait, look at the flags, take one sample.

A process subclasses :class:`Inbox` with what its ticks wait for (an agent: its state and its
in-neighbours' consensus; the plant: every agent's set point).

Examples
--------
>>> inbox = Inbox()
>>> inbox.set_present("gs/r/alive/plant/main", True)
>>> sorted(inbox.present), inbox.stopped
(['gs/r/alive/plant/main'], '')
>>> inbox.stop("stop command"); inbox.stop("later")
>>> inbox.stopped
'stop command'
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Generic, TypeVar

import zenoh

from bus.decoder import Decoder
from bus.messages import Control, Message
from bus.wake import Waker

__all__ = ["Feed", "Inbox", "stop_reason"]

M = TypeVar("M", bound=Message)

_DELETE = zenoh.SampleKind.DELETE


class Feed(Generic[M]):
    """A FIFO subscriber on ``key`` whose samples the loop thread decodes into ``put`` itself.

    A DELETE sample is only a wake-up (:func:`bus.wake.wake`; our publishers only put). A
    sample on an exact key is decoded against that key without asking the sample for it (the
    per-message path); on a key with a wildcard, against the sample's own key. ``wake_key`` is
    a key the subscriber matches, for the :class:`bus.wake.Waker` (default ``key``). Use in a
    ``with`` block: the subscriber is undeclared at its end.

    Parameters
    ----------
    session : zenoh.Session
        The session to subscribe on.
    key : str
        The key expression.
    tp : type
        The message type published on it.
    decoder : bus.decoder.Decoder
        The process's decoder (a bad sample is counted there and dropped).
    put : callable
        Takes each message that passes the decoder (on the loop thread).
    capacity : int
        Samples the FIFO channel holds (a full one makes the senders wait).
    wake_key : str, optional
        A concrete key the subscription matches.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        tp: type[M],
        decoder: Decoder,
        put: Callable[[M], None],
        *,
        capacity: int,
        wake_key: str | None = None,
    ) -> None:
        self.key = key
        self.tp = tp
        self.decoder = decoder
        self.put = put
        self.wake_key = wake_key or key
        self._exact = "*" not in key
        self._sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))

    def __enter__(self) -> Feed[M]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare the subscriber."""
        self._sub.undeclare()

    def take(self, sample: zenoh.Sample) -> None:
        """Decode one sample and hand it to ``put`` (a DELETE or a bad payload: nothing)."""
        if sample.kind == _DELETE:
            return
        key = self.key if self._exact else str(sample.key_expr)
        m = self.decoder.decode(sample.payload.to_bytes(), self.tp, key=key)
        if m is not None:
            self.put(m)

    def drain(self) -> None:
        """Take everything already queued (no wait)."""
        for sample in iter(self._sub.try_recv, None):
            self.take(sample)

    def recv(self) -> None:
        """Block until one sample (or a wake-up) comes; take it."""
        self.take(self._sub.recv())


class Inbox:
    """What arrived for a process's loop: the state its waits look at, under one lock.

    Attributes
    ----------
    cond : threading.Condition
        The lock of everything callbacks change; notified when a wait may be over.
    stopped : str
        Why the process stops ('' while it runs); the first reason given stays.
    present : set of str
        Liveliness tokens seen (their keys).
    """

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.stopped = ""
        self.present: set[str] = set()

    def stop(self, why: str) -> None:
        """Stop the loop (any thread); the first reason stays."""
        with self.cond:
            self.stopped = self.stopped or why
            self.cond.notify()

    def stop_on(self, sample: zenoh.Sample, decoder: Decoder) -> bool:
        """Stop if ``sample`` (on the stop key) is a valid stop command; whether it was."""
        why = stop_reason(decoder.decode(sample.payload.to_bytes(), Control,
                                         key=str(sample.key_expr)))  # fmt: skip
        if why:
            self.stop(why)
        return bool(why)

    def set_present(self, key: str, here: bool) -> None:
        """Note a liveliness token ``key`` that came (``here``) or went (any thread)."""
        with self.cond:
            (self.present.add if here else self.present.discard)(key)
            self.cond.notify()

    def wait_one(
        self, waker: Waker, feed: Feed[M], done: Callable[[], bool], due: float | None = None
    ) -> bool:
        """One step of the loop's wait on ``feed``: False once the deadline ``due`` has passed.

        Announces the wait to ``waker`` (so a callback's change or the deadline wakes it),
        stops the inbox when the waker's stop event is set, and unless ``done()`` holds or the
        deadline has passed, takes one sample of ``feed`` (blocking). Call it while ``done()``
        does not hold, and ``waker.unblock()`` when the wait is over.
        """
        waker.block(feed.wake_key, due)
        if waker.stopped:
            self.stop("stopped")
        if done():
            return True
        if waker.overdue():
            return False
        feed.recv()
        return True


def stop_reason(m: Control | None) -> str:
    """Why a process stops on the control message ``m`` ('' unless it is a stop).

    >>> c = Control(run="r", tick=0, t=0.0, sender="launcher/main", action="stop", text="SIGINT")
    >>> stop_reason(c), stop_reason(None)
    ('stop command (SIGINT)', '')
    """
    if m is None or m.action != "stop":
        return ""
    return f"stop command ({m.text})" if m.text else "stop command"
