"""Engine benchmark: the agents' side of ``gridswarm simulate``, batched over DGs or one by one.

Every ratio compares runs made on the same machine in the same run, alternately, best of
``--repeat``. Times are this process's CPU time (``time.process_time``; the loop's own clock is
switched to it), since on a shared 2-core machine wall time mostly measures the neighbours; the
child processes of ``--old`` report wall time (``SimResult.wall_s``).

1. The agents' part of one tick alone (the plant's measurement held fixed) at N = 5 (the paper's
   ``ring5``) and N = 100 (``ring:100``, small-world graph): agent by agent through the intakes
   and :func:`agents.control.step` (the engine's path when a link is impaired, and its only path
   at the old commit), a lean per-DG loop over Python floats (no objects; tried, not used), and
   :class:`agents.control_batch.Batch` (numpy over DGs, the path with no impairment).
2. ``simulate`` of the paper's Case 1 (``scenarios/ring5_pin3.toml``) and of ``ring:100``
   (dq, from its steady state), ticks per second with the batch and agent by agent, and the
   agents' share of a tick (time inside ``_Agents.tick`` over the loop's).
3. ``--old COMMIT`` (default ``9a7a919``): the paper's case at that commit, in a child process
   (its code checked out read-only with ``git worktree add``), beside this tree's in a child.

Usage: ``.venv/bin/python bench/engine.py [--json] [--repeat K] [--quick] [--old COMMIT|none]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import numpy as np  # noqa: E402

from gridswarm.experiment import engine  # noqa: E402
from gridswarm.experiment.scenario import load_scenario, parse_scenario, resolve  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "ring5_pin3.toml"

_CHILD = """
import json, sys
from pathlib import Path
try:
    from gridswarm.experiment.engine import simulate
    from gridswarm.experiment.scenario import load_scenario
except ImportError:
    from swarm.scenario import load_scenario
    from swarm.simulate import simulate
exp = load_scenario(Path(sys.argv[1]))
print(json.dumps({"wall_s": simulate(exp).wall_s, "ticks": exp.n_ticks}))
"""


def ring100(duration: float):
    text = (f'[run]\nsystem = "ring:100"\nduration = {duration}\nwarmup = 0.0\n'
            'initial = "steady"\n[control]\npins = [1, 51]\n'
            'graph = { kind = "small-world", k = 4, p = 0.2, seed = 1 }\n')
    return resolve(parse_scenario(text, source="<ring:100>"), text=text)


def lean_law(exp):
    """The law per DG over Python floats and lists, no objects (the alternative to the batch)."""
    g, n, max_age = exp.gains, exp.n_dg, exp.max_age
    specs = [exp.agent_spec(i + 1) for i in range(n)]
    nbrs = [tuple(j - 1 for j in s.in_neighbours) for s in specs]
    pins = [g.g if s.pinned else 0.0 for s in specs]
    mp, nq = [s.mp for s in specs], [s.nq for s in specs]
    ev_h, ew_h, ep_h, tick_h = [0.0] * n, [0.0] * n, [0.0] * n, [-(2**62)] * n
    v_int, w_n, v_n = [0.0] * n, [0.0] * n, [0.0] * n
    cv, cw, cp, ts, vr, wr = -g.c_v, -g.c_w, -g.c_p, g.ts, g.v_ref, g.omega_ref

    def tick(k, m):
        v_od, om, p, q = m.v_od.tolist(), m.omega.tolist(), m.p.tolist(), m.q.tolist()
        new = []
        for i in range(n):
            ev, ew, ep = v_od[i] - vr, om[i] - wr, mp[i] * p[i]
            sv = sw = sp = 0.0
            for j in nbrs[i]:
                if k - tick_h[j] <= max_age:
                    sv += ev - ev_h[j]
                    sw += ew - ew_h[j]
                    sp += ep - ep_h[j]
            pin = pins[i]
            v_int[i] += ts * (cv * (sv + pin * ev))
            w_n[i] += ts * (cw * (sw + pin * ew) + cp * sp)
            v_n[i] = nq[i] * q[i] + v_int[i]
            new.append((ev, ew, ep))
        for i, (ev, ew, ep) in enumerate(new):
            ev_h[i], ew_h[i], ep_h[i], tick_h[i] = ev, ew, ep, k
        return np.array(w_n), np.array(v_n)

    return tick


def law_us(exp, kind: str, ticks: int) -> float:
    """Microseconds per tick of the agents' part alone, the measurement held fixed."""
    from plant.model import Simulator

    sim = Simulator(exp.system, model="dq")
    sim.initialise(initial="steady", warmup=0.0)
    m0 = sim.measure()
    m = SimpleNamespace(v_od=m0.v_od.copy(), omega=m0.omega.copy(), p=m0.p.copy(),
                        q=m0.q.copy(), tripped=np.zeros(exp.n_dg, dtype=bool))
    w0, v0 = (np.array(a, dtype=float) for a in sim.nominal_setpoints())
    if kind == "lean":
        fn = lean_law(exp)
    else:
        engine._Agents.batched = kind == "batch"
        agents = engine._Agents(exp, None, w0, v0)
        records: list = []

        def fn(k, m):
            return agents.tick(k, m, records)
    engine._Agents.batched = True
    t0 = time.process_time()
    for k in range(ticks):
        fn(k, m)
    return (time.process_time() - t0) / ticks * 1e6


