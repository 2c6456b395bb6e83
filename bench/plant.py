"""Plant benchmark: the integrator against Radau, simulate now and at an old commit, large systems.

Every ratio compares runs made on the same machine in the same run. The plant alone is timed in
CPU time (``time.process_time``; one thread, ``OPENBLAS_NUM_THREADS=1``): on a shared host wall
time adds the wait for a core, which moved the same code by 10x between runs while this was
written; ``simulate`` is given in both.

1. The paper's Case 2 on ``ring5`` (DG3 pinned, load step at 0.6 s, off at 1.2 s) through
   ``gridswarm simulate``'s loop, once with the Rosenbrock integrator and once with
   ``solve_ivp(method="Radau", rtol=atol=1e-9)`` restarted every control period, as a
   co-simulation must. Reports both wall times, the speed-up and the worst relative error of
   v_od, P and Q. (Radau restarted every 0.5 ms costs about 10 minutes per simulated second, so
   this compares the first 0.3 s after islanding unless ``--full``.)
2. ``gridswarm simulate`` of the paper's 1.5 s Case 1 (``scenarios/ring5_pin3.toml``), the ticks
   after the warm-up (``SimResult.wall_s``), here and at the old commit (default ``9a7a919``,
   checked out read-only with ``git worktree add`` into a temporary folder), each in its own
   child process, alternately, best of ``--repeat``: target >= 3x the old commit's speed. The
   same children time the plant alone on that system (set points in, one period, a
   measurement out, per tick; best of 3 blocks of 1000), its share of the engine.
3. ``simulate`` (dq) of ``ring:100`` from its steady state: real-time factor of the whole loop
   (plant and agents' law), and of the plant alone (its step per period with the set points
   held); target >= 1x. Then the plant alone replaying the set points the loop sent, with the
   integrator's substeps per period: the loop's first 0.1 s after the secondary control
   starts is a transient in which every period's set-point step takes the integrator several
   substeps (measured: about 12 a period over the first 10 ms, 4 up to 70 ms, 2 up to 140 ms,
   then 1), so the plant under the loop costs several times the plant with the set points
   held, and the law little.
4. The phasor model on ``ring:1000`` from rest, the plant alone: target >= 1x (and on a 100-DG
   chain, as before).
5. The linearisation of ``ring:100`` (what ``gridswarm modes`` asks of the plant), sparse ``A``.
6. ``--sizes``: the dq plant's step per 0.5 ms period against N on ``ring:N``, dense and sparse,
   and the Jacobian's nonzeros: the cost must grow no faster than linearly in N.

Usage: ``.venv/bin/python bench/plant.py [--full] [--sizes] [--json] [--old COMMIT|PATH]
[--repeat K] [--quick] [--no-radau]`` (``--quick``: shorter runs, for a smoke test;
``--no-radau``: without row 1, which restarts Radau every period and takes minutes on a busy
host). ``--json`` prints one
JSON object of every figure as the last line.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # threaded BLAS on tiny matrices only thrashes

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# this file is named like the package: keep its folder off the import path
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import msgspec  # noqa: E402
import numpy as np  # noqa: E402

from gridswarm.experiment.engine import simulate  # noqa: E402
from gridswarm.experiment.scenario import load_scenario, parse_scenario, resolve  # noqa: E402
from plant.model import Simulator  # noqa: E402
from plant.systems import chain, ring  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"
OLD_COMMIT = "9a7a919"

_CHILD = """
import json, sys, time
from pathlib import Path
try:  # this tree's layout, or an earlier commit's (before the gridswarm package)
    from gridswarm.experiment.engine import simulate
    from gridswarm.experiment.scenario import load_scenario
except ImportError:
    from swarm.scenario import load_scenario
    from swarm.simulate import simulate
from plant.model import Simulator
exp = load_scenario(Path(sys.argv[1]))
c0 = time.process_time()
res = simulate(exp)
cpu = time.process_time() - c0
# the plant alone on the same system: set points in, one period, a measurement out, per tick
sim = Simulator(exp.system)
sim.initialise("steady", warmup=0.0)
w, v = sim.nominal_setpoints()
ts, best = exp.gains.ts, float("inf")
for _ in range(3):
    t0 = time.process_time()
    for _ in range(1000):
        sim.set_setpoints(w, v)
        sim.advance(ts)
        sim.measure()
    best = min(best, (time.process_time() - t0) / 1000)
