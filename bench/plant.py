"""Plant integrator benchmark: the Rosenbrock-W scheme against scipy's Radau, and the phasor model.

Runs, in one process:

1. ``ring5``, 1.5 s after islanding from the droop steady state, with the paper's secondary
   control (eqs. 3-7; DG3 pinned, g = 0.2, c = 400, Ts = 1 ms, neighbour values one period old)
   and the Case 2 load step (12 kW + j1 kvar at bus 3 on at 0.6 s, off at 1.2 s). The set points
   of the Rosenbrock run are recorded and replayed into Radau (rtol = atol = 1e-9) restarted
   every control period, as a co-simulation must.
2. The same 1.5 s with primary control only (set points held), Radau as one continuous call
   per event interval: the strongest Radau baseline.
3. The phasor model on a 100-DG chain: real-time factor.

Usage: ``.venv/bin/python bench/plant.py [--quick]`` (``--quick`` runs 0.3 s of case 1).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # threaded BLAS on tiny matrices only thrashes

import sys
import time

# this file is named like the package: keep its folder off the import path
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import numpy as np  # noqa: E402

from plant.model import Simulator  # noqa: E402
from plant.systems import chain, ring5  # noqa: E402

TS = 1e-3
# 5-bus communication graph (DESIGN.md): in-neighbours of each DG
IN_NB = {0: [1], 1: [0, 2], 2: [1, 3], 3: [2], 4: [0, 3]}
PINS = {2}


def secondary_run(sim: Simulator, duration: float, replay=None):
    """Closed loop (or replay of recorded set points); returns outputs and set points."""
    sim.initialise("steady", warmup=0.0)
    n = sim.n_dg
    mp = np.array([d.mp for d in sim.system.dgs])
    nq = np.array([d.nq for d in sim.system.dgs])
    w_n, v_n = sim.nominal_setpoints()
    m = sim.measure()
    int_v = v_n - nq * m.q  # continuous V_n at the hand-over
    int_w = w_n.copy()
    prev = None
    outs, sps = [], []
    n_ticks = round(duration / TS)
    for k in range(n_ticks):
        t = k * TS
        if abs(t - 0.6) < TS / 2:
            sim.apply_event("load_on", bus=3, p=12000.0, q=1000.0)
        if abs(t - 1.2) < TS / 2:
            sim.apply_event("load_off", bus=3)
        m = sim.measure()
        if replay is None:
            ev, ew, sh = m.v_od - 380.0, m.omega - 2 * np.pi * 50, mp * m.p
            old = prev if prev is not None else (ev, ew, sh)
            uv, uw, up = np.zeros(n), np.zeros(n), np.zeros(n)
            for i in range(n):
                for j in IN_NB[i]:
                    uv[i] += ev[i] - old[0][j]
                    uw[i] += ew[i] - old[1][j]
                    up[i] += sh[i] - old[2][j]
                if i in PINS:
                    uv[i] += 0.2 * ev[i]
                    uw[i] += 0.2 * ew[i]
            int_v = int_v - TS * 400.0 * uv
            int_w = int_w - TS * 400.0 * (uw + up)
            prev = (ev, ew, sh)
            sp = (int_w.copy(), nq * m.q + int_v)
        else:
            sp = replay[k]
        sim.set_setpoints(*sp)
        sps.append(sp)
        outs.append([m.v_od, m.omega, m.p, m.q])
        sim.advance(TS)
    m = sim.measure()
    outs.append([m.v_od, m.omega, m.p, m.q])
    return np.array(outs), sps


def primary_run(sim: Simulator):
    sim.initialise("steady", warmup=0.0)
    out = sim.run(0.6, TS)
    sim.apply_event("load_on", bus=3, p=12000.0, q=1000.0)
    out += sim.run(0.6, TS)
    sim.apply_event("load_off", bus=3)
    out += sim.run(0.3, TS)
    return np.array([[m.v_od, m.omega, m.p, m.q] for m in out])


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    """Worst relative error over v_od, P, Q (each against its own largest magnitude)."""
    return max(
        float(np.max(np.abs(a[:, k] - b[:, k])) / np.max(np.abs(b[:, k]))) for k in (0, 2, 3)
    )


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> int:
    quick = "--quick" in sys.argv
    dur = 0.3 if quick else 1.5
    rows = []
    (ros, sps), t_ros = timed(lambda: secondary_run(Simulator(ring5()), dur))
    (rad, _), t_rad = timed(lambda: secondary_run(Simulator(ring5(), integrator="radau"), dur, sps))
    rows.append((f"ring5 {dur} s, secondary, Radau per 1 ms", t_rad, t_ros, rel_err(ros, rad)))
    if not quick:
        p_ros, t1 = timed(lambda: primary_run(Simulator(ring5())))
        p_rad, t2 = timed(lambda: primary_run(Simulator(ring5(), integrator="radau")))
        rows.append(("ring5 1.5 s, primary, Radau continuous", t2, t1, rel_err(p_ros, p_rad)))
    print(f"{'case':44s} {'Radau s':>9s} {'ROS2 s':>8s} {'speed-up':>9s} {'max rel err':>12s}")
    for name, a, b, e in rows:
        print(f"{name:44s} {a:9.2f} {b:8.3f} {a / b:8.1f}x {e:12.1e}")
    sim = Simulator(chain(100), model="phasor")
    sim.initialise("rest", warmup=0.0)
    _, t_ph = timed(lambda: sim.advance(1.0 if not quick else 0.2))
    sim_s = 1.0 if not quick else 0.2
    print(f"{'phasor chain(100), from rest':44s} wall {t_ph:.3f} s for {sim_s} s: "
          f"real-time factor {sim_s / t_ph:.1f}x")
    w = ros[-1, 0]
    print(f"closed loop (c=400, Ts=1 ms, DG3 pinned) at {dur} s: v_od {np.round(w, 2)}; "
          f"omega {np.round(ros[-1, 1], 4)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
