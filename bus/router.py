"""The embedded Zenoh router as a process: ``python -m bus.router [--listen ENDPOINT ...]``.

No router binary ships in any package here, so the hub of a run is a Python Zenoh session in
``mode: "router"``. It listens on ``--listen`` (default ``tcp/127.0.0.1:0``: a free loopback
port picked by the OS, so there is no race for the port), then prints exactly one line on
stdout::

    READY tcp/127.0.0.1:40213

(all locators, space separated, ports resolved) and flushes it; a launcher reads that line to
learn where to connect. It runs until SIGTERM or SIGINT, then closes its session and exits 0.
A listen endpoint that cannot be bound ends it with one line on stderr and exit code 2.

With ``--connect ENDPOINT`` (repeatable) it also joins other routers, and Zenoh routes between
them: a mesh of routers, e.g. one per switch of a lab (``gridswarm router``,
:mod:`gridswarm.run.router_cmd`). On a secured mesh it logs in to the others with the user and
password of :data:`bus.security.ENV_USER` / :data:`bus.security.ENV_PASSWORD` (``router/mesh``, a
relay in every router's access list) and, without ``--tls``, serves and opens its ``tls/`` links
with the files the ``GRIDSWARM_TLS_*`` variables name.

From Python (tests, the launcher), :class:`RouterProcess` starts and stops the child::

    with RouterProcess() as router:
        with open_session(router.locator) as session:
            ...
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import logging
import math
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from bus.exceptions import BusError, BusUnreachable
from bus.realtime import elevate
from bus.security import ENV_ALL, Credentials, TlsFiles, from_env
from bus.session import LOOPBACK_ANY, open_session, router_config, router_locators

__all__ = ["READY", "RouterProcess", "add_router_arguments", "build_parser", "die_with_parent",
           "main", "run", "serve"]

log = logging.getLogger(__name__)

READY = "READY"
"""First word of the line the router prints once it listens."""

CLOSE_S = 10.0
"""Seconds a stopped router may take to close its session before it exits regardless."""


def serve(
    listen: Sequence[str],
    stop: threading.Event,
    out=None,
    *,
    connect: Sequence[str] = (),
    users: str | None = None,
    acl: str | None = None,
    tls: Sequence[str] | None = None,
    credentials: Credentials | None = None,
    realtime: bool = False,
) -> None:
    """Run a router on ``listen`` until ``stop`` is set; print the READY line to ``out``.

    ``users`` (a ``user:password`` file) and ``acl`` (a JSON ``access_control`` file) secure
    it (:mod:`bus.security`); ``tls`` (CA, certificate and key files) serves its ``tls/``
    endpoints with mutual TLS. ``connect`` joins the routers there, logged in with
    ``credentials`` on a secured mesh (their TLS files are used when ``tls`` is not given).
    ``realtime`` (a realtime run's router) puts its threads under ``SCHED_FIFO`` where
    permitted, as the plant's and the agents' are (:func:`bus.realtime.elevate`), so that
    their loops do not starve the router that carries their messages.
    """
    out = sys.stdout if out is None else out
    rules = None
    files = None
    for path in [*([users] if users else []), *(tls or [])]:
        Path(path).read_bytes()  # a missing or unreadable file: an OSError naming it
    if tls:
        files = TlsFiles(*map(Path, tls))
    elif credentials is not None:
        files = credentials.tls
    if users and connect and (files is None or any(not e.startswith("tls/") for e in connect)):
        raise BusError("--connect on a secured router: a mesh of secured routers needs mutual "
                       "TLS (tls/ endpoints, and --tls or the GRIDSWARM_TLS_* files), since "
                       "only its certificate tells the router joined from a stranger")  # fmt: skip
    if acl is not None:
        try:
            rules = json.loads(Path(acl).read_text())
        except json.JSONDecodeError as exc:
            raise BusError(f"{acl}: not JSON: {exc}") from None
    config = router_config(list(listen), connect=list(connect), users=users, acl=rules,
                           tls=files, credentials=credentials)  # fmt: skip
    with open_session(" ".join(connect) or None, mode="router", config=config,
                      credentials=credentials) as session:  # fmt: skip
        locators = router_locators(session)
        if realtime:
            elevate("router")  # Zenoh's threads exist now; said in one line when refused
        print(READY, *locators, file=out, flush=True)
        log.info("router %s listening on %s", session.zid(), " ".join(locators))
        stop.wait()
    log.info("router closed")


def add_router_arguments(parser: argparse.ArgumentParser) -> None:
    """The router's options: ``--listen``, ``--connect``, ``--users``, ``--acl``, ``--tls``."""
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to listen on, repeatable (default {LOOPBACK_ANY})",
    )
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="another router to join (a mesh), repeatable")  # fmt: skip
    parser.add_argument("--users", metavar="FILE", help="secured: the user:password file")
    parser.add_argument("--acl", metavar="FILE", help="secured: the access_control JSON file")
    parser.add_argument("--tls", nargs=3, metavar=("CA", "CERT", "KEY"),
                        help="serve tls/ endpoints with this certificate, mutual TLS")


