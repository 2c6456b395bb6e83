"""The dq plant model: integrator accuracy, droop steady state, events, trips, phasor variant.

    DG1      DG2      DG3      DG4            bidram4 (ring5 closes bus5-bus1)
     |        |        |        |
    bus1 --- bus2 --- bus3 --- bus4
     |                 |
   load1             load2 (+ load steps)
"""

import numpy as np
import pytest
from scipy.optimize import root

from plant.exceptions import ModelError
from plant.model import Simulator
from plant.systems import bidram4, chain, ring5

W0 = 2 * np.pi * 50


def _run_schedule(sim: Simulator) -> np.ndarray:
    """From rest: 0.3 s nominal, set-point step, 0.2 s, load step at bus 3, 0.5 s (1 ms grid)."""
    sim.initialise("rest", warmup=0.0)
    ms = sim.run(0.3, 1e-3)
    w, v = sim.nominal_setpoints()
    sim.set_setpoints(w + 0.5, v + 3.0)
    ms += sim.run(0.2, 1e-3)
    sim.apply_event("load_on", bus=3, p=12000.0, q=1000.0)
    ms += sim.run(0.5, 1e-3)
    return np.array([[m.v_od, m.p, m.q] for m in ms])  # (t, quantity, dg)


@pytest.fixture(scope="module")
def radau_reference():
    return _run_schedule(Simulator(bidram4(), integrator="radau", ref_tol=1e-9))


def test_integrator_matches_radau_within_0p1_percent(radau_reference):
    sim = Simulator(bidram4())
    got = _run_schedule(sim)
    for k, name in enumerate(("v_od", "P", "Q")):
        ref = radau_reference[:, k]
        err = np.max(np.abs(got[:, k] - ref)) / np.max(np.abs(ref))
        assert err < 1e-3, f"{name}: relative error {err:.2e}"


def _power_flow(omega_n=W0):
    """Independent droop power flow of bidram4 (phasors at the common frequency omega)."""
    mp = np.array([9.4e-5, 9.4e-5, 12.5e-5, 12.5e-5])
    nq = np.array([1.3e-3, 1.3e-3, 1.5e-3, 1.5e-3])
    lines = [(0, 1, 0.23, 0.318e-3), (1, 2, 0.35, 1.847e-3), (2, 3, 0.23, 0.318e-3)]
    loads = [(0, 12000.0, 12000.0), (2, 15300.0, 7600.0)]

    def currents(omega, theta, u):
        zc = 0.03 + 1j * omega * 0.35e-3
        y = np.zeros((4, 4), complex)
        for a, b, r, ll in lines:
            yl = 1 / (r + 1j * omega * ll)
            y[[a, b], [a, b]] += yl
            y[a, b] -= yl
            y[b, a] -= yl
        for bus, p, q in loads:
            z = 380.0**2 / complex(p, -q)
            y[bus, bus] += 1 / complex(z.real, omega * z.imag / W0)
        y += np.eye(4) * (1e-4 + 1 / zc)
        e = u * np.exp(1j * theta)
        vb = np.linalg.solve(y, e / zc)
        return e, (e - vb) / zc

    def resid(z):
        omega, theta, q = z[0], np.r_[0.0, z[1:4]], z[4:]
        e, i = currents(omega, theta, 380.0 - nq * q)
        s = e * np.conj(i)
        p = (omega_n - omega) / mp
        return np.r_[(s.real - p) / 1e3, (s.imag - q) / 1e3]

    sol = root(resid, np.r_[omega_n - 0.7, 0, 0, 0, np.full(4, 5e3)], tol=1e-12)
    assert sol.success
    omega, q = sol.x[0], sol.x[4:]
    return omega, (omega_n - omega) / mp, q


def test_droop_steady_state_matches_an_independent_power_flow():
    omega, p, q = _power_flow()
    for initial, warmup, tol in (("steady", 0.0, 1e-7), ("rest", 1.5, 1e-3)):
        sim = Simulator(bidram4())
        sim.initialise(initial, warmup=warmup)
        m = sim.measure()
        mp = np.array([d.mp for d in sim.system.dgs])
        assert np.ptp(mp * m.p) < tol * 1.0, initial  # proportional sharing
        assert m.omega == pytest.approx(W0 - mp * m.p, abs=1e-12)
        assert m.omega == pytest.approx(np.full(4, omega), rel=tol)
        assert m.p == pytest.approx(p, rel=tol), initial
        assert m.q == pytest.approx(q, rel=tol), initial
        assert np.all(np.abs(m.v_oq) < 1e-6 + 380 * tol)


