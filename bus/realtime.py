"""Realtime scheduling of a process's loop: a real-time priority where permitted, exact wake-ups.

A realtime run (``--mode realtime``) keeps its own schedule: the plant starts tick k at
``t_start + k ts`` of wall time and an agent answers each state as it comes. On a loaded
machine what spoils that is the scheduler: a woken thread waits for a core behind everyone
else's, and ``time.sleep`` wakes up to a time slice late. So:

- :func:`elevate` puts every thread of the process (the loop and Zenoh's own, which deliver
  the samples) under ``SCHED_FIFO`` at a low real-time priority (:data:`PRIORITY`), and pins
  it to ``cpus`` when given. Where that is not permitted (no ``CAP_SYS_NICE``, a container
  that forbids it, another OS) it says so in one log line and the run goes on as it is. The
  kernel's real-time throttling (``sched_rt_runtime_us``, 95% by default) still bounds what a
  runaway real-time thread could take from the others.
- :func:`ordinary` puts the calling thread back under ``SCHED_OTHER`` (and lowers it by a nice
  value): a process elevated for its receiving side (the recorder's) keeps its writing thread
  at an ordinary priority this way, so that file writing never competes with the loops.
- :func:`sleep_until` sleeps to :data:`SPIN_S` before the deadline and spins the rest on the
  monotonic performance counter, so a tick starts within microseconds of its time when the
  thread has a core.

Lockstep runs use neither: their clock is the plant's, and a real-time priority would only
take cores from the machine's other work.

Examples
--------
>>> import time
>>> t = time.perf_counter() + 0.002
>>> sleep_until(t) >= 0.0 and time.perf_counter() >= t
True
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Iterable

__all__ = ["NO_FIFO_ENV", "PRIORITY", "SPIN_S", "elevate", "ordinary", "sleep_until"]

log = logging.getLogger(__name__)

PRIORITY = 10
"""``SCHED_FIFO`` priority of a realtime run's processes (1-99; low: above every ordinary
process, below the kernel's own real-time threads)."""

NO_FIFO_ENV = "GRIDSWARM_NO_FIFO"
"""Set (to anything) in a realtime run's environment: no ``SCHED_FIFO`` (ordinary scheduling)."""

SPIN_S = 300e-6
"""The last part of a wait spent spinning instead of sleeping [s] (a sleep's wake-up is late by
up to a time slice on a loaded machine; a spin of this length costs under a sixth of a core at
500 Hz)."""


def elevate(label: str, cpus: Iterable[int] | None = None, priority: int = PRIORITY) -> str:
    """Give every thread of this process ``SCHED_FIFO`` at ``priority`` (and ``cpus``).

    Threads started later inherit the policy from the one that starts them. Returns what was
    done, in words; what could not be done is logged once (a warning) and is no error.

    Parameters
    ----------
    label : str
        Who asks (the log line's subject), e.g. ``"plant"``, ``"agent 3"``.
    cpus : iterable of int, optional
        Pin the process to these CPUs (default: leave the affinity as it is).
    priority : int
        The real-time priority.
    """
    done: list[str] = []
    missing: list[str] = []
    if os.environ.get(NO_FIFO_ENV):
        log.info("%s: realtime without SCHED_FIFO (%s is set)", label, NO_FIFO_ENV)
        return "no real-time scheduling"
    setsched = getattr(os, "sched_setscheduler", None)
    fifo = getattr(os, "SCHED_FIFO", None)
    if setsched is None or fifo is None:
        missing.append("SCHED_FIFO (not on this OS)")
    else:
        refused = 0
        tids = _threads()
        for tid in tids:
            try:
                setsched(tid, fifo, os.sched_param(priority))
            except (PermissionError, ProcessLookupError, OSError):
                refused += 1
        if refused == len(tids):
            missing.append("SCHED_FIFO (not permitted)")
        else:
            done.append(f"SCHED_FIFO {priority} on {len(tids) - refused} threads")
    if cpus is not None:
        want = set(cpus)
        try:
            for tid in _threads():
                os.sched_setaffinity(tid, want)
            done.append(f"CPUs {sorted(want)}")
        except (AttributeError, OSError) as exc:
            missing.append(f"CPU affinity {sorted(want)} ({exc.__class__.__name__})")
    text = ", ".join(done) or "no real-time scheduling"
    if missing:
        log.warning("%s: realtime without %s; ticks may start late on a busy machine",
                    label, " and ".join(missing))
    else:
        log.info("%s: realtime with %s", label, text)
    return text


def ordinary(label: str, nice: int = 0) -> None:
    """Put the calling thread (only it) back under ``SCHED_OTHER``, then lower it by ``nice``.

    Threads it starts later inherit that. What is not permitted is logged (INFO) and no error.

    Parameters
    ----------
    label : str
        Who asks (the log line's subject), e.g. ``"recorder's writer"``.
    nice : int
        How much to lower the thread's priority (0: keep; on Linux a thread's own).
    """
    setsched = getattr(os, "sched_setscheduler", None)
    other = getattr(os, "SCHED_OTHER", None)
    if setsched is not None and other is not None:
        try:
            setsched(threading.get_native_id(), other, os.sched_param(0))
        except OSError as exc:
            log.info("%s: could not return to SCHED_OTHER (%s)", label, exc)
    if nice > 0:
        try:
            os.nice(nice)
        except OSError as exc:  # not allowed here: go on at the normal priority
            log.info("%s: could not lower the priority (%s)", label, exc)


def sleep_until(target: float, spin: float = SPIN_S) -> float:
    """Wait until ``time.perf_counter()`` reaches ``target``; return the lateness [s] (>= 0).

    Sleeps until ``spin`` seconds before it, then spins (a sleep alone wakes late by up to a
    time slice). Returns at once when ``target`` has passed.
    """
    left = target - time.perf_counter()
    if left > spin:
        time.sleep(left - spin)
    now = time.perf_counter()
    while now < target:
        now = time.perf_counter()
    return now - target


def _threads() -> list[int]:
    """The thread ids of this process (Linux: ``/proc/self/task``; elsewhere: this one)."""
    try:
        return sorted(int(t) for t in os.listdir("/proc/self/task"))
    except OSError:
        return [0]
