"""A run's credentials as the launcher hands them out, and how a process elsewhere joins.

On a secured run (``[run] security = true``) :func:`make_credentials` makes one credential per
process (:func:`bus.security.generate`), writes the router's user list and ACL into a private
folder (mode 0700, deleted at the end of the run) and, when the router listens on TLS, the
certificates for the names of this host; :func:`child_env` is a child's environment, ours
without any credential plus its own. :func:`invite_external` says how each external agent
(``--external``) and a router of another host join the run, with the credentials they need.
"""

from __future__ import annotations

import logging
import os
import shlex
import tempfile
from collections.abc import Sequence
from pathlib import Path

from bus import keys, security

__all__ = ["child_env", "invite_external", "make_credentials"]

log = logging.getLogger("gridswarm.run.launcher")  # said as the launcher's own lines


def make_credentials(
    run_id: str, n_dg: int, listen: Sequence[str], tls_names: Sequence[str]
) -> tuple[dict[str, security.Credentials], Path, security.TlsFiles | None]:
    """Credentials per member, the private folder of the router's files, its TLS files (if any).

    ``listen`` are the router's endpoints (a ``tls/`` one makes certificates for their hosts and
    ``tls_names``); ``operator.env`` in the folder is what ``gridswarm link`` takes.
    """
    creds = security.generate(n_dg)
    secrets = Path(tempfile.mkdtemp(prefix=f"gs-{run_id}-"))  # mode 0700
    security.write_router_files(secrets, run_id, creds)
    router_tls = None
    if any(endpoint.startswith("tls/") for endpoint in listen):
        hosts = list(dict.fromkeys([*security.tls_hosts(listen), *tls_names]))
        router_tls, files = security.make_tls(secrets, creds, hosts)
        creds = security.with_tls(creds, files)
        log.info("TLS certificates for %s in %s", ", ".join(hosts), secrets)
    creds["operator/main"].write_env(secrets / "operator.env")
    log.warning("secured run: credentials for 'gridswarm link' in %s (deleted at the end)",
                secrets / "operator.env")
    return creds, secrets, router_tls


def child_env(
    creds: dict[str, security.Credentials] | None, member: str | None
) -> dict[str, str]:
    """A child's environment: ours without credentials, plus ``member``'s on a secured run."""
    env = {k: v for k, v in os.environ.items() if k not in security.ENV_ALL}
    if creds is not None and member is not None:
        env.update(creds[member].env())
    return env


def invite_external(
    run_id: str,
    external: Sequence[int],
    locators: Sequence[str],
    creds: dict[str, security.Credentials] | None,
    secrets: Path | None,
) -> None:
    """Say how each external agent joins (and where its credentials are, if secured)."""
    locator = locators[0]
    for dg in external:
        cmd = (f"gridswarm agent --run {run_id} --dg {dg} --connect {locator} "
               "--bus-mode client")  # fmt: skip
        if creds is not None and secrets is not None:
            path = secrets / f"agent-dg{dg}.env"
            creds[f"agent/{keys.agent_id(dg)}"].write_env(path)
            cmd = f"(set -a; . {shlex.quote(str(path))}; set +a; exec {cmd})"
        also = f" (the router also listens on {' '.join(locators[1:])})"
        log.warning("waiting for DG%d's agent to join: %s%s", dg, cmd,
                    also if len(locators) > 1 else "")
    if external:
        _invite_routers(locator, creds, secrets)


def _invite_routers(
    locator: str, creds: dict[str, security.Credentials] | None, secrets: Path | None
) -> None:
    """Say how a router of another host joins this one (the agents there join it instead)."""
    proto = locator.split("/", 1)[0]
    cmd = f"gridswarm router --listen {proto}/HOST:7447 --connect {locator}"
    if creds is not None and secrets is not None:
        path = secrets / "router-mesh.env"
        creds[security.MESH].write_env(path)
        cmd += (f" --users {shlex.quote(str(secrets / 'users.txt'))}"
                f" --acl {shlex.quote(str(secrets / 'acl.json'))}")
        cmd = f"(set -a; . {shlex.quote(str(path))}; set +a; exec {cmd})"
    named = ("; HOST one that the certificates name: this host's, or a --tls-name"
             if proto == "tls" else "")  # fmt: skip
    log.warning("a router joins the mesh: %s (then an agent there joins with --connect "
                "%s/HOST:7447%s)", cmd, proto, named)