print(json.dumps({"wall_s": res.wall_s, "cpu_s": cpu, "v_od": [float(x) for x in res.traj.v_od[-1]],
                  "plant_tick_s": best}))
"""


def rel_err(a, b) -> float:
    """Worst relative error over v_od, P, Q, each against its own largest magnitude."""
    worst = 0.0
    for x, y in ((a.v_od, b.v_od), (a.p, b.p), (a.q, b.q)):
        worst = max(worst, float(np.max(np.abs(x - y)) / np.max(np.abs(y))))
    return worst


def row(label: str, figure: str) -> None:
    print(f"{label:54s} {figure}", flush=True)


def timed(fn, clock=time.perf_counter):
    t0 = clock()
    out = fn()
    return out, clock() - t0


def load_average() -> float:
    try:
        return os.getloadavg()[0]
    except OSError:  # pragma: no cover - not on every OS
        return float("nan")


def old_checkout(spec: str, stack: list[Path]) -> Path:
    """A read-only checkout of ``spec`` (a folder, or a commit put in a temporary worktree)."""
    if Path(spec).is_dir():
        return Path(spec)
    where = Path(tempfile.mkdtemp(prefix="plant-bench-old-"))
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), spec],
                   check=True, capture_output=True, timeout=120)
    stack.append(where)
    return where


def remove_checkouts(stack: list[Path]) -> None:
    for where in stack:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(where)],
                       capture_output=True, timeout=120)


def child_sim(code_root: Path, scenario: Path) -> dict:
    """``simulate`` of ``scenario`` in a child process running the code at ``code_root``."""
    env = {**os.environ, "PYTHONPATH": str(code_root), "OPENBLAS_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", _CHILD, str(scenario)], env=env,
                          capture_output=True, text=True, timeout=600, cwd=str(code_root))
    if done.returncode != 0:
        raise RuntimeError(f"simulate at {code_root} failed: {done.stderr.strip()[-400:]}")
    return json.loads(done.stdout.splitlines()[-1])


def old_vs_new(old: Path, repeat: int) -> dict:
    """The paper's Case 1 through simulate here and at ``old``, alternately, best of ``repeat``."""
    scen = SCENARIOS / "ring5_pin3.toml"
    new_t, old_t, new_p, old_p, new_c, old_c = [], [], [], [], [], []
    for _ in range(repeat):
        a = child_sim(ROOT, scen)
        b = child_sim(old, scen)
        new_t.append(a["wall_s"])
        old_t.append(b["wall_s"])
        new_c.append(a["cpu_s"])
        old_c.append(b["cpu_s"])
        new_p.append(a["plant_tick_s"])
        old_p.append(b["plant_tick_s"])
    dv = float(np.max(np.abs(np.array(a["v_od"]) - np.array(b["v_od"]))))
    return {"paper_new_s": min(new_t), "paper_old_s": min(old_t),
            "paper_speedup": min(old_t) / min(new_t), "paper_final_v_od_diff_V": dv,
            "paper_plant_tick_new_us": 1e6 * min(new_p),
            "paper_plant_tick_old_us": 1e6 * min(old_p),
            "paper_plant_speedup": min(old_p) / min(new_p),
            "paper_cpu_new_s": min(new_c), "paper_cpu_old_s": min(old_c),
            "paper_cpu_speedup": min(old_c) / min(new_c)}


def plant_step(system, model: str, period: float, n_periods: int, *, sparse: bool | None = None,
               initial: str = "steady") -> float:
    """CPU seconds per simulated second of the plant alone (set points held, measured every
    period, as the loop does)."""
    sim = Simulator(system, model=model, sparse=sparse)
    sim.initialise(initial, warmup=0.0)
    sim.advance(period)  # the first factorisation
    t0 = time.process_time()  # CPU time: on a shared host, wall time adds the wait for a core
    for _ in range(n_periods):
        sim.advance(period)
        sim.measure()
    return (time.process_time() - t0) / (n_periods * period)


