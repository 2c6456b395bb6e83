"""Peers, side by side: the swarm's tick pattern over HELICS and mosaik 3 beside our floor and tick.

Run as ``.venv/bin/python bench/peers.py [--ticks 1000] [--json]`` (the peers are a benchmark-only
extra: ``pip install -e '.[peers]'``; a peer that is not installed is said in one line and left
out). Every row is the same tick pattern with **no work at all**: the plant publishes 5 states;
each agent, once it has its state and its in-neighbours' consensus values of the tick before
(the paper's ``ring5`` graph), answers with a set point and a consensus value to its
out-neighbours; the plant waits for all 5 set points. Rows, all measured in this one run:

- ``helics zmq``: six value federates, one process each, on HELICS's default core (zmq) with
  its broker in this process on a free port; the plant at integer times, the agents half a
  step later, so one ``requestTime`` per tick and federate carries the whole cycle (an agent
  granted ``k + 0.5`` sees the states of ``k`` and its neighbours' values of ``k - 0.5``; the
  plant granted ``k + 1`` sees every set point of ``k + 0.5``); uninterruptible federates;
- ``helics inproc``: the same six federates as threads of one process on the inproc core
  (which works inside one process only; HELICS's calls let go of the interpreter);
- ``mosaik``: six simulators as processes (mosaik 3, time-based, step 1), plant -> agent
  connections within the step, agent -> plant and agent -> agent time-shifted (the cycles);
- ``ours, floor``: ``bench/bus.py``'s floor (the same pattern over our bus, with a recorder);
- ``ours, paper tick``: ``bench/bus.py``'s recorded lockstep run of the paper's case
  (``scenarios/ring5_pin3.toml``: plant, law and recorder included).

Per tick: the plant's wall time from one tick to the next (p50, mean, p99) after a warm-up; the
last column is the row's p50 over our paper-case tick's p50 (above 1: that peer's empty tick is
slower than our full tick). The load average at the start is printed with the table.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import itertools
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

N_DG = 5
WARMUP = 100
"""Ticks left out at the start of every row."""
TIMEOUT_S = 300.0
"""Longest a peer's run may take before it is ended and said so."""


def ring5_in() -> dict[int, list[int]]:
    """Each DG's in-neighbours in the paper's ring5 graph."""
    from selector.graphs import builtin

    edges = builtin("ring5").edges
    return {i: sorted(j for j, k in edges if k == i) for i in range(1, N_DG + 1)}