def run(args: argparse.Namespace, name: str = "router") -> int:
    """Run the router of parsed :func:`add_router_arguments` until SIGTERM or SIGINT.

    Returns the exit code: 0 once stopped, 2 (one line on stderr, prefixed ``name``) when it
    cannot start: an endpoint that cannot be bound, a router to join that does not answer, a
    bad file.
    """
    stop = threading.Event()
    why: list[str] = []

    def on_signal(signum: int, _frame: object) -> None:
        why.append(signal.Signals(signum).name)
        stop.set()
        _exit_unless_closed(CLOSE_S, name)

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    run_file = getattr(args, "run_file", None)
    try:
        serve(args.listen or [LOOPBACK_ANY], stop, connect=args.connect, users=args.users,
              acl=args.acl, tls=args.tls, credentials=from_env(),
              realtime=getattr(args, "realtime", False))  # fmt: skip
    except (OSError, ValueError) as exc:
        print(f"{name}: error: {exc}", file=sys.stderr, flush=True)
        return 2
    finally:
        if run_file:  # nobody may find a router that is gone
            Path(run_file).unlink(missing_ok=True)
    print(f"{name} stopped ({why[0] if why else 'end'})", file=sys.stderr, flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    return run(build_parser().parse_args(argv))


def build_parser() -> argparse.ArgumentParser:
    """The options of ``python -m bus.router``: :func:`add_router_arguments`, ``--run-file``
    and ``--realtime`` (the two a run's launcher passes)."""
    parser = argparse.ArgumentParser(
        prog="python -m bus.router", description=__doc__.split("\n")[0]
    )
    add_router_arguments(parser)
    parser.add_argument("--run-file", metavar="FILE",
                        help="a file that names this router (a run's router.json): removed when "
                        "the router ends, however it is stopped")  # fmt: skip
    parser.add_argument("--realtime", action="store_true",
                        help="a realtime run's router: SCHED_FIFO where permitted")
    return parser


class RouterProcess:
    """Start ``python -m bus.router`` as a child process; stop it on exit (for tests, launchers).

    Parameters
    ----------
    listen : sequence of str, optional
        Listen endpoints (default :data:`bus.session.LOOPBACK_ANY`).
    timeout : float
        Seconds to wait for the READY line.
    users, acl : path, optional
        Secure the router (see :func:`serve`).
    tls : bus.security.TlsFiles, optional
        Serve ``tls/`` endpoints with these files (see :func:`serve`).
    connect : sequence of str
        Other routers to join (a mesh).
    credentials : bus.security.Credentials, optional
        Its login to the other routers of a secured mesh (handed over in the environment).

    Attributes
    ----------
    locators : list of str
        Where the router listens (set once it is ready).
    locator : str
        The first of them.
    proc : subprocess.Popen
        The child.
    """

    def __init__(
        self, listen: Sequence[str] | None = None, timeout: float = 20.0, *,
        users: str | os.PathLike[str] | None = None, acl: str | os.PathLike[str] | None = None,
        tls: TlsFiles | None = None, connect: Sequence[str] = (),
        credentials: Credentials | None = None,
    ) -> None:  # fmt: skip
        self.listen = list(listen or [LOOPBACK_ANY])
        self.connect = list(connect)
        self.env = {k: v for k, v in os.environ.items() if k not in ENV_ALL}
        self.env |= credentials.env() if credentials is not None else {}
        self.secured = [arg for flag, path in (("--users", users), ("--acl", acl))
                        if path is not None for arg in (flag, str(path))]  # fmt: skip
        if tls is not None:
            self.secured += ["--tls", str(tls.ca), str(tls.cert), str(tls.key)]
        self.timeout = timeout
        self.locators: list[str] = []
        self.proc: subprocess.Popen[str] | None = None

    @property
    def locator(self) -> str:
        """The first locator."""
        return self.locators[0]

    def start(self) -> RouterProcess:
        """Start the child and wait for its READY line; raise BusUnreachable if it does not come."""
        cmd = [sys.executable, "-m", "bus.router"]
        for ep in self.listen:
            cmd += ["--listen", ep]
        for ep in self.connect:
            cmd += ["--connect", ep]
        cmd += self.secured
        guard = functools.partial(die_with_parent, os.getpid())
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=self.env, preexec_fn=guard)  # fmt: skip
        line = _readline(self.proc, self.timeout)
        if not line.startswith(READY + " "):
            err = self._stop_and_collect()
            why = (line + err).strip() or "no READY line"
            raise BusUnreachable(f"router did not start: {why}")
        self.locators = line.split()[1:]
        return self

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGTERM the child and wait for it (kill if it does not end); return its exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()
        return self.proc.returncode

    def __enter__(self) -> RouterProcess:
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _stop_and_collect(self) -> str:
        assert self.proc is not None
        if self.proc.poll() is None:
            self.proc.kill()
        try:
            _, err = self.proc.communicate(timeout=10)
        except (subprocess.TimeoutExpired, ValueError, OSError):
            err = ""
        self.stop()
        return err or ""


