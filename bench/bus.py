"""Bus benchmark: a lockstep tick of the 5-bus swarm against the raw Zenoh baseline, in one run.

1. The raw baseline of a lockstep tick's critical path: three Python processes A, B, C and an
   embedded router; a round is three one-way hops A -> B -> C -> A, each process blocked in a
   FIFO subscriber's ``recv`` and republishing at once (the shape of a tick: plant -> agent ->
   neighbour agent -> plant). Measured for both ways of joining the router (``client``: every
   hop through the router; ``peer``: direct links found through the router), so the choice of
   :data:`bus.session.DEFAULT_MODE` rests on a number; the default mode's ring is the baseline.
2. The floor of a swarm tick: the same eight processes (5 agents, plant, router, recorder) and
   the same messages per tick as the 5-bus swarm (the plant's 5 States; each agent, once it
   has its State and its in-neighbours' consensus values of the tick before, sends its
   Output, set points and consensus value in one message, to the plant and its
   out-neighbours; the recorder takes in everything), with real encoded payloads but no work
   at all: no decoding, no control law, no integration. The same with two messages per agent
   (a Setpoint and a Consensus, the pattern before the Output message) is a row of its own.
   No implementation with one Python process per DG on this bus can have a faster tick on
   this machine, so it says how much of a tick is ours and how much is the message pattern.
3. The lockstep tick of the whole swarm (5 agents, plant, router, recorder: ``gridswarm run``),
   per tick from the plant's State timestamps in the MCAP, with its ratio to the baseline and
   where the tick goes (states out -> last set point in: the agents; last set point -> next
   states: the plant), for a scenario whose plant is cheap (gains c = 40, so the integrator
   takes few steps: the tick is mostly the bus) and for the paper's 1.5 s single-pin case
   (``scenarios/ring5_pin3.toml`` at the file's ts), with the real-time factor and the plant and
   law alone (``gridswarm simulate``) for comparison.
4. Realtime mode at 1 kHz, 500 Hz and 200 Hz (the cheap plant's gains, stable there): missed
   set points, overrun ticks and the lateness (jitter) of tick starts, p50/p99, and whether the
   recording is complete.

Run ``.venv/bin/python bench/bus.py [--rounds N] [--quick] [--no-swarm] [--tree PATH] [--json]``
(``--tree /work/main``: that checkout's agents' CPU per tick, measured in the same run,
interleaved with this tree's: see :func:`agent_cpu_rows`).

::

    A --hop/1--> B --hop/2--> C --hop/3--> A     (each arrow one Zenoh put, one wake-up)

    floor, per tick:  plant --state x5--> agents --setpoint x5--> plant
                      agent j --consensus--> agent i (10 links)     all 20 --> recorder
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bus.liveliness import AliveWatcher, declare_alive
from bus.router import RouterProcess
from bus.session import DEFAULT_MODE, Mode, open_session

__all__ = [
    "Result",
    "baseline_tick",
    "main",
    "measure",
    "pattern_floor",
    "print_table",
    "swarm_run",
]

ROOT = Path(__file__).resolve().parents[1]

_PREFIX = "gsbench"


class Result:
    """Timing of one benchmark configuration: per-round wall times [s]."""

    def __init__(self, name: str, rounds: Sequence[float], hops: int = 3) -> None:
        self.name, self.rounds, self.hops = name, list(rounds), hops

    @property
    def mean(self) -> float:
        """Mean seconds per round."""
        return statistics.fmean(self.rounds)

    def quantile(self, q: float) -> float:
        """A quantile of seconds per round."""
        xs = sorted(self.rounds)
        return xs[min(len(xs) - 1, int(q * len(xs)))]


def measure(n: int = 2000, *, mode: Mode = DEFAULT_MODE, warmup: int = 200) -> Result:
    """Run the three-hop ring ``n`` times (after ``warmup`` rounds); return the round times."""
    with RouterProcess() as router, _ring(router.locator, mode) as (_session, pub, sub):
        times = []
        for k in range(warmup + n):
            t0 = time.perf_counter()
            pub.put(k.to_bytes(8, "little"))
            sample = sub.recv()
            t1 = time.perf_counter()
            if int.from_bytes(sample.payload.to_bytes(), "little") != k:
                raise RuntimeError("ring lost or reordered a message")
            if k >= warmup:
                times.append(t1 - t0)
        pub.put(b"")  # tell B and C to stop
    return Result(mode, times)


def pattern_floor(n: int = 2000, *, mode: Mode = DEFAULT_MODE, warmup: int = 200,
                  merged: bool = False) -> Result:
    """Time ``n`` ticks of the 5-bus swarm's message pattern with no work (see the module doc).

    This process is the plant; the five agents and the recorder are processes of their own.
    ``merged``: each agent sends its set point and consensus value as ONE message (on its
    consensus key, which the plant then subscribes to), the design measured against two.
    """
    import zenoh

    from bus import keys
    from bus import messages as bm

    run, n_dg = "floor", 5
    ticks = warmup + n
    state = bm.encode(bm.State(run=run, tick=ticks, t=ticks * 5e-4, sender="plant/main", dg=1,
                               v_od=380.123456, v_oq=0.0123456, omega=314.159265, p=12345.678,
                               q=2345.6789, i_od=12.345678, i_oq=0.1234567))  # fmt: skip
    with (
        RouterProcess() as router,
        open_session(router.locator, mode=mode) as session,
        AliveWatcher(session, keys.alive_all(run)) as watcher,
        session.declare_subscriber((keys.consensus_all if merged else keys.setpoint_all)(run),
                                   zenoh.handlers.FifoChannel(4096)) as sub,
        contextlib.ExitStack() as stack,
    ):
        pubs = [stack.enter_context(_publisher(session, keys.state(run, i)))
                for i in range(1, n_dg + 1)]  # fmt: skip
        roles = [*map(str, range(1, n_dg + 1)), "recorder"]
        argv = [sys.executable, __file__, "--pattern", router.locator,
                f"{mode}{'+merged' if merged else ''}"]
        procs = [subprocess.Popen([*argv, role]) for role in roles]
        stack.callback(_reap, procs)
        with declare_alive(session, keys.alive(run, "plant", "main")):
            watcher.wait([keys.alive(run, "agent", keys.agent_id(i)) for i in range(1, n_dg + 1)]
                         + [keys.alive(run, "recorder", "main")], timeout=60)  # fmt: skip
            times = []
            for _k in range(ticks):
                t0 = time.perf_counter()
                for pub in pubs:
                    pub.put(state)
                for _ in range(n_dg):
                    sub.recv()
                times.append(time.perf_counter() - t0)
            for pub in pubs:
                pub.put(b"")  # the end
    return Result(f"swarm's messages, no work ({mode}{', one message' if merged else ''})",
                  times[warmup:])


def _pattern_role(locator: str, mode: str, role: str) -> None:
    """One process of :func:`pattern_floor`: agent ``role`` (a DG number) or the recorder."""
    import zenoh

    from bus import keys
    from bus import messages as bm
    from selector.graphs import builtin

    run = "floor"
    mode, _, merged = mode.partition("+")
    with open_session(locator, mode=mode) as session:  # type: ignore[arg-type]
        fifo = zenoh.handlers.FifoChannel
        if role == "recorder":
            with (
                session.declare_subscriber(keys.all(run), fifo(1 << 16)) as sub,
                declare_alive(session, keys.alive(run, "recorder", "main")),
            ):
                ends = 0
                while ends < 5:  # drain in batches, as the recorder does
                    for sample in iter(sub.try_recv, None):
                        ends += not sample.payload.to_bytes()
                    time.sleep(0.01)  # the recorder's batching, not a wait (noqa: sleep-ok)
            return
        dg = int(role)
        ins = sorted(j for j, i in builtin("ring5").edges if i == dg)
        head = {"run": run, "tick": 99999, "t": 49.9995, "sender": f"agent/dg{dg}"}
        sp = bm.encode(bm.Setpoint(**head, dg=dg, omega_n=314.26543, v_n=381.234567))
        cons = bm.encode(bm.Consensus(**head, dg=dg, e_v=0.00123456, e_w=1.234e-05, mp_p=0.0314))
        if merged:  # one message of both sizes' sum, as a merged one would be
            cons, sp = cons[:-1] + b',"sp":' + sp + b"}", b""
        with (
            session.declare_subscriber(keys.state(run, dg), fifo(4096)) as own,
            contextlib.ExitStack() as stack,
        ):
            declare = session.declare_subscriber
            subs = [stack.enter_context(declare(keys.consensus(run, j), fifo(4096))) for j in ins]
            pub_sp = stack.enter_context(_publisher(session, keys.setpoint(run, dg)))
            pub_c = stack.enter_context(_publisher(session, keys.consensus(run, dg)))
            with (
                AliveWatcher(session, keys.alive_all(run)) as watcher,
                declare_alive(session, keys.alive(run, "agent", keys.agent_id(dg))),
            ):
                watcher.wait([keys.alive(run, "recorder", "main"),  # every receiver is there
                              *(keys.alive(run, "agent", keys.agent_id(j)) for j in range(1, 6))],
                             60)  # fmt: skip
                have = dict.fromkeys(ins, 0)
                k = 0
                while own.recv().payload.to_bytes():
                    for j, s in zip(ins, subs, strict=True):
                        while have[j] < k:  # the neighbour's value of tick k - 1
                            s.recv()
                            have[j] += 1
                    if sp:
                        pub_sp.put(sp)
                    pub_c.put(cons)
                    k += 1


def _reap(procs: Sequence[subprocess.Popen]) -> None:
    for p in procs:
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def baseline_tick(n: int = 2000, *, mode: Mode = DEFAULT_MODE) -> float:
    """Seconds per round of the raw three-hop baseline (the denominator of tick ratios)."""
    return measure(n, mode=mode).mean


def print_table(results: Sequence[Result], baseline: Result) -> None:
    """Print rounds/s, mean, p50, p99 round and mean hop latency, with ratios to ``baseline``.

    ``ratio`` compares means, ``p50 ratio`` medians (steadier on a shared machine).
    """
    head = f"{'case':<28}{'rounds/s':>10}{'mean us':>10}{'p50 us':>10}{'p99 us':>10}"
    print(head + f"{'hop us':>9}{'ratio':>8}{'p50 ratio':>11}")
    for r in results:
        print(
            f"{r.name:<28}{1 / r.mean:>10.0f}{r.mean * 1e6:>10.0f}{r.quantile(0.5) * 1e6:>10.0f}"
            f"{r.quantile(0.99) * 1e6:>10.0f}{r.mean / r.hops * 1e6:>9.0f}"
            f"{r.mean / baseline.mean:>8.2f}{r.quantile(0.5) / baseline.quantile(0.5):>11.2f}"
        )


def main(argv: Sequence[str] | None = None) -> int:
    """Measure the rings and the swarm; print the tables (or run one relay, internally)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3000, help="timed rounds per ring")
    parser.add_argument("--quick", action="store_true", help="short swarm runs, no paper case")
    parser.add_argument("--no-swarm", action="store_true", help="only the raw rings")
    parser.add_argument("--tree", action="append", default=[], metavar="[LABEL=]PATH",
                        help="another checkout (e.g. main's) whose agents' CPU per tick is "
                        "measured in the same run")
    parser.add_argument("--json", action="store_true", help="at the end, one JSON object")
    parser.add_argument(
        "--relay", nargs=4, metavar=("CONNECT", "MODE", "IN", "OUT"), help=argparse.SUPPRESS
    )
    parser.add_argument("--pattern", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.relay:
        _relay(*args.relay)
        return 0
    if args.pattern:
        _pattern_role(*args.pattern)
        return 0
    load = [round(x, 2) for x in os.getloadavg()]
    rings = {mode: measure(args.rounds, mode=mode) for mode in ("client", "peer")}
    baseline = rings[DEFAULT_MODE]
    print(
        f"three one-way hops A->B->C->A between Python processes, {args.rounds} rounds; "
        f"baseline: {DEFAULT_MODE} (the default mode); load average {load}"
    )
    print_table(list(rings.values()), baseline=baseline)
    if args.no_swarm:
        return 0
    print()
    floor = pattern_floor(args.rounds, merged=True)  # the swarm's pattern: one Output each
    two = pattern_floor(args.rounds)
    print_table([baseline, floor, two], baseline=baseline)
    print(f"two messages per agent and tick instead of one: p50 "
          f"{two.quantile(0.5) / floor.quantile(0.5):.2f}x the floor")
    print()
    trees = {}
    for spec in args.tree:
        label, _, path = spec.rpartition("=")
        trees[label or Path(path).name] = Path(path).resolve()
    found = _swarm_rows(args.quick, trees)
    _print_swarm(found, baseline, floor)
    if args.json:
        figures = _figures(found, baseline, floor, load, rings)
        figures["floor_two_messages_us"] = two.mean * 1e6
        figures["floor_two_messages_p50_us"] = two.quantile(0.5) * 1e6
        print(json.dumps(figures))
    return 0


def _figures(found: dict, baseline: Result, floor: Result, load: list[float],
             rings: dict[str, Result]) -> dict[str, object]:  # fmt: skip
    """Every figure of one run, for ``--json``."""
    out: dict[str, object] = {
        "load_start": load, "load_end": [round(x, 2) for x in os.getloadavg()],
        "baseline_us": baseline.mean * 1e6, "baseline_p50_us": baseline.quantile(0.5) * 1e6,
        "client_ring_us": rings["client"].mean * 1e6, "peer_ring_us": rings["peer"].mean * 1e6,
        "floor_us": floor.mean * 1e6, "floor_p50_us": floor.quantile(0.5) * 1e6,
        "agent_cpu_us": found["agent_cpu"] * 1e6,
        "agent_cpu_trees_us": {k: v * 1e6 for k, v in found["agent_cpu_trees"].items()},
    }
    for key in ("cheap", "paper"):
        if key in found:
            rep = found[key]
            out[f"tick_{key}_us"] = statistics.fmean(rep["tick_s"]) * 1e6
            out[f"tick_{key}_p50_us"] = statistics.median(rep["tick_s"]) * 1e6
            out[f"tick_{key}_x_floor"] = statistics.median(rep["tick_s"]) / floor.quantile(0.5)
            out[f"rtf_{key}"] = rep["t_end"] / rep["wall_s"]
    for key, hz in _REALTIME:
        rt = found[key]
        n, expect = _realtime_missed(rt)
        out[f"realtime_{hz}hz_missed"] = 100 * n / max(1, expect)
        out[f"realtime_{hz}hz_deadlines"] = rt.get("deadlines")
    return out


_REALTIME = (("realtime", 1000), ("realtime500", 500), ("realtime200", 200))
"""The realtime rows: key in the found runs, rate [Hz]."""


def _realtime_missed(rt: dict) -> tuple[int, int]:
    """Set points missed in a realtime run and set points due."""
    expect = round(rt["t_end"] / rt["ts"]) * len(rt["dg"])
    return rt["messages"]["missed"].get("plant/main", 0), expect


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
"""A scenario whose plant is cheap to integrate (low gains): its tick is mostly the bus."""


def swarm_run(scenario: Path, out: Path, *extra: str, tree: Path = ROOT) -> dict:
    """``gridswarm run`` one scenario (with ``tree``'s code); return its report plus per-tick
    times from the MCAP.

    Adds ``tick_s`` (wall seconds between DG 1's consecutive States), ``agents_s`` (first
    State of a tick -> its last Setpoint), ``plant_s`` (last Setpoint -> the next tick's first
    State), ``ts`` and ``timing`` (the plant's realtime timing event, if any).
    """
    argv = [
        sys.executable,
        "-m",
        "gridswarm.cli",
        "run",
        str(scenario),
        "--out",
        str(out),
        "--json",
        "--no-progress",
        *extra,
    ]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run(argv, capture_output=True, text=True, cwd=tree, env=env, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"gridswarm run {scenario} (in {tree}) failed: "
                           f"{done.stderr.strip()[-400:]}")
    report = json.loads(done.stdout.splitlines()[-1])
    report.update(_phases(out / "run.mcap"))
    from gridswarm.experiment.scenario import load_scenario

    report["ts"] = load_scenario(scenario).gains.ts
    report["timing"] = _timing_event(out / "run.mcap")
    report["agent_cpu_s"] = _agent_cpu(out / "logs")
    return report


def _agent_cpu(logs: Path) -> float:
    """Mean CPU seconds of the run's agents (user + system, every thread), from their logs."""
    found = [float(m.group(1)) for f in sorted(logs.glob("agent-dg*.log"))
             if (m := re.search(r"([0-9.]+) s of CPU", f.read_text()))]  # fmt: skip
    return statistics.fmean(found) if found else float("nan")


def agent_cpu_per_tick(tree: Path, tmp: Path, long: dict | None = None) -> float:
    """An agent's CPU per tick [s] with ``tree``'s code: two runs of the cheap scenario.

    The difference of the agents' CPU between a 1.5 s and a 0.2 s run at 1 ms, over the
    difference of their ticks, so the start-up (imports, joining) cancels; ``long`` is a 1.5 s
    run of this tree already made. Works for any tree whose agents log their CPU at the end.
    """
    name = tree.name or "tree"
    for duration in (0.2, 1.5):
        scenario = tmp / f"cpu-{name}-{duration:g}.toml"
        scenario.write_text(CHEAP.format(duration=duration, ts=1e-3))
    if long is None:
        long = swarm_run(tmp / f"cpu-{name}-1.5.toml", tmp / f"cpu-{name}-long", "--force",
                         tree=tree)
    short = swarm_run(tmp / f"cpu-{name}-0.2.toml", tmp / f"cpu-{name}-short", "--force",
                      tree=tree)
    ticks = round(long["t_end"] / 1e-3) - round(short["t_end"] / 1e-3)
    return (long["agent_cpu_s"] - short["agent_cpu_s"]) / ticks


def agent_cpu_rows(trees: dict[str, Path], tmp: Path, reps: int = 3) -> tuple[float, dict]:
    """An agent's CPU per tick [s], this tree's and every other's, measured interleaved.

    ``reps`` rounds, each :func:`agent_cpu_per_tick` of this tree and then of every other
    (run after run, so a round sees one load); each figure is the median over the rounds.
    """
    mine: list[float] = []
    other: dict[str, list[float]] = {label: [] for label in trees}
    for _ in range(reps):
        mine.append(agent_cpu_per_tick(ROOT, tmp))
        for label, tree in trees.items():
            other[label].append(agent_cpu_per_tick(tree, tmp))
    return statistics.median(mine), {k: statistics.median(v) for k, v in other.items()}


def _swarm_rows(quick: bool, trees: dict[str, Path]) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="gs-bench-"))  # kept: the runs' logs and recordings
    print(f"swarm runs in {tmp}", file=sys.stderr)
    duration = 0.5 if quick else 1.5
    cheap = tmp / "cheap.toml"
    cheap.write_text(CHEAP.format(duration=duration, ts=1e-3))
    found: dict = {"cheap": swarm_run(cheap, tmp / "cheap"), "cheap_sim": _simulate(cheap)}
    found["agent_cpu"], found["agent_cpu_trees"] = agent_cpu_rows(trees, tmp)
    if not quick:
        paper = ROOT / "scenarios" / "ring5_pin3.toml"
        found["paper"] = swarm_run(paper, tmp / "paper")
        found["paper_sim"] = _simulate(paper)
    for key, hz in _REALTIME:
        scenario = tmp / f"cheap{hz}.toml"
        scenario.write_text(CHEAP.format(duration=duration, ts=1.0 / hz))
        found[key] = swarm_run(scenario, tmp / key, "--mode", "realtime", "--force")
    return found