def ring100_simulate(duration: float) -> dict:
    text = (f'[run]\nsystem = "ring:100"\nduration = {duration}\nwarmup = 0.0\n'
            'initial = "steady"\n[control]\npins = [1, 51]\n'
            'graph = { kind = "small-world", k = 4, p = 0.2, seed = 1 }\n')
    exp = resolve(parse_scenario(text, source="<ring:100>"), text=text)
    c0 = time.process_time()
    res, wall = timed(lambda: simulate(exp))
    cpu = time.process_time() - c0
    ts = exp.gains.ts
    plant_w = plant_step(exp.system, "dq", ts, round(duration / ts))
    replay_cpu, substeps = plant_replay(exp, res)
    return {"ring100_dq_simulate_rtf": duration / res.wall_s, "ring100_dq_plant_rtf": 1.0 / plant_w,
            "ring100_dq_simulate_wall_s": res.wall_s, "ring100_dq_start_s": wall - res.wall_s,
            "ring100_dq_simulate_cpu_rtf": duration / cpu,
            "ring100_dq_replay_rtf": duration / replay_cpu,
            "ring100_dq_substeps_per_period": substeps}


def plant_replay(exp, res) -> tuple[float, float]:
    """The plant alone under the set points the loop sent (``res``), tick by tick as the loop
    runs it (measure, set points, one period): its CPU seconds and the integrator's substeps
    (accepted and rejected) per period. What the whole loop costs beyond it is the law and
    the bookkeeping; what it costs beyond :func:`plant_step` (set points held) is the plant
    following the set points' steps."""
    sim = Simulator(exp.system)
    sim.initialise(exp.scenario.run.initial, warmup=exp.scenario.run.warmup)
    ts, n_ticks = exp.gains.ts, exp.n_ticks
    ros = sim._engine.ros  # the dq engine's integrator (no topology change here)
    s0 = ros.n_steps + ros.n_rejected
    t0 = time.process_time()
    for k in range(n_ticks):
        sim.measure()
        sim.set_setpoints(res.omega_n[k], res.v_n[k])
        sim.advance(ts)
    cpu = time.process_time() - t0
    return cpu, (ros.n_steps + ros.n_rejected - s0) / n_ticks


def radau_vs_ros2(full: bool, quick: bool) -> dict:
    """Row 1: ring5's Case 2 with the Rosenbrock integrator and with Radau per period."""
    case2 = load_scenario(SCENARIOS / "ring5_case2_load.toml")
    if not full:
        run = msgspec.structs.replace(case2.scenario.run, duration=0.05 if quick else 0.3)
        case2 = resolve(msgspec.structs.replace(case2.scenario, run=run, event=[]))
    ros, t_ros = timed(lambda: simulate(case2))
    rad, t_rad = timed(lambda: simulate(case2, plant_options={"integrator": "radau"}))
    dur = case2.scenario.run.duration
    err = rel_err(ros.traj, rad.traj)
    row(f"ring5 Case 2, {dur} s: Radau per period / ROS2",
        f"{t_rad:.2f} / {t_ros:.3f} s = {t_rad / t_ros:.1f}x (max rel err {err:.1e})")
    return {"radau_s": t_rad, "ros2_s": t_ros, "radau_speedup": t_rad / t_ros,
            "radau_rel_err": err}


