"""Signals of our processes: SIGTERM and SIGHUP stop a process the way Ctrl-C does."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

__all__ = ["sigterm_as_interrupt"]


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM (and SIGHUP) raise KeyboardInterrupt like SIGINT does.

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


def _raise_interrupt(*_: object) -> None:
    raise KeyboardInterrupt
