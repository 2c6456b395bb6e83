"""The sparse dq solve by block elimination against one sparse LU of the whole matrix.

::

    W = I - gamma h J      ordered [ per-DG blocks | coupled currents, DG1's P ]
      = [[A, B],           A block-diagonal (13 states a DG and 2 an RL load at its bus,
                             or 11 where DGs share a bus)
         [C, D]]           x_rest = S^-1 (v_rest - C A^-1 v_loc), S = D - C A^-1 B
                           x_loc  = A^-1 (v_loc - B x_rest)

    ring:12 (one DG per bus)     ring:12 with DG2 moved to bus 1 (two DGs share a bus)
    ring:12, DG5 tripped         Schur complement dense (small) and as splu (forced)

Each case solves ``W x = v`` for random ``v`` both ways on the Jacobian at the droop steady
state, at the step size a control period uses: a backward error of round-off (at most 1e-14;
both give about 5e-18, a wrong entry anywhere gives order 1) and the same solution as the
LU's (1e-8 of its largest entry: W's rows span eight decades, so the two differ by more than
the last digit). A matrix with an entry between two blocks does not fit the plan: the solver
says so (None) and the integrator falls back to the plain LU. No timing here
(``bench/plant.py`` times it).
"""

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from plant import _blocks
from plant._blocks import block_solver
from plant.model import Simulator
from plant.systems import ring

GH = (1.0 + 1.0 / np.sqrt(2.0)) * 5e-4  # gamma h of ROS2 at one 0.5 ms period


def _w_at_steady(system, trip: int | None = None) -> tuple[sp.csc_matrix, object]:
    sim = Simulator(system, sparse=True)
    sim.initialise("steady", warmup=0.0)
    if trip is not None:
        sim.apply_event("dg_trip", dg=trip)
    sim.advance(5e-4)
    model = sim._engine.model
    jac = model.jac(sim._engine.yf[1:])
    w = sp.csc_matrix(sp.identity(jac.shape[0], format="csc") - GH * jac)
    return w, model.block_plan()


def _shared_bus() -> object:
    s = ring(12)
    return dataclasses.replace(s, dg_bus=(1, 1, *s.dg_bus[2:]))


def _backward_error(w: sp.csc_matrix, x: np.ndarray, v: np.ndarray) -> float:
    """Normwise, ``|W x - v| / (|W| |x| + |v|)`` in the max norm: round-off is about 1e-16."""
    norm_w = float(abs(w).sum(axis=1).max())
    return float(np.max(np.abs(w @ x - v)) / (norm_w * np.max(np.abs(x)) + np.max(np.abs(v))))


def _check(w: sp.csc_matrix, plan) -> None:
    solve = block_solver(plan, w)
    assert solve is not None
    lu = spla.splu(w)
    rng = np.random.default_rng(7)
    for _ in range(3):
        v = rng.standard_normal(w.shape[0])
        want, got = lu.solve(v), solve(v)
        assert _backward_error(w, got, v) <= 1e-14
        assert np.max(np.abs(got - want)) <= 1e-8 * np.max(np.abs(want))


@pytest.mark.parametrize("case", ["one_dg_a_bus", "shared_bus", "tripped"])
def test_block_solve_equals_whole_lu(case):
    system = _shared_bus() if case == "shared_bus" else ring(12)
    w, plan = _w_at_steady(system, trip=5 if case == "tripped" else None)
    # i_o joins the block alone on a bus, and then the RL load currents at the bus too
    loads = max(sum(ld.bus == b and ld.l > 0 for ld in system.loads) for b in system.dg_bus)
    assert plan.b == (11 if case == "shared_bus" else 13 + 2 * loads)
    assert case == "shared_bus" or plan.rest.size == 2 * len(system.lines) + 1
    _check(w, plan)


def test_schur_complement_as_sparse_lu(monkeypatch):
    monkeypatch.setattr(_blocks, "DENSE_SCHUR_MAX", 0)  # what a system of thousands of states gets
    w, plan = _w_at_steady(ring(12))
    _check(w, plan)


def test_entry_between_blocks_is_not_forced_into_the_plan():
    w, plan = _w_at_steady(ring(12))
    first, second = plan.flat[plan.b + 2], plan.flat[2 * plan.b + 2]  # DG2's and DG3's third
    w = sp.lil_matrix(w)
    w[first, second] = 0.5
    assert block_solver(plan, sp.csc_matrix(w)) is None

