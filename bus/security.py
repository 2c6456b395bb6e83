"""Secured runs: a user and password per process, and the router's access-control list.

With ``security = true`` in a scenario, every process of the run joins the router as a
``client`` (so every message passes the router, the one place that checks it) with a user and
a password generated for this run only, and the router denies everything the list below does
not allow. Each process may read the whole run, and may write only its own keys::

    agent/dg<i>    gs/<run>/agent/dg<i>/**, its Stats, its events, its acknowledgements of
                   live commands (gs/<run>/ack/agent/dg<i>), its liveliness token
    plant/main     gs/<run>/plant/** (states, clock), Stats, events; answers queries on
                   its states and on the set points in force (gs/<run>/agent/*/setpoint)
    recorder/main  nothing but its liveliness tokens (its own, and one per Stats it recorded)
    launcher/main  gs/<run>/control/** (start, stop, the config queryable), events
    operator       gs/<run>/control/link (``gridswarm link`` on a secured run)
    router/mesh    every message on gs/<run>/**: the login of the routers of a mesh
                   (``gridswarm router --connect``); each router checks the members that join
                   it, and passes on what the others checked

Each member's events go on its own key ``gs/<run>/event/<role>/<id>``, so no member can write
an event in another's name, and each of the first four its own log records,
``gs/<run>/log/<role>/<id>``.

A process without credentials, or with a wrong password, cannot join; one with an agent's
credentials cannot publish another agent's set point (the router drops it). A process reads
its credentials from :data:`ENV_USER` and :data:`ENV_PASSWORD`, never from its command line,
which other users of the machine can see.

Across machines the router listens on a ``tls/`` endpoint: :func:`make_tls` makes a
certificate authority for the run (with the ``openssl`` command), a certificate for the router
naming the hosts it is reached at, and one client certificate per process, so both ends of
every link prove who they are (mutual TLS) and the traffic is encrypted. A process finds its
files through :data:`ENV_TLS_CA`, :data:`ENV_TLS_CERT` and :data:`ENV_TLS_KEY`. The
certificate of :data:`MESH` names the same hosts and serves as well as joins, so the routers
of a mesh also talk mutual TLS to one another.

Examples
--------
>>> creds = generate(3)
>>> sorted(creds)[:3]
['agent/dg1', 'agent/dg2', 'agent/dg3']
>>> creds["agent/dg1"].user
'agent-dg1'
>>> rules = access_control("r1", creds)
>>> rules["default_permission"]
'deny'
"""

from __future__ import annotations

import ipaddress
import json
import os
import secrets
import shlex
import socket
import subprocess
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from bus import keys
from bus.exceptions import BusError

__all__ = [
    "ENV_ALL",
    "ENV_PASSWORD",
    "ENV_TLS_CA",
    "ENV_TLS_CERT",
    "ENV_TLS_KEY",
    "ENV_USER",
    "MESH",
    "Credentials",
    "TlsFiles",
    "access_control",
    "endpoint_host",
    "from_env",
    "generate",
    "make_tls",
    "tls_hosts",
    "with_tls",
    "write_private",
    "write_router_files",
]

ENV_USER = "GRIDSWARM_USER"
"""Environment variable holding a process's user name on a secured run."""

ENV_PASSWORD = "GRIDSWARM_PASSWORD"
"""Environment variable holding a process's password on a secured run."""

ENV_TLS_CA = "GRIDSWARM_TLS_CA"
"""Environment variable naming the run's CA certificate (PEM) on a run over TLS."""

ENV_TLS_CERT = "GRIDSWARM_TLS_CERT"
"""Environment variable naming a process's own certificate (PEM) on a run over TLS."""

ENV_TLS_KEY = "GRIDSWARM_TLS_KEY"
"""Environment variable naming a process's private key (PEM) on a run over TLS."""

MESH = "router/mesh"
"""The member every router of a mesh logs in to the others as (a relay in the access list)."""

ROUTER_NAMES = ("router", "router-mesh")
"""The common names of the run router's certificate and of :data:`MESH`'s (:func:`make_tls`)."""

ENV_ALL = (ENV_USER, ENV_PASSWORD, ENV_TLS_CA, ENV_TLS_CERT, ENV_TLS_KEY)
"""Every variable :func:`from_env` reads."""

