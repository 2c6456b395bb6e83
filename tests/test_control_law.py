"""The secondary control law alone, closed around an ideal inverter.

::

    agent i --(V_n, omega_n)--> ideal inverter: v_od = V_n - nQ Q, omega = omega_n - mP P
       ^                                                   |
       +---- own measurement (this tick), neighbours' consensus (last tick) <--+

With P and Q held, the errors obey e(k+1) = (I - c ts (L + gZ)) e(k) with neighbour values one
tick old. On the paper's 5-bus graph at c = 400, ts = 1 ms the measured rate (1% band) is
12.35 1/s pinning DG3 and 25.16 1/s pinning DG1 and DG3, pinned here to the last digit, and
below the c * phi(Z) that the analysis predicts (18.55 and 38.0 1/s; docs/architecture.md,
"The control law").
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.control import (
    AgentSpec,
    Consensus,
    ControlGains,
    Measurement,
    fresh,
    initial_state,
    share,
    step,
)
from selector.graphs import builtin
from selector.spectral import phi

RING5_GRAPH = builtin("ring5")
RING5_IN = {1: (2,), 2: (1, 3), 3: (2, 4), 4: (3,), 5: (1, 4)}  # DG j -> DG i: j in RING5_IN[i]


def _ideal_run(pins: set[int], ticks: int = 1500) -> np.ndarray:
    gains = ControlGains(ts=1e-3)  # the ideal inverter is stable at 1 ms (the dq plant is not)
    nq, mp, q, p = 1.3e-3, 9.4e-5, 5000.0, 8000.0
    specs = [AgentSpec(i, RING5_IN[i], i in pins, mp, nq) for i in range(1, 6)]
    v_n = np.full(5, 380.0)
    w_n = np.full(5, gains.omega_ref)
    v_od = v_n - nq * q + np.array([0.0, -1.0, -2.0, -3.0, 1.0])
    states = [
        initial_state(s, Measurement(v_od[k], w_n[k] - mp * p, p, q), v_n[k], w_n[k])
        for k, s in enumerate(specs)
    ]
    held: list[dict] = [{} for _ in specs]
    errors = []
    for tick in range(ticks):
        omega = w_n - mp * p
        errors.append(np.abs(v_od - gains.v_ref).max())
        shared = {}
        for k, spec in enumerate(specs):
            meas = Measurement(float(v_od[k]), float(omega[k]), p, q)
            states[k], sp = step(spec, gains, states[k], meas, fresh(held[k], tick, 50))
            v_n[k], w_n[k] = sp.v_n, sp.omega_n
            shared[spec.dg] = share(spec, gains, meas)
        for k, spec in enumerate(specs):
            for j in spec.in_neighbours:
                held[k][j] = (tick, shared[j])
        v_od = v_n - nq * q
    return np.array(errors)


def _rate(errors: np.ndarray, ts: float = 1e-3) -> float:
    """Convergence rate ln(100)/t_settle with the 1% band of the initial error."""
    outside = np.flatnonzero(errors > 0.01 * errors[0])
    return math.log(100.0) / (outside[-1] * ts)


@pytest.mark.parametrize(("pins", "expected"),
                         [({3}, 12.346300766724108), ({1, 3}, 25.164864404306513)])  # fmt: skip
def test_rate_equals_the_pinned_value(pins, expected):
    rate = _rate(_ideal_run(pins))
    assert rate == pytest.approx(expected, rel=1e-9)
    assert rate < 400 * phi(RING5_GRAPH, sorted(pins))  # the discrete loop is slower


def test_more_pins_converge_faster():
    assert _rate(_ideal_run({1, 3})) > 1.5 * _rate(_ideal_run({3}))


def test_handover_is_continuous():
    spec = AgentSpec(1, (2,), False, 1e-4, 1e-3)
    gains = ControlGains()
    meas = Measurement(370.0, 314.0, 4000.0, 3000.0)
    state = initial_state(spec, meas, 381.0, 314.5)
    # all errors equal and no pin: every consensus term is zero, set points stay where they were
    same = share(spec, gains, meas)
    _, sp = step(spec, gains, state, meas, {2: same})
    assert sp.v_n == pytest.approx(381.0)
    assert sp.omega_n == pytest.approx(314.5)


@given(
    e=st.lists(st.floats(-50, 50), min_size=3, max_size=3),
    mpp=st.lists(st.floats(0.0, 2.0), min_size=3, max_size=3),
)
def test_consensus_sum_vanishes_on_a_balanced_graph(e, mpp):
    """On an undirected unpinned graph the u_v and u_p terms sum to zero over the agents."""
    gains = ControlGains()
    nbrs = {1: (2, 3), 2: (1, 3), 3: (1, 2)}
    vals = {i: Consensus(e[i - 1], 0.0, mpp[i - 1]) for i in nbrs}
    total_v = total_w = 0.0
    for i, row in nbrs.items():
        spec = AgentSpec(i, row, False, 1.0, 0.0)
        meas = Measurement(gains.v_ref + e[i - 1], gains.omega_ref, mpp[i - 1], 0.0)
        state = initial_state(spec, meas, 380.0, 0.0)
        new, _ = step(spec, gains, state, meas, {j: vals[j] for j in row})
        total_v += new.v_int - state.v_int
        total_w += new.omega_n - state.omega_n
    assert total_v == pytest.approx(0.0, abs=1e-9)
    assert total_w == pytest.approx(0.0, abs=1e-9)


def test_missing_neighbour_contributes_nothing():
    spec = AgentSpec(2, (1, 3), True, 1e-4, 1e-3)
    gains = ControlGains(ts=1e-3)
    meas = Measurement(379.0, gains.omega_ref, 0.0, 0.0)
    state = initial_state(spec, meas, 380.0, gains.omega_ref)
    only1, _ = step(spec, gains, state, meas, {1: Consensus(0.0, 0.0, 0.0)})
    both, _ = step(
        spec, gains, state, meas, {1: Consensus(0.0, 0.0, 0.0), 3: Consensus(0.0, 0.0, 0.0)}
    )
    # each neighbour 1 V above pulls up by c ts 1 V = 0.4 V
    assert both.v_int - only1.v_int == pytest.approx(0.4)
