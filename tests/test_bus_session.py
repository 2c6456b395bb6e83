"""A real router process and sessions joining it: messages flow, readiness is seen by liveliness.

[python -m bus.router]  <-- tcp/127.0.0.1:<free port> -->  session A (pub)  session B (sub)
"""

import signal
import subprocess
import sys
import threading

import pytest
import zenoh

from bus import keys
from bus.decoder import Decoder
from bus.exceptions import BusError, BusTimeout
from bus.liveliness import AliveWatcher, declare_alive, wait_alive
from bus.messages import Setpoint, encode
from bus.router import RouterProcess
from bus.session import free_port, open_session, publisher, session_config

pytestmark = pytest.mark.processes
RUN = "t1"
WAIT = 15.0


@pytest.fixture(scope="module")
def router():
    r = RouterProcess()
    with r:
        yield r
    assert r.proc.returncode == 0  # SIGTERM ends it cleanly


@pytest.mark.parametrize("mode", ["client", "peer"])
def test_two_sessions_exchange_a_message(router, mode):
    key = keys.setpoint(RUN, 2)
    alive = keys.alive(RUN, "agent", keys.agent_id(2))
    msg = Setpoint(run=RUN, tick=7, t=0.007, sender="agent/dg2", dg=2, omega_n=314.0, v_n=381.2)
    got: list[zenoh.Sample] = []
    arrived = threading.Event()

    def on_sample(sample):
        got.append(sample)
        arrived.set()

    with (
        open_session(router.locator, mode=mode) as a,
        open_session(router.locator, mode=mode) as b,
        b.declare_subscriber(key, on_sample),
        declare_alive(b, alive),
    ):
        wait_alive(a, keys.alive_all(RUN), [alive], timeout=WAIT)
        with publisher(a, key) as pub:
            pub.put(encode(msg))
            assert arrived.wait(WAIT)
    sample = got[0]
    assert str(sample.key_expr) == key
    assert str(sample.encoding) == "application/json"
    assert sample.timestamp is not None  # timestamping on, also peer to peer
    assert Decoder(RUN, n_dg=5).decode(sample.payload.to_bytes(), Setpoint, key=key) == msg


def test_watcher_sees_tokens_come_and_go(router):
    changes = []
    mine = [keys.alive(RUN, "plant", "main"), keys.alive(RUN, "recorder", "main")]
    with (
        open_session(router.locator, mode="client") as s,
        AliveWatcher(
            s, keys.alive_all(RUN), on_change=lambda k, here: changes.append((k, here))
        ) as w,
    ):
        with open_session(router.locator) as other:
            with declare_alive(other, mine[0]), declare_alive(other, mine[1]):
                w.wait(mine, WAIT)
                assert w.present >= set(mine)
            w.wait_gone(mine, WAIT)
        assert w.lost >= set(mine)
    assert (mine[0], True) in changes and (mine[0], False) in changes


def test_wait_alive_times_out_naming_the_missing(router):
    missing = keys.alive(RUN, "agent", keys.agent_id(9))
    with open_session(router.locator) as s, pytest.raises(BusTimeout, match="agent/dg9"):
        wait_alive(s, keys.alive_all(RUN), [missing], timeout=0.3)


def test_session_started_before_the_router_joins_it_later():
    port = free_port()
    locator = f"tcp/127.0.0.1:{port}"
    box: dict = {}

    def join():
        try:
            with open_session(locator, mode="client") as s:
                box["routers"] = s.info.routers_zid()
        except BaseException as exc:
            box["error"] = exc

    joiner = threading.Thread(target=join)
    joiner.start()
    try:
        with RouterProcess(listen=[locator]) as r:
            assert r.locator == locator
            joiner.join(WAIT)
    finally:
        joiner.join()
    assert "error" not in box and len(box["routers"]) == 1


def test_no_router_is_a_clear_error():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        pytest.raises(ConnectionError, match="cannot open a zenoh client session"),
        open_session(endpoint, mode="client", timeout_ms=200),
    ):
        pass


def test_router_cli_bad_listen_fails_in_one_line():
    out = subprocess.run(
        [sys.executable, "-m", "bus.router", "--listen", "tcp/999.1.1.1:1"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    assert out.stdout == ""
    assert out.stderr.startswith("router: error:") and out.stderr.count("\n") == 1


def test_router_cli_ends_cleanly_on_sigint():
    with RouterProcess() as r:
        r.proc.send_signal(signal.SIGINT)
        assert r.proc.wait(WAIT) == 0


def test_bad_session_arguments():
    port = free_port()  # nothing listens or connects: only the arguments are checked
    with pytest.raises(BusError, match="connect endpoint"):
        session_config(f"127.0.0.1:{port}")
    with pytest.raises(BusError, match="mode"):
        session_config(f"tcp/127.0.0.1:{port}", mode="router")
    with pytest.raises(BusError, match="a client does not listen"):
        session_config(f"tcp/127.0.0.1:{port}", mode="client", listen="tcp/127.0.0.1:0")


def test_a_stopped_router_whose_close_never_returns_still_exits():
    # the close is replaced by a wait that never ends: the router's own bound must end it
    code = ("import threading, bus.router as r; r._exit_unless_closed(0.2, 'router'); "
            "threading.Event().wait()")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=WAIT)  # fmt: skip
    assert proc.returncode == 1
    assert "did not close within 0.2 s of the signal" in proc.stderr
