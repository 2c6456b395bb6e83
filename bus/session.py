"""Zenoh session configuration, in one place, and the helpers for opening and using a session.

Topology: one embedded router (``python -m bus.router``, see :mod:`bus.router`) is the rendezvous;
every process joins it with multicast scouting off. A process is either a ``client`` (all its
data goes through the router) or a ``peer`` that also listens on its own loopback port, learns
the other peers through the router (gossip) and then exchanges data with them directly, the
router staying the rendezvous and the fallback. :data:`DEFAULT_MODE` is the faster of the two on
the benchmark (``bench/bus.py``).

Settings common to every session:

- ``scouting/multicast/enabled = false`` and ``scouting/delay = 0``: only configured endpoints,
  and ``open`` does not wait half a second for scouting replies that cannot come;
- ``connect/timeout_ms`` (default :data:`CONNECT_TIMEOUT_MS`) with retries, so a process may
  start before the router: it keeps trying until then, and fails with a clear error after;
- ``transport/link/tx/lease`` = :data:`LEASE_MS` (keep-alive every quarter of it), so a hung or
  killed process is noticed (its liveliness token goes away) within about two seconds;
- ``timestamping/enabled = true``, so every sample carries a Zenoh timestamp (the recorder's
  ``publish_time``) also when it flows peer to peer.

Close everything you declare: use ``with`` for sessions, publishers, subscribers and tokens
(a callback subscriber that is never undeclared keeps the interpreter from exiting). Liveliness
tokens are :mod:`bus.liveliness`, waking a thread blocked on a FIFO channel is :mod:`bus.wake`,
and turning SIGTERM into KeyboardInterrupt is :mod:`bus.signals`. A process of a run joins it
with :func:`join_run`, from the command-line arguments of :func:`add_join_arguments`.

Examples
--------
>>> import json
>>> json.loads(client_config(["tcp/127.0.0.1:7447"]).get_json("mode"))
'client'
>>> json.loads(peer_config(["tcp/127.0.0.1:7447"]).get_json("listen/endpoints"))
['tcp/127.0.0.1:0']
>>> 1024 <= free_port() <= 65535
True
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import secrets
import socket
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, Literal, TypeVar, overload

import msgspec
import zenoh

from bus.exceptions import BusError, BusTimeout, BusUnreachable
from bus.security import Credentials, TlsFiles, from_env

__all__ = [
    "CONNECT_TIMEOUT_MS",
    "DEFAULT_MODE",
    "JSON",
    "LEASE_MS",
    "LOOPBACK_ANY",
    "Mode",
    "client_config",
    "fetch_json",
    "free_port",
    "guarded",
    "open_session",
    "peer_config",
    "publisher",
    "router_config",
    "router_locators",
    "session_config",
]

log = logging.getLogger(__name__)

Mode = Literal["client", "peer"]
"""How a process joins the router."""

DEFAULT_MODE: Mode = "peer"
"""Mode chosen by the benchmark: a peer mesh beat routing through the hub (see bench/bus.py)."""

LEASE_MS = 2000
"""Transport lease [ms]: a silent process is dropped, and its tokens vanish, after this long."""

CONNECT_TIMEOUT_MS = 15_000
"""How long a process keeps trying to reach the router at start [ms]."""

LOOPBACK_ANY = "tcp/127.0.0.1:0"
"""Listen endpoint on a free loopback port chosen by the operating system."""

JSON = "application/json"
"""Encoding of every message of ours."""


_Item = TypeVar("_Item")
"""What a callback takes: a sample, a query, a reply."""


def router_config(
    listen: str | Sequence[str] = LOOPBACK_ANY,
    *,
    connect: str | Sequence[str] = (),
    users: str | os.PathLike[str] | None = None,
    acl: Mapping[str, Any] | None = None,
    tls: TlsFiles | None = None,
    credentials: Credentials | None = None,
    timeout_ms: int = CONNECT_TIMEOUT_MS,
) -> zenoh.Config:
    """Config of the embedded router listening on ``listen`` (port 0: the OS picks one).

    The admin space is enabled (read only) so that :func:`router_locators` can report the port.
    A secured router (:mod:`bus.security`) takes ``users``, a file of ``user:password`` lines
    that every session must match to join, and ``acl``, its ``access_control`` config; with
    ``tls`` its ``tls/`` endpoints use that certificate and require one from every client,
    signed by the same CA (mutual TLS).

    ``connect`` joins other routers (Zenoh routes between routers itself: a mesh), tried for
    ``timeout_ms``. On a secured mesh every router logs in to the others with ``credentials``
    (a user in their ``users`` file, a relay in their access list; without them a random
    password that no other router knows) and presents the ``tls`` certificate on the links it
    opens too, so a router-to-router link is mutual TLS as well.
    """
    cfg = _base("router", connect=_endpoints(connect, "connect"),
                listen=_endpoints(listen, "listen"), timeout_ms=timeout_ms,
                credentials=None)  # fmt: skip
    cfg.insert_json5("adminspace/enabled", "true")
    if users is not None:
        login = credentials or Credentials("router", secrets.token_urlsafe(32))
        auth = {"user": login.user, "password": login.password,
                "dictionary_file": str(users)}  # fmt: skip
        cfg.insert_json5("transport/auth/usrpwd", json.dumps(auth))
    if tls is not None:
        for key, value in {"listen_certificate": tls.cert, "listen_private_key": tls.key,
                           "connect_certificate": tls.cert, "connect_private_key": tls.key,
                           "root_ca_certificate": tls.ca}.items():  # fmt: skip
            cfg.insert_json5(f"transport/link/tls/{key}", json.dumps(str(value)))
        cfg.insert_json5("transport/link/tls/enable_mtls", "true")
    if acl is not None:
        try:
            cfg.insert_json5("access_control", json.dumps(acl))
        except zenoh.ZError as exc:
            raise BusError(f"access_control: not a valid access list: {exc}") from None
    return cfg


def client_config(
    connect: str | Sequence[str],
    *,
    timeout_ms: int = CONNECT_TIMEOUT_MS,
    credentials: Credentials | Literal["env"] | None = "env",
) -> zenoh.Config:
    """Config of a client joining the router(s) at ``connect``; all data goes via the router.

    ``credentials`` log in to a secured router (default "env": :func:`bus.security.from_env`).
    """
    return _base("client", connect=_endpoints(connect, "connect"), listen=(),
                 timeout_ms=timeout_ms, credentials=credentials)  # fmt: skip


def peer_config(
    connect: str | Sequence[str],
    listen: str | Sequence[str] = LOOPBACK_ANY,
    *,
    timeout_ms: int = CONNECT_TIMEOUT_MS,
    credentials: Credentials | Literal["env"] | None = "env",
) -> zenoh.Config:
    """Config of a peer joining the router(s) at ``connect`` and listening on ``listen``.

    Peers find each other through the router (gossip) and then connect directly. On several
    machines, ``listen`` must be an address the other peers can reach (e.g. ``tcp/0.0.0.0:0``).
    """
    return _base(
        "peer",
        connect=_endpoints(connect, "connect"),
        listen=_endpoints(listen, "listen"),
        timeout_ms=timeout_ms,
        credentials=credentials,
    )


def session_config(
    connect: str | Sequence[str],
    *,
    mode: Mode = DEFAULT_MODE,
    listen: str | Sequence[str] | None = None,
    timeout_ms: int = CONNECT_TIMEOUT_MS,
    credentials: Credentials | Literal["env"] | None = "env",
) -> zenoh.Config:
    """:func:`client_config` or :func:`peer_config` by ``mode``."""
    if mode == "client":
        if listen:
            raise BusError("listen: a client does not listen; use mode 'peer'")
        return client_config(connect, timeout_ms=timeout_ms, credentials=credentials)
    if mode == "peer":
        return peer_config(connect, LOOPBACK_ANY if listen is None else listen,
                           timeout_ms=timeout_ms, credentials=credentials)  # fmt: skip
    raise BusError(f"mode {mode!r}: expected 'client' or 'peer'")


@contextlib.contextmanager
def open_session(
    connect: str | Sequence[str] | None = None,
    *,
    mode: Mode | Literal["router"] = DEFAULT_MODE,
    listen: str | Sequence[str] | None = None,
    timeout_ms: int = CONNECT_TIMEOUT_MS,
    config: zenoh.Config | None = None,
    credentials: Credentials | Literal["env"] | None = "env",
) -> Iterator[zenoh.Session]:
    """Open a Zenoh session joining the router at ``connect``, and close it on exit.

    Parameters
    ----------
    connect : str or sequence of str
        Router endpoint(s), e.g. ``"tcp/127.0.0.1:7447"`` (not needed for ``mode="router"``).
    mode : {"peer", "client", "router"}
        How to join (default :data:`DEFAULT_MODE`); ``"router"`` opens a router on ``listen``.
    listen : str or sequence of str, optional
        Own endpoint(s) for peers and routers (default :data:`LOOPBACK_ANY`).
    timeout_ms : int
        How long to keep trying to reach the router before failing.
    config : zenoh.Config, optional
        Use this config as is instead (the other arguments are ignored).
    credentials : Credentials or "env" or None
        User and password for a secured router (:mod:`bus.security`); the default "env" takes
        them from the environment when set there.

    Raises
    ------
    OSError
        If the session cannot be opened (e.g. no router answered in time); the message names the
        endpoint.

    Examples
    --------
    >>> with open_session(mode="router") as router:
    ...     [loc] = router_locators(router)
    ...     with open_session(loc, mode="client") as s:
    ...         s.info.routers_zid() == [router.zid()]
    True
    """
    if config is None:
        if mode == "router":
            config = router_config(LOOPBACK_ANY if listen is None else listen)
        else:
            if connect is None:
                raise BusError("connect: a router endpoint is needed, e.g. tcp/127.0.0.1:7447")
            config = session_config(connect, mode=mode, listen=listen, timeout_ms=timeout_ms,
                                    credentials=credentials)  # fmt: skip
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        where = connect if connect is not None else listen
        who = from_env() if credentials == "env" else credentials
        hint = ("; is the router up and reachable?" if who is None else
                f" as user {who.user}: is the router up and reachable, are the user and password "
                "this run's" + (", the certificates and the host name right" if who.tls else "")
                + "?")  # fmt: skip
        raise BusUnreachable(f"cannot open a zenoh {mode} session ({where}){hint} {exc}") from None
    try:
        yield session
    finally:
        session.close()


def router_locators(session: zenoh.Session, timeout: float = 5.0) -> list[str]:
    """The locators a router session listens on (with the ports the OS picked).

    Needs the admin space, which :func:`router_config` enables.
    """
    for reply in session.get(f"@/{session.zid()}/router", timeout=timeout):
        if reply.ok is not None:
            info = msgspec.json.decode(reply.ok.payload.to_bytes())
            return [str(loc) for loc in info.get("locators", [])]
    raise BusTimeout(f"router {session.zid()} did not report its locators in {timeout} s")


def publisher(session: zenoh.Session, key: str, *, block: bool = True,
              remote_only: bool = False) -> zenoh.Publisher:
    """Declare a JSON publisher on ``key``; congestion control BLOCK unless ``block=False``.

    BLOCK makes a publisher wait rather than drop when a receiver (the recorder) lags, so every
    message sent is recorded; use it for everything the recorder must keep. ``remote_only``
    keeps the samples from this session's own subscribers. Use the result in a ``with`` block.
    """
    cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
    where = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
    return session.declare_publisher(key, encoding=JSON, congestion_control=cc,
                                     allowed_destination=where)


@overload
def fetch_json(
    session: zenoh.Session, key: str, timeout: float = ..., *, required: Literal[True] = ...,
    hint: str = ...,
) -> dict[str, object]: ...


@overload
def fetch_json(
    session: zenoh.Session, key: str, timeout: float = ..., *, required: bool, hint: str = ...
) -> dict[str, object] | None: ...


def fetch_json(
    session: zenoh.Session,
    key: str,
    timeout: float = 15.0,
    *,
    required: bool = True,
    hint: str = "",
) -> dict[str, object] | None:
    """Ask the queryable on ``key`` for one JSON object, retrying until ``timeout`` seconds pass.

    Used for the launcher's ``gs/<run>/control/config`` (:func:`bus.keys.config`), which may be
    declared a little after the asking process starts: while nobody answers, it asks again.

    Parameters
    ----------
    session : zenoh.Session
        The session to ask on.
    key : str
        The key of the queryable.
    timeout : float
        Seconds to keep asking (at most 2 s per query); 0 or less: do not ask at all.
    required : bool
        Without an answer in time, raise (True) or return None (False).
    hint : str
        Appended to the timeout message, e.g. ``"is the launcher up?"``.

    Returns
    -------
    dict or None
        The first answer; None if nobody answered and ``required`` is False.

    Raises
    ------
    BusTimeout
        Nobody answered in time and ``required`` is True (the message names the key).
    BusError
        The answer is not JSON, or not a JSON object (a ValueError naming the key).
    """
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            if not required:
                return None
            extra = f" ({hint})" if hint else ""
            raise BusTimeout(f"no answer on {key} within {timeout:g} s{extra}")
        for reply in session.get(key, timeout=min(left, 2.0)):
            if reply.ok is not None:
                try:
                    data = msgspec.json.decode(reply.ok.payload.to_bytes())
                except msgspec.DecodeError as exc:
                    raise BusError(f"{key}: the answer is not JSON ({exc})") from None
                if not isinstance(data, dict):
                    raise BusError(f"{key}: the answer is not a JSON object")
                return data
        time.sleep(0.05)  # the queryable is not declared yet: ask again shortly


def guarded(
    fn: Callable[[_Item], None], logger: logging.Logger | None = None
) -> zenoh.handlers.Callback:
    """``fn`` as a callback run directly on the Zenoh thread that never lets an exception out.

    An exception is logged (with its traceback, on ``logger``, default this module's) and the
    sample or query is dropped: a bad message must never stop the process.

    Examples
    --------
    >>> cb = guarded(lambda sample: 1 / 0)
    >>> isinstance(cb, zenoh.handlers.Callback)
    True
    """
    out = logger or log

    def _guarded(item: _Item) -> None:
        try:
            fn(item)
        except Exception:  # a bad sample must never stop the process
            out.exception("error handling %s", getattr(item, "key_expr", "?"))

    return zenoh.handlers.Callback(_guarded, indirect=False)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now (the OS's pick; racy, so prefer port 0 listens)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def _endpoints(value: str | Sequence[str], field: str) -> list[str]:
    items = [value] if isinstance(value, str) else list(value)
    for item in items:
        if not isinstance(item, str) or "/" not in item:
            raise BusError(f"{field} endpoint {item!r}: expected e.g. tcp/127.0.0.1:7447")
    return items


def _base(
    mode: str,
    *,
    connect: Sequence[str],
    listen: Sequence[str],
    timeout_ms: int = CONNECT_TIMEOUT_MS,
    credentials: Credentials | Literal["env"] | None = "env",
) -> zenoh.Config:
    """The settings every session shares; ``credentials`` ("env": :func:`from_env`) to log in."""
    cfg = zenoh.Config()
    settings: dict[str, Any] = {
        "mode": mode,
        "connect/endpoints": list(connect),
        "listen/endpoints": list(listen),
        "scouting/multicast/enabled": False,
        "scouting/delay": 0,
        "timestamping/enabled": True,
        "transport/link/tx/lease": LEASE_MS,
        "transport/link/tx/keep_alive": 4,
    }
    if connect:
        settings["connect/timeout_ms"] = int(timeout_ms)
        settings["connect/exit_on_failure"] = True
    if credentials == "env":
        credentials = from_env()
    if credentials is not None:
        settings["transport/auth/usrpwd"] = {"user": credentials.user,
                                             "password": credentials.password}  # fmt: skip
        if credentials.tls is not None:
            settings["transport/link/tls/root_ca_certificate"] = str(credentials.tls.ca)
            settings["transport/link/tls/connect_certificate"] = str(credentials.tls.cert)
            settings["transport/link/tls/connect_private_key"] = str(credentials.tls.key)
            settings["transport/link/tls/enable_mtls"] = True  # present the certificate
    for key, value in settings.items():
        cfg.insert_json5(key, json.dumps(value))
    return cfg