def _print_swarm(found: dict, baseline: Result, floor: Result) -> None:
    cases = [
        (k, label)
        for k, label in (("cheap", "swarm tick, cheap plant"), ("paper", "swarm tick, paper case"))
        if k in found
    ]
    print("lockstep tick of the 5-bus swarm vs the baseline (ratio = tick / three hops)")
    ticks = [Result(label, found[k]["tick_s"]) for k, label in cases]
    print_table([baseline, floor, *ticks], baseline=baseline)
    for r in ticks:
        print(f"{r.name}: p50 {r.quantile(0.5) / floor.quantile(0.5):.2f}x the floor")
    print()
    print(
        f"{'run':<36}{'sim s':>7}{'wall s':>8}{'sim/wall':>9}{'alone s':>9}{'missed':>8}"
        f"{'agents p50 us':>15}{'plant p50 us':>14}"
    )
    for key, label in (("cheap", "cheap plant, lockstep"), ("paper", "paper case, lockstep")):
        if key not in found:
            continue
        rep = found[key]
        label = f"{label}, ts {rep['ts'] * 1e3:g} ms"
        missed = sum(rep["messages"]["missed"].values())
        print(
            f"{label:<36}{rep['t_end']:>7.2f}{rep['wall_s']:>8.2f}"
            f"{rep['t_end'] / rep['wall_s']:>9.2f}{found[key + '_sim']:>9.2f}{missed:>8}"
            f"{statistics.median(rep['agents_s']) * 1e6:>15.0f}"
            f"{statistics.median(rep['plant_s']) * 1e6:>14.0f}"
        )
    print(
        "(alone: gridswarm simulate of the same scenario, the plant and the law in one "
        "process; agents: a tick's first State -> its last Setpoint; plant: last Setpoint -> "
        "next States)"
    )
    print()
    for key, hz in _REALTIME:
        rt = found[key]
        complete = "plant/main" in rt["messages"]["missed"]  # the plant's final counters
        n, expect = _realtime_missed(rt)
        print(
            f"realtime {hz} Hz, {rt['t_end']:.2f} s recorded"
            f"{'' if complete else ' (INCOMPLETE: no plant counters in the file)'}: "
            f"{n} of {expect} set points missed ({100 * n / max(1, expect):.1f}%); "
            f"{rt['timing'] or 'no timing event'}"
        )
    print()
    print(f"agent CPU per tick (every thread; 1.5 s run less 0.2 s run, cheap plant, 1 ms): "
          f"this tree {found['agent_cpu'] * 1e6:.0f} us"
          + "".join(f", {label} {v * 1e6:.0f} us ({found['agent_cpu'] / v:.2f}x)"
                    for label, v in found["agent_cpu_trees"].items()))


