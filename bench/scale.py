"""Scale benchmark: the lockstep swarm, recorded, from 5 to 100 DGs, one or K agents a process.

Every row is one ``gridswarm run`` of ``ring:N`` with a small-world control graph
(``{kind = "small-world", k = 4, p = 0.2, seed = 1}``, two DGs pinned), lockstep, recorded, with
the dq or the phasor plant, and ``--agents-per-process K``: 1 (one agent per process) where the
machine allows it (``--one-up-to``, default 50 DGs) and the launcher's default K
(:func:`gridswarm.run.hosting.agents_per_process`), or the K of ``--k``. Measured per row:

- ``wall_per_sim_s``: wall seconds per simulated second (the report's ``wall_s`` over the
  simulated time; 10 means ten times slower than real time);
- ``tick_ms``: the median wall time between DG 1's consecutive States in the recording
  (``bench/bus.py``'s phases), and ``agents_ms`` / ``plant_ms``: its two halves;
- ``cpu_s_per_agent`` and ``rss_mb_per_agent``: the agent processes' CPU time (user + system,
  sampled from ``/proc`` every 0.2 s) and resident memory, summed over the processes, per agent;
- ``msgs_per_s``: per-tick messages (states, set points, consensus) recorded per wall second,
  and ``lost``: those missing from the recording against what lockstep must produce, plus the
  recorder's own ``messages_lost``;
- ``startup_s``: command to the launcher's ``control/start`` (every process alive), and
  ``shutdown_s``: the plant's last tick to the prompt.

Targets (issue 18): the 100-DG swarm with the phasor plant at most 10x slower than real time,
recorded, with no message lost; tick time growing no faster than linearly in N (the exponent of a
log-log fit of ``tick_ms`` against N, at the default K, at most 1.1); start-up of a 100-DG run
under 10 s. A plot of tick time against N goes to ``--plot`` (default
``docs/figures/scale.png``).

Run ``.venv/bin/python bench/scale.py [--sizes 5,20,50,100] [--models dq,phasor] [--k 1,5]
[--ticks 50] [--quick] [--json] [--plot PATH]``; ``--quick`` is N = 5, 20 and 20 ticks (about
two minutes on two cores).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]  # bench/bus.py != bus
ROOT = Path(_HERE).parent
sys.path.insert(0, str(ROOT))

from gridswarm.run.hosting import agents_per_process  # noqa: E402

__all__ = ["TARGETS", "main", "measure_row", "scenario_text"]

TARGETS = {"phasor_100_wall_per_sim_s": 10.0, "tick_exponent": 1.1, "startup_100_s": 10.0}
"""Issue 18's targets: the 100-DG phasor swarm at most 10x slower than real time, tick time at
most linear in N (exponent, with 0.1 for noise), a 100-DG start-up under 10 s."""

TS = 1e-3
"""Control period of the rows [s]."""

_TIMEOUT_S = 900.0


def scenario_text(n: int, model: str, ticks: int) -> str:
    """The scenario of one row: ``ring:n``, small-world graph, ``ticks`` control periods."""
    return f"""\
[run]
system = "ring:{n}"
duration = {ticks * TS!r}
warmup = 0.0
initial = "steady"
ts = {TS!r}

[plant]
model = "{model}"

