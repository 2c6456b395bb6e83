"""Receive lag of a recording, ``log_time - publish_time``, against an idle subscriber's.

Run as ``.venv/bin/python bench/lag.py [--repeat 3] [--json]``. Each case is one real
``gridswarm run`` (router, recorder, plant, five agents) of a short scenario; beside it this
script starts a **probe**: one more process with a Zenoh session that subscribes to the whole
run and does nothing but read the clock in its subscriber callback. The probe is the baseline
measured in the same run: its lag is what the bus and the machine give any subscriber that is
never busy (the publisher's Zenoh threads, the kernel, the receiving Zenoh thread and the
interpreter, on the same loaded cores), so the recorder cannot do better than it. For every
message both saw (matched by key and Zenoh timestamp) the table gives p50 / p90 / p99 of the
recorder's lag and of the probe's, the share within 1 ms, the recorder's lag beyond the probe's
(p90), and the ratio of the two shares within 1 ms.

Cases:

- ``lockstep``: the 5-DG ring with a cut and a trip, 0.3 s (600 ticks as fast as the swarm
  goes: the run itself keeps both cores busy);
- ``lockstep -v``: the same with every process logging at INFO (its records on the bus too);
- ``realtime 200 Hz``: a cheap plant (gains 40) at ts = 5 ms for 1 s in realtime mode, so the
  machine idles between ticks.

``--tree NAME=PATH`` adds runs with another checkout's code (e.g. ``main=/work/main``: before
and after a change, interleaved in one run); ``--variant NAME:K=V,...`` runs with those
environment variables. The load average at the start of each run is printed: on a machine
shared with other work the absolute figures move a lot from run to run, the ratio to the probe
much less.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
WITHIN_NS = 1_000_000
"""The issue's bound: within 1 ms of publish_time."""
TARGET_RATIO = 0.9
"""The recorder's share within 1 ms against the probe's, in every run (issue 19)."""

CUT_TRIP = """
[run]
system = "ring5"
duration = 0.3
warmup = 1.0

[control]
pins = [3]

[[event]]
t = 0.05
kind = "link_cut"
from = 2
to = 3

[[event]]
t = 0.15
kind = "link_restore"
from = 2
to = 3

[[event]]
t = 0.2
kind = "dg_trip"
dg = 5
"""

REALTIME = """
[run]
system = "ring5"
duration = 1.0
warmup = 1.0
initial = "steady"
ts = 5e-3
mode = "realtime"

[control]
pins = [3]
c_v = 40.0
c_w = 40.0
c_p = 40.0
"""

CASES = (
    ("lockstep", CUT_TRIP, ()),
    ("lockstep -v", CUT_TRIP, ("-v",)),
    ("realtime 200 Hz", REALTIME, ()),
)


def probe(folder: Path, out: Path) -> int:
    """The probe process: wait for the run's ``router.json``, stamp every sample until SIGTERM."""
    from bus import keys
    from bus.session import open_session

    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    info_path = folder / "router.json"
    info = None
    while info is None and not done.is_set():
        try:
            info = json.loads(info_path.read_text())
        except (OSError, ValueError):  # not there yet, or half written
            time.sleep(0.002)
    if info is None:
        return 1
    rows: list[tuple[int, int, str]] = []
    clock = time.time_ns

    def stamp(sample) -> None:
        now = clock()
        ts = sample.timestamp
        rows.append((now, ts.get_time_as_ntp64().as_nanos() if ts is not None else 0,
                     str(sample.key_expr)))  # fmt: skip

    with open_session(info["locator"]) as session, \
            session.declare_subscriber(keys.all(info["run"]), stamp):  # fmt: skip
        done.wait()
    out.write_text(json.dumps(rows))
    return 0


def measure(tmp: Path, name: str, scenario_text: str, flags: tuple[str, ...],
            env: dict[str, str] | None = None) -> dict:
    """One ``gridswarm run`` with a probe beside it; the two lag distributions."""
    from gridswarm.recording.mcap.reader import iter_messages, read_summary

    work = tmp / name.replace(" ", "_")
    work.mkdir()
    scenario = work / "scenario.toml"
    scenario.write_text(scenario_text)
    out, rows_path = work / "run", work / "probe.json"
    env = dict(env or {})
    cwd = env.pop(TREE_KEY, str(ROOT))  # --tree: that checkout's code for the run's processes
    load = os.getloadavg()[0]
    with subprocess.Popen([sys.executable, __file__, "--probe", str(out), str(rows_path)],
                          cwd=ROOT) as prober:  # fmt: skip
        try:
            done = subprocess.run(
                [sys.executable, "-m", "gridswarm.cli", *flags, "run", str(scenario), "--out",
                 str(out), "--json", "--no-progress"],
                capture_output=True, text=True, cwd=cwd, check=False,
                env={**os.environ, **env},
            )  # fmt: skip
        finally:
            prober.send_signal(signal.SIGTERM)
            prober.wait(30)
    if done.returncode != 0:
        raise SystemExit(f"gridswarm run failed: {done.stderr.strip()[-400:]}")
    seen = {(key, pub): now for now, pub, key in json.loads(rows_path.read_text())}
    rec, base, lost = [], [], 0
    for r in iter_messages(out / "run.mcap", decode=False):
        now = seen.get((r.key, r.publish_time))
        if now is None:
            lost += 1  # published before the probe had subscribed
            continue
        rec.append(r.log_time - r.publish_time)
        base.append(now - r.publish_time)
    behind = json.loads(read_summary(out / "run.mcap").recorder.get("behind", "[]"))
    return {"case": name, "load": load, "matched": len(rec), "unmatched": lost,
            "recorder": np.array(rec, dtype=np.int64), "probe": np.array(base, dtype=np.int64),
            "behind": len(behind)}


