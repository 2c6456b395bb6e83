"""Bus benchmark: the raw Zenoh baseline of a lockstep tick's critical path.

Three Python processes A, B, C and an embedded router; a round is three one-way hops
A -> B -> C -> A, each process blocked in a FIFO subscriber's ``recv`` and republishing at once
(the shape of a lockstep tick: plant -> agent -> neighbour agent -> plant). Measured for both
ways of joining the router (``client``: every hop through the router; ``peer``: direct links
found through the router), so the choice of :data:`bus.session.DEFAULT_MODE` rests on a number.

Run ``.venv/bin/python bench/bus.py [--rounds N]``. Other benchmarks import :func:`baseline_tick`
(seconds per round) and :func:`print_table` to put their own rows next to the baseline.

::

    A --hop/1--> B --hop/2--> C --hop/3--> A     (each arrow one Zenoh put, one wake-up)
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bus.router import RouterProcess
from bus.session import DEFAULT_MODE, AliveWatcher, Mode, declare_alive, open_session

__all__ = ["Result", "baseline_tick", "measure", "print_table"]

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
    """Measure client and peer rings and print the table (or run one relay, internally)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3000, help="timed rounds per case")
    parser.add_argument(
        "--relay", nargs=4, metavar=("CONNECT", "MODE", "IN", "OUT"), help=argparse.SUPPRESS
    )
    args = parser.parse_args(argv)
    if args.relay:
        _relay(*args.relay)
        return 0
    client = measure(args.rounds, mode="client")
    peer = measure(args.rounds, mode="peer")
    print(f"three one-way hops A->B->C->A between Python processes, {args.rounds} rounds")
    print_table([client, peer], baseline=client)
    print(f"default mode: {DEFAULT_MODE}")
    return 0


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
