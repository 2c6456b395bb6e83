"""The sparse path of ``gridswarm modes`` (the loop as an operator, ARPACK) against the dense one.

::

    ring:30 (30 DGs, ring graph, pins DG1 and DG16), dq plant, ts 0.5 ms
        dense:  F = [[Phi + Gamma U], [rest]]  -> scipy.linalg.eig  (every mode)
        sparse: F by extrapolated implicit Euler, no Phi -> shift-invert eigs near z = 1
        the slowest modes agree at their own scale

A mid-size loop (629 states) where both paths run; a loop of 100 DGs only takes the sparse one.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp

from gridswarm.analysis.loop_modes import analyse
from gridswarm.analysis.sampled_loop import (
    closed_loop,
    discrete_plant,
    loop_spec,
    operating_point,
)
from gridswarm.analysis.sparse_loop import SIGMA, ZOH, loop_operator, slow_modes
from gridswarm.experiment.scenario import parse_scenario, resolve
from plant.linear import discretise

RING30 = """
[run]
system = "ring:30"
duration = 0.2
warmup = 0.2
initial = "steady"
[control]
pins = [1, 16]
"""


@pytest.fixture(scope="module")
def ring30():
    exp = resolve(parse_scenario(RING30, source="<ring:30>"), text=RING30)
    return exp, operating_point(exp)


def test_zoh_matches_the_matrix_exponential_on_a_stiff_system():
    """Slow, oscillatory and very stiff modes (1e8 1/s, as the dq plant has): Phi x + Gamma u."""
    rng = np.random.default_rng(3)
    q = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    d = np.diag([-1.0, -1.0, -3e3, -1e8, -5e5, -0.1])
    d[0, 1], d[1, 0] = 300.0, -300.0  # an oscillation near 50 Hz
    a = q @ d @ q.T
    b = rng.normal(size=(6, 2))
    ts = 5e-4
    phi, gam = discretise(a, b, ts)
    x, u = rng.normal(size=6), rng.normal(size=2)
    zoh = ZOH(sp.csc_matrix(a), b, ts)
    want = phi @ x + gam @ u
    # order 6 on H = ts: the mode at -3e3 1/s (H r = 1.5) is the worst, ~1e-5 (ZOH docstring)
    assert np.allclose(zoh.apply(x, u), want, rtol=0, atol=1e-4 * np.max(np.abs(want)))
    y = rng.normal(size=6)
    zx, zu = zoh.apply_t(y)
    assert np.allclose(zx, phi.T @ y, atol=1e-4 * np.max(np.abs(phi.T @ y)))
    assert np.allclose(zu, gam.T @ y, atol=1e-4 * np.max(np.abs(gam.T @ y)))


@pytest.mark.slow
def test_slowest_modes_agree_with_the_dense_path(ring30):
    exp, point = ring30
    spec = loop_spec(exp)
    f, _ = closed_loop(discrete_plant(point, exp.gains.ts), spec)
    dense = scipy.linalg.eigvals(f)
    op, _ = loop_operator(point, spec)
    assert op.size == f.shape[0]
    w, vl, vr = slow_modes(op, 10)
    ts = exp.gains.ts
    rates = np.sort(-np.log(np.abs(w)) / ts)
    near = dense[np.argsort(np.abs(dense - SIGMA))[: w.size]]  # what the sparse path looks for
    want = np.sort(-np.log(np.abs(near)) / ts)
    assert rates[0] == pytest.approx(np.min(-np.log(np.abs(dense)) / ts), rel=1e-4)  # slowest
    # the modes' own scale: 0.1% of the rate, or 1e-3 1/s for the slowest (rate ~0.7 1/s)
    assert np.allclose(rates, want, rtol=1e-3, atol=1e-3), (rates, want)
    # eigenvectors: F vr = z vr and vl^H F = z vl^H, to the operator's accuracy
    for i in range(w.size):
        r = op.matvec(vr[:, i].real) + 1j * op.matvec(vr[:, i].imag)
        assert np.linalg.norm(r - w[i] * vr[:, i]) < 1e-5 * np.linalg.norm(vr[:, i])
        lt = op.rmatvec(vl[:, i].real) - 1j * op.rmatvec(vl[:, i].imag)  # F^T conj(vl)
        assert np.linalg.norm(lt - w[i] * vl[:, i].conj()) < 1e-5 * np.linalg.norm(
            vl[:, i])


@pytest.mark.slow
def test_analysis_on_the_sparse_path_lists_the_dense_slowest_modes(ring30):
    """The analysis on the sparse path: the same loop, radius and slowest modes, with their
    participations. (Its predicted rates come from the modes near z = 1 alone and are not
    those of the dense path: ring:30's voltage rate is 2.99 1/s there against 3.85; the pairs at
    10.3 1/s, oscillating, are not among the modes nearest z = 1.)"""
    exp, point = ring30
    dense = analyse(exp, point=point, sparse=False)
    sparse = analyse(exp, point=point, sparse=True)
    assert sparse.n_states == dense.n_states
    assert any(n.startswith("sparse:") for n in sparse.notes)
    assert sparse.stable and dense.stable
    assert sparse.radius == pytest.approx(dense.radius, abs=1e-6)
    slow = [m for m in dense.modes if m.rate < 6.0]  # the five below the first fast oscillation
    assert len(slow) == 5
    for a, b in zip(sparse.modes[: len(slow)], slow, strict=True):
        assert a.rate == pytest.approx(b.rate, rel=1e-4, abs=1e-4)
        assert list(a.participation)[:1] == list(b.participation)[:1]
