"""The realtime cost model: what a tick costs, with the bus in it, from given component costs.

::

    plant 0.2 ms + slowest agent 0.05 ms             --> 0.25 ms in a row: ts 0.3 ms passes
    ... + 3 one-way bus hops of 0.1 ms               --> 0.55 ms in a row: ts 0.3 ms refused
    CPU 0.4 ms + 15 messages x 0.1 ms on 2 CPUs      --> 0.95 ms: the CPU term takes over
    a real router, two sessions (bus_cost)           --> a positive one-way latency and CPU

No timed assertion: the costs are given, or (bus_cost) only checked to be measured at all.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import pytest

from gridswarm.experiment.scenario import load_scenario
from gridswarm.run.calibrate import HOPS, BusCost, TickCost, bus_cost, refusal

CPU_ONLY = TickCost(plant_s=2e-4, agent_s=5e-5, recorder_s=1e-5, cpu_s=4e-4, cpus=2, ticks=100,
                    messages=15)


def _with_bus(one_way_s: float, per_msg_s: float = 0.0) -> TickCost:
    return dataclasses.replace(CPU_ONLY, bus=BusCost(one_way_s=one_way_s,
                                                     cpu_per_msg_s=per_msg_s, rounds=40))


def test_bus_hops_lengthen_the_critical_path():
    assert CPU_ONLY.floor_s == pytest.approx(2.5e-4)  # plant + agent > CPU / 2 = 0.2 ms
    cost = _with_bus(1e-4)
    assert cost.path_s == pytest.approx(2.5e-4 + HOPS * 1e-4)
    assert cost.floor_s == pytest.approx(5.5e-4)
    assert "3 bus hops of 0.1 ms" in cost.describe() and "0.55 ms" in cost.describe()
    assert "bus not measured" in CPU_ONLY.describe()


def test_bus_cpu_counts_per_message_over_the_cpus():
    cost = _with_bus(1e-5, per_msg_s=1e-4)
    assert cost.total_cpu_s == pytest.approx(4e-4 + 15 * 1e-4)
    assert cost.floor_s == pytest.approx((4e-4 + 15e-4) / 2)  # the CPU term is the larger
    assert "for 15 messages" in cost.describe()


@pytest.fixture(scope="module")
def ring5(tmp_path_factory):
    path: Path = tmp_path_factory.mktemp("calib") / "r.toml"
    path.write_text('[run]\nsystem = "ring5"\nduration = 0.1\nts = 3e-4\n'
                    '[control]\npins = [3]\nc_v = 40.0\nc_w = 40.0\nc_p = 40.0\n')
    return load_scenario(path)


def test_a_period_the_cpu_holds_is_refused_once_the_bus_is_in(ring5):
    """ts 0.3 ms: above plant + agent (0.25 ms), below with three 0.1 ms hops (0.55 ms)."""
    assert refusal(ring5, CPU_ONLY) is None
    line = refusal(ring5, _with_bus(1e-4))
    assert line is not None and "cannot hold ts = 0.3 ms" in line
    assert "could hold ts = 0.55 ms" in line and "--force" in line and "\n" not in line


@pytest.mark.processes
def test_bus_cost_is_measured_through_a_real_router_within_its_budget():
    t0 = time.perf_counter()
    bus = bus_cost("peer", budget_s=1.5)
    took = time.perf_counter() - t0
    assert bus is not None and bus.rounds >= 3
    assert bus.one_way_s > 0 and bus.cpu_per_msg_s >= 0
    assert took < 10, f"bus_cost took {took:.1f} s"  # generous: its budget is 1.5 s