_EVERY_MESSAGE = [
    "put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
]  # fmt: skip
_READ = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]


@dataclass(frozen=True)
class TlsFiles:
    """The PEM files of one end of a TLS link: the run's CA, a certificate and its key."""

    ca: Path
    cert: Path
    key: Path

    def env(self) -> dict[str, str]:
        """The environment variables that name these files to a child process."""
        return {ENV_TLS_CA: str(self.ca), ENV_TLS_CERT: str(self.cert), ENV_TLS_KEY: str(self.key)}


@dataclass(frozen=True)
class Credentials:
    """A user name and password of one process of a secured run (and its TLS files, if any)."""

    user: str
    password: str
    tls: TlsFiles | None = None

    def env(self) -> dict[str, str]:
        """The environment variables that hand these credentials to a child process."""
        env = {ENV_USER: self.user, ENV_PASSWORD: self.password}
        return env | (self.tls.env() if self.tls is not None else {})

    def write_env(self, path: str | os.PathLike[str]) -> None:
        """Write :meth:`env` as shell ``NAME=value`` lines to an owner-only file.

        A shell takes them in with ``set -a; . FILE; set +a`` (which keeps the password off
        every command line, unlike ``env $(cat FILE)``).
        """
        lines = (f"{k}={shlex.quote(v)}\n" for k, v in self.env().items())
        write_private(path, "".join(lines))

    def __repr__(self) -> str:  # never print a password
        return f"Credentials(user={self.user!r}, password=<hidden>, tls={self.tls is not None})"


def generate(n_dg: int) -> dict[str, Credentials]:
    """Fresh credentials for every process of a run with ``n_dg`` agents.

    Keys are ``"<role>/<id>"`` (``agent/dg1`` ... ``agent/dg<n>``, ``plant/main``,
    ``recorder/main``, ``launcher/main``, ``operator/main``, ``router/mesh``: the login of
    every router of a mesh, see the module doc); passwords are 32 random bytes.
    """
    members = [("agent", keys.agent_id(i)) for i in range(1, n_dg + 1)]
    members += [("plant", "main"), ("recorder", "main"), ("launcher", "main"),
                ("operator", "main"), ("router", "mesh")]  # fmt: skip
    return {
        f"{role}/{ident}": Credentials(f"{role}-{ident}", secrets.token_urlsafe(32))
        for role, ident in members
    }


