"""The launcher's fork server: children forked from a process that has imported what they need.

Every child of a run is a fresh ``python -m gridswarm.cli <role>`` (or ``python -m bus.router``)
that spends most of its start-up importing Python, numpy, scipy and Zenoh; eight of them do it
at once on the same cores. :class:`ForkServer` starts one process early
(:mod:`gridswarm.run.zygote`, see there for how it keeps every guarantee) that imports all of
that once while the launcher loads the scenario, and forks each child from it on request: the
children are still one OS process each, with their own log, session (process group), pidfd,
environment and Zenoh session, and show in ``ps`` with the command line they would have had.

A child forked by it is a :class:`Forked`, the part of :class:`subprocess.Popen` that
:class:`gridswarm.run.children.Child` uses (``pid``, ``stdout``, ``returncode``, ``poll``,
``wait``, ``send_signal``, ``kill``), signalled through its pidfd (so never another process that
took its pid) and told its exit code by the server, which is its parent.

Where it cannot be used the launcher starts children with :class:`subprocess.Popen` as before,
and says why once at ``-v``: not Linux or no pidfds (Linux before 5.3), a launcher not on its
main thread, ``GRIDSWARM_FORK_SERVER=0`` in the environment, a server that has ended, or one
that refuses (a thread in it: nothing is forked from a process with threads).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import IO

__all__ = ["DISABLE_ENV", "ForkServer", "ForkServerError", "Forked", "fork_server"]

log = logging.getLogger(__name__)

DISABLE_ENV = "GRIDSWARM_FORK_SERVER"
"""Set to ``0`` to start every child with :class:`subprocess.Popen` (no fork server)."""

UNKNOWN_CODE = 255
"""The exit code of a forked child whose server ended before it could say the real one."""

_PAD = 4096  # bytes of command line a forked child can show (its argv, NUL-separated)
_REPLY_S = 60.0  # a request not served in this long is refused (the launcher's start timeout)
_LATE_S = 60.0  # ... and a refusal not come this long after: the server is not asked again


class ForkServerError(RuntimeError):
    """The fork server cannot start this child (the caller starts it the ordinary way)."""


class Forked:
    """A child forked by the :class:`ForkServer`: a :class:`subprocess.Popen` look-alike."""

    def __init__(self, server: ForkServer, ident: int, pid: int, pidfd: int, argv: list[str],
                 stdout: IO[bytes] | None) -> None:  # fmt: skip
        self.server, self.ident, self.pid, self.pidfd = server, ident, pid, pidfd
        self.args = argv
        self.stdout = stdout
        self.returncode: int | None = None
        self._lock = threading.Lock()  # the pidfd is closed once, never while in use

    def poll(self) -> int | None:
        """Its exit code once the server has said it (None while it runs)."""
        if self.returncode is not None:
            return self.returncode
        return self._settle(self.server.code_of(self.ident, self.pidfd, 0.0))

    def wait(self, timeout: float | None = None) -> int:
        """Wait for its end; raise :class:`subprocess.TimeoutExpired` after ``timeout`` s."""
        if self.returncode is not None:
            return self.returncode
        code = self._settle(self.server.code_of(self.ident, self.pidfd, timeout))
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return code

    def send_signal(self, sig: int) -> None:
        """Signal it through its pidfd (nothing once it has ended)."""
        with self._lock:
            if self.returncode is None and self.pidfd >= 0:
                with contextlib.suppress(ProcessLookupError):
                    signal.pidfd_send_signal(self.pidfd, sig)

    def terminate(self) -> None:
        """SIGTERM."""
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        """SIGKILL."""
        self.send_signal(signal.SIGKILL)

    def dup_pidfd(self) -> int:
        """A new pidfd of it (for a watcher that closes its own)."""
        with self._lock:
            if self.pidfd < 0:
                raise ProcessLookupError(f"pid {self.pid} has ended")
            return os.dup(self.pidfd)

    def _settle(self, code: int | None) -> int | None:
        """Keep the first exit code known, and close the pidfd then."""
        with self._lock:
            if self.returncode is None and code is not None:
                self.returncode = code
                if self.pidfd >= 0:
                    os.close(self.pidfd)
                    self.pidfd = -1
            return self.returncode


class ForkServer:
    """One :mod:`gridswarm.run.zygote` process and the launcher's end of its socket.

    Start it with :meth:`start` (or :func:`fork_server`), then :meth:`spawn` children;
    :meth:`close` ends it (after the children: they end with it).
    """

    def __init__(self, proc: subprocess.Popen, sock: socket.socket) -> None:
        self.proc, self.sock = proc, sock
        self._next = 0
        self._lock = threading.Lock()  # one request at a time
        self._replies: queue.SimpleQueue = queue.SimpleQueue()
        self._codes: dict[int, int] = {}
        self._ended = threading.Condition()
        self.gone = False  # its socket has closed: it has ended
        self.broken = ""  # why it is not asked again
        self._reader = threading.Thread(target=self._read, name="fork-server", daemon=True)
        self._reader.start()

    @classmethod
    def start(cls) -> ForkServer:
        """Start the server process; raise :class:`ForkServerError` where it cannot be used."""
        if os.environ.get(DISABLE_ENV, "1") == "0":
            raise ForkServerError(f"{DISABLE_ENV}=0")
        if not sys.platform.startswith("linux") or not hasattr(os, "pidfd_open") or not hasattr(
                signal, "pidfd_send_signal"):  # fmt: skip
            raise ForkServerError("no pidfds here (Linux 5.3 and Python 3.9 or later needed)")
        if threading.current_thread() is not threading.main_thread():
            raise ForkServerError("the launcher is not on its main thread")  # PDEATHSIG's owner
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "gridswarm.run.zygote", str(theirs.fileno()),
                 str(os.getpid()), " " * _PAD],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, pass_fds=[theirs.fileno()],
                start_new_session=True,
            )  # fmt: skip
        except OSError as exc:
            ours.close()
            raise ForkServerError(f"cannot start it: {exc}") from None
        finally:
            theirs.close()
        return cls(proc, ours)

    def spawn(self, argv: list[str], *, env: dict[str, str], stdout: int, stderr: int,
              stdout_pipe: bool = False, guard: bool = True) -> Forked:  # fmt: skip
        """Fork a child running ``argv`` (``[python, "-m", module, ...]``) with ``env``, its
        stderr on the file descriptor ``stderr`` and its stdout on ``stdout`` (or on a pipe
        that the handle's ``stdout`` reads, with ``stdout_pipe``); ``guard``: it dies with the
        server (so with the launcher)."""
        from gridswarm.run.zygote import MODULES

        if argv[:2] != [sys.executable, "-m"] or argv[2] not in MODULES:
            raise ForkServerError(f"not a command it runs: {' '.join(argv[:3])}")
        if self.broken or self.gone:
            raise ForkServerError(self.broken or "it has ended")
        read_end: IO[bytes] | None = None
        pipe_w = -1
        if stdout_pipe:
            r, pipe_w = os.pipe()
            read_end = os.fdopen(r, "rb")
            stdout = pipe_w
        try:
            with open(os.devnull, "rb") as null, self._lock:
                self._next += 1
                ident = self._next
                req = {"id": ident, "argv": argv, "env": env, "cwd": os.getcwd(), "guard": guard,
                       "deadline": time.time() + _REPLY_S}  # fmt: skip
                try:
                    socket.send_fds(self.sock, [json.dumps(req).encode()],
                                    [null.fileno(), stdout, stderr])  # fmt: skip
                except OSError as exc:
                    self.broken = f"cannot reach it: {exc}"
                    raise ForkServerError(self.broken) from None
                reply, fds = self._reply(ident)
        except BaseException:
            if read_end is not None:
                read_end.close()
            raise
        finally:
            if pipe_w >= 0:
                os.close(pipe_w)
        if "pid" not in reply or not fds:
            if read_end is not None:
                read_end.close()
            raise ForkServerError(reply.get("refused") or "no child")
        return Forked(self, ident, int(reply["pid"]), fds[0], argv, read_end)

    def _reply(self, ident: int) -> tuple[dict, list[int]]:
        """The answer to request ``ident``: within :data:`_REPLY_S` s, or (a server busy
        importing on a loaded machine) its refusal, which comes once it reads the request past
        its deadline; a server that has ended or says nothing for :data:`_LATE_S` s more is
        not asked again."""
        give_up = time.monotonic() + _REPLY_S + _LATE_S
        while time.monotonic() < give_up and not self.gone:
            with contextlib.suppress(queue.Empty):
                reply, fds = self._replies.get(timeout=0.5)
                if reply.get("id") == ident:
                    return reply, fds
                for fd in fds:  # an answer to an earlier request given up on: refused
                    os.close(fd)
        self.broken = "it has ended" if self.gone else f"no answer in {_REPLY_S + _LATE_S:g} s"
        raise ForkServerError(self.broken)

    def code_of(self, ident: int, pidfd: int, timeout: float | None) -> int | None:
        """Child ``ident``'s exit code, waiting up to ``timeout`` s (None: for ever) for it."""
        with self._ended:
            self._ended.wait_for(lambda: ident in self._codes or self.gone, timeout)
            if ident in self._codes:
                return self._codes[ident]
        if self.gone and pidfd >= 0 and _ended(pidfd, timeout):
            log.warning("a child's exit code is lost (its fork server ended first)")
            return UNKNOWN_CODE
        return None

    def close(self, timeout: float = 2.0) -> None:
        """End the server (its children, if any are left, get SIGTERM as it ends); it holds
        nothing to finish, so it is killed if it has not ended within ``timeout`` s."""
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.sock.close()

    def _read(self) -> None:
        """The reader thread: replies to the requester, exit codes to :meth:`code_of`."""
        try:
            while True:
                data, fds, _, _ = socket.recv_fds(self.sock, 1 << 16, 1)
                if not data:
                    break
                msg = json.loads(data)
                if "code" in msg:
                    log.debug("forked child %d ended with code %d", msg["id"], msg["code"])
                    with self._ended:
                        self._codes[msg["id"]] = int(msg["code"])
                        self._ended.notify_all()
                else:
                    self._replies.put((msg, fds))
        except OSError:
            pass
        with self._ended:
            self.gone = True
            self._ended.notify_all()


def _ended(pidfd: int, timeout: float | None) -> bool:
    """Whether the process of ``pidfd`` ends within ``timeout`` s (None: wait for it)."""
    import select

    return bool(select.select([pidfd], [], [], timeout)[0])


@contextlib.contextmanager
def fork_server() -> Iterator[ForkServer | None]:
    """A :class:`ForkServer` for the block, or None where it cannot be used (said at ``-v``)."""
    try:
        server: ForkServer | None = ForkServer.start()
    except ForkServerError as exc:
        log.info("children started one by one (no fork server: %s)", exc)
        server = None
    try:
        yield server
    finally:
        if server is not None:
            server.close()
