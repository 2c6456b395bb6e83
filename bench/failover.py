"""Recorder failover: where the time goes when the recorder is SIGKILLed in a lockstep run.

``gridswarm run scenarios/ring5_pin3.toml`` (lockstep, 0.5 ms, 1.5 s after a 1 s warm-up); at
tick 1500 the recorder is SIGKILLed and the supervisor replaces it (``run.1.mcap``). From the
joined recording and the new recorder's own start-up times (metadata ``startup`` of
``run.1.mcap``, wall clock):

- ``unflushed``: from the last state the dead recorder had written to the kill (what it lost:
  its open chunk, up to its flush period);
- ``detect``: from the kill to the replacement started (``spawned``) or told to record
  (``activated``, a standby);
- ``python``, ``session``, ``config``, ``open``: the new process's interpreter and imports,
  opening its session, fetching the run's config, opening its MCAP (a standby has done these
  before the kill: ``-``);
- ``subscribe``: from then (or from a standby's activation) to its subscriber declared;
  ``ready``: to its token declared; ``first``: from the subscriber to the first state it wrote;
- ``gap``: the longest wall-clock gap between recorded states (what the issue bounds at ~1 s).

Usage: ``.venv/bin/python bench/failover.py [--repeat 2] [--no-standby] [--json]``; the
baseline ``--no-standby`` starts the replacement only once the recorder has died.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
ROOT = Path(_HERE).parent

SCENARIO = ROOT / "scenarios" / "ring5_pin3.toml"
"""The paper's Case 1 (3000 ticks of 0.5 ms after islanding): the run that is recorded."""
KILL_AT = 1500
PHASES = ("unflushed", "detect", "python", "session", "config", "open", "subscribe", "ready",
          "first", "gap")


def failover(standby: bool = True, out: Path | None = None) -> dict:
    """One run with the recorder killed at :data:`KILL_AT`; its phases in seconds."""
    work = Path(tempfile.mkdtemp(prefix="gs-failover-")) if out is None else out
    work.mkdir(parents=True, exist_ok=True)
    folder = work / "run"
    argv = [sys.executable, "-m", "gridswarm.cli", "run", str(SCENARIO), "--out", str(folder),
            "--json", "--no-progress", *([] if standby else ["--no-standby"])]
    from gridswarm.recording.synthetic import run_pids, wait_for_tick

    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        info = _router_info(folder, proc)
        wait_for_tick(info["locator"], info["run"], KILL_AT, timeout=300.0)
        pid = run_pids(info["run"])["recorder"]
        t_kill = time.time_ns()
        os.kill(pid, signal.SIGKILL)
        _, stderr = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"run failed ({proc.returncode}): {stderr[-2000:]}")
    return _phases(folder, t_kill)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--no-standby", action="store_true", help="the baseline: no standby")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    load = os.getloadavg()[0]
    runs = [failover(standby=not args.no_standby) for _ in range(args.repeat)]
    fig = {"standby": not args.no_standby, "load_avg": round(load, 1), "runs": runs,
           "median": {k: round(statistics.median(r[k] for r in runs if r.get(k) is not None), 3)
                      for k in PHASES if any(r.get(k) is not None for r in runs)}}  # fmt: skip
    if args.json:
        print(json.dumps(fig))
    else:
        print(f"recorder failover ({'standby' if fig['standby'] else 'no standby'}), "
              f"load average {fig['load_avg']}, s")
        print("| run | " + " | ".join(PHASES) + " |")
        print("|---" * (len(PHASES) + 1) + "|")
        for i, r in enumerate(runs):
            print(f"| {i} | " + " | ".join(_cell(r.get(k)) for k in PHASES) + " |")
        print("| median | " + " | ".join(_cell(fig["median"].get(k)) for k in PHASES) + " |")
    return 0


# ---------------------------------------------------------------------------------------------


def _cell(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def _phases(folder: Path, t_kill: int) -> dict:
    from gridswarm.recording.mcap.reader import iter_messages, read_summary

    startup = json.loads(read_summary(folder / "run.1.mcap").recorder.get("startup", "{}"))
    times = sorted(r.log_time for r in iter_messages(folder / "run.mcap", kinds=["state"])
                   if r.msg is not None)  # fmt: skip
    before = [t for t in times if t <= t_kill]
    after = [t for t in times if t > t_kill]
    s = 1e-9
    out: dict[str, float | None] = dict.fromkeys(PHASES)
    out["gap"] = max(b - a for a, b in itertools.pairwise(times)) * s
    out["unflushed"] = (t_kill - before[-1]) * s if before else None
    begun = startup.get("activated") or startup.get("spawned")
    if begun:
        out["detect"] = (begun - t_kill) * s
    if "activated" not in startup and "spawned" in startup:  # a standby did these ahead
        out["python"] = (startup["main"] - startup["spawned"]) * s
        out["session"] = (startup["session"] - startup["main"]) * s
        out["config"] = (startup["config"] - startup["session"]) * s
        out["open"] = (startup["opened"] - startup["config"]) * s
    if "subscribed" in startup:
        out["subscribe"] = (startup["subscribed"] - (startup.get("activated")
                                                     or startup["opened"])) * s  # fmt: skip
        out["ready"] = (startup["ready"] - startup["subscribed"]) * s
        if after:
            out["first"] = (after[0] - startup["subscribed"]) * s
    return {k: (round(v, 3) if v is not None else None) for k, v in out.items()}


def _router_info(folder: Path, proc: subprocess.Popen) -> dict:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            return json.loads((folder / "router.json").read_text())
        except (OSError, ValueError):
            time.sleep(0.05)
    raise RuntimeError("the run did not start (no router.json)")


if __name__ == "__main__":
    raise SystemExit(main())