def _phases(mcap: Path) -> dict[str, list[float]]:
    """Per-tick wall times from the MCAP's publish times (Zenoh timestamps) [s]."""
    import numpy as np

    from gridswarm.recording.mcap.reader import iter_messages

    stamps: dict[str, dict[int, dict[int, int]]] = {"state": {}, "setpoint": {}}
    for r in iter_messages(mcap, kinds=["state", "setpoint"]):
        if r.msg is not None:
            kind = "state" if type(r.msg).__name__ == "State" else "setpoint"
            stamps[kind].setdefault(r.msg.tick, {})[r.msg.dg] = r.publish_time
    st, sp = stamps["state"], stamps["setpoint"]
    one = [st[k][1] for k in sorted(st) if 1 in st[k]]
    full = [k for k in sorted(sp) if k + 1 in st and k in st and len(sp[k]) == len(st[k])]
    agents = [max(sp[k].values()) - min(st[k].values()) for k in full]
    plant = [min(st[k + 1].values()) - max(sp[k].values()) for k in full]
    return {
        "tick_s": list(np.diff(np.array(one, dtype=np.int64)) / 1e9),
        "agents_s": [x / 1e9 for x in agents] or [float("nan")],
        "plant_s": [x / 1e9 for x in plant] or [float("nan")],
    }


