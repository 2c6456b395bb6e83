"""A process's log records on the bus: each one also published as a :class:`bus.messages.Log`.

:func:`log_to_bus` puts a handler on the root logger for as long as a session is open; every
record that passes the process's log level (``-v`` on the command line) goes to
``gs/<run>/log/<role>/<id>`` (:func:`bus.keys.log`), where the recorder files it on a channel of
its own with the ``foxglove.Log`` schema, beside the plots, and the ``.rrd`` shows it as a text
log. A record logged while one is being published (Zenoh logging about the put itself) is left
out rather than published in a loop; a put that fails is counted, never raised. The publisher
drops rather than waits when the bus is congested (``CongestionControl.DROP``): a log record
must never hold up a process, least of all one shutting down with its router gone. Records go
to other processes only, never to the process's own subscribers: the recorder's own records are
therefore not in its recording (they are in its log file).

Examples
--------
>>> record = logging.LogRecord("agents.process", logging.WARNING, "/x/process.py", 42,
...                            "late by %d ticks", (3,), None)
>>> m = to_message(record, run="r1", sender="agent/dg3", now=lambda: (7, 0.0035))
>>> m.level, m.message, m.name, m.line, m.tick
(3, 'late by 3 ticks', 'agents.process', 42, 7)
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable, Iterator

import zenoh

from bus import keys
from bus import messages as bm

__all__ = ["BusLogHandler", "LogFilter", "log_to_bus", "to_message"]

Clock = Callable[[], tuple[int, float]]
"""Returns the process's current ``(tick, t)``; processes without a clock give none."""

LogFilter = Callable[[logging.LogRecord], bool]
"""Whether a log record goes to the bus (a process hosting several members gives each its own
records: :mod:`agents.host`)."""


def to_message(record: logging.LogRecord, *, run: str, sender: str,
               now: Clock | None = None) -> bm.Log:
    """The :class:`~bus.messages.Log` message of one log record."""
    tick, t = now() if now is not None else (0, 0.0)
    ns = int(record.created * 1e9)
    return bm.Log(
        run=run, tick=max(int(tick), 0), t=max(float(t), 0.0), sender=sender,
        timestamp=bm.LogTime(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000),
        level=_LEVELS.get(record.levelno, 5 if record.levelno > logging.ERROR else 1),
        message=record.getMessage(), name=record.name, file=record.pathname or "",
        line=max(int(record.lineno or 0), 0),
    )  # fmt: skip


class BusLogHandler(logging.Handler):
    """Publish every record it handles on ``gs/<run>/log/<role>/<id>`` (see the module)."""

    def __init__(self, publisher: zenoh.Publisher, run: str, member: keys.Member,
                 now: Clock | None = None) -> None:  # fmt: skip
        super().__init__()
        self._pub = publisher
        self._run = run
        self._sender = str(member)
        self._now = now
        self._busy = threading.local()
        self.failed = 0

    def emit(self, record: logging.LogRecord) -> None:
        if getattr(self._busy, "on", False):
            return
        self._busy.on = True
        try:
            msg = to_message(record, run=self._run, sender=self._sender, now=self._now)
            self._pub.put(bm.encode(msg))
        except Exception:  # a closed session, a message that does not fit: never raise
            self.failed += 1
        finally:
            self._busy.on = False


@contextlib.contextmanager
def log_to_bus(session: zenoh.Session, run: str, role: str, ident: str,
               now: Clock | None = None, *, log_filter: LogFilter | None = None
               ) -> Iterator[BusLogHandler]:  # fmt: skip
    """Publish the process's log records while the ``with`` block runs (see the module); with
    ``log_filter``, only those it passes."""
    from bus.session import publisher

    member = keys.Member(role, ident)
    # remote only: the recorder subscribes to the whole run on a queue only its main thread
    # empties; its own records in that queue made it wait on itself when the queue was full
    # (seen: a recorder that logged "fell behind" hung), so a recorder's records stay out of
    # its recording (they are in its log file)
    with publisher(session, keys.log(run, role, ident), block=False, remote_only=True) as pub:
        handler = BusLogHandler(pub, run, member, now)
        if log_filter is not None:
            handler.addFilter(log_filter)
        root = logging.getLogger()
        root.addHandler(handler)
        try:
            yield handler
        finally:
            root.removeHandler(handler)


_LEVELS = {logging.DEBUG: 1, logging.INFO: 2, logging.WARNING: 3, logging.ERROR: 4,
           logging.CRITICAL: 5}  # fmt: skip
