"""Signals of our processes: SIGTERM and SIGHUP stop a process the way Ctrl-C does."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

__all__ = ["Terminated", "exit_code", "sigterm_as_interrupt"]


class Terminated(KeyboardInterrupt):
    """A stop by a signal other than SIGINT (SIGTERM, SIGHUP), raised like Ctrl-C.

    ``signum`` is the signal's number: the process ends with exit code ``128 + signum``, as a
    shell reports a process killed by it (143 for SIGTERM).
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def exit_code(stop: KeyboardInterrupt) -> int:
    """The exit code of a process stopped by ``stop``: 143 for SIGTERM, 130 for Ctrl-C.

    >>> exit_code(Terminated(signal.SIGTERM)), exit_code(KeyboardInterrupt())
    (143, 130)
    """
    return 128 + (stop.signum if isinstance(stop, Terminated) else signal.SIGINT)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM (and SIGHUP) raise :class:`Terminated`, a KeyboardInterrupt.

    So a process stopped by its launcher (SIGTERM), or whose terminal went away (SIGHUP),
    unwinds its ``with`` blocks and closes its session and files as on Ctrl-C. The old handlers
    are restored on exit. Only the main thread may set signal handlers: elsewhere this does
    nothing.

    Examples
    --------
    >>> with sigterm_as_interrupt():
    ...     signal.getsignal(signal.SIGTERM) is _raise_interrupt
    True
    >>> signal.getsignal(signal.SIGTERM) is _raise_interrupt
    False
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    signals = [signal.SIGTERM, *([signal.SIGHUP] if hasattr(signal, "SIGHUP") else [])]
    old = {sig: signal.signal(sig, _raise_interrupt) for sig in signals}
    try:
        yield
    finally:  # None: the handler was not set from Python; the default is then restored
        for sig, handler in old.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)


def _raise_interrupt(signum: int, _frame: object) -> None:
    raise Terminated(signum)
