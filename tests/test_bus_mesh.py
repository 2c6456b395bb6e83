"""Two secured routers meshed over mutual TLS: each checks its own members, the link relays.

::

    plant, recorder --tls--> hub router  <--tls, router/mesh--  router B  <--tls-- agent dg1
                             (users, acl)                       (users, acl)
    agent dg1's own set point   --> B --> hub --> recorder
    agent dg1's forged DG2 one  --X B (dropped where it joined)
    the plant's clock           --> hub --> B --> agent dg1
    secured --connect over tcp/ --X refused: one line, exit code 2

A forged message goes before a genuine one of the same session, so once the genuine one is in,
a forged one that had passed would be in too.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bus import keys, security
from bus.router import RouterProcess
from bus.session import free_port, open_session

pytestmark = pytest.mark.processes

RUN = "mesh"


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    """A hub router and router B joined to it, both secured; yields (hub, b, creds)."""
    creds = security.generate(2)
    folder = tmp_path_factory.mktemp("mesh")
    users, acl = security.write_router_files(folder, RUN, creds)
    hub_files, files = security.make_tls(folder, creds, security.tls_hosts(["tls/127.0.0.1:0"]))
    creds = security.with_tls(creds, files)
    with (
        RouterProcess(["tls/127.0.0.1:0"], users=users, acl=acl, tls=hub_files) as hub,
        RouterProcess(["tls/127.0.0.1:0"], users=users, acl=acl, connect=[hub.locator],
                      credentials=creds[security.MESH]) as b,
    ):  # fmt: skip
        yield hub.locator, b.locator, creds


def _seen(session, key: str, payload: bytes, wanted: threading.Event, timeout: float) -> bool:
    """Put ``payload`` on ``key`` until ``wanted`` is set (the far side's subscription may still
    be on its way through the mesh); False if not within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        session.put(key, payload)
        if wanted.wait(0.2):
            return True
    return False


def test_a_member_behind_one_router_reaches_the_other_and_only_with_its_own_keys(mesh) -> None:
    hub, b, creds = mesh
    got: list[str] = []
    mine = threading.Event()

    def on_sample(sample) -> None:
        got.append(str(sample.key_expr))
        if str(sample.key_expr) == keys.setpoint(RUN, 1):
            mine.set()

    with (
        open_session(hub, mode="client", credentials=creds["recorder/main"]) as reader,
        reader.declare_subscriber(keys.all(RUN), on_sample),
        open_session(b, mode="client", credentials=creds["agent/dg1"]) as agent,
    ):
        agent.put(keys.setpoint(RUN, 2), b"{}")  # another DG's key: B drops it
        assert _seen(agent, keys.setpoint(RUN, 1), b"{}", mine, 30.0), got
    assert keys.setpoint(RUN, 2) not in got


def test_the_hub_s_messages_reach_a_member_behind_the_other_router(mesh) -> None:
    hub, b, creds = mesh
    ticked = threading.Event()
    with (
        open_session(b, mode="client", credentials=creds["agent/dg1"]) as agent,
        agent.declare_subscriber(keys.clock(RUN), lambda _s: ticked.set()),
        open_session(hub, mode="client", credentials=creds["plant/main"]) as plant,
    ):
        assert _seen(plant, keys.clock(RUN), b"{}", ticked, 30.0)


def test_a_secured_router_joins_others_over_mutual_tls_only(tmp_path: Path) -> None:
    creds = security.generate(1)
    users, acl = security.write_router_files(tmp_path, RUN, creds)
    peer = f"tcp/127.0.0.1:{free_port()}"  # refused before anything connects to it
    done = subprocess.run([sys.executable, "-m", "gridswarm.cli", "router", "--users", str(users),
                           "--acl", str(acl), "--connect", peer],
                          capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
    assert done.returncode == 2
    [line] = done.stderr.splitlines()
    assert line.startswith("gridswarm router: error:") and "mutual TLS" in line
