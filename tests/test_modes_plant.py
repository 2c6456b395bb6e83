"""The plant's linearisation and its zero-order-hold discretisation against the nonlinear model.

    x0 (droop steady state) + dx, set points u0 + du held for one period ts
        nonlinear dq model, Radau at 1e-10  --> x(ts)
        Phi dx + Gamma du                   --> the same, to first order in (dx, du)
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant._dq import DQModel
from plant.linear import discretise, linearise
from plant.systems import bidram4, ring5


@pytest.mark.parametrize("system", [bidram4(), ring5()], ids=["bidram4", "ring5"])
@pytest.mark.parametrize("ts", [2e-4, 1e-3])
def test_zoh_step_matches_the_nonlinear_plant(system, ts):
    lin = linearise(system)
    n = system.n_dg
    assert np.max(np.abs(lin.f0)) < 1e-6 * np.max(np.abs(lin.a @ lin.x0))  # an equilibrium
    model = DQModel(system, system.loads, np.ones(n, dtype=bool))
    rng = np.random.default_rng(7)
    scale = model.scales()[1:]
    eps = 1e-4
    dx = eps * scale * rng.uniform(-1.0, 1.0, scale.size)
    du = eps * np.concatenate((np.full(n, 3.0), np.full(n, 38.0))) * rng.uniform(-1, 1, 2 * n)
    u = lin.u0 + du
    model.set_setpoints(u[:n], u[n:])
    sol = solve_ivp(lambda _t, y: model.rhs(y), (0.0, ts), lin.x0 + dx, method="Radau",
                    rtol=1e-10, atol=1e-10 * scale, jac=lambda _t, y: model.jac_full(
                        np.concatenate(([0.0], y)))[1:, 1:])
    assert sol.success
    phi, gamma = discretise(lin.a, lin.b, ts)
    want = sol.y[:, -1] - lin.x0
    got = phi @ dx + gamma @ du
    err = np.abs(got - want) / scale
    assert np.max(err) < 1e-2 * np.max(np.abs(want) / scale)  # second order in eps
