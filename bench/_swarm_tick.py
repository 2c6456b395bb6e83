"""Swarm benchmark: a lockstep tick of the 5-bus swarm against the raw three-hop baseline.

In one run:

- the raw Zenoh baseline of a tick's critical path (:func:`bench.bus.measure`: three one-way
  hops between Python processes through the router, in the default bus mode);
- the lockstep tick of the whole swarm (5 agents, plant, router, recorder; ``gridswarm run``),
  per tick from the plant's State timestamps in the MCAP, for a scenario whose plant is cheap
  (gains c = 40, so the plant integrator takes few steps: the tick is mostly the bus) and for
  the paper's 1.5 s single-pin case (``scenarios/ring5_pin3.toml``, at the file's ts), with
  its real-time factor and the plant alone (``gridswarm simulate``) for comparison;
- realtime mode at 1 kHz (and 200 Hz): missed set points, overrun ticks and the lateness
  (jitter) of tick starts, p50/p99.

Run ``.venv/bin/python bench/_swarm_tick.py [--quick]``. :func:`rows` returns the measured rows
so that ``bench/bus.py`` can print them under its own.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script: make the repository importable
    sys.path.insert(0, str(ROOT))

__all__ = ["main", "rows", "swarm_run"]

CHEAP = """
[run]
system = "ring5"
duration = {duration}
warmup = 0.05
initial = "steady"
ts = {ts}

[control]
pins = [3]
c_v = 40.0
c_w = 40.0
c_p = 40.0
"""


def swarm_run(scenario: Path, out: Path, *extra: str) -> dict:
    """``gridswarm run`` one scenario; return its report plus per-tick wall times [s]."""
    argv = [
        sys.executable,
        "-m",
        "swarm.cli",
        "run",
        str(scenario),
        "--out",
        str(out),
        "--json",
        "--no-progress",
        *extra,
    ]
    done = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"gridswarm run {scenario} failed: {done.stderr.strip()[-400:]}")
    report = json.loads(done.stdout.splitlines()[-1])
    report["tick_s"] = _tick_times(out / "run.mcap")
    from swarm.scenario import load_scenario

    report["ts"] = load_scenario(scenario).gains.ts
    report["timing"] = _timing_event(out / "run.mcap")
    return report


def rows(quick: bool = False) -> list[tuple[str, object]]:
    """Measure everything; return ``(label, value)`` rows (Results and plain numbers)."""
    bus = _bench_bus()
    from bus.session import DEFAULT_MODE

    baseline = bus.measure(500 if quick else 2000, mode=DEFAULT_MODE)
    out: list[tuple[str, object]] = [("baseline", baseline)]
    tmp = Path(tempfile.mkdtemp(prefix="gs-bench-"))  # kept: the runs' logs and recordings
    print(f"runs in {tmp}", file=sys.stderr)
    cheap = tmp / "cheap.toml"
    cheap.write_text(CHEAP.format(duration=0.5 if quick else 1.5, ts=1e-3))
    slow = tmp / "cheap200.toml"
    slow.write_text(CHEAP.format(duration=0.5 if quick else 1.5, ts=5e-3))
    rep = swarm_run(cheap, tmp / "cheap")
    out.append(("cheap", (bus.Result("swarm tick, cheap plant", rep["tick_s"]), rep)))
    t0 = time.perf_counter()
    sim = _simulate(cheap)
    out.append(("cheap_sim", (sim, time.perf_counter() - t0)))
    out.append(("realtime", swarm_run(cheap, tmp / "rt", "--mode", "realtime")))
    out.append(("realtime200", swarm_run(slow, tmp / "rt200", "--mode", "realtime")))
    if not quick:
        paper = ROOT / "scenarios" / "ring5_pin3.toml"
        rep = swarm_run(paper, tmp / "paper")
        out.append(("paper", (bus.Result("swarm tick, paper case", rep["tick_s"]), rep)))
        out.append(("paper_sim", (_simulate(paper), None)))
    return out


def main(argv: list[str] | None = None) -> int:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs, no paper case")
    args = parser.parse_args(argv)
    found = dict(rows(args.quick))
    bus = _bench_bus()
    baseline = found["baseline"]
    results = [baseline] + [found[k][0] for k in ("cheap", "paper") if k in found]
    print("lockstep tick of the 5-bus swarm vs three one-way hops (ratio = tick / baseline)")
    bus.print_table(results, baseline=baseline)
    print()
    print(f"{'run':<40}{'sim s':>8}{'wall s':>9}{'sim/wall':>10}{'plant alone s':>15}{'missed':>8}")
    for key, label in (("cheap", "cheap plant, lockstep"), ("paper", "paper case, lockstep")):
        if key not in found:
            continue
        rep = found[key][1]
        label = f"{label}, ts {rep['ts'] * 1e3:g} ms"
        sim_wall = found[f"{key}_sim"][0]
        missed = sum(rep["messages"]["missed"].values())
        print(
            f"{label:<34}{rep['t_end']:>8.2f}{rep['wall_s']:>9.2f}"
            f"{rep['t_end'] / rep['wall_s']:>10.2f}{sim_wall:>15.2f}{missed:>8}"
        )
    print()
    for key, hz, ts in (("realtime", 1000, 1e-3), ("realtime200", 200, 5e-3)):
        rt = found[key]
        expect = round(rt["t_end"] / ts) * len(rt["dg"])
        missed = rt["messages"]["missed"].get("plant/main", 0)
        print(
            f"realtime {hz} Hz, {rt['t_end']:.2f} s: {missed} of {expect} set points missed "
            f"({100 * missed / max(1, expect):.1f}%); {rt['timing'] or 'no timing event'}"
        )
    return 0


def _tick_times(mcap: Path) -> list[float]:
    """Wall seconds between consecutive ticks: DG 1's State Zenoh timestamps."""
    from swarm.mcapio import iter_messages

    stamps = [
        r.publish_time
        for r in iter_messages(mcap, kinds=["state"])
        if r.msg is not None and r.msg.dg == 1
    ]
    return list(np.diff(np.array(stamps, dtype=np.int64)) / 1e9)


def _timing_event(mcap: Path) -> str:
    from swarm.mcapio import iter_messages

    texts = [
        r.msg.text
        for r in iter_messages(mcap, kinds=["event"])
        if r.msg is not None and r.msg.kind == "timing"
    ]
    return texts[-1] if texts else ""


def _simulate(scenario: Path) -> float:
    """Wall seconds of ``gridswarm simulate`` after the warm-up (the plant and the law alone)."""
    from swarm.scenario import load_scenario
    from swarm.simulate import simulate

    return simulate(load_scenario(scenario)).wall_s


def _bench_bus():
    """bench/bus.py as a module (the bus helper's baseline)."""
    spec = importlib.util.spec_from_file_location("_bench_bus", ROOT / "bench" / "bus.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("_bench_bus", module)
    spec.loader.exec_module(module)
    return module


if __name__ == "__main__":
    raise SystemExit(main())
