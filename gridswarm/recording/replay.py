"""``gridswarm replay``: put a recorded run back on the bus, or rebuild its ``.rrd``.

``gridswarm replay RUN.mcap`` re-publishes every recorded message, in ``log_time`` order, at the
recorded pace (``--speed 2`` twice as fast, ``--speed 0`` as fast as the bus takes them), on its
original key or with the run's prefix ``gs/<run>`` replaced by ``--prefix`` (payloads are sent
unchanged, so their ``run`` field still names the recorded run). A dashboard or another recorder
consumes it as if the run were live. Without ``--connect`` it starts its own router on a free
loopback port and prints where; before sending it waits up to ``--wait-s`` for a subscriber.

``gridswarm replay RUN.mcap --to-rrd OUT.rrd`` rebuilds the ``.rrd`` from the MCAP alone.

Examples
--------
>>> rewrite_key("gs/r1/plant/dg1/state", "r1", "gs/again")
'gs/again/plant/dg1/state'
>>> rewrite_key("gs/r1/event", "r1", None)
'gs/r1/event'
"""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus import keys
from gridswarm.exceptions import RecordingError
from gridswarm.recording.mcap.reader import check_mcap, iter_messages, read_metadata

__all__ = ["ReplayConfig", "ReplayResult", "main", "register", "rewrite_key", "to_rrd"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayConfig:
    """Parameters of one replay.

    Attributes
    ----------
    mcap : Path
        The recording.
    speed : float
        Pace factor: 1 recorded pace, 2 twice as fast, 0 as fast as possible.
    prefix : str or None
        Replaces ``gs/<run>`` in every key (None: original keys).
    connect : tuple of str
        Router endpoint(s); empty: start an embedded router.
    wait_s : float
        Longest wait for a matching subscriber before sending, s.
    mode : str
        How to join the router: ``"peer"`` or ``"client"`` (default: the bus's default).
    """

    mcap: Path
    speed: float = 1.0
    prefix: str | None = None
    connect: tuple[str, ...] = ()
    wait_s: float = 2.0
    mode: str = ""


@dataclass(frozen=True)
class ReplayResult:
    """How many messages were sent, over how many keys, in how long (wall s)."""

    sent: int
    keys: int
    wall_s: float
    recorded_s: float


def rewrite_key(key: str, run: str, prefix: str | None) -> str:
    """``key`` with ``gs/<run>`` replaced by ``prefix`` (unchanged if None)."""
    if prefix is None:
        return key
    head = f"{keys.PREFIX}/{run}"
    if key == head or key.startswith(head + "/"):
        return prefix.rstrip("/") + key[len(head) :]
    return key


def to_rrd(mcap: str | Path, out: str | Path, *, force: bool = False) -> Path:
    """Rebuild a ``.rrd`` from an MCAP recording alone."""
    from gridswarm.recording.rrd.writer import rrd_from_mcap

    return rrd_from_mcap(mcap, out, force=force)


def main(cfg: ReplayConfig, *, announce: Any = None) -> ReplayResult:
    """Replay ``cfg.mcap`` onto Zenoh; returns the counts.

    ``announce(locator)`` is called with the embedded router's locator when one is started.
    """
    import contextlib

    from bus.session import DEFAULT_MODE, open_session, router_locators

    if not 0 <= cfg.speed < math.inf:
        raise RecordingError(f"--speed {cfg.speed:g}: expected 0 (as fast as possible) or more")
    if not 0 <= cfg.wait_s < math.inf:
        raise RecordingError(f"--wait-s {cfg.wait_s:g}: expected a number of seconds >= 0")
    if cfg.prefix is not None:
        _check_prefix(cfg.prefix)
    path = check_mcap(cfg.mcap)
    meta = read_metadata(path)
    with contextlib.ExitStack() as stack:
        connect = list(cfg.connect)
        mode = cfg.mode or DEFAULT_MODE
        if not connect:
            router = stack.enter_context(open_session(mode="router"))
            connect = router_locators(router)[:1]
            if announce is not None:
                announce(connect[0])
        session = stack.enter_context(open_session(connect, mode=mode))  # type: ignore[arg-type]
        return _send(session, path, meta.run, cfg)


def register(subparsers: Any) -> None:
    """Add ``gridswarm replay``."""
    p = subparsers.add_parser(
        "replay", help="re-publish a recorded run onto Zenoh, or rebuild its .rrd",
        description=__doc__.splitlines()[0],
    )  # fmt: skip
    p.add_argument("mcap", type=Path, help="the run's MCAP file")
    p.add_argument("--speed", type=float, default=1.0,
                   help="pace factor (1 recorded pace, 0 as fast as possible)")  # fmt: skip
    p.add_argument("--prefix", help="replace gs/<run> in every key by this prefix")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="router endpoint (default: start an embedded router)")  # fmt: skip
    p.add_argument("--wait-s", type=float, default=2.0,
                   help="longest wait for a subscriber before sending, s")  # fmt: skip
    p.add_argument("--mode", choices=("peer", "client"), default="", help="how to join")
    p.add_argument("--to-rrd", type=Path, metavar="OUT.rrd", help="only rebuild the .rrd")
    p.add_argument("--force", action="store_true", help="overwrite OUT.rrd")
    p.set_defaults(func=_run)


