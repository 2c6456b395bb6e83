"""Joining a run: what every process of a run does first, on top of a session.

:func:`join_run` opens the process's session to the run's router (:func:`bus.session.open_session`),
sends its log records to the bus as well (:func:`bus.buslog.log_to_bus`) and fetches its
section of ``gs/<run>/control/config`` (a :class:`RunConfig`, extended by each process);
:func:`add_join_arguments` adds the flags that say how (``--run``, ``--connect``,
``--bus-mode``); :data:`SPAWNED_ENV` is the child environment the launcher sets. The transport
(:mod:`bus.session`) knows nothing of runs.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time
from collections.abc import Callable, Iterator
from typing import Literal

import msgspec
import zenoh

from bus import keys
from bus.buslog import LogFilter, log_to_bus
from bus.session import DEFAULT_MODE, Mode, fetch_json, open_session

__all__ = ["SPAWNED_ENV", "ConfigFetch", "RunConfig", "add_join_arguments", "fetch_config",
           "join_run", "since_spawned"]

SPAWNED_ENV = "GRIDSWARM_SPAWNED_NS"
"""The environment variable in which the launcher gives each child the wall time (ns since the
epoch) it was started at, so the child can log how long its start-up took."""


ConfigFetch = Callable[[zenoh.Session, str, float], dict[str, object]]
"""How a joining process gets the run's config: ``fetch(session, run, timeout)``."""


def since_spawned() -> float:
    """Wall seconds since the launcher started this process (:data:`SPAWNED_ENV`; 0 if not
    started by one)."""
    spawned = os.environ.get(SPAWNED_ENV, "")
    return (time.time_ns() - int(spawned)) / 1e9 if spawned.isdigit() else 0.0


class RunConfig(msgspec.Struct, frozen=True, kw_only=True):
    """What every process of a run finds in its section of ``gs/<run>/control/config``.

    Each process's own configuration (the plant's, an agent's) extends it.

    Attributes
    ----------
    run : str
        Run id.
    mode : {"lockstep", "realtime"}
        Time mode.
    n_ticks : int
        Control periods after islanding: set points are computed for ticks 0 .. n_ticks - 1,
        states published for ticks 0 .. n_ticks.
    deadline_s : float
        Lockstep: wall-clock seconds a process waits for a live sender's message of a tick
        (default 1 s; the plant waits for set points, an agent for its in-neighbours).
    """

    run: str
    mode: Literal["lockstep", "realtime"] = "lockstep"
    n_ticks: int
    deadline_s: float = 1.0


@contextlib.contextmanager
def join_run(
    run: str, connect: str, mode: Mode | None, role: str, ident: str, *, timeout: float = 15.0,
    log_filter: LogFilter | None = None, fetch: ConfigFetch | None = None,
) -> Iterator[tuple[zenoh.Session, dict[str, object]]]:
    """Join run ``run`` as process ``role/ident``: its session and the launcher's config.

    Opens a session to the router at ``connect`` (``mode`` default :data:`DEFAULT_MODE`), sends
    the process's log records to the bus as well (:func:`bus.buslog.log_to_bus`) and fetches
    ``gs/<run>/control/config`` (:func:`fetch_json`, for ``timeout`` s); both are closed when
    the ``with`` block ends. ``log_filter`` picks the records that go to the bus (default all);
    ``fetch(session, timeout)`` gets the config instead (a process hosting several members asks
    once for all of them).
    """
    keys.check_run(run)
    with (open_session(connect, mode=mode or DEFAULT_MODE) as session,
          log_to_bus(session, run, role, ident, log_filter=log_filter)):  # fmt: skip
        yield session, (fetch or fetch_config)(session, run, timeout)


def fetch_config(session: zenoh.Session, run: str, timeout: float) -> dict[str, object]:
    """The launcher's ``gs/<run>/control/config``, asked for ``timeout`` s on ``session``."""
    return fetch_json(session, keys.config(run), timeout, hint="is the launcher up?")


def add_join_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--run``, ``--connect`` and ``--bus-mode``: how a process of a run joins its router.

    >>> p = argparse.ArgumentParser()
    >>> add_join_arguments(p)
    >>> vars(p.parse_args(["--run", "r1", "--connect", "tcp/127.0.0.1:7447"]))
    {'run': 'r1', 'connect': 'tcp/127.0.0.1:7447', 'bus_mode': None}
    """
    parser.add_argument("--run", required=True, help="run id")
    parser.add_argument("--connect", required=True,
                        help="router endpoint, e.g. tcp/127.0.0.1:7447")  # fmt: skip
    parser.add_argument("--bus-mode", choices=("peer", "client"), default=None,
                        help="join the router as a peer (direct links) or a client")  # fmt: skip