def _timing_event(mcap: Path) -> str:
    from gridswarm.recording.mcap.reader import iter_messages

    texts = [
        r.msg.text
        for r in iter_messages(mcap, kinds=["event"])
        if r.msg is not None and r.msg.kind == "timing"
    ]
    return texts[-1] if texts else ""


def _simulate(scenario: Path) -> float:
    """Wall seconds of ``gridswarm simulate`` after the warm-up (the plant and the law alone)."""
    from gridswarm.experiment.engine import simulate
    from gridswarm.experiment.scenario import load_scenario

    return simulate(load_scenario(scenario)).wall_s


@contextlib.contextmanager
def _ring(locator: str, mode: Mode) -> Iterator[tuple]:
    """Start relays B and C, open A; yield A's (session, publisher, subscriber) once wired."""
    procs = [
        subprocess.Popen([sys.executable, __file__, "--relay", locator, mode, src, dst])
        for src, dst in (("1", "2"), ("2", "3"))
    ]
    try:
        with (
            open_session(locator, mode=mode) as session,
            AliveWatcher(session, f"{_PREFIX}/alive/*") as watcher,
            session.declare_subscriber(f"{_PREFIX}/hop/3") as sub,
            _publisher(session, f"{_PREFIX}/hop/1") as pub,
        ):
            watcher.wait([f"{_PREFIX}/alive/2", f"{_PREFIX}/alive/3"], timeout=30)
            _wait_matching(pub, 30)
            yield session, pub, sub
    finally:
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _relay(locator: str, mode: str, src: str, dst: str) -> None:
    """Relay B or C: forward hop/<src> to hop/<dst> until an empty payload (forwarded too)."""
    with (
        open_session(locator, mode=mode) as session,
        session.declare_subscriber(f"{_PREFIX}/hop/{src}") as sub,
        _publisher(session, f"{_PREFIX}/hop/{dst}") as pub,
    ):
        _wait_matching(pub, 30)
        with declare_alive(session, f"{_PREFIX}/alive/{dst}"):
            for sample in sub:
                data = sample.payload.to_bytes()
                pub.put(data)
                if not data:
                    break


def _publisher(session, key: str):
    import zenoh

    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)


def _wait_matching(pub, timeout: float) -> None:
    """Block until the publisher has a matching subscriber (no sleeping)."""
    ready = threading.Event()
    with pub.declare_matching_listener(lambda status: status.matching and ready.set()):
        if not pub.matching_status and not ready.wait(timeout):
            raise TimeoutError(f"no subscriber for {pub.key_expr} after {timeout} s")


if __name__ == "__main__":
    raise SystemExit(main())
