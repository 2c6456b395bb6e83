"""The plant's sparse path against its dense one, on a 20-DG ring, and the sparsity of its cost.

::

    DG1   DG2         DG20        ring:20 (bidram4's DG types, lines and loads around a ring)
     |     |           |
    bus1--bus2-- ... --bus20--+
     |                        |      dq: DQModel(sparse=True) vs (sparse=False)
     +------------------------+      phasor: PhasorEngine(sparse=True) vs (sparse=False)

Both paths compute the same model: the same numbers to round-off, compared at each figure's own
scale (a tolerance far below the integrator's own error, far above the last digit). The
nonzeros of the Jacobian and of the right-hand side's matrix grow linearly in N (a fixed number
per DG on a ring), which is what makes every cost of a step linear in N. No timing here.
"""

import numpy as np
import pytest

from plant._dq import DQModel
from plant.exceptions import DivergedError
from plant.linear import linearise
from plant.model import HOLD_S, Simulator
from plant.systems import ring

N = 20


def _schedule(sim: Simulator) -> np.ndarray:
    """From the droop steady state: 20 ms, set-point step, 20 ms, load step at bus 3, 20 ms."""
    sim.initialise("steady", warmup=0.0)
    ms = sim.run(0.02, 5e-4)
    w, v = sim.nominal_setpoints()
    sim.set_setpoints(w + 0.5, v + 3.0)
    ms += sim.run(0.02, 5e-4)
    sim.apply_event("load_on", bus=3, p=12000.0, q=1000.0)
    ms += sim.run(0.02, 5e-4)
    return np.array([[m.v_od, m.omega, m.p, m.q] for m in ms])  # (t, quantity, dg)


def _assert_close_at_scale(a: np.ndarray, b: np.ndarray, rel: float) -> None:
    """Each quantity within ``rel`` of its own largest magnitude over the run."""
    for k, name in enumerate(("v_od", "omega", "P", "Q")):
        scale = float(np.max(np.abs(b[:, k])))
        err = float(np.max(np.abs(a[:, k] - b[:, k])))
        assert err <= rel * scale, f"{name}: sparse and dense apart by {err:.3g} of {scale:.3g}"


@pytest.mark.parametrize("model", ["dq", "phasor"])
def test_sparse_and_dense_paths_agree_on_ring20(model):
    dense = Simulator(ring(N), model=model, sparse=False)
    sparse = Simulator(ring(N), model=model, sparse=True)
    a, b = _schedule(sparse), _schedule(dense)
    assert np.ptp(b[:, 2]) > 100.0  # the load step moved P: the comparison sees a transient
    _assert_close_at_scale(a, b, 1e-9)


def test_sparse_model_matches_dense_terms():
    s = ring(N)
    act = np.ones(N, dtype=bool)
    act[4] = False  # a tripped DG: its rows are empty in both forms
    d, sp_ = DQModel(s, s.loads, act, sparse=False), DQModel(s, s.loads, act, sparse=True)
    y = d.scales() * np.random.default_rng(3).uniform(-1.0, 1.0, d.n_full)
    y[0] = 0.0
    jd, js = d.jac_full(y), sp_.jac_sparse(y).toarray()
    assert np.max(np.abs(jd - js)) <= 1e-12 * np.max(np.abs(jd))
    fd, fs = d.rhs(y[1:].copy()), sp_.rhs(y[1:].copy())
    assert np.max(np.abs(fd - fs)) <= 1e-12 * np.max(np.abs(fd))
    od, os_ = d.outputs(y), sp_.outputs(y)
    assert np.allclose(od["v_bus"], os_["v_bus"], rtol=1e-12, atol=0.0)


def test_cost_structure_is_sparse_and_linear_in_n():
    nnz = {}
    for n in (10, 20, 40, 80):
        s = ring(n)
        m = DQModel(s, s.loads, np.ones(n, dtype=bool), sparse=True)
        y = m.scales() * np.random.default_rng(n).uniform(-1.0, 1.0, m.n_full)
        y[0] = 0.0
        nnz[n] = (m.jac_sparse(y).nnz, m._mz.nnz, m.n_full)
    for k in range(3):  # the same count per DG added, whatever N: a n + b
        per_dg = (nnz[20][k] - nnz[10][k]) / 10
        for n in (40, 80):
            assert (nnz[n][k] - nnz[10][k]) / (n - 10) == pytest.approx(per_dg, rel=0.02)
    per_state = nnz[80][0] / nnz[80][2]
    assert per_state < 10.0  # a few nonzeros per state, not a dense row


def test_sparse_linearisation_equals_dense():
    lin_d, lin_s = linearise(ring(6)), linearise(ring(6), sparse=True)
    a_s = lin_s.a.toarray()
    assert np.max(np.abs(a_s - lin_d.a)) <= 1e-12 * np.max(np.abs(lin_d.a))
    assert np.allclose(lin_s.x0, lin_d.x0, rtol=1e-9, atol=1e-9 * np.max(np.abs(lin_d.x0)))


def test_sparse_path_detects_divergence():
    """A wild state held there by set points 30 times nominal diverges on the sparse path as on
    the dense one (tests/test_simulate_diverged.py): within the hold time and one period."""
    found = []
    for sparse in (True, False):
        sim = Simulator(ring(N), sparse=sparse)
        sim.initialise("steady", warmup=0.0)
        sim._engine.yf = sim._engine.yf * 40.0
        omega_n, v_n = sim.nominal_setpoints()
        sim.set_setpoints(omega_n, 30.0 * v_n)
        with pytest.raises(DivergedError):
            for _ in range(100):
                sim.advance(5e-4)
        assert sim.diverged is not None and 0.0 < sim.diverged.t <= HOLD_S + 3 * 5e-4
        found.append((sim.diverged.quantity, sim.diverged.dg))
    assert found[0] == found[1]
