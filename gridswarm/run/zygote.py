"""The fork server's own process: ``python -m gridswarm.run.zygote FD LAUNCHER_PID PAD``.

A run's launcher starts it first (:class:`gridswarm.run.forkserver.ForkServer`), before it loads
the scenario. It imports what the run's children import (:data:`PRELOAD`: Zenoh, numpy, scipy,
msgspec, the router, the plant, the agents, the recorder and its MCAP writer), one module at a
time while it answers requests, and on each request forks: the child takes the request's log
file and environment, its own session, a command line in ``ps`` as if it had been started with
``argv`` (written over this process's padded argument area, :func:`set_title`), and then runs
``argv``'s module's ``main`` as ``python -m`` would, exiting the way an interpreter does (its
threads joined, its ``atexit`` handlers run) but without freeing every module one by one
(:func:`exit_now`). Each child opens its own Zenoh session after the
fork, so no Zenoh runtime crosses a fork.

Guarantees, and how:

- **Nothing but the main thread at a fork.** Zenoh, numpy (one BLAS thread), scipy and msgspec
  start no thread on import (rerun does, so it is not preloaded: the recorder imports it when it
  writes ``run.rrd``). The thread count is checked before every fork; a server with a second
  thread refuses, and the launcher starts that child the ordinary way.
- **Dies with the launcher.** It asks Linux for SIGKILL when the launcher's main thread (which
  started it) ends, then checks that the launcher is still its parent; and it ends when its
  socket to the launcher reads end-of-file, which only the launcher's end can cause (that end
  is not inherited by any process). Each child asks for SIGTERM when this single-threaded
  process ends (the same signal a child got when the launcher ended before), then checks it,
  so the chain launcher -> fork server -> child holds whatever thread of the launcher asked.
- **Exit codes known.** It waits for each child (through a pidfd each) and sends the launcher
  the code (``os.waitstatus_to_exitcode``: negative for a signal, as :mod:`subprocess` says).

The protocol (one datagram each way on a ``SOCK_SEQPACKET`` pair, JSON):

- launcher -> server: ``{"id", "argv", "env", "cwd", "guard", "deadline"}`` with three file
  descriptors (the child's stdin, stdout, stderr); a request is refused once past its deadline
  (wall time), after which the launcher no longer waits for it;
- server -> launcher: ``{"id", "pid"}`` with the child's pidfd, or ``{"id", "refused": why}``,
  and later ``{"id", "code"}`` when the child has ended.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import gc
import importlib
import json
import os
import select
import signal
import socket
import sys
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from typing import NoReturn

__all__ = ["MODULES", "PRELOAD", "Job", "exit_now", "main", "needs", "serve", "set_title",
           "thread_count"]

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: one BLAS thread (see cli)

MODULES = ("gridswarm.cli", "bus.router")
"""The ``python -m`` modules the server runs (each has ``main(argv) -> int``)."""

PRELOAD = (
    "bus.router", "gridswarm.cli", "bus.joining", "gridswarm.recording.recorder",
    "gridswarm.recording.mcap.writer", "agents.process", "agents.host", "plant.server",
    "plant.model", "plant.envelope", "gridswarm.recording.mcap.reader",
    "gridswarm.experiment.events",
)  # fmt: skip
"""What the server imports when idle, in this order (the router's first, the plant's scipy
last: the launcher starts the plant last)."""

_NEEDS = {
    "router": ("bus.router",),
    "agent": ("agents.process", "agents.host"),
    "plant": ("plant.server", "plant.model", "plant.envelope"),
    "recorder": ("gridswarm.recording.recorder", "gridswarm.recording.mcap.writer"),
}
"""The modules each kind of child is forked with (forked without, it would import them itself
while the server imports them too, on the same cores)."""

_PR_SET_PDEATHSIG = 1


def needs(argv: list[str]) -> tuple[str, ...]:
    """The preloaded modules a child of ``argv`` waits for (() for one not known).

    >>> needs(["python", "-m", "gridswarm.cli", "-v", "agent", "--dg", "1"])
    ('agents.process', 'agents.host')
    >>> needs(["python", "-m", "bus.router", "--listen", "tcp/127.0.0.1:0"])
    ('bus.router',)
    """
    if argv[2:3] == ["bus.router"]:
        return _NEEDS["router"]
    role = next((a for a in argv[3:] if not a.startswith("-")), "")
    return _NEEDS.get(role, ())


def thread_count() -> int:
    """Threads of this process (Linux: /proc/self/task)."""
    return len(os.listdir("/proc/self/task"))


def set_title(words: list[str]) -> bool:
    """Make this process's command line (``/proc/self/cmdline``, what ``ps`` shows) ``words``.

    Writes them, NUL-separated and NUL-padded, over the argument area the process was started
    with (found in ``/proc/self/stat``), so it must be long enough: the launcher starts the
    server with a long padding argument. Returns False (nothing written) where it is not.
    """
    try:
        with open("/proc/self/stat", "rb") as f:
            stat = f.read()
        fields = stat[stat.rindex(b")") + 2 :].split()
        start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end (fields 48, 49)
    except (OSError, ValueError, IndexError):
        return False
    data = b"\0".join(os.fsencode(w) for w in words) + b"\0"
    if not start or len(data) > end - start:
        return False
    ctypes.memmove(start, data.ljust(end - start, b"\0"), end - start)
    return True


def _pdeathsig(sig: int) -> None:
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)


@dataclass
class Job:
    """What a forked child runs: ``argv``'s module's ``main`` (``python -m`` without the exec)."""

    argv: list[str]

    def run(self) -> int:
        """Run it; return its exit code (a traceback on stderr and 1 for an uncaught error)."""
        module, args = self.argv[2], self.argv[3:]
        try:
            mod = importlib.import_module(module)
            sys.argv = [getattr(mod, "__file__", None) or module, *args]
            return _code(mod.main(args))
        except SystemExit as stop:
            return _code(stop.code)
        except KeyboardInterrupt:
            return 128 + signal.SIGINT
        except BaseException:  # what an interpreter does with an uncaught error
            traceback.print_exc()
            return 1


def _code(value: object) -> int:
    if value is None:
        return 0
    if isinstance(value, int):
        return value
    print(value, file=sys.stderr)
    return 1


@dataclass
class _State:
    sock: socket.socket
    pending: deque = field(default_factory=deque)  # (request, [fds])
    children: dict[int, tuple[int, int]] = field(default_factory=dict)  # pidfd -> id, pid
    to_load: deque = field(default_factory=lambda: deque(PRELOAD))
    tried: set[str] = field(default_factory=set)


def serve(sock: socket.socket) -> Job | None:
    """The server's loop; returns None in the server when the launcher has gone, and the
    :class:`Job` to run in a child it forked."""
    st = _State(sock)
    while True:
        timeout = 0.0 if st.to_load else None
        watched: list[int] = [sock.fileno(), *st.children]
        ready, _, _ = select.select(watched, [], [], timeout)
        for fd in [fd for fd in ready if fd in st.children]:
            _reap(st, fd)
        if sock.fileno() in ready:
            data, fds, _, _ = socket.recv_fds(sock, 1 << 20, 3)
            if not data:
                return None  # the launcher's end is closed: it has ended
            st.pending.append((json.loads(data), fds))
        while st.pending:
            req, fds = st.pending.popleft()
            for name in needs(req["argv"]):  # first what this child needs (it waits for it)
                _load(st, name)
            job = _fork(st, req, fds)
            if job is not None:
                return job
        if not ready and st.to_load:
            _load(st, st.to_load[0])


def _load(st: _State, name: str) -> None:
    if name in st.tried:
        return
    st.tried.add(name)
    with contextlib.suppress(ValueError):
        st.to_load.remove(name)
    try:
        importlib.import_module(name)
    except Exception as exc:  # the child imports it again and says why
        print(f"fork server: {name} not preloaded: {exc}", file=sys.stderr, flush=True)
    if thread_count() > 1:  # no fork from here on (each request is refused, saying why)
        st.to_load.clear()


def _reap(st: _State, fd: int) -> None:
    ident, pid = st.children.pop(fd)
    _, status = os.waitpid(pid, 0)
    os.close(fd)
    _send(st.sock, {"id": ident, "code": os.waitstatus_to_exitcode(status)})


def _send(sock: socket.socket, msg: dict, fds: list[int] | None = None) -> None:
    with contextlib.suppress(OSError):  # the launcher has gone: the loop sees it next
        socket.send_fds(sock, [json.dumps(msg).encode()], fds or [])


def _fork(st: _State, req: dict, fds: list[int]) -> Job | None:
    ident = req["id"]
    refused = ""
    if (threads := thread_count()) > 1:
        refused = f"the fork server has {threads} threads"
    elif time.time() > req["deadline"]:  # the launcher has stopped waiting for this reply
        refused = "its request came too late"
    if refused:
        _close(fds)
        _send(st.sock, {"id": ident, "refused": refused})
        return None
    me = os.getpid()
    gc.freeze()  # what the server holds stays out of the children's collections (no copies)
    pid = os.fork()
    if pid == 0:
        _become(st, req, fds, me)
        return Job(list(req["argv"]))
    _close(fds)
    try:
        pidfd = os.pidfd_open(pid)
    except OSError as exc:  # cannot watch it: it must not run unwatched
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        _send(st.sock, {"id": ident, "refused": f"no pidfd for the child: {exc}"})
        return None
    st.children[pidfd] = (ident, pid)
    _send(st.sock, {"id": ident, "pid": pid}, [pidfd])
    return None


def _become(st: _State, req: dict, fds: list[int], server: int) -> None:
    """In the forked child: its guard, session, files, environment and command line."""
    if req.get("guard", True):
        _pdeathsig(signal.SIGTERM)
        if os.getppid() != server:  # the server ended before the request: end as it would
            os.kill(os.getpid(), signal.SIGTERM)
    os.setsid()
    st.sock.close()
    _close([*st.children, *(fd for _, more in st.pending for fd in more)])
    for target, fd in enumerate(fds):
        os.dup2(fd, target)
    _close([fd for fd in fds if fd > 2])
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.environ.clear()
    os.environ.update(req["env"])
    os.chdir(req["cwd"])
    set_title(req["argv"])


def _close(fds) -> None:
    for fd in fds:
        with contextlib.suppress(OSError):
            os.close(fd)


def main(argv: list[str]) -> int:
    """``FD LAUNCHER_PID [PAD]``: serve on the socket ``FD`` for the launcher ``LAUNCHER_PID``."""
    fd, launcher = int(argv[0]), int(argv[1])
    _pdeathsig(signal.SIGKILL)
    if os.getppid() != launcher:  # it ended before the request
        return 1
    set_title([sys.executable, "-m", "gridswarm.run.zygote", f"(launcher {launcher})"])
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the launcher's to handle
    job = serve(socket.socket(fileno=fd))
    if job is None:  # the launcher has gone: nothing here to finish
        os._exit(0)
    exit_now(job.run())


def exit_now(code: int) -> NoReturn:
    """End this process as an interpreter ends, less the teardown of its modules.

    Its non-daemon threads are joined and its ``atexit`` handlers run (so its log is flushed),
    as at any interpreter's exit; what is skipped is freeing every object one module at a time,
    which in a forked child writes to (and so copies) every page it shares with the server:
    seconds on a loaded machine, at the end of the run, where people wait. For a process whose
    files and sessions are all closed.
    """
    with contextlib.suppress(Exception):
        threading._shutdown()  # type: ignore[attr-defined]  # what Py_Finalize does first
    with contextlib.suppress(Exception):
        atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
