"""Realtime soak: a long realtime run with 20% loss on every link and an agent killed every minute.

``gridswarm run --mode realtime --restart`` of the 5-bus case (gains 40, 200 Hz by default) for
``--minutes`` minutes, every consensus link and the measurement path losing 20% (Bernoulli), and
one agent, picked by a seeded generator, SIGKILLed every ``--kill-every`` seconds (the supervisor
restarts it). Measured, from the run's own files and /proc:

- whether every process is alive at the end (launcher exit code 0, every process's Stats);
- messages missing from the recording: for the plant and every agent that was never killed, the
  messages its final Stats say it sent, against the messages of its keys in ``run.mcap``; and
  the recorder's own count of ticks missing per key;
- the memory (VmRSS) of every process that lived through the run, at minute 1 and at the end;
- set points missed (the plant's deadline) and the recorder's largest lag.

Usage: ``.venv/bin/python bench/soak.py [--minutes 10] [--rate 200] [--json]``. Not run in CI
(tests/test_soak.py runs a one-minute version).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
ROOT = Path(_HERE).parent

SCENARIO = """
[run]
system = "ring5"
duration = {duration}
warmup = 0.05
initial = "steady"
ts = {ts}
mode = "realtime"
seed = 1
[control]
pins = [3]
c_v = 40.0
c_w = 40.0
c_p = 40.0
stale_after = 0.1
[[link]]
from = "*"
to = "*"
loss = {loss}
[[link]]
from = "plant"
to = "*"
loss = {loss}
"""


def soak(minutes: float, rate: float = 200.0, loss: float = 0.2, kill_every: float = 60.0,
         out: Path | None = None, seed: int = 0, verbose: bool = False) -> dict:
    """Run the soak; return its figures (see the module docstring)."""
    work = Path(tempfile.mkdtemp(prefix="gs-soak-")) if out is None else out
    work.mkdir(parents=True, exist_ok=True)
    scenario = work / "soak.toml"
    scenario.write_text(SCENARIO.format(duration=minutes * 60.0, ts=1.0 / rate, loss=loss))
    folder = work / "run"
    argv = [sys.executable, "-m", "gridswarm.cli", *(["-v"] if verbose else []), "run",
            str(scenario),
            "--out", str(folder),
            "--json", "--no-progress", "--restart"]
    rng = random.Random(seed)
    t0 = time.monotonic()
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    killed: list[int] = []
    rss_1: dict[str, int] = {}
    rss_end: dict[str, int] = {}
    try:
        run_id = _run_id(folder, proc)
        start = _started(folder, t0)
        next_kill = start + kill_every
        minute_1 = start + min(60.0, minutes * 60.0 / 2)
        end = start + minutes * 60.0
        while proc.poll() is None:
            now = time.monotonic()
            if not rss_1 and now >= minute_1:
                rss_1 = _rss(run_id, proc.pid, folder)
            if now >= end - 5.0 and not rss_end:
                rss_end = _rss(run_id, proc.pid, folder)
            if now >= next_kill and now < end - kill_every / 2:
                dg = rng.randint(1, 5)
                pid = _agent_pid(run_id, dg)
                if pid is not None:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(dg)
                next_kill += kill_every
            time.sleep(0.5)
        stdout, stderr = proc.communicate()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return _figures(folder, proc.returncode, stdout, stderr, killed, rss_1, rss_end,
                    time.monotonic() - t0, minutes, rate)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--rate", type=float, default=200.0, help="control rate, Hz")
    p.add_argument("--loss", type=float, default=0.2)
    p.add_argument("--kill-every", type=float, default=60.0, help="s between agent kills")
    p.add_argument("--out", type=Path, help="folder to keep the run in (default: a temp one)")
    p.add_argument("--verbose", action="store_true", help="children log at INFO (gridswarm -v)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    fig = soak(args.minutes, args.rate, args.loss, args.kill_every, args.out,
               verbose=args.verbose)
    if args.json:
        print(json.dumps(fig))
    else:
        _table(fig)
    return 0 if fig["ok"] else 1


# ---------------------------------------------------------------------------------------------


def _run_id(folder: Path, proc: subprocess.Popen) -> str:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            return json.loads((folder / "router.json").read_text())["run"]
        except (OSError, ValueError, KeyError):
            time.sleep(0.1)
    raise RuntimeError("the run did not start (no router.json)")


def _started(folder: Path, t0: float) -> float:
    """When the plant started ticking (its log is written from then on), as monotonic time."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if (folder / "logs" / "plant.log").exists():
            return time.monotonic()
        time.sleep(0.1)
    return t0


