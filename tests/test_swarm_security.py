"""A secured run: a user and password per process, and a router that checks every message.

::

    agent-dg1 --(own keys only)--> router (users.txt, acl.json) --> everyone who may read
    no credentials / wrong password --X  router
    agent-dg1 --setpoint of DG2--X  router (dropped: not its key)
    over tls/: no client certificate, or plain tcp/ to the TLS port --X  router

At the bus: a session without credentials or with a wrong password cannot join, and a member
can publish its own keys only. A forged message is followed by a marker on the sender's own
key; one session's messages keep their order, so once the marker is in, a forged message that
had passed would be in too. Over TLS a member also needs its certificate from the run's CA.
Then a whole secured ``gridswarm run`` (over TCP and over mutual TLS) computes exactly what the
open run computes, and leaves no credential behind.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from bus import keys, security
from bus import messages as bm
from bus.liveliness import AliveWatcher, declare_alive
from bus.router import RouterProcess
from bus.session import open_session
from bus.wake import Waker
from gridswarm.recording.mcap.reader import read_summary
from gridswarm.recording.readback import read_trajectory

pytestmark = pytest.mark.processes

RUN = "sec"


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    """A secured router for run ``sec`` with 3 agents; yields (locator, credentials)."""
    creds = security.generate(3)
    folder = tmp_path_factory.mktemp("secrets")
    users, acl = security.write_router_files(folder, RUN, creds)
    assert users.stat().st_mode & 0o077 == 0 and acl.stat().st_mode & 0o077 == 0
    with RouterProcess(users=users, acl=acl) as router:
        yield router.locator, creds


@pytest.fixture
def reader(secured):
    """The recorder's credentials, subscribed to the whole run; yields (session, subscriber)."""
    import zenoh

    locator, creds = secured
    with (
        open_session(locator, mode="client", credentials=creds["recorder/main"]) as session,
        session.declare_subscriber(keys.all(RUN), zenoh.handlers.FifoChannel(1024)) as sub,
        declare_alive(session, keys.alive(RUN, "recorder", "main")),
    ):
        yield session, sub


def _setpoint(dg: int, sender: str = "agent/dg1") -> bytes:
    return bm.encode(bm.Setpoint(run=RUN, tick=1, t=1e-3, sender=sender, dg=dg, omega_n=314.2,
                                 v_n=380.0))  # fmt: skip


def _forge(secured, reader, member: str, forged: list[tuple[str, bytes]],
           marker: str) -> list[str]:  # fmt: skip
    """Publish ``forged``, then a marker on ``marker``, as ``member``; return the keys received.

    Fails if the marker has not come within 20 s (a waker ends the wait).
    """
    locator, creds = secured
    reading, sub = reader
    with (
        open_session(locator, mode="client", credentials=creds[member]) as session,
        AliveWatcher(session, keys.alive_all(RUN)) as watcher,
        Waker(reading, period=0.05) as waker,
    ):
        watcher.wait([keys.alive(RUN, "recorder", "main")], timeout=20)  # its subscriber too
        for key, data in forged:
            session.put(key, data)
        session.put(marker, _setpoint(1))
        got: list[str] = []
        waker.block(marker, time.monotonic() + 20)
        while not got or got[-1] != marker:
            sample = sub.recv()
            assert not waker.overdue(), f"no marker on {marker} within 20 s; got {got}"
            got.append(str(sample.key_expr))
        return got


@pytest.mark.parametrize("password", [None, "wrong"])
def test_no_join_without_the_right_password(secured, password) -> None:
    locator, creds = secured
    who = None if password is None else security.Credentials(creds["agent/dg1"].user, password)
    with (
        pytest.raises(ConnectionError, match="cannot open a zenoh client session"),
        open_session(locator, mode="client", credentials=who, timeout_ms=1500),
    ):
        pass


def test_an_agent_publishes_its_own_keys_only(secured, reader) -> None:
    forged = [
        (keys.setpoint(RUN, 2), _setpoint(2, "agent/dg2")),  # another agent's set point
        (keys.output(RUN, 2), b"{}"),  # another agent's Output
        (keys.state(RUN, 1), b"{}"),  # the plant's key
        (keys.stop(RUN), b"{}"),  # the launcher's
    ]
    got = _forge(secured, reader, "agent/dg1", forged, keys.setpoint(RUN, 1))
    assert got == [keys.setpoint(RUN, 1)]
    for own in (keys.consensus(RUN, 1), keys.output(RUN, 1)):
        assert _forge(secured, reader, "agent/dg1", [], own) == [own]


def test_the_operator_commands_links_and_nothing_else(secured, reader) -> None:
    forged = [(keys.stop(RUN), b"{}"), (keys.setpoint(RUN, 1), _setpoint(1))]
    got = _forge(secured, reader, "operator/main", forged, keys.link(RUN))
    assert got == [keys.link(RUN)]


