"""Where a sweep's runs go: this process, a local Dask cluster of warm workers, or a scheduler.

A local cluster costs this process the import of ``distributed``, the start of its scheduler and
workers and their close; on a 2-core machine that is about a second, and two workers give at most
the machine's parallel speed-up (under 2x). So, unless told where (``--jobs``, ``--scheduler``, or
the ``swarm`` engine, whose runs go to a cluster as before), a sweep times its first run here and
keeps going here when the rest would take less than a cluster saves (:func:`worth_a_cluster`);
otherwise it starts the cluster in a thread and goes on running here until the workers are up.

The local workers are forked from this process (``multiprocessing-method = fork`` where the
platform has it), which has imported the engine to read the study: they start warm, with nothing
to import (measured on 2 cores at load averages 12-15: a 2-worker cluster up in 0.6-3.8 s
against 19-26 s spawned and 16-17 s from a forkserver, closed in 0.1-0.5 s against 4.4-5.3 s
spawned). They ignore SIGINT (set as they are forked): Ctrl-C is the client's to handle, which
cancels and closes them.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
from collections.abc import Iterator

from gridswarm.exceptions import LaunchError

__all__ = [
    "CLUSTER_COST_S",
    "WORKER_CONFIG",
    "BackgroundCluster",
    "client_for",
    "n_workers",
    "worth_a_cluster",
]

log = logging.getLogger(__name__)

CLUSTER_COST_S = 1.0
"""What a local cluster costs this process (import of ``distributed``, start of the scheduler
and of forked workers, close): an estimate from issue 19's figures on an idle 2-core machine
(import 0.6 s; start 0.76 s and close 0.44 s with spawned workers, which forked ones cut)."""
EFFICIENCY = 0.8
"""Share of one core per worker a run gets in a local cluster (an estimate: two Dask workers
gave 1.4-1.6x one process on 2 cores in issue 19; ``bench/sweep.py``'s ceiling row measures
what the machine allows at the moment)."""
START_TIMEOUT_S = 60.0
"""Longest wait for a local cluster to start (or to finish starting, to be closed)."""
CLOSE_TIMEOUT_S = 10.0
"""Longest wait for the client and the local cluster to close."""

WORKER_CONFIG: dict[str, object] = {
    # a worker's event loop thread takes the GIL from the run's thread each time it wakes (and,
    # on a loaded machine, may be descheduled holding it): its profiler (every 10 ms), its
    # health tick (20 ms), its memory monitor (100 ms) and its system monitor (500 ms) wake it
    # far more often than a sweep needs
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.tick.limit": "30s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.admin.system-monitor.gil.enabled": False,
}
"""Dask configuration of the local cluster's workers (and of its scheduler, in this process)."""

_quiet_children = threading.Event()  # set: a child forked now ignores SIGINT


def _ignore_sigint_in_child() -> None:
    if _quiet_children.is_set():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_ignore_sigint_in_child)


def worth_a_cluster(rest_s: float, workers: int) -> bool:
    """Whether ``rest_s`` seconds of runs (as timed here) go faster on ``workers`` local workers
    than here, counting what the cluster costs (:data:`CLUSTER_COST_S`).

    >>> worth_a_cluster(1.0, 2), worth_a_cluster(20.0, 2), worth_a_cluster(20.0, 1)
    (False, True, False)
    """
    saved = rest_s * (1.0 - 1.0 / max(EFFICIENCY * workers, 1.0))
    return saved > CLUSTER_COST_S


def n_workers(jobs: int | None, engine: str, n_todo: int, *, force: bool = False) -> int:
    """Local worker processes for ``n_todo`` runs: ``jobs`` (default one per core; 1 for the
    swarm engine), at most one per core unless ``force`` (said in a warning), and never more
    than the runs.

    >>> n_workers(None, "simulate", 1), n_workers(3, "simulate", 10, force=True)
    (1, 3)
    """
    n = jobs or (1 if engine == "swarm" else cores())
    if n > cores() and not force:
        log.warning("--jobs %d: capped at %d, the cores here (--force starts %d)", n, cores(), n)
        n = cores()
    return max(1, min(n, n_todo))