# ---------------------------------------------------------------------------------------------


def _check_prefix(prefix: str) -> None:
    parts = prefix.rstrip("/").split("/")
    for part in parts:
        keys.check_part(part, "--prefix part")


def _send(session: Any, path: Path, run: str, cfg: ReplayConfig) -> ReplayResult:
    import contextlib

    from bus.session import publisher

    pubs: dict[str, Any] = {}
    sent, first, last = 0, None, 0
    with contextlib.ExitStack() as stack:
        for rec in iter_messages(path, decode=False):
            key = rewrite_key(rec.key, run, cfg.prefix)
            if key not in pubs:
                pubs[key] = stack.enter_context(publisher(session, key))
        _wait_matching(pubs, cfg.wait_s)
        start = time.perf_counter()
        for rec in iter_messages(path, decode=False):
            if first is None:
                first = rec.log_time
            last = rec.log_time
            if cfg.speed > 0:
                delay = start + (rec.log_time - first) / 1e9 / cfg.speed - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            pubs[rewrite_key(rec.key, run, cfg.prefix)].put(rec.data)
            sent += 1
        wall = time.perf_counter() - start
    recorded = (last - first) / 1e9 if first is not None else 0.0
    return ReplayResult(sent=sent, keys=len(pubs), wall_s=wall, recorded_s=recorded)


def _wait_matching(pubs: dict[str, Any], wait_s: float) -> None:
    deadline = time.monotonic() + wait_s
    waiting = list(pubs.values())
    while waiting and time.monotonic() < deadline:
        waiting = [p for p in waiting if not p.matching_status]
        if waiting:
            time.sleep(0.01)
    if waiting and pubs:
        log.warning("%d of %d keys have no subscriber; sending anyway", len(waiting), len(pubs))


def _run(args: Any) -> int:
    if args.to_rrd is not None:
        out = to_rrd(args.mcap, args.to_rrd, force=args.force)
        print(f"wrote {out}")
        return 0
    cfg = ReplayConfig(
        mcap=args.mcap, speed=args.speed, prefix=args.prefix, connect=tuple(args.connect),
        wait_s=args.wait_s, mode=args.mode,
    )  # fmt: skip
    result = main(cfg, announce=lambda loc: print(f"router listening on {loc}", flush=True))
    sys.stdout.write(
        f"replayed {result.sent} messages on {result.keys} keys in {result.wall_s:.2f} s "
        f"(recorded span {result.recorded_s:.2f} s)\n"
    )
    return 0
