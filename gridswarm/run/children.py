"""The launcher's child processes: each started, watched and stopped by its own handle.

A :class:`Child` is one OS process of a run (router, recorder, plant, an agent) with its log file
under ``logs/``; it runs in its own session (so a Ctrl-C reaches the launcher only, which stops
the children in order) and, unless told otherwise, dies with the launcher. :meth:`Child.watch`
calls back as soon as it ends (a thread waiting on its pidfd), so the supervisor need not poll.
Each child finds the wall time it was started at in ``GRIDSWARM_SPAWNED_NS``
(:data:`bus.joining.SPAWNED_ENV`), for its start-up timings.

A child that is a ``gridswarm`` command (``python -m gridswarm.cli ...``) sets up its own orphan
guard as it starts (:func:`die_with_launcher`, told the launcher's pid in
:data:`PARENT_ENV`), so starting it runs no Python between fork and exec and the eight processes
of a run are spawned in a few milliseconds each; any other child (the router) gets the guard
before its exec (:func:`bus.router.die_with_parent`).

Given a fork server (``spawner``, :mod:`gridswarm.run.forkserver`), a child is forked from it
instead, with everything above kept (its handle is then a
:class:`gridswarm.run.forkserver.Forked`); where the server cannot start it, it is started
as above.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import selectors
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from bus.joining import SPAWNED_ENV
from bus.router import die_with_parent
from gridswarm.run.forkserver import Forked, ForkServer, ForkServerError

__all__ = ["PARENT_ENV", "SPAWNED_ENV", "Child", "die_with_launcher", "read_line"]

PARENT_ENV = "GRIDSWARM_DIE_WITH"
"""Environment variable holding the pid of the launcher a ``gridswarm`` child dies with."""

log = logging.getLogger(__name__)


@dataclass
class Child:
    """One child process of the swarm, started and stopped by its handle."""

    name: str
    argv: list[str]
    log_path: Path
    role: str
    dg: int | None = None
    proc: subprocess.Popen | Forked | None = None
    restarts: int = 0
    env: dict[str, str] | None = None
    dgs: tuple[int, ...] = ()
    """The DGs whose agents it hosts (an agent process; :mod:`gridswarm.run.hosting`)."""
    spawner: ForkServer | None = None
    """The fork server it is started from, if any (:mod:`gridswarm.run.forkserver`)."""

    def start(self, *, stdout_pipe: bool = False, orphan_guard: bool = True) -> None:
        """Start it in its own session, output appended to ``log_path``.

        With ``orphan_guard`` the child dies with this process (Linux), so a killed launcher
        leaves nothing running.
        """
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        logf = open(self.log_path, "ab")  # noqa: SIM115 - kept open for the child's life
        env = {**(os.environ if self.env is None else self.env),
               SPAWNED_ENV: str(time.time_ns())}  # fmt: skip
        env.pop(PARENT_ENV, None)
        try:
            if self._fork(env, logf, stdout_pipe=stdout_pipe, guard=orphan_guard):
                return
        except BaseException:
            logf.close()
            raise
        own_guard = orphan_guard and self.argv[1:3] == ["-m", "gridswarm.cli"]
        if own_guard:
            env[PARENT_ENV] = str(os.getpid())
        try:
            self.proc = subprocess.Popen(
                self.argv, stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE if stdout_pipe else logf, stderr=logf,
                start_new_session=True, env=env,
                preexec_fn=partial(die_with_parent, os.getpid())
                if orphan_guard and not own_guard else None,
            )  # fmt: skip
        finally:
            logf.close()

    def _fork(self, env: dict[str, str], logf, *, stdout_pipe: bool, guard: bool) -> bool:
        """Start it from the fork server; False (nothing started) where that cannot be."""
        if self.spawner is None or self.spawner.gone or self.spawner.broken:
            return False
        try:
            self.proc = self.spawner.spawn(self.argv, env=env, stdout=logf.fileno(),
                                           stderr=logf.fileno(), stdout_pipe=stdout_pipe,
                                           guard=guard)  # fmt: skip
        except ForkServerError as exc:
            log.info("%s: started without the fork server (%s)", self.name, exc)
            return False
        logf.close()
        return True

    def watch(self, on_exit: Callable[[Child], None]) -> None:
        """Call ``on_exit(self)`` from a daemon thread as soon as the process ends.

        The thread waits on the process's pidfd (Linux 5.3 and later), which leaves the reaping
        to :meth:`alive` and :meth:`wait`; without pidfds it does nothing (the supervisor's
        loop still sees the end, at its next turn).
        """
        proc = self.proc
        if proc is None or not hasattr(os, "pidfd_open"):
            return
        try:
            fd = proc.dup_pidfd() if isinstance(proc, Forked) else os.pidfd_open(proc.pid)
        except OSError:  # already reaped, or not allowed
            on_exit(self)
            return

        def wait() -> None:
            try:
                select.select([fd], [], [])
            finally:
                os.close(fd)
            if isinstance(proc, Forked):  # ended: its code comes from the server just after
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(5.0)
            if self.proc is proc:  # not started again meanwhile
                on_exit(self)

        threading.Thread(target=wait, name=f"watch-{self.name}", daemon=True).start()

    @property
    def alive(self) -> bool:
        """Whether it was started and has not ended."""
        return self.proc is not None and self.proc.poll() is None

    @property
    def pid(self) -> int | None:
        """Its process id (None before it was started)."""
        return self.proc.pid if self.proc is not None else None

    @property
    def returncode(self) -> int | None:
        """Its exit code (None while it runs or before it was started)."""
        return self.proc.poll() if self.proc is not None else None

    def last_line(self) -> str:
        """The last line of its log that is not part of a traceback ('' if none)."""
        try:
            lines = [ln for ln in self.log_path.read_text(errors="replace").splitlines() if ln]
        except OSError:
            return ""
        for line in reversed(lines):
            if "Traceback" not in line and not line.startswith(" "):
                return line.strip()
        return lines[-1].strip() if lines else ""

    def signal(self, sig: int) -> None:
        """Send ``sig`` if it is running."""
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(sig)

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for it to end; True if it has ended (or never started)."""
        if self.proc is None:
            return True
        try:
            self.proc.wait(timeout)
            return True
        except subprocess.TimeoutExpired:
            return False

    def stop(self, grace: float = 5.0) -> None:
        """SIGTERM, wait ``grace`` s, then SIGKILL; always reaps the process."""
        if self.proc is None:
            return
        if self.alive:
            self.signal(signal.SIGTERM)
            if not self.wait(grace):
                log.warning("%s did not stop in %.0f s; killing it", self.name, grace)
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def die_with_launcher() -> None:
    """In a ``gridswarm`` child started with the orphan guard: die with the launcher.

    Reads (and removes, so that no grandchild inherits it) :data:`PARENT_ENV`; asks Linux for
    SIGTERM when the parent dies, then checks that the parent is still the launcher: if the
    launcher died before the request, this process ends as the guard would have ended it.
    Does nothing without the variable.
    """
    parent = os.environ.pop(PARENT_ENV, "")
    if not parent.isdigit():
        return
    die_with_parent()
    if os.getppid() != int(parent):
        log.warning("the launcher (pid %s) is gone: ending", parent)
        os.kill(os.getpid(), signal.SIGTERM)


def read_line(proc: subprocess.Popen | Forked | None, timeout: float) -> str:
    """One line of a child's stdout within ``timeout`` s ('' if none, or no stdout pipe)."""
    if proc is None or proc.stdout is None:
        return ""
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        if not sel.select(timeout):
            return ""
        return proc.stdout.readline().decode(errors="replace")