def test_steady_state_stays_put_and_runs_are_bit_identical():
    runs = []
    for _ in range(2):
        sim = Simulator(ring5())
        sim.initialise("steady", warmup=0.0)
        m0 = sim.measure()
        sim.advance(0.05)
        w, v = sim.nominal_setpoints()
        sim.set_setpoints(w + 0.1, v)
        sim.advance(0.02)
        runs.append((m0, sim.measure()))
    (a0, a1), (_b0, b1) = runs
    for key in ("v_od", "v_oq", "omega", "p", "q", "i_od", "i_oq", "v_bus"):
        assert np.array_equal(getattr(a1, key), getattr(b1, key)), key
    sim = Simulator(ring5())
    sim.initialise("steady", warmup=0.2)
    assert sim.t == 0.0
    assert sim.measure().p == pytest.approx(a0.p, rel=1e-6)


def test_load_step_fires_at_its_time_and_off_restores():
    base, stepped = Simulator(ring5()), Simulator(ring5())
    for s in (base, stepped):
        s.initialise("steady", warmup=0.0)
        s.advance(0.1)
    assert np.array_equal(base.measure().p, stepped.measure().p)
    stepped.apply_event("load_on", bus=3, p=12000.0, q=1000.0)
    base.advance(0.001)
    stepped.advance(0.001)
    assert np.max(np.abs(stepped.measure().i_od - base.measure().i_od)) > 1.0
    stepped.advance(0.5)
    base.advance(0.5)
    extra = stepped.measure().p.sum() - base.measure().p.sum()
    assert 9000.0 < extra < 13000.0  # constant impedance at a slightly low voltage
    stepped.apply_event("load_off", bus=3)
    assert len(stepped.loads()) == 2
    stepped.advance(0.8)
    base.advance(0.8)
    assert stepped.measure().p == pytest.approx(base.measure().p, rel=2e-3)


def test_dg_trip_leaves_the_rest_running():
    sim = Simulator(ring5())
    sim.initialise("steady", warmup=0.0)
    total = sim.measure().p.sum()
    sim.apply_event("dg_trip", dg=2)
    assert sim.tripped.tolist() == [False, True, False, False, False]
    sim.advance(0.8)
    m = sim.measure()
    assert m.tripped[1] and m.p[1] == 0.0 and m.v_od[1] == 0.0
    alive = ~m.tripped
    assert np.all(np.isfinite(m.p))
    assert np.ptp(m.omega[alive]) < 1e-3
    assert m.p[alive].sum() == pytest.approx(total, rel=0.05)
    assert np.all((m.v_od[alive] > 340) & (m.v_od[alive] < 400))
    mp = np.array([d.mp for d in sim.system.dgs])
    assert np.ptp(mp[alive] * m.p[alive]) < 1e-3
    with pytest.raises(ModelError, match="already tripped"):
        sim.apply_event("dg_trip", dg=2)


def test_trip_of_the_reference_dg():
    sim = Simulator(bidram4())
    sim.initialise("steady", warmup=0.0)
    sim.apply_event("dg_trip", dg=1)
    sim.advance(0.5)
    m = sim.measure()
    assert np.ptp(m.omega[1:]) < 1e-3 and np.all(m.p[1:] > 7000)


def test_phasor_matches_dq_steady_state_and_warmup():
    for system in (bidram4(), ring5()):
        dq, ph = Simulator(system), Simulator(system, model="phasor")
        dq.initialise("steady", warmup=0.0)
        ph.initialise("steady", warmup=0.0)
        a, b = dq.measure(), ph.measure()
        for key in ("v_od", "omega", "p", "q", "i_od", "i_oq"):
            assert getattr(b, key) == pytest.approx(getattr(a, key), rel=1e-7, abs=1e-6), key
    ph = Simulator(bidram4(), model="phasor")
    ph.initialise("rest", warmup=1.5)
    assert ph.measure().p == pytest.approx(_power_flow()[1], rel=2e-3)


def test_phasor_scales_to_100_dgs():
    sim = Simulator(chain(100), model="phasor")
    sim.initialise("rest", warmup=0.2)
    m = sim.measure()
    assert m.p.shape == (100,) and np.all(np.isfinite(m.p)) and np.all(m.v_od > 300)


@pytest.mark.parametrize(
    ("kind", "fields", "message"),
    [
        ("load_on", {"bus": 9, "p": 1.0, "q": 0.0}, "event.bus"),
        ("load_on", {"bus": 1}, "give either"),
        ("load_off", {"bus": 2}, "no load is connected"),
        ("dg_trip", {"dg": 0}, "event.dg"),
        ("explode", {}, "unknown event"),
    ],
)
def test_bad_events_raise_model_error(kind, fields, message):
    sim = Simulator(bidram4())
    with pytest.raises(ModelError, match=message):
        sim.apply_event(kind, **fields)
