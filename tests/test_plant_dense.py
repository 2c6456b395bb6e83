"""The dq plant's small dense path steps as the generic Rosenbrock integrator does.

::

    ring5 (steady state, set points moved, a load step) --+-- Ros2 (rhs, W^-1 per level)
                                                          +-- DenseRos2 (P1, P2 per level)
    the same accepted and rejected steps, the same levels; states equal to round-off;
    the measurement from DenseRos2's product equal to DQModel.outputs of the same state

:mod:`plant._dqdense` folds ``W^-1`` into the right-hand side's matrix, so its sums run in
another order: the states agree to a relative 1e-9 of each state's nominal size (round-off
grows through the closed-form step, not the model), which the step control never notices.
"""

from __future__ import annotations

import numpy as np
import pytest

from plant._dqdense import FUSE_AFTER
from plant._rosenbrock import Ros2
from plant.exceptions import DivergedError
from plant.model import Simulator
from plant.systems import ring5


def _pair() -> tuple[Simulator, Simulator]:
    """Two simulators of ring5 at its steady state: the dense path, and the generic Ros2."""
    dense, plain = Simulator(ring5()), Simulator(ring5())
    for sim in (dense, plain):
        sim.initialise("steady", warmup=0.0)
    eng = plain._engine
    yf = eng.yf
    eng._dense, eng._yf = None, yf
    eng.model.set_setpoints(*eng._sp)
    m = eng.model
    eng.ros = Ros2(m.rhs, m.jac, rtol=eng.rtol, atol=eng.rtol * m.scales()[1:],
                   chunk=eng.chunk, jac_every=eng.jac_every)
    return dense, plain


def _drive(sim: Simulator, ticks: int) -> list:
    """Set points stepped away from nominal, a load switched on half way, measured per tick."""
    w, v = sim.nominal_setpoints()
    out = []
    for k in range(ticks):
        sim.set_setpoints(w + 0.5 * np.sin(0.01 * k), v - 2.0 * np.cos(0.02 * k))
        if k == ticks // 2:
            sim.apply_event("load_on", bus=2, p=20000.0, q=5000.0)
        sim.advance(5e-4)
        out.append(sim.measure())
    return out


def test_dense_path_takes_the_generic_steps_and_measures_alike():
    dense, plain = _pair()
    assert dense._engine._dense is not None and plain._engine._dense is None
    a, b = _drive(dense, 300), _drive(plain, 300)
    rd, rp = dense._engine.ros, plain._engine.ros
    assert rd.n_steps > 300 + FUSE_AFTER  # some chunks took several steps
    assert (rd.n_steps, rd.n_rejected, rd.level) == (rp.n_steps, rp.n_rejected, rp.level)
    scales = dense._engine.model.scales()
    assert np.max(np.abs(dense._engine.yf - plain._engine.yf) / scales) < 1e-9
    # each figure's scale (V, rad/s, W, A); a bus voltage is r_N = 10 kOhm times the currents
    # into the bus, which nearly cancel: their round-off (1e-11 A) shows there 1e4 times larger
    nominal = {"v_od": 380.0, "v_oq": 380.0, "v_bus": 380.0 * 100.0, "omega": 314.0, "p": 1e4,
               "q": 1e4, "i_od": 50.0, "i_oq": 50.0}
    for ma, mb in zip(a, b, strict=True):
        for key, size in nominal.items():
            x, y = getattr(ma, key), getattr(mb, key)
            assert np.max(np.abs(x - y)) < 1e-9 * size, key


def test_dense_measurement_is_the_models_outputs_of_its_state():
    dense, _ = _pair()
    _drive(dense, 40)
    eng = dense._engine
    got = eng.measure()
    want = eng.model.outputs(eng.yf)
    for key, x in want.items():
        assert np.allclose(got[key], x, rtol=1e-12, atol=1e-12 * np.max(np.abs(x))), key
    w, _ = dense.setpoints()
    assert np.allclose(got["omega"], w - eng.model.g["mp"] * want["p"], rtol=1e-14)


def test_a_failed_chunk_leaves_the_state_at_its_start():
    dense, _ = _pair()
    _drive(dense, 5)
    eng = dense._engine
    before = eng.yf
    eng._dense.max_substeps = 1  # any chunk that needs a second step fails
    eng._dense.level = 0
    dense.set_setpoints(*(x * f for x, f in zip(dense.nominal_setpoints(), (1.02, 1.3),
                                                strict=True)))
    with pytest.raises(DivergedError):
        for _ in range(200):
            dense.advance(5e-4)
            before = eng.yf
    assert np.array_equal(eng.yf, before)