def test_what_each_member_may_write_is_its_own() -> None:
    """The list itself: the recorder only declares its tokens and logs; nobody writes another's
    keys."""
    creds = security.generate(4)
    acl = security.access_control(RUN, creds)
    rules = {r["id"]: r for r in acl["rules"]}
    by_subject = {p["subjects"][0]: [rules[r] for r in p["rules"]] for p in acl["policies"]}
    recorder = by_subject["recorder/main"]
    assert [(r["messages"], r["key_exprs"]) for r in recorder] == [
        # main or segment<n>, and one per Stats it has written (its member waits for it)
        (["liveliness_token"], [keys.alive_all(RUN, "recorder"), keys.recorded_all(RUN)]),
        (["put", "delete"], [f"{keys.log(RUN, 'recorder', 'main').rsplit('/', 1)[0]}/*"])]
    for i in range(1, 5):
        written = {k for r in by_subject[f"agent/dg{i}"] for k in r["key_exprs"]}
        assert all(f"/dg{i}" in k for k in written), written  # its events too: event/agent/dg<i>
    assert acl["default_permission"] == "deny"
    assert all(r["flows"] == ["ingress"] for r in rules.values() if r["id"] != "deliver")


def _run(run_swarm, fast_ring5, tmp_path: Path, secure: bool, *extra: str):
    name = f"ring5_{'secured' if secure else 'open'}"
    scenario = fast_ring5(tmp_path / f"{name}.toml", security=secure)
    return run_swarm(scenario, tmp_path / name, *extra)


@pytest.mark.parametrize("extra", [(), ("--listen", "tls/127.0.0.1:0")], ids=["tcp", "tls"])
def test_a_secured_run_computes_what_the_open_run_does(run_swarm, fast_ring5, tmp_path: Path,
                                                        extra) -> None:  # fmt: skip
    done = _run(run_swarm, fast_ring5, tmp_path, True, *extra)
    report, out, stderr = done.report, done.out, done.stderr  # report: the run ended with 0
    plain = _run(run_swarm, fast_ring5, tmp_path, False)
    assert plain.returncode == 0, plain.stderr
    a, b = read_trajectory(out / "run.mcap"), read_trajectory(plain.out / "run.mcap")
    for name in ("t", "v_od", "omega", "p", "q"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert read_summary(out / "run.mcap").message_count == report["messages"]["sent_total"]
    # the credentials lived in a private folder that is gone, and never in the run's files
    [line] = [ln for ln in stderr.splitlines() if "secured run" in ln]
    assert not Path(line.split(" in ")[1].split(" (")[0]).parent.exists()
    names = {p.name for p in out.rglob("*")}
    assert not names & {"users.txt", "acl.json", "operator.env"}
    assert all(b"password" not in p.read_bytes().lower() for p in out.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def over_tls(tmp_path_factory):
    """A secured router for run ``sec`` on a ``tls/`` endpoint with mutual TLS."""
    creds = security.generate(1)
    folder = tmp_path_factory.mktemp("tls")
    users, acl = security.write_router_files(folder, RUN, creds)
    router_files, files = security.make_tls(folder, creds, security.tls_hosts(["tls/127.0.0.1:0"]))
    assert all(f.key.stat().st_mode & 0o077 == 0 for f in [router_files, *files.values()])
    with RouterProcess(["tls/127.0.0.1:0"], users=users, acl=acl, tls=router_files) as router:
        yield router.locator, creds, security.with_tls(creds, files)


def test_over_tls_a_member_needs_its_certificate(over_tls) -> None:
    locator, plain, with_files = over_tls
    assert locator.startswith("tls/")
    with open_session(locator, mode="client", credentials=with_files["plant/main"]) as session:
        assert session.info.routers_zid()  # joined through the TLS link
    for who, where in [(plain["plant/main"], locator),  # a password but no certificate
                       (with_files["plant/main"], locator.replace("tls/", "tcp/"))]:  # fmt: skip
        with (
            pytest.raises(ConnectionError, match="cannot open a zenoh client session"),
            open_session(where, mode="client", credentials=who, timeout_ms=1500),
        ):
            pass


@pytest.mark.parametrize("files", ["users-missing", "acl-not-json", "acl-wrong-type"])
def test_a_router_with_bad_security_files_gives_one_line(tmp_path: Path, files: str) -> None:
    import subprocess
    import sys

    bad = tmp_path / "bad"
    if files == "acl-not-json":
        bad.write_text("{")
    elif files == "acl-wrong-type":
        bad.write_text('{"enabled": 3}')
    flag = "--users" if files.startswith("users") else "--acl"
    done = subprocess.run([sys.executable, "-m", "bus.router", flag, str(bad)],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 2 and done.stdout == ""
    [line] = done.stderr.strip().splitlines()
    assert line.startswith("router: error:")
    assert str(bad) in line or "not a valid access list" in line