def bench_bus() -> ModuleType:
    """``bench/bus.py`` as a module (its floor and its swarm run are reused, not copied)."""
    spec = importlib.util.spec_from_file_location("bench_bus", ROOT / "bench" / "bus.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def missing(names: Sequence[str]) -> list[str]:
    """Which of the modules ``names`` cannot be imported here."""
    return [n for n in names if importlib.util.find_spec(n) is None]


def free_port(pair: bool = False) -> int:
    """A TCP port free on the loopback now (with ``pair``, the next one is free too)."""
    for _ in range(100):
        with socket.socket() as s, socket.socket() as t:
            s.bind(("127.0.0.1", 0))
            port = int(s.getsockname()[1])
            if not pair:
                return port
            with contextlib.suppress(OSError):
                t.bind(("127.0.0.1", port + 1))
                return port
    raise OSError("no two free ports side by side on the loopback")


# -- HELICS -----------------------------------------------------------------------------------


def helics_federate(role: str, core: str, init: str, ticks: int, out: Path | None) -> list[float]:
    """One HELICS value federate of the pattern: ``plant`` or an agent's DG number.

    Returns the plant's wall times per tick (an agent: none); writes them to ``out`` if given.
    """
    import helics as h

    info = h.helicsCreateFederateInfo()
    h.helicsFederateInfoSetCoreTypeFromString(info, core)
    h.helicsFederateInfoSetCoreInitString(info, init)
    h.helicsFederateInfoSetFlagOption(info, h.HELICS_FLAG_UNINTERRUPTIBLE, True)
    h.helicsFederateInfoSetTimeProperty(info, h.HELICS_PROPERTY_TIME_DELTA, 0.5)
    fed = h.helicsCreateValueFederate(role if role == "plant" else f"agent{role}", info)
    times: list[float] = []
    try:
        if role == "plant":
            pubs = [h.helicsFederateRegisterGlobalTypePublication(fed, f"state{i}", "double", "")
                    for i in range(1, N_DG + 1)]  # fmt: skip
            subs = [h.helicsFederateRegisterSubscription(fed, f"sp{i}", "")
                    for i in range(1, N_DG + 1)]  # fmt: skip
            h.helicsFederateEnterExecutingMode(fed)
            for k in range(ticks):
                times.append(time.perf_counter())
                for p in pubs:
                    h.helicsPublicationPublishDouble(p, float(k))
                h.helicsFederateRequestTime(fed, k + 1.0)
                got = [h.helicsInputGetDouble(s) for s in subs]
                if got != [float(k)] * N_DG:
                    raise RuntimeError(f"helics: set points of tick {k} were {got}")
        else:
            dg = int(role)
            state = h.helicsFederateRegisterSubscription(fed, f"state{dg}", "")
            cons = [h.helicsFederateRegisterSubscription(fed, f"cons{j}", "")
                    for j in ring5_in()[dg]]  # fmt: skip
            sp = h.helicsFederateRegisterGlobalTypePublication(fed, f"sp{dg}", "double", "")
            out_c = h.helicsFederateRegisterGlobalTypePublication(fed, f"cons{dg}", "double", "")
            h.helicsFederateEnterExecutingMode(fed)
            for k in range(ticks):
                h.helicsFederateRequestTime(fed, k + 0.5)
                if h.helicsInputGetDouble(state) != float(k):
                    raise RuntimeError(f"helics: agent {dg} missed the state of tick {k}")
                if k and any(h.helicsInputGetDouble(c) != float(k - 1) for c in cons):
                    raise RuntimeError(f"helics: agent {dg} missed a consensus of tick {k - 1}")
                h.helicsPublicationPublishDouble(sp, float(k))
                h.helicsPublicationPublishDouble(out_c, float(k))
    finally:
        h.helicsFederateDisconnect(fed)
        h.helicsFederateFree(fed)
        h.helicsFederateInfoFree(info)
    ticks_s = [b - a for a, b in itertools.pairwise(times)][WARMUP:]
    if out is not None:
        out.write_text(json.dumps(ticks_s))
    return ticks_s


def helics_zmq(ticks: int, tmp: Path) -> list[float]:
    """Six federates as processes on the zmq core, the broker in this process."""
    import helics as h

    port = free_port(pair=True)
    broker = h.helicsCreateBroker("zmq", "", f"--federates={N_DG + 1} --port={port} "
                                  "--loglevel=error")  # fmt: skip
    init = f"--federates=1 --broker_address=tcp://127.0.0.1:{port} --loglevel=error"
    out = tmp / "helics_plant.json"
    argv = [sys.executable, __file__, "--helics-federate", "zmq", init, str(ticks)]
    procs = []
    for role in ("plant", *map(str, range(1, N_DG + 1))):  # each core on ports of its own
        argv[4] = f"{init} --localport={free_port(pair=True)}"
        procs.append(subprocess.Popen([*argv, role, str(out) if role == "plant" else ""]))
    try:
        _wait_all(procs, "helics zmq")
    finally:
        h.helicsBrokerWaitForDisconnect(broker, int(TIMEOUT_S * 1000))
        h.helicsBrokerFree(broker)
    return json.loads(out.read_text())


def helics_inproc(ticks: int) -> list[float]:
    """Six federates as threads of this process on the inproc core."""
    import helics as h

    name = f"peers{os.getpid()}"
    broker = h.helicsCreateBroker("inproc", name, f"--federates={N_DG + 1} --loglevel=error")
    init = f"--federates=1 --broker={name} --loglevel=error"
    result: dict[str, list[float]] = {}
    errors: list[BaseException] = []

    def one(role: str) -> None:
        try:
            result[role] = helics_federate(role, "inproc", init, ticks, None)
        except BaseException as exc:  # said below, once every thread has ended
            errors.append(exc)

    threads = [threading.Thread(target=one, args=(r,), daemon=True)
               for r in ("plant", *map(str, range(1, N_DG + 1)))]  # fmt: skip
    for t in threads:
        t.start()
    for t in threads:
        t.join(TIMEOUT_S)
    h.helicsBrokerWaitForDisconnect(broker, 10_000)
    h.helicsBrokerFree(broker)
    if errors or any(t.is_alive() for t in threads):
        raise RuntimeError(f"helics inproc: {errors[0] if errors else 'did not end in time'}")
    return result["plant"]


def _wait_all(procs: Sequence[subprocess.Popen], what: str) -> None:
    """Wait for every child, bounded; end them all by their handles if one fails or lingers."""
    deadline = time.monotonic() + TIMEOUT_S
    try:
        for p in procs:
            code = p.wait(max(0.1, deadline - time.monotonic()))
            if code != 0:
                raise RuntimeError(f"{what}: a process exited with {code}")
    except subprocess.TimeoutExpired:
        raise RuntimeError(f"{what}: not done within {TIMEOUT_S:.0f} s") from None
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


# -- mosaik -----------------------------------------------------------------------------------


def mosaik_sim(role: str, addr: str) -> None:
    """One mosaik simulator process (``plant`` or ``agent``), serving mosaik at ``addr``."""
    import mosaik_api_v3

    sys.argv = [sys.argv[0], addr, "--log-level", "warning"]  # not a line for every connection
    mosaik_api_v3.start_simulation(_Plant() if role == "plant" else _Agent(),
                                   "gridswarm peers bench")  # fmt: skip


def _plant_type() -> type:
    import mosaik_api_v3

    class Plant(mosaik_api_v3.Simulator):
        """Publishes 5 states a step; takes the 5 set points of the step before."""

        def __init__(self) -> None:
            attrs = [f"state{i}" for i in range(1, N_DG + 1)]
            attrs += [f"sp{i}" for i in range(1, N_DG + 1)]
            super().__init__({"api_version": "3.0", "type": "time-based",
                              "models": {"Plant": {"public": True, "params": [],
                                                   "attrs": attrs}}})  # fmt: skip
            self.times: list[float] = []
            self.out = ""

        def init(self, sid, time_resolution=1.0, out=""):
            self.out = out
            return self.meta

        def create(self, num, model):
            return [{"eid": "plant", "type": model}]

        def step(self, t, inputs, max_advance):
            self.times.append(time.perf_counter())
            if t:
                got = sorted(v for key, src in inputs.get("plant", {}).items()
                             if key.startswith("sp") for v in src.values())  # fmt: skip
                if got != [t - 1] * N_DG:
                    raise RuntimeError(f"mosaik: set points of step {t - 1} were {got}")
            self.now = t
            return t + 1

        def get_data(self, outputs):
            return {"plant": {a: self.now for a in outputs.get("plant", [])}}

        def finalize(self) -> None:
            ticks = [b - a for a, b in itertools.pairwise(self.times)]
            Path(self.out).write_text(json.dumps(ticks[WARMUP:]))

    return Plant


def _agent_type() -> type:
    import mosaik_api_v3

    class Agent(mosaik_api_v3.Simulator):
        """Answers its state with a set point and a consensus value."""

        def __init__(self) -> None:
            super().__init__({"api_version": "3.0", "type": "time-based",
                              "models": {"Agent": {"public": True, "params": [],
                                                   "attrs": ["state", "cons_in", "sp",
                                                             "cons"]}}})  # fmt: skip

        def create(self, num, model):
            return [{"eid": "agent", "type": model}]

        def step(self, t, inputs, max_advance):
            got = inputs.get("agent", {})
            if list(got.get("state", {}).values()) != [t]:
                raise RuntimeError(f"mosaik: an agent missed the state of step {t}")
            self.now = t
            return t + 1

        def get_data(self, outputs):
            return {"agent": {a: self.now for a in outputs.get("agent", [])}}

    return Agent


def _Plant() -> object:
    return _plant_type()()


def _Agent() -> object:
    return _agent_type()()


def mosaik_run(ticks: int, tmp: Path) -> list[float]:
    """Six simulators as processes, one mosaik world in this process."""
    import mosaik

    cmd = f"{sys.executable} {__file__} --mosaik-sim {{role}} %(addr)s"
    config = {"Plant": {"cmd": cmd.format(role="plant")},
              "Agent": {"cmd": cmd.format(role="agent")}}  # fmt: skip
    out = tmp / "mosaik_plant.json"
    with _quiet_loguru():
        world = mosaik.World(config, {"addr": ("127.0.0.1", free_port())},  # type: ignore
                             skip_greetings=True, configure_logging=False)  # fmt: skip
        plant = world.start("Plant", out=str(out)).Plant()
        agents = {i: world.start("Agent").Agent() for i in range(1, N_DG + 1)}
        for i, a in agents.items():
            world.connect(plant, a, (f"state{i}", "state"))
            world.connect(a, plant, ("sp", f"sp{i}"), time_shifted=True, initial_data={"sp": -1})
        for i, js in ring5_in().items():
            for j in js:
                world.connect(agents[j], agents[i], ("cons", "cons_in"), time_shifted=True,
                              initial_data={"cons": -1})  # fmt: skip
        world.run(until=ticks, print_progress=False)
    return json.loads(out.read_text())


@contextlib.contextmanager
def _quiet_loguru() -> Iterator[None]:
    """mosaik logs every simulator's start at INFO through loguru: warnings only while it runs."""
    from loguru import logger

    logger.remove()
    handler = logger.add(sys.stderr, level="WARNING")
    try:
        yield
    finally:
        logger.remove(handler)


# -- the table ----------------------------------------------------------------------------------


def row(name: str, ticks_s: Sequence[float]) -> dict[str, float | str | int]:
    """p50 / mean / p99 of one row's tick times, in microseconds."""
    xs = sorted(ticks_s)
    return {"row": name, "ticks": len(xs), "p50_us": round(statistics.median(xs) * 1e6, 1),
            "mean_us": round(statistics.fmean(xs) * 1e6, 1),
            "p99_us": round(xs[min(len(xs) - 1, int(0.99 * len(xs)))] * 1e6, 1)}  # fmt: skip


def measure_all(ticks: int, tmp: Path) -> tuple[list[dict], list[str]]:
    """Every row that can run here, and one line for each that cannot."""
    said: list[str] = []
    rows = []
    runs: list[tuple[str, Sequence[str], Callable[[], Sequence[float]]]] = [
        ("helics zmq", ("helics",), lambda: helics_zmq(ticks, tmp)),
        ("helics inproc", ("helics",), lambda: helics_inproc(ticks)),
        ("mosaik", ("mosaik", "mosaik_api_v3"), lambda: mosaik_run(ticks, tmp)),
    ]
    for name, needs, run in runs:
        lacking = missing(needs)
        if lacking:
            said.append(f"{name}: not measured, {', '.join(lacking)} not installed "
                        "(pip install -e '.[peers]')")  # fmt: skip
            continue
        try:
            rows.append(row(name, run()))
        except (RuntimeError, OSError) as exc:
            said.append(f"{name}: not measured ({exc})")
    bus = bench_bus()
    rows.append(row("ours, floor", bus.pattern_floor(ticks).rounds))
    paper = bus.swarm_run(ROOT / "scenarios" / "ring5_pin3.toml", tmp / "paper")
    rows.append(row("ours, paper tick", paper["tick_s"]))
    return rows, said


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=1000, help="ticks per peer row (default "
                        "%(default)s; the warm-up of 100 left out)")  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    parser.add_argument("--helics-federate", nargs=5, help=argparse.SUPPRESS)
    parser.add_argument("--mosaik-sim", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.helics_federate:
        core, init, ticks, role, out = args.helics_federate
        helics_federate(role, core, init, int(ticks), Path(out) if out else None)
        return 0
    if args.mosaik_sim:
        mosaik_sim(*args.mosaik_sim)
        return 0
    load = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="gs-peers-") as tmp:
        rows, said = measure_all(args.ticks + WARMUP, Path(tmp))
    ours = next(r for r in rows if r["row"] == "ours, paper tick")["p50_us"]
    for r in rows:
        r["over_our_tick"] = round(float(r["p50_us"]) / float(ours), 2)
    if args.json:
        print(json.dumps({"load": [round(x, 2) for x in load], "rows": rows, "missing": said},
                         indent=2))  # fmt: skip
        return 0
    print(f"one tick of the 5-DG pattern (5 states, 5 set points, 10 consensus values), "
          f"load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")  # fmt: skip
    print(f"{'row':<18}{'ticks':>7}{'p50 us':>10}{'mean us':>10}{'p99 us':>10}"
          f"{'/ our tick':>12}")  # fmt: skip
    for r in rows:
        print(f"{r['row']:<18}{r['ticks']:>7}{r['p50_us']:>10.0f}{r['mean_us']:>10.0f}"
              f"{r['p99_us']:>10.0f}{r['over_our_tick']:>12.2f}")  # fmt: skip
    for line in said:
        print(line)
    for r in rows:
        if str(r["row"]).startswith("ours"):
            continue
        factor = float(r["p50_us"]) / ours
        print(f"{r['row']}: its empty tick is {factor:.2f}x our paper-case tick (plant, law "
              f"and recorder included): ours is {'below' if factor > 1 else 'above'} it")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