def sizes(quick: bool) -> list[dict]:
    from plant._dq import DQModel

    rows = []
    for n in (5, 10, 20, 40, 100) if not quick else (5, 20, 40):
        s = ring(n)
        m = DQModel(s, s.loads, np.ones(n, dtype=bool), sparse=True)
        y = np.zeros(m.n_full)
        row = {"n": n, "states": m.n_full - 1, "jac_nnz": int(m.jac_sparse(y).nnz),
               "rhs_nnz": int(m._mz.nnz)}
        for sparse in (False, True):
            if not sparse and n > 40:
                continue
            w = plant_step(s, "dq", 5e-4, 200 if not quick else 40, sparse=sparse)
            row["sparse_us" if sparse else "dense_us"] = w * 5e-4 * 1e6
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--full", action="store_true", help="Radau over the whole 1.5 s")
    ap.add_argument("--sizes", action="store_true", help="the plant's step against N")
    ap.add_argument("--json", action="store_true", help="print every figure as JSON last")
    ap.add_argument("--old", default=OLD_COMMIT, help="commit or folder to compare with")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each side (best counts)")
    ap.add_argument("--quick", action="store_true", help="shorter runs (a smoke test)")
    ap.add_argument("--no-radau", action="store_true",
                    help="leave out row 1 (Radau restarted every period: minutes on a busy host)")
    args = ap.parse_args(argv)
    # a TERM (a timeout's) unwinds like Ctrl-C, so the old commit's worktree is removed
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    out: dict = {"load_average_start": load_average()}
    row("case", "figure")
    if not args.no_radau:
        out.update(radau_vs_ros2(args.full, args.quick))
    stack: list[Path] = []
    try:
        out.update(old_vs_new(old_checkout(args.old, stack), 1 if args.quick else args.repeat))
    finally:
        remove_checkouts(stack)
    row(f"simulate ring5_pin3 ticks: {args.old} / now (target 3x)",
        f"{out['paper_old_s']:.3f} / {out['paper_new_s']:.3f} s = {out['paper_speedup']:.2f}x "
        f"(final v_od apart by {out['paper_final_v_od_diff_V']:.1e} V)")
    row(f"  the same in CPU time, start-up included: {args.old} / now",
        f"{out['paper_cpu_old_s']:.3f} / {out['paper_cpu_new_s']:.3f} s = "
        f"{out['paper_cpu_speedup']:.2f}x")
    row(f"the plant alone, ring5 per tick: {args.old} / now",
        f"{out['paper_plant_tick_old_us']:.0f} / {out['paper_plant_tick_new_us']:.0f} us = "
        f"{out['paper_plant_speedup']:.2f}x")
    out.update(ring100_simulate(0.02 if args.quick else 0.1))
    row("simulate dq ring:100, whole loop (target 1x)",
        f"real-time factor {out['ring100_dq_simulate_rtf']:.2f}x wall, "
        f"{out['ring100_dq_simulate_cpu_rtf']:.2f}x CPU with its start")
    row("dq ring:100, the plant alone (target 1x)",
        f"real-time factor {out['ring100_dq_plant_rtf']:.2f}x")
    row("  the plant alone under the loop's set points",
        f"real-time factor {out['ring100_dq_replay_rtf']:.2f}x CPU, "
        f"{out['ring100_dq_substeps_per_period']:.1f} substeps a period")
    for name, system, key, period in (
        ("phasor chain(100), from rest, alone", chain(100), "phasor_chain100_rtf", 1e-3),
        ("phasor ring:1000, from rest, alone (target 1x)", ring(1000), "phasor_ring1000_rtf",
         1e-3),
    ):
        w = plant_step(system, "phasor", period, 100 if args.quick else 500, initial="rest")
        out[key] = 1.0 / w
        row(name, f"real-time factor {1.0 / w:.2f}x")
    from plant.linear import linearise

    lin, t_lin = timed(lambda: linearise(ring(100), sparse=True))
    out.update(ring100_linearise_s=t_lin, ring100_a_nnz=int(lin.a.nnz),
               ring100_states=int(lin.a.shape[0]))
    row("linearise ring:100 (sparse A, for modes)",
        f"{t_lin:.2f} s, {lin.a.shape[0]} states, {lin.a.nnz} nonzeros")
    if args.sizes:
        rows = sizes(args.quick)
        out["sizes"] = rows
        print(f"\n{'ring:N':>7s} {'states':>7s} {'J nnz':>7s} {'M nnz':>7s} "
              f"{'dense us':>9s} {'sparse us':>10s}  (plant step per 0.5 ms period)")
        for r in rows:
            dense = f"{r['dense_us']:9.0f}" if "dense_us" in r else f"{'-':>9s}"
            print(f"{r['n']:7d} {r['states']:7d} {r['jac_nnz']:7d} {r['rhs_nnz']:7d} {dense} "
                  f"{r['sparse_us']:10.0f}")
    out["load_average_end"] = load_average()
    print(f"\nload average (1 min): {out['load_average_start']:.2f} at the start, "
          f"{out['load_average_end']:.2f} at the end, on {os.cpu_count()} cores")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