def die_with_parent(parent: int | None = None) -> None:  # pragma: no cover - in the child
    """Linux, in a child before exec: get SIGTERM when the parent dies without cleaning up.

    A parent that died between the fork and the request is not signalled: the child is then
    already an orphan (its parent is no longer ``parent``, the pid of the process that forked
    it, or, not given, it was adopted by pid 1), and ends here. An orphan is not always adopted
    by pid 1 (a subreaper may take it), so callers pass ``parent``.

    Linux sends the signal when the *thread* that forked the child ends, not the process: fork
    from a thread that lives as long as the process (the main thread).
    """
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        if os.getppid() == 1 or (parent is not None and os.getppid() != parent):
            os._exit(1)


def _exit_unless_closed(seconds: float, name: str) -> None:
    """End this process in ``seconds`` unless it has ended by then (a close that never returns).

    A timer thread says so and exits; it needs the GIL, which a close blocked inside Zenoh may
    hold, so the kernel ends the process too (SIGALRM, its default action) a little later.
    """
    with contextlib.suppress(ValueError, OSError):  # ValueError: not the main thread
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.alarm(math.ceil(seconds) + 5)

    def expire() -> None:
        print(f"{name}: its session did not close within {seconds:g} s of the signal; exiting",
              file=sys.stderr, flush=True)  # fmt: skip
        os._exit(1)

    timer = threading.Timer(seconds, expire)
    timer.daemon = True
    timer.start()


def _readline(proc: subprocess.Popen[str], timeout: float) -> str:
    """Read one stdout line of ``proc`` within ``timeout`` s ('' on timeout or end)."""
    box: list[str] = []
    stdout = proc.stdout
    if stdout is None:
        raise ValueError("_readline needs a child started with stdout=PIPE")
    reader = threading.Thread(target=lambda: box.append(stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout)
    if not box:
        with contextlib.suppress(OSError):
            proc.kill()
        reader.join()
    return box[0] if box else ""


if __name__ == "__main__":
    raise SystemExit(main())
