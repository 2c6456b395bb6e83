"""A realtime loop's schedule: a real-time priority where permitted, said when not; exact waits.

::

    elevate("plant") --sched_setscheduler(tid, SCHED_FIFO) for every tid in /proc/self/task-->
        permitted: done, in words       refused: ONE warning line, the run goes on as it is
    sleep_until(t): sleep to t - SPIN_S, then spin --> returns at t or later, never before
    recorder, realtime: elevate() every thread, then its writer ordinary() again
        inbox + Zenoh threads: SCHED_FIFO      writer thread: SCHED_OTHER, niced
    python -m bus.router --realtime --> serve(realtime=True)  (gridswarm router: no such flag)

The scheduler calls are replaced by recorders here (the test process itself must not become a
real-time one); what the kernel then does is the benchmark's business (bench/bus.py).
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
import time
from collections.abc import Iterator

import pytest

from bus import realtime, router
from gridswarm.recording import receiver


def test_every_thread_asked_for_fifo(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[int, int, int]] = []
    monkeypatch.setattr(os, "sched_setscheduler",
                        lambda tid, policy, param: calls.append((tid, policy,
                                                                 param.sched_priority)))
    tids = {int(t) for t in os.listdir("/proc/self/task")}
    text = realtime.elevate("plant")
    assert {c[0] for c in calls} == tids
    assert calls and all(c[1:] == (os.SCHED_FIFO, realtime.PRIORITY) for c in calls)
    assert text.startswith("SCHED_FIFO")


def test_refused_says_one_line(monkeypatch: pytest.MonkeyPatch,
                               caplog: pytest.LogCaptureFixture) -> None:  # fmt: skip
    def refuse(tid: int, policy: int, param: os.sched_param) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with caplog.at_level(logging.INFO, logger="bus.realtime"):
        text = realtime.elevate("agent 3")
    lines = [r for r in caplog.records if r.name == "bus.realtime"]
    assert len(lines) == 1 and lines[0].levelno == logging.WARNING
    assert "agent 3" in lines[0].getMessage() and "not permitted" in lines[0].getMessage()
    assert text == "no real-time scheduling"


@pytest.mark.parametrize("ahead", [-1e-3, 0.0, 1e-4, 2e-3])
def test_sleep_until_never_returns_early(ahead: float) -> None:
    target = time.perf_counter() + ahead
    late = realtime.sleep_until(target)
    assert time.perf_counter() >= target
    assert late >= 0.0


@pytest.fixture
def kernel(monkeypatch: pytest.MonkeyPatch) -> dict[int, int]:
    """A stand-in for the kernel's policies, tid -> policy (what os.sched_getscheduler says)."""
    policy: dict[int, int] = {}
    monkeypatch.setattr(os, "sched_setscheduler",
                        lambda tid, pol, param: policy.__setitem__(tid, pol))  # fmt: skip
    monkeypatch.setattr(os, "sched_getscheduler", lambda tid: policy.get(tid, os.SCHED_OTHER))
    return policy


@pytest.fixture
def inbox() -> Iterator[int]:
    """A thread alive beside the test's (the recorder's receiving one); yields its tid."""
    up, done = threading.Event(), threading.Event()
    thread = threading.Thread(target=lambda: (up.set(), done.wait(30.0)), name="inbox")
    thread.start()
    try:
        assert up.wait(30.0)
        assert thread.native_id is not None
        yield thread.native_id
    finally:
        done.set()
        thread.join(30.0)


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_recorder_writer_ordinary_receivers_fifo(
    kernel: dict[int, int], inbox: int, mode: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    niced: list[tuple[int, int]] = []
    monkeypatch.setattr(os, "nice", lambda inc: niced.append((threading.get_native_id(), inc)))
    writer = threading.get_native_id()
    receiver._prioritise(mode == "realtime", 5)  # on the writing thread, as RecordLoop.run
    tids = {int(t) for t in os.listdir("/proc/self/task")}
    others = tids - {writer}
    assert inbox in others
    assert os.sched_getscheduler(writer) == os.SCHED_OTHER
    want = os.SCHED_FIFO if mode == "realtime" else os.SCHED_OTHER
    assert {os.sched_getscheduler(t) for t in others} == {want}
    assert niced == [(writer, 5)]  # the writer's own nice; nobody else's


def test_router_realtime_flag_reaches_serve(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[bool] = []
    monkeypatch.setattr(router, "serve", lambda *a, **kw: seen.append(kw["realtime"]))
    monkeypatch.setattr(router.signal, "signal", lambda *a: None)  # not the test process's
    assert router.build_parser().parse_args([]).realtime is False
    assert router.run(router.build_parser().parse_args(["--realtime"])) == 0
    assert router.run(router.build_parser().parse_args([])) == 0
    assert seen == [True, False]


def test_external_router_has_no_realtime_flag() -> None:
    parser = argparse.ArgumentParser()
    router.add_router_arguments(parser)  # what `gridswarm router` offers
    with pytest.raises(SystemExit):
        parser.parse_args(["--realtime"])


def test_no_fifo_in_the_environment_asks_for_nothing(monkeypatch: pytest.MonkeyPatch,
                                                     caplog: pytest.LogCaptureFixture) -> None:
    calls: list[int] = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda tid, policy, param: calls.append(tid))
    monkeypatch.setenv(realtime.NO_FIFO_ENV, "1")
    with caplog.at_level(logging.INFO, logger="bus.realtime"):
        text = realtime.elevate("plant")
    assert calls == [] and text == "no real-time scheduling"
    assert any(realtime.NO_FIFO_ENV in r.getMessage() for r in caplog.records)
