"""Secured runs: a user and password per process, and the router's access-control list.

With ``security = true`` in a scenario, every process of the run joins the router as a
``client`` (so every message passes the router, the one place that checks it) with a user and
a password generated for this run only, and the router denies everything the list below does
not allow. Each process may read the whole run, and may write only its own keys::

    agent/dg<i>    gs/<run>/agent/dg<i>/**, its Stats, the event log, its liveliness token
    plant/main     gs/<run>/plant/** (states, clock), Stats, events; answers queries on
                   its states and on the set points in force (gs/<run>/agent/*/setpoint)
    recorder/main  nothing but its liveliness token (it only reads)
    launcher/main  gs/<run>/control/** (start, stop, the config queryable), events
    operator       gs/<run>/control/link (``gridswarm link`` on a secured run)

A process without credentials, or with a wrong password, cannot join; one with an agent's
credentials cannot publish another agent's set point (the router drops it). A process reads
its credentials from :data:`ENV_USER` and :data:`ENV_PASSWORD`, never from its command line,
which other users of the machine can see. On several machines the router should also listen
on TLS (Zenoh's ``tls/`` endpoints, with certificates), which this module does not set up.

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

import json
import os
import secrets
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from bus import keys

__all__ = [
    "ENV_PASSWORD",
    "ENV_USER",
    "Credentials",
    "access_control",
    "from_env",
    "generate",
    "write_private",
    "write_router_files",
]

ENV_USER = "GRIDSWARM_USER"
"""Environment variable holding a process's user name on a secured run."""

ENV_PASSWORD = "GRIDSWARM_PASSWORD"
"""Environment variable holding a process's password on a secured run."""

_EVERY_MESSAGE = [
    "put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
]  # fmt: skip
_READ = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]


@dataclass(frozen=True)
class Credentials:
    """A user name and password of one process of a secured run."""

    user: str
    password: str

    def env(self) -> dict[str, str]:
        """The environment variables that hand these credentials to a child process."""
        return {ENV_USER: self.user, ENV_PASSWORD: self.password}

    def __repr__(self) -> str:  # never print a password
        return f"Credentials(user={self.user!r}, password=<hidden>)"


def generate(n_dg: int) -> dict[str, Credentials]:
    """Fresh credentials for every process of a run with ``n_dg`` agents.

    Keys are ``"<role>/<id>"`` (``agent/dg1`` ... ``agent/dg<n>``, ``plant/main``,
    ``recorder/main``, ``launcher/main``, ``operator/main``); passwords are 32 random bytes.
    """
    members = [("agent", keys.agent_id(i)) for i in range(1, n_dg + 1)]
    members += [("plant", "main"), ("recorder", "main"), ("launcher", "main"),
                ("operator", "main")]  # fmt: skip
    return {
        f"{role}/{ident}": Credentials(f"{role}-{ident}", secrets.token_urlsafe(32))
        for role, ident in members
    }


def access_control(run: str, creds: Mapping[str, Credentials]) -> dict:
    """The router's ``access_control`` config for ``run`` (default deny; see the module doc)."""
    everything = f"{keys.all(run)}"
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
    if not user and not password:
        return None
    if not user or not password:
        raise ValueError(f"{ENV_USER} and {ENV_PASSWORD}: set both or neither")
    return Credentials(user, password)


def write_private(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` readable by the owner only (created so, never widened)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)


# ---- helpers ------------------------------------------------------------------------------
def _rule(ident: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict:
    return {"id": ident, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": key_exprs}  # fmt: skip


def _writes(run: str, role: str, ident: str) -> list[tuple[list[str], list[str]]]:
    """What one member may send: ``(message kinds, key expressions)`` pairs."""
    token = (["liveliness_token"], [keys.alive(run, role, ident)])
    put = ["put", "delete"]
    if role == "agent":
        dg = int(ident[2:])
        own = f"{keys.setpoint(run, dg).rsplit('/', 1)[0]}/**"
        return [token, (put, [own, keys.event(run), keys.stats(run, role, ident)])]
    if role == "plant":
        own = f"{keys.clock(run).rsplit('/', 1)[0]}/**"
        answers = [own, keys.setpoint_all(run)]  # its queryables: states, set points in force
        return [token, (put, [own, keys.event(run), keys.stats(run, role, ident)]),
                (["declare_queryable", "reply"], answers)]  # fmt: skip
    if role == "recorder":
        return [token]
    if role == "launcher":
        return [token, (put, [keys.control_all(run), keys.event(run)]),
                (["declare_queryable", "reply"], [keys.config(run)])]  # fmt: skip
    if role == "operator":
        return [(put, [keys.link(run)])]
    return []
