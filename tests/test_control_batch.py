"""The control law over every DG at once equals the per-agent law bitwise.

::

    random graph, gains, measurements, ticks     per DG: agents.control.step(spec, ..., fresh(held))
              |                                                 |
              +--> Batch.step / Lean.step (all DGs) ==  bitwise  ==+

Several ticks in a row on a random directed graph (some DGs with no in-neighbour, some pinned),
with DGs that stop running at random (their last value ages past ``max_age`` and drops out of the
sums, as a silent neighbour's does), against the scalar law fed exactly what an agent's intake
holds. Then ``gridswarm simulate`` batched against agent by agent, with a DG trip.
"""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.control import (
    AgentSpec,
    Consensus,
    ControlGains,
    ControlState,
    Measurement,
    fresh,
    initial_state,
    share,
    step,
)
from agents.control_batch import Batch, Lean

floats = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False, width=64)


@st.composite
def cases(draw):
    n = draw(st.integers(1, 9))
    in_nb = []
    for i in range(n):
        others = [j for j in range(1, n + 1) if j != i + 1]
        nb = draw(st.lists(st.sampled_from(others), unique=True) if others else st.just([]))
        in_nb.append(tuple(nb))  # any order: the sums follow it
    specs = [AgentSpec(dg=i + 1, in_neighbours=in_nb[i], pinned=draw(st.booleans()),
                       mp=draw(st.floats(1e-6, 1e-3)), nq=draw(st.floats(1e-5, 1e-2)))
             for i in range(n)]
    gains = ControlGains(c_v=draw(st.floats(0, 1e3)), c_w=draw(st.floats(0, 1e3)),
                         c_p=draw(st.floats(0, 1e3)), g=draw(st.floats(0, 2)),
                         v_ref=draw(st.floats(100, 500)), omega_ref=draw(st.floats(300, 330)),
                         ts=draw(st.floats(1e-5, 1.0)))
    ticks = draw(st.integers(1, 6))
    meas = [[Measurement(gains.v_ref + draw(floats), gains.omega_ref + draw(floats),
                         draw(floats) * 10, draw(floats) * 10) for _ in range(n)]
            for _ in range(ticks)]
    stop = [draw(st.integers(0, ticks + 1)) for _ in range(n)]  # the tick each DG stops at
    start = [(draw(floats), draw(floats)) for _ in range(n)]  # small too: no bit hidden
    return specs, gains, draw(st.integers(1, 3)), meas, stop, start


def scalar(specs, gains, max_age, meas, stop, start):
    """Every tick through agents.control, fed what each agent's intake would hold."""
    n = len(specs)
    held: dict[int, tuple[int, Consensus]] = {}  # what every receiver holds (no impairment)
    states: list[ControlState | None] = [None] * n
    w, v = [s[1] for s in start], [s[0] for s in start]
    out = []
    for k, ms in enumerate(meas):
        shared = {}
        for i, spec in enumerate(specs):
            if k >= stop[i]:
                continue
            state = states[i] or initial_state(spec, ms[i], v[i], w[i])
            states[i], sp = step(spec, gains, state, ms[i], fresh(held, k, max_age))
            w[i], v[i] = sp.omega_n, sp.v_n
            shared[spec.dg] = (k, share(spec, gains, ms[i]))
        held.update(shared)
        out.append((list(w), list(v)))
    return out


@pytest.mark.parametrize("cls", [Batch, Lean])
@settings(max_examples=150, deadline=None)
@given(case=cases())
def test_batch_equals_the_law_per_dg_bitwise(cls, case):
    specs, gains, max_age, meas, stop, start = case
    want = scalar(specs, gains, max_age, meas, stop, start)
    b = cls(specs, gains, max_age)
    v0, w0 = (np.array([s[q] for s in start]) for q in (0, 1))
    b.start(np.array([m.q for m in meas[0]]), v0, w0)
    stop_a = np.array(stop)
    for k, ms in enumerate(meas):
        v_od, omega, p, q = (np.array([getattr(m, f) for m in ms])
                             for f in ("v_od", "omega", "p", "q"))
        b.step(k, v_od, omega, p, q, running=stop_a > k)
        w, v = want[k]
        # bitwise: the same float64 bits, not merely close
        assert b.omega_n.tobytes() == np.array(w).tobytes(), (k, b.omega_n, w)
        assert b.v_n.tobytes() == np.array(v).tobytes(), (k, b.v_n, v)


@pytest.mark.parametrize("cls", [Batch, Lean])
def test_a_neighbour_older_than_max_age_drops_out(cls):
    """DG2 stops after tick 0: DG1 uses its value at tick 1 (age 1) but not at tick 2 (age 2)."""
    gains = ControlGains(c_v=100.0, c_w=0.0, c_p=0.0, g=0.0, ts=1e-3)
    specs = [AgentSpec(1, (2,), False, 1e-4, 0.0), AgentSpec(2, (1,), False, 1e-4, 0.0)]
    b = cls(specs, gains, 1)
    b.start(np.zeros(2), np.full(2, 380.0), np.full(2, gains.omega_ref))
    v_od = np.array([380.0, 370.0])
    zero = np.zeros(2)
    b.step(0, v_od, np.full(2, gains.omega_ref), zero, zero)
    vi0 = float(b.v_int[0])
    b.step(1, v_od, np.full(2, gains.omega_ref), zero, zero, running=np.array([True, False]))
    assert float(b.v_int[0]) < vi0  # DG2 is 10 V below: DG1 lowers its voltage
    vi1 = float(b.v_int[0])
    b.step(2, v_od, np.full(2, gains.omega_ref), zero, zero, running=np.array([True, False]))
    assert float(b.v_int[0]) == vi1  # stale: no term, DG1 (on reference, unpinned) holds


TRIP = """
[run]
system = "ring5"
duration = 0.08
warmup = 0.05
seed = 0
[control]
pins = [3]
[[event]]
t = 0.03
kind = "dg_trip"
dg = 5
"""


@pytest.mark.parametrize("lean_below", [0, 1000])
def test_simulate_batched_equals_agent_by_agent(monkeypatch, lean_below):
    """The engine's batch (numpy or lean) against its per-agent path: trajectories, set points,
    message counts and events bitwise, with DG5 tripping at 30 ms."""
    from agents import control_batch
    from gridswarm.experiment import engine
    from gridswarm.experiment.scenario import parse_scenario, resolve

    monkeypatch.setattr(control_batch, "LEAN_BELOW", lean_below)
    exp = resolve(parse_scenario(TRIP, source="<trip>"), text=TRIP)
    runs = {}
    for batched in (True, False):
        monkeypatch.setattr(engine._Agents, "batched", batched)
        runs[batched] = engine.simulate(exp)
    a, b = runs[True], runs[False]
    for key in ("v_od", "omega", "p", "q"):
        assert np.array_equal(getattr(a.traj, key), getattr(b.traj, key)), key
    assert np.array_equal(a.omega_n, b.omega_n) and np.array_equal(a.v_n, b.v_n)
    assert a.traj.tripped is not None and a.traj.tripped[-1, 4]
    assert [msgspec.to_builtins(s) for s in a.stats] == [msgspec.to_builtins(s) for s in b.stats]
    assert a.traj.events == b.traj.events
