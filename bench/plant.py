"""Plant benchmark: the Rosenbrock integrator against scipy's Radau, simulate, and the phasor model.

All in one process, so every ratio compares runs made on the same machine at the same moment:

1. The paper's Case 2 on ``ring5`` (DG3 pinned, load step at 0.6 s, off at 1.2 s) through
   ``gridswarm simulate``'s loop, once with the Rosenbrock integrator and once with
   ``solve_ivp(method="Radau", rtol=atol=1e-9)`` restarted every control period, as a
   co-simulation must. Reports both wall times, the speed-up and the worst relative error of
   v_od, P and Q.
2. ``gridswarm simulate`` of the paper's 1.5 s Case 1 (``scenarios/ring5_pin3.toml``): real-time
   factor (simulated seconds per wall second, target >= 5).
3. The phasor model on a 100-DG chain from rest: real-time factor (target >= 1).

Radau restarted every 0.5 ms period costs about 10 minutes per simulated second here, so case 1
compares the first 0.3 s after islanding (the hardest part: the largest transients) unless
``--full`` asks for the whole 1.5 s with both load steps.

Usage: ``.venv/bin/python bench/plant.py [--full]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # threaded BLAS on tiny matrices only thrashes

import sys
import time
from pathlib import Path

# this file is named like the package: keep its folder off the import path
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import msgspec  # noqa: E402
import numpy as np  # noqa: E402

from gridswarm.experiment.scenario import load_scenario, resolve  # noqa: E402
from gridswarm.run.simulate import simulate  # noqa: E402
from plant.model import Simulator  # noqa: E402
from plant.systems import chain  # noqa: E402

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


def rel_err(a, b) -> float:
    """Worst relative error over v_od, P, Q, each against its own largest magnitude."""
    worst = 0.0
    for x, y in ((a.v_od, b.v_od), (a.p, b.p), (a.q, b.q)):
        worst = max(worst, float(np.max(np.abs(x - y)) / np.max(np.abs(y))))
    return worst


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> int:
    full = "--full" in sys.argv
    case2 = load_scenario(SCENARIOS / "ring5_case2_load.toml")
    if not full:
        run = msgspec.structs.replace(case2.scenario.run, duration=0.3)
        case2 = resolve(msgspec.structs.replace(case2.scenario, run=run, event=[]))
    ros, t_ros = timed(lambda: simulate(case2))
    rad, t_rad = timed(lambda: simulate(case2, plant_options={"integrator": "radau"}))
    dur = case2.scenario.run.duration
    print(f"{'case':46s} {'Radau s':>9s} {'ROS2 s':>8s} {'speed-up':>9s} {'max rel err':>12s}")
    print(
        f"{f'ring5 Case 2, {dur} s, Radau restarted per period':46s} {t_rad:9.2f} "
        f"{t_ros:8.3f} {t_rad / t_ros:8.1f}x {rel_err(ros.traj, rad.traj):12.1e}"
    )
    case1 = load_scenario(SCENARIOS / "ring5_pin3.toml")
    res, wall = timed(lambda: simulate(case1))
    print(
        f"{'simulate ring5_pin3 (1.5 s, Ts 0.5 ms)':46s} wall {wall:.2f} s "
        f"(after warm-up {res.wall_s:.2f} s): real-time factor {1.5 / wall:.1f}x"
    )
    sim = Simulator(chain(100), model="phasor")
    sim.initialise("rest", warmup=0.0)
    sim_s = 1.0
    _, t_ph = timed(lambda: sim.advance(sim_s))
    print(
        f"{'phasor chain(100), from rest':46s} wall {t_ph:.3f} s for {sim_s} s: "
        f"real-time factor {sim_s / t_ph:.1f}x"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