def cores() -> int:
    """The cores this process may run on."""
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return n or 1


@contextlib.contextmanager
def client_for(scheduler: str | None, workers: int) -> Iterator:
    """A Dask client of ``scheduler`` (an address) or of a local cluster of ``workers``."""
    with contextlib.ExitStack() as stack:
        if scheduler is not None:
            from dask.distributed import Client

            try:
                client = stack.enter_context(Client(scheduler, timeout="20s"))
            except (OSError, TimeoutError, ValueError) as exc:
                why = " ".join(str(exc).split()) or type(exc).__name__
                raise LaunchError(f"--scheduler {scheduler}: cannot connect: {why}") from None
            yield client
            return
        starting = stack.enter_context(BackgroundCluster(workers))
        yield starting.client(START_TIMEOUT_S)


class BackgroundCluster:
    """A local cluster of ``workers`` forked workers, started in a thread; closed on exit.

    ``ready()`` says whether it is up; ``client(timeout)`` waits for it (bounded) and returns
    its client, or raises :class:`~gridswarm.exceptions.LaunchError` naming why it did not
    start. Leaving the ``with`` block closes what started, whenever that was.
    """

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._done = threading.Event()
        self._client = None
        self._cluster = None
        self._error: BaseException | None = None
        self._closing = False
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._start, name="sweep-cluster", daemon=True)

    def __enter__(self) -> BackgroundCluster:
        _quiet_children.set()
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        try:
            self._thread.join(START_TIMEOUT_S)
            with self._lock:
                self._closing = True  # a start that outlived the wait closes what it made
                client, cluster = self._client, self._cluster
            _close(client, cluster)
        finally:
            _quiet_children.clear()

    def ready(self) -> bool:
        """Whether the cluster is up (or failed to start: :meth:`client` says why)."""
        return self._done.is_set()

    def client(self, timeout: float):
        """The cluster's client, once it is up (at most ``timeout`` s from now)."""
        if not self._done.wait(timeout):
            raise LaunchError(f"the local Dask cluster did not start within {timeout:g} s")
        if self._error is not None or self._client is None:
            why = " ".join(str(self._error).split()) or type(self._error).__name__
            raise LaunchError(f"the local Dask cluster did not start: {why}")
        return self._client

    def _start(self) -> None:
        try:
            client, cluster = _start_local(self.workers)
            with self._lock:
                late = self._closing
                if not late:
                    self._client, self._cluster = client, cluster
            if late:
                _close(client, cluster)
        except BaseException as exc:  # said by client(); the thread must not die silently
            self._error = exc
        finally:
            self._done.set()


def _start_local(workers: int):
    import dask
    from dask.distributed import Client, LocalCluster

    import gridswarm.experiment.engine  # noqa: F401  (imported before the workers fork: warm)

    level = logging.getLogger().getEffectiveLevel()
    logging.getLogger("distributed").setLevel(max(logging.WARNING, level))  # INFO: not the user's
    # the worker processes' warnings (a task cancelled as the cluster closes) neither, but -vv
    quiet = level if level <= logging.DEBUG else logging.ERROR
    config: dict[str, object] = dict(WORKER_CONFIG)
    if hasattr(os, "fork"):
        config["distributed.worker.multiprocessing-method"] = "fork"
    with dask.config.set(config):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=":0", silence_logs=quiet)
        try:
            client = Client(cluster)
        except BaseException:
            cluster.close(timeout=CLOSE_TIMEOUT_S)
            raise
    return client, cluster


def _close(client, cluster) -> None:
    if client is not None:
        with contextlib.suppress(Exception):
            client.close(timeout=CLOSE_TIMEOUT_S)
    if cluster is not None:
        with contextlib.suppress(Exception):
            cluster.close(timeout=CLOSE_TIMEOUT_S)