def _rss(run_id: str, launcher: int, folder: Path) -> dict[str, int]:
    out = {}
    from gridswarm.recording.synthetic import run_pids

    for name, pid in {"launcher": launcher, **run_pids(run_id, folder)}.items():
        try:
            for line in (Path("/proc") / str(pid) / "status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    out[f"{name}:{pid}"] = int(line.split()[1])
        except OSError:
            continue
    return out


def _agent_pid(run_id: str, dg: int) -> int | None:
    from gridswarm.recording.synthetic import run_pids

    return run_pids(run_id).get(f"agent-dg{dg}")


def _figures(folder: Path, code: int, stdout: str, stderr: str, killed: list[int],
             rss_1: dict[str, int], rss_end: dict[str, int], wall: float, minutes: float,
             rate: float) -> dict:
    from gridswarm.recording.mcap.reader import iter_messages, read_summary

    fig: dict = {"minutes": minutes, "rate_hz": rate, "exit_code": code, "wall_s": round(wall, 1),
                 "killed": killed, "last_lines": stderr.strip().splitlines()[-3:]}
    mcap = folder / "run.mcap"
    if not mcap.exists():
        fig["ok"] = False
        return fig
    summary = read_summary(mcap)
    recorded: Counter[str] = Counter()
    stats = {}
    for rec in iter_messages(mcap):
        who = rec.key.split("/")
        if rec.msg is not None and type(rec.msg).__name__ == "Stats":
            stats[f"{rec.msg.role}/{rec.msg.id}"] = rec.msg
        if len(who) >= 5 and who[2] in ("plant", "agent") and who[3].startswith("dg"):
            recorded[f"{who[2]}/{who[3]}/{who[4]}"] += 1
    missing = {}
    plant = stats.get("plant/main")
    if plant is not None:
        missing["plant states"] = plant.sent.get("state", 0) - sum(
            n for k, n in recorded.items() if k.startswith("plant/"))
    for dg in sorted(set(range(1, 6)) - set(killed)):
        st = stats.get(f"agent/dg{dg}")
        if st is not None:
            for kind in ("setpoint", "consensus"):
                missing[f"agent {dg} {kind}"] = (st.sent.get(kind, 0)
                                                 - recorded[f"agent/dg{dg}/{kind}"])
    growth = {}
    for key, end in rss_end.items():
        if rss_1.get(key):
            growth[key.split(":")[0]] = round(100.0 * (end - rss_1[key]) / rss_1[key], 1)
    report = {}
    if (folder / "report.json").exists():
        report = json.loads((folder / "report.json").read_text())
    missed = sum((report.get("messages") or {}).get("missed", {}).values())
    sent_sp = sum(st.sent.get("setpoint", 0) for st in stats.values())
    fig.update({
        "processes_with_stats": sorted(stats),
        "recorded": summary.message_count,
        "missing": missing,
        "missing_total": sum(missing.values()),
        "recorder_gaps": json.loads(summary.recorder.get("gaps", "{}")),
        "recorder_max_lag_s": float(summary.recorder.get("max_lag_s", "nan")),
        "rss_kb_minute_1": rss_1,
        "rss_kb_end": rss_end,
        "rss_growth_pct": growth,
        "missed_setpoints": missed,
        "setpoints_sent": sent_sp,
    })
    fig["ok"] = (code == 0 and fig["missing_total"] == 0
                 and all(g < 10.0 for g in growth.values()))
    return fig


def _table(fig: dict) -> None:
    print(f"realtime soak: {fig['minutes']:g} min at {fig['rate_hz']:g} Hz, agents killed: "
          f"{fig['killed']}, exit code {fig['exit_code']}, wall {fig['wall_s']} s")
    print("| figure | value |\n|---|---|")
    for key in ("processes_with_stats", "recorded", "missing_total", "missing", "recorder_gaps",
                "recorder_max_lag_s", "missed_setpoints", "setpoints_sent", "rss_growth_pct"):
        print(f"| {key} | {fig.get(key)} |")
    print(f"ok: {fig['ok']}")


if __name__ == "__main__":
    raise SystemExit(main())
