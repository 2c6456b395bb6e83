"""A realtime loop's schedule: a real-time priority where permitted, said when not; exact waits.

::

    elevate("plant") --sched_setscheduler(tid, SCHED_FIFO) for every tid in /proc/self/task-->
        permitted: done, in words       refused: ONE warning line, the run goes on as it is
    sleep_until(t): sleep to t - SPIN_S, then spin --> returns at t or later, never before

The scheduler calls are replaced by recorders here (the test process itself must not become a
real-time one); what the kernel then does is the benchmark's business (bench/bus.py).
"""

from __future__ import annotations

import logging
import os
import time

import pytest

from bus import realtime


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