def sim_tps(exp, batched: bool) -> tuple[float, float]:
    """Ticks per second of ``simulate`` and the agents' share of the loop's time."""
    spent = [0.0]
    real = engine._Agents.tick

    def timed_tick(self, *a):
        t0 = time.process_time()
        out = real(self, *a)
        spent[0] += time.process_time() - t0
        return out

    engine._Agents.batched = batched
    engine._Agents.tick = timed_tick  # type: ignore[method-assign]
    engine.time = SimpleNamespace(perf_counter=time.process_time)  # type: ignore[attr-defined]
    try:
        res = engine.simulate(exp)
    finally:
        engine._Agents.tick = real  # type: ignore[method-assign]
        engine._Agents.batched = True
        engine.time = time  # type: ignore[attr-defined]
    return exp.n_ticks / res.wall_s, spent[0] / res.wall_s


def old_vs_new(spec: str, repeat: int) -> dict:
    where = Path(tempfile.mkdtemp(prefix="engine-bench-old-"))
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), spec],
                   check=True, capture_output=True, timeout=120)
    try:
        best = {"old": 0.0, "new": 0.0}
        for _ in range(repeat):
            for key, root in (("new", ROOT), ("old", where)):
                env = {**os.environ, "PYTHONPATH": str(root), "OPENBLAS_NUM_THREADS": "1"}
                done = subprocess.run([sys.executable, "-c", _CHILD, str(PAPER)], env=env,
                                      capture_output=True, text=True, timeout=600, cwd=str(root))
                if done.returncode != 0:
                    raise RuntimeError(f"{key}: {done.stderr.strip()[-300:]}")
                r = json.loads(done.stdout.splitlines()[-1])
                best[key] = max(best[key], r["ticks"] / r["wall_s"])
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(where)],
                       capture_output=True, timeout=120)
    return {"paper_old_tps": best["old"], "paper_new_tps": best["new"],
            "paper_speedup_vs_old": best["new"] / best["old"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print every figure as JSON last")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each side (best counts)")
    ap.add_argument("--quick", action="store_true", help="shorter runs (a smoke test)")
    ap.add_argument("--old", default="9a7a919", help="commit to compare with, or 'none'")
    args = ap.parse_args(argv)
    out: dict = {}
    paper, big = load_scenario(PAPER), ring100(0.01 if args.quick else 0.05)
    ticks = 200 if args.quick else 2000
    print(f"{'agents alone, us per tick':40s} {'each':>9s} {'lean':>9s} {'batch':>9s}")
    for label, exp in (("N = 5 (ring5)", paper), ("N = 100 (ring:100)", big)):
        best = {k: min(law_us(exp, k, ticks) for _ in range(args.repeat))
                for k in ("each", "lean", "batch")}
        out[f"law_us_n{exp.n_dg}"] = best
        print(f"{label:40s} " + " ".join(f"{best[k]:9.1f}" for k in ("each", "lean", "batch")))
    print(f"\n{'simulate, ticks/s (agents share)':40s} {'each':>16s} {'batch':>16s} {'ratio':>6s}")
    for label, exp in (("paper case (ring5_pin3)", paper), ("ring:100 dq", big)):
        runs = {True: (0.0, 0.0), False: (0.0, 0.0)}
        for _ in range(args.repeat):
            for batched in (False, True):
                tps, share = sim_tps(exp, batched)
                if tps > runs[batched][0]:
                    runs[batched] = (tps, share)
        key = f"sim_n{exp.n_dg}"
        out[key] = {"each_tps": runs[False][0], "each_agents_share": runs[False][1],
                    "batch_tps": runs[True][0], "batch_agents_share": runs[True][1],
                    "ratio": runs[True][0] / runs[False][0]}
        print(f"{label:40s} " + " ".join(f"{runs[b][0]:9.0f} ({runs[b][1]:4.0%})"
                                         for b in (False, True))
              + f" {out[key]['ratio']:6.2f}")
    if args.old != "none":
        out.update(old_vs_new(args.old, 1 if args.quick else args.repeat))
        print(f"\npaper case at {args.old} / now, ticks/s (child processes): "
              f"{out['paper_old_tps']:.0f} / {out['paper_new_tps']:.0f} = "
              f"{out['paper_speedup_vs_old']:.2f}x")
    print(f"load average (1 min) {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