[control]
pins = [1, {n // 2 + 1}]
graph = {{ kind = "small-world", k = 4, p = 0.2, seed = 1 }}
c_v = 40.0
c_w = 40.0
c_p = 40.0
"""


class _Watch:
    """The run's processes, sampled from ``/proc`` until stopped: CPU and peak memory per pid."""

    def __init__(self) -> None:
        self.run_id = ""
        self.cpu: dict[int, float] = {}
        self.rss: dict[int, float] = {}
        self.role: dict[int, str] = {}
        self.done = threading.Event()
        self.tick = os.sysconf("SC_CLK_TCK")

    def loop(self) -> None:
        while not self.done.wait(0.2):
            if self.run_id:
                self._sample()

    def _sample(self) -> None:
        want = self.run_id.encode()
        for entry in os.scandir("/proc"):
            if not entry.name.isdigit():
                continue
            pid = int(entry.name)
            try:
                argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                if want not in argv:
                    continue
                stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                status = Path(f"/proc/{pid}/status").read_text()
            except OSError:
                continue
            self.role[pid] = next((a.decode() for a in argv if a in (b"agent", b"plant",
                                                                      b"recorder")), "?")
            self.cpu[pid] = (int(stat[11]) + int(stat[12])) / self.tick
            rss = next((ln.split()[1] for ln in status.splitlines() if ln.startswith("VmRSS")),
                       "0")  # fmt: skip
            self.rss[pid] = max(self.rss.get(pid, 0.0), int(rss) / 1024)

    def of(self, role: str) -> tuple[int, float, float]:
        """Processes of ``role``, their CPU seconds and peak RSS MB, summed."""
        pids = [p for p, r in self.role.items() if r == role]
        return len(pids), sum(self.cpu[p] for p in pids), sum(self.rss[p] for p in pids)


def _phases(mcap: Path) -> dict[str, list[float]]:
    """``bench/bus.py``'s per-tick phases of a recording (loaded by path: bench is no package)."""
    spec = importlib.util.spec_from_file_location("bench_bus", Path(_HERE) / "bus.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod._phases(mcap)


def measure_row(n: int, model: str, k: int, ticks: int, out: Path, *extra: str) -> dict:
    """One ``gridswarm run`` of :func:`scenario_text` with ``--agents-per-process k`` (and
    ``extra`` flags)."""
    import statistics

    from gridswarm.recording.mcap.reader import iter_messages, read_summary

    out.mkdir(parents=True, exist_ok=True)
    scenario = out / f"ring{n}_{model}.toml"
    scenario.write_text(scenario_text(n, model, ticks))
    argv = [sys.executable, "-m", "gridswarm.cli", "run", str(scenario), "--out",
            str(out / "run"), "--json", "--no-progress", "--force", "--deadline", "30",
            "--agents-per-process", str(k), *extra]  # fmt: skip
    watch = _Watch()
    sampler = threading.Thread(target=watch.loop, daemon=True)
    sampler.start()
    t0_ns = time.time_ns()
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})  # fmt: skip
    try:
        assert proc.stderr is not None and proc.stdout is not None
        first = proc.stderr.readline()  # "gridswarm run: RUN in FOLDER": what to watch
        watch.run_id = first.split()[2] if first.startswith("gridswarm run:") else ""
        stdout, stderr = proc.communicate(timeout=_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        watch.done.set()
        sampler.join()
    prompt_s = (time.time_ns() - t0_ns) / 1e9
    if proc.returncode != 0:
        raise RuntimeError(f"N={n} {model} K={k}: exit {proc.returncode}: "
                           f"{(first + stderr).strip()[-400:]}")  # fmt: skip
    report = json.loads(stdout.splitlines()[-1])
    mcap = out / "run" / "run.mcap"
    start_ns = min(r.publish_time for r in iter_messages(mcap, kinds=["control/start"]))
    kinds = read_summary(mcap).per_kind
    want = {"state": n * (ticks + 1), "setpoint": n * ticks, "consensus": n * ticks}
    lost = sum(max(0, w - kinds.get(kind, 0)) for kind, w in want.items())
    phases = _phases(mcap)
    n_proc, cpu, rss = watch.of("agent")
    startup = (start_ns - t0_ns) / 1e9
    return {
        "n": n, "model": model, "k": k, "processes": n_proc, "ticks": ticks,
        "wall_per_sim_s": report["wall_s"] / (ticks * TS),
        "tick_ms": 1e3 * statistics.median(phases["tick_s"]),
        "agents_ms": 1e3 * statistics.median(phases["agents_s"]),
        "plant_ms": 1e3 * statistics.median(phases["plant_s"]),
        "cpu_s_per_agent": cpu / n, "rss_mb_per_agent": rss / n,
        "msgs_per_s": sum(kinds.get(kind, 0) for kind in want) / report["wall_s"],
        "lost": lost + int(report["recording"]["messages_lost"]),
        "startup_s": startup, "shutdown_s": prompt_s - startup - report["wall_s"],
        "prompt_s": prompt_s,
    }  # fmt: skip


def tick_exponent(rows: Sequence[dict]) -> float | None:
    """The slope of log(tick_ms) against log(N) (least squares); None below two sizes."""
    pts = [(math.log(r["n"]), math.log(r["tick_ms"])) for r in rows]
    if len({x for x, _ in pts}) < 2:
        return None
    mx = sum(x for x, _ in pts) / len(pts)
    my = sum(y for _, y in pts) / len(pts)
    return (sum((x - mx) * (y - my) for x, y in pts)
            / sum((x - mx) ** 2 for x, _ in pts))  # fmt: skip


def verdicts(rows: Sequence[dict]) -> dict:
    """Each target against what was measured (None where the rows do not reach it)."""
    auto = [r for r in rows if r["auto"]]
    found: dict = {}
    for model in sorted({r["model"] for r in auto}):
        found[f"tick_exponent_{model}"] = tick_exponent([r for r in auto if r["model"] == model])
    big = [r for r in auto if r["n"] == 100]
    phasor = [r for r in big if r["model"] == "phasor"]
    found["phasor_100_wall_per_sim_s"] = phasor[0]["wall_per_sim_s"] if phasor else None
    found["phasor_100_lost"] = phasor[0]["lost"] if phasor else None
    found["startup_100_s"] = max((r["startup_s"] for r in big), default=None)
    return found


def print_table(rows: Sequence[dict], found: dict) -> None:
    head = (f"{'model':6} {'N':>4} {'K':>3} {'proc':>4} {'wall/sim':>9} {'tick ms':>8} "
            f"{'agents':>7} {'plant':>7} {'cpu s/ag':>8} {'MB/ag':>6} {'msg/s':>7} {'lost':>4} "
            f"{'start s':>7} {'stop s':>6}")  # fmt: skip
    print(head)
    for r in rows:
        print(f"{r['model']:6} {r['n']:>4} {r['k']:>3}{'*' if r['auto'] else ' '}"
              f"{r['processes']:>4} {r['wall_per_sim_s']:>9.1f} {r['tick_ms']:>8.2f} "
              f"{r['agents_ms']:>7.2f} {r['plant_ms']:>7.2f} {r['cpu_s_per_agent']:>8.2f} "
              f"{r['rss_mb_per_agent']:>6.1f} {r['msgs_per_s']:>7.0f} {r['lost']:>4} "
              f"{r['startup_s']:>7.1f} {r['shutdown_s']:>6.1f}")  # fmt: skip
    print("(* the launcher's default K; wall/sim: wall s per simulated s)")
    for key, limit in TARGETS.items():
        got = [v for k, v in found.items() if v is not None
               and (k.startswith("tick_exponent_") if key == "tick_exponent" else k == key)]
        if not got:
            print(f"target {key} <= {limit:g}: not measured in these rows")
            continue
        worst = max(got)
        print(f"target {key} <= {limit:g}: {worst:.2f} {'met' if worst <= limit else 'MISSED'}")
    if found.get("phasor_100_lost") is not None:
        print(f"100-DG phasor run: {found['phasor_100_lost']} messages lost")


def plot(rows: Sequence[dict], path: Path) -> None:
    """Tick time against N, log-log, one line per model and hosting, with a linear guide."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for model in sorted({r["model"] for r in rows}):
        for auto in (False, True):
            pts = sorted((r["n"], r["tick_ms"]) for r in rows if r["model"] == model
                         and (r["auto"] if auto else r["k"] == 1))  # fmt: skip
            if pts:
                label = f"{model}, {'default K' if auto else 'one agent per process'}"
                ax.plot([n for n, _ in pts], [t for _, t in pts], marker="o" if auto else "s",
                        linestyle="-" if auto else "--", label=label)  # fmt: skip
    ns = sorted({r["n"] for r in rows})
    if ns:
        first = min((r["tick_ms"] for r in rows if r["n"] == ns[0]), default=1.0)
        ax.plot(ns, [first * n / ns[0] for n in ns], color="grey", linestyle=":",
                label="linear in N")  # fmt: skip
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("DGs (N)")
    ax.set_ylabel("tick time [ms] (lockstep, recorded)")
    ax.set_title("Swarm tick time against N (ring:N, small-world graph)")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def _ints(text: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected numbers like 5,20") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected numbers >= 1")
    return values


def _plan(sizes: Sequence[int], models: Sequence[str], ks: Sequence[int] | None,
          one_up_to: int) -> list[tuple[int, str, int, bool]]:  # fmt: skip
    """Rows as (N, model, K, is the default K)."""
    plan = []
    for model in models:
        for n in sizes:
            auto = agents_per_process(None, n)
            chosen = [k for k in ks if k <= n] if ks else [1] if n <= one_up_to else []
            for k in sorted({*chosen, auto}):
                plan.append((n, model, k, k == auto))
    return plan


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--sizes", type=_ints, default=None, help="DG counts (default 5,20,50,100)")
    p.add_argument("--models", default="dq,phasor", help="plant models (default dq,phasor)")
    p.add_argument("--k", type=_ints, default=None,
                   help="agents per process besides the default (default 1 where allowed)")
    p.add_argument("--one-up-to", type=int, default=50,
                   help="one agent per process up to this N (default 50)")
    p.add_argument("--ticks", type=int, default=None, help="ticks per run (default 50)")
    p.add_argument("--quick", action="store_true", help="N = 5, 20 and 20 ticks")
    p.add_argument("--bus-mode", choices=("peer", "client"),
                   help="how the processes join the router (default: the launcher's)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.add_argument("--plot", type=Path, default=ROOT / "docs" / "figures" / "scale.png",
                   help="where the plot of tick time against N goes")
    args = p.parse_args(argv)
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    if bad := [m for m in models if m not in ("dq", "phasor")]:
        p.error(f"--models {bad[0]!r}: expected dq or phasor")
    sizes = args.sizes or ([5, 20] if args.quick else [5, 20, 50, 100])
    ticks = args.ticks or (20 if args.quick else 50)
    rows = []
    with tempfile.TemporaryDirectory(prefix="gs-scale-") as tmp:
        for i, (n, model, k, auto) in enumerate(_plan(sizes, models, args.k, args.one_up_to)):
            extra = ["--bus-mode", args.bus_mode] if args.bus_mode else []
            row = measure_row(n, model, k, ticks, Path(tmp) / f"row{i}", *extra)
            row["auto"] = auto
            rows.append(row)
            print(f"{model} N={n} K={k}: tick {row['tick_ms']:.2f} ms, start-up "
                  f"{row['startup_s']:.1f} s", file=sys.stderr)  # fmt: skip
    found = verdicts(rows)
    plot(rows, args.plot)
    found["load_average"] = os.getloadavg()  # the machine is shared: what else ran meanwhile
    if args.json:
        print(json.dumps({"rows": rows, "targets": TARGETS, "found": found,
                          "plot": str(args.plot)}))  # fmt: skip
    else:
        print_table(rows, found)
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