def figures(lags: np.ndarray) -> dict[str, float]:
    """p50 / p90 / p99 in microseconds and the share within 1 ms."""
    p50, p90, p99 = np.percentile(lags, [50, 90, 99]) / 1e3
    return {"p50_us": round(float(p50), 1), "p90_us": round(float(p90), 1),
            "p99_us": round(float(p99), 1),
            "within_1ms": round(float((lags <= WITHIN_NS).mean()), 4),
            "negative": int((lags < 0).sum())}  # fmt: skip


def _variant(text: str) -> tuple[str, dict[str, str]]:
    """``NAME:K=V,K=V`` -> (NAME, {K: V}): environment of the run's processes for one variant."""
    name, _, pairs = text.partition(":")
    env = dict(pair.split("=", 1) for pair in pairs.split(",") if "=" in pair)
    return name, env


def _tree(text: str) -> tuple[str, dict[str, str]]:
    """``NAME=PATH`` -> a variant whose run uses the checkout at PATH (its code, its cwd)."""
    name, _, path = text.partition("=")
    folder = Path(path).resolve()
    if not name or not (folder / "gridswarm" / "cli.py").is_file():
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=PATH of a gridswarm checkout")
    return name, {TREE_KEY: str(folder), "PYTHONPATH": str(folder)}


TREE_KEY = "_LAG_TREE"
"""A variant's key (not an environment variable) for the checkout its run uses."""


def one_run(tmp: Path, k: int, case: tuple, variant: tuple[str, dict[str, str]]) -> dict:
    """Measure one case once and reduce it to its figures."""
    name, text, flags = case
    vname, env = variant
    label = f"{name} {vname} {k + 1}".replace(" ", "_")
    r = measure(tmp, label, text, flags, env)
    rec, base = figures(r["recorder"]), figures(r["probe"])
    beyond = figures(r["recorder"] - r["probe"])
    return {"case": name, "variant": vname, "run": k + 1, "load": round(r["load"], 1),
            "matched": r["matched"], "recorder": rec, "probe": base, "behind": r["behind"],
            "beyond_probe_p90_us": beyond["p90_us"],
            "ratio_within_1ms": round(rec["within_1ms"] / max(base["within_1ms"], 1e-9), 3)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per case (default 3)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--case", action="append", choices=[c[0] for c in CASES],
                        help="only this case (repeatable; default all)")
    parser.add_argument("--variant", action="append", type=_variant, metavar="NAME:K=V,...",
                        help="also run with these environment variables (repeatable; the "
                        "runs of all variants interleave)")  # fmt: skip
    parser.add_argument("--tree", action="append", type=_tree, metavar="NAME=PATH",
                        help="also run with the code of the checkout at PATH, e.g. "
                        "main=/work/main (repeatable; interleaved like --variant)")
    parser.add_argument("--probe", nargs=2, type=Path, metavar=("RUN_DIR", "OUT"),
                        help=argparse.SUPPRESS)  # fmt: skip
    args = parser.parse_args()
    if args.probe:
        return probe(*args.probe)
    cases = [c for c in CASES if not args.case or c[0] in args.case]
    variants = [("", {}), *(args.variant or []), *(args.tree or [])]
    with tempfile.TemporaryDirectory(prefix="gs-lag-") as tmp:
        results = [one_run(Path(tmp), k, case, v) for k in range(args.repeat)
                   for case in cases for v in variants]  # fmt: skip
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print("log_time - publish_time, us: the recorder against an idle probe subscriber in the "
          "same run")  # fmt: skip
    head = (f"{'case':<16} {'variant':<8} {'run':>3} {'load':>5} {'msgs':>6} | {'rec p50':>8} "
            f"{'p90':>7} {'p99':>8} {'<=1ms':>6} | {'probe p50':>9} {'p90':>7} {'p99':>8} "
            f"{'<=1ms':>6} | {'beyond p90':>10} {'ratio':>6} {'behind':>6}")  # fmt: skip
    print(head)
    for r in results:
        a, b = r["recorder"], r["probe"]
        print(f"{r['case']:<16} {r['variant']:<8} {r['run']:>3} {r['load']:>5.1f} "
              f"{r['matched']:>6} | {a['p50_us']:>8.0f} {a['p90_us']:>7.0f} {a['p99_us']:>8.0f} "
              f"{a['within_1ms']:>6.1%} | {b['p50_us']:>9.0f} {b['p90_us']:>7.0f} "
              f"{b['p99_us']:>8.0f} {b['within_1ms']:>6.1%} | "
              f"{r['beyond_probe_p90_us']:>10.0f} {r['ratio_within_1ms']:>6.2f} "
              f"{r['behind']:>6}")  # fmt: skip
    for name, _, _ in cases:
        for vname, _ in variants:
            mine = [r for r in results if r["case"] == name and r["variant"] == vname]
            worst = min(r["ratio_within_1ms"] for r in mine)
            spells = sum(r["behind"] for r in mine)
            neg = sum(r["recorder"]["negative"] for r in mine)
            ok = worst >= TARGET_RATIO and not spells
            print(f"{name}{' ' + vname if vname else ''}: share within 1 ms at worst "
                  f"{worst:.2f} of the probe's (target {TARGET_RATIO} in every run), "
                  f"{spells} spells behind -> {'ok' if ok else 'not reached'}; log_time "
                  f"before publish_time: {neg}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