def access_control(run: str, creds: Mapping[str, Credentials]) -> dict:
    """The router's ``access_control`` config for ``run`` (default deny; see the module doc)."""
    everything = keys.all(run)
    rules = [
        _rule("read", "ingress", _READ, [everything]),
        _rule("deliver", "egress", _EVERY_MESSAGE, [everything]),
    ]
    subjects = [{"id": "members", "usernames": sorted(c.user for c in creds.values())}]
    policies = [{"rules": ["read", "deliver"], "subjects": ["members"]}]
    for member, cred in sorted(creds.items()):
        role, ident = member.split("/")
        writes = _writes(run, role, ident)
        if not writes:
            continue
        ids = []
        for n, (messages, key_exprs) in enumerate(writes):
            ids.append(f"{member} {n}")
            rules.append(_rule(ids[-1], "ingress", messages, key_exprs))
        subjects.append({"id": member, "usernames": [cred.user]})
        policies.append({"rules": ids, "subjects": [member]})
    # the routers of a mesh, known by their certificates' names: the router a router joined
    # does not log in to it (the user and password go one way), its TLS certificate does
    if MESH in creds:
        subjects.append({"id": "routers", "cert_common_names": sorted(ROUTER_NAMES)})
        policies.append({"rules": ["read", "deliver", f"{MESH} 0"], "subjects": ["routers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}  # fmt: skip


def write_router_files(folder: str | os.PathLike[str], run: str,
                       creds: Mapping[str, Credentials]) -> tuple[Path, Path]:  # fmt: skip
    """Write the router's user dictionary and access list into ``folder`` (owner-only files).

    Returns ``(users, acl)``: the paths for ``python -m bus.router --users ... --acl ...``.
    """
    folder = Path(folder)
    users = folder / "users.txt"
    acl = folder / "acl.json"
    write_private(users, "".join(f"{c.user}:{c.password}\n" for c in creds.values()))
    write_private(acl, json.dumps(access_control(run, creds), indent=1))
    return users, acl


def from_env(environ: Mapping[str, str] | None = None) -> Credentials | None:
    """The credentials handed to this process (None on an open run).

    >>> from_env({ENV_USER: "agent-dg1", ENV_PASSWORD: "x"}).user
    'agent-dg1'
    >>> from_env({}) is None
    True
    """
    env = os.environ if environ is None else environ
    user, password = env.get(ENV_USER, ""), env.get(ENV_PASSWORD, "")
    names = (ENV_TLS_CA, ENV_TLS_CERT, ENV_TLS_KEY)
    files = [env.get(name, "") for name in names]
    if not user and not password:
        if any(files):
            raise BusError(f"{', '.join(names)}: TLS files without {ENV_USER} and "
                             f"{ENV_PASSWORD}")  # fmt: skip
        return None
    if not user or not password:
        raise BusError(f"{ENV_USER} and {ENV_PASSWORD}: set both or neither")
    if not any(files):
        return Credentials(user, password)
    if not all(files):
        raise BusError(f"{', '.join(names)}: set all three or none")
    for name, path in zip(names, files, strict=True):
        if not Path(path).is_file():
            raise FileNotFoundError(f"{name}={path}: no such file")
    return Credentials(user, password, TlsFiles(*map(Path, files)))


def tls_hosts(listen: Sequence[str]) -> list[str]:
    """The names and addresses a router listening on ``listen`` is reached at (for its cert).

    Loopback always; the wildcard address ``0.0.0.0`` adds this host's name and the IPv4
    addresses of its interfaces.

    >>> tls_hosts(["tls/127.0.0.1:0"])
    ['127.0.0.1', 'localhost']
    >>> tls_hosts(["tls/10.1.2.3:7447"])
    ['127.0.0.1', 'localhost', '10.1.2.3']
    """
    hosts = ["127.0.0.1", "localhost"]
    for endpoint in listen:
        host = endpoint_host(endpoint)
        if host == "0.0.0.0":
            hosts += [socket.gethostname(), *_interface_addresses()]
        elif host:
            hosts.append(host)
    return list(dict.fromkeys(hosts))


def endpoint_host(endpoint: str) -> str:
    """The host part of a Zenoh endpoint.

    >>> endpoint_host("tls/10.1.2.3:7447"), endpoint_host("tcp/[::1]:0")
    ('10.1.2.3', '::1')
    """
    return endpoint.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")


def make_tls(
    folder: str | os.PathLike[str], members: Iterable[str], hosts: Sequence[str], days: int = 7
) -> tuple[TlsFiles, dict[str, TlsFiles]]:
    """Make a run's CA, the router's certificate for ``hosts`` and a client cert per member.

    Keys are EC P-256, written owner-only into ``folder``; certificates last ``days``, and the
    CA's own key is deleted once they are signed. Returns ``(router files, {member: files})``.
    Needs the ``openssl`` command.
    """
    folder = Path(folder)
    ca = folder / "ca.pem"
    _openssl(["req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
              "-nodes", "-keyout", str(folder / "ca.key"), "-out", str(ca), "-days", str(days),
              "-subj", "/CN=gridswarm run CA", "-addext", "basicConstraints=critical,CA:TRUE",
              "-addext", "keyUsage=critical,keyCertSign,cRLSign"])  # fmt: skip
    alt = ",".join(f"IP:{h}" if _is_ip(h) else f"DNS:{h}" for h in hosts)
    router = _issue(folder, "router", days, f"subjectAltName={alt}\nextendedKeyUsage=serverAuth")
    mesh = f"subjectAltName={alt}\nextendedKeyUsage=serverAuth,clientAuth"  # serves, and joins
    clients = {m: _issue(folder, m.replace("/", "-"), days,
                         mesh if m == MESH else "extendedKeyUsage=clientAuth")
               for m in members}  # fmt: skip
    (folder / "ca.key").unlink()  # nothing more is signed: the CA's key has done its work
    (folder / "ca.srl").unlink(missing_ok=True)
    return router, clients


def with_tls(creds: Mapping[str, Credentials],
             files: Mapping[str, TlsFiles]) -> dict[str, Credentials]:  # fmt: skip
    """``creds`` with each member's TLS files added."""
    return {m: replace(c, tls=files[m]) for m, c in creds.items()}


def write_private(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` readable by the owner only (created so, never widened)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)


# ---- helpers ------------------------------------------------------------------------------
def _issue(folder: Path, name: str, days: int, extensions: str) -> TlsFiles:
    """A key and a certificate for ``name``, signed by the CA in ``folder``."""
    key, csr, cert = (folder / f"{name}.{ext}" for ext in ("key", "csr", "pem"))
    ext = folder / f"{name}.ext"
    write_private(ext, extensions + "\n")
    _openssl(["req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
              "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={name}"])  # fmt: skip
    _openssl(["x509", "-req", "-in", str(csr), "-CA", str(folder / "ca.pem"), "-CAkey",
              str(folder / "ca.key"), "-CAcreateserial", "-out", str(cert), "-days", str(days),
              "-extfile", str(ext)])  # fmt: skip
    csr.unlink()
    ext.unlink()
    return TlsFiles(folder / "ca.pem", cert, key)


def _openssl(args: list[str]) -> None:
    old = os.umask(0o077)  # keys are created owner-only
    try:
        done = subprocess.run(["openssl", *args], capture_output=True, text=True, check=False)
    except FileNotFoundError:
        raise BusError("openssl: command not found (needed for a run over TLS)") from None
    finally:
        os.umask(old)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["failed"])[-1]
        raise BusError(f"openssl {args[0]}: {last}")


def _interface_addresses() -> list[str]:
    """The IPv4 address of each network interface that has one (Linux; elsewhere none)."""
    import struct

    try:
        import fcntl

        names = [name for _, name in socket.if_nameindex()]
    except (ImportError, AttributeError, OSError):
        return []
    found = []
    for name in names:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                req = struct.pack("256s", name[:15].encode())
                found.append(socket.inet_ntoa(fcntl.ioctl(s.fileno(), 0x8915, req)[20:24]))
            except OSError:  # no IPv4 address (SIOCGIFADDR fails)
                continue
    return found


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def _rule(ident: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict:
    return {"id": ident, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": key_exprs}  # fmt: skip


def _writes(run: str, role: str, ident: str) -> list[tuple[list[str], list[str]]]:
    """What one member may send: ``(message kinds, key expressions)`` pairs."""
    token = (["liveliness_token"], [keys.alive(run, role, ident)])
    put = ["put", "delete"]
    if role == "operator":
        return [(put, [keys.link(run)])]
    if role == "router":  # a relay: each router checks its own members, the mesh passes it on
        return [(_EVERY_MESSAGE, [keys.all(run)])]
    logs = keys.log(run, role, ident)
    if role == "agent":
        dg = keys.Member(role, ident).dg
        assert dg is not None, ident
        own = f"{keys.setpoint(run, dg).rsplit('/', 1)[0]}/**"
        return [token, (put, [own, keys.event(run, role, ident), keys.stats(run, role, ident),
                              keys.ack(run, role, ident), logs])]  # fmt: skip
    if role == "plant":
        own = f"{keys.clock(run).rsplit('/', 1)[0]}/**"
        answers = [own, keys.setpoint_all(run)]  # its queryables: states, set points in force
        return [token, (put, [own, keys.event(run, role, ident), keys.stats(run, role, ident),
                              logs]),
                (["declare_queryable", "reply"], answers)]  # fmt: skip
    if role == "recorder":  # a recorder started in its place has its own token, segment<n>
        every = f"{logs.rsplit('/', 1)[0]}/*"  # and its own log key
        tokens = [keys.alive_all(run, "recorder"), keys.recorded_all(run)]
        return [(["liveliness_token"], tokens), (put, [every])]
    if role == "launcher":
        return [token, (put, [keys.control_all(run), keys.event(run, role, ident), logs]),
                (["declare_queryable", "reply"], [keys.config(run)])]  # fmt: skip
    return []
