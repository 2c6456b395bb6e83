"""``gridswarm recorder``: the process that writes every message of a run to MCAP (and ``.rrd``).

It joins the run's router and subscribes to ``gs/<run>/**`` through a large FIFO handler (a full
queue blocks the Zenoh thread, so with publishers on ``CongestionControl.BLOCK`` a slow recorder
slows the run down instead of losing messages). A thread of its own takes each sample from it as
it comes (it waits without holding the interpreter) and reads the clock at once: the sample's
``log_time``, its receive time whatever the main thread's backlog; it hands the sample on in a
second bounded queue. The main thread writes the samples to ``<out>/run.mcap`` in batches
(everything queued, then a short sleep: a wake-up per sample would cost more than the sample;
see :mod:`swarm.mcapio`) at a lowered CPU priority (:data:`NICE`: the plant and the agents are
a tick's critical path; only the writing thread's, so the stamps are not late by it), and only
then declares its liveliness token ``gs/<run>/alive/recorder/main``: that token is its
readiness. The log channel of every process of the run is declared at the start, so two runs of
a scenario have the same channels whether a process logged anything or not.

It stops on ``gs/<run>/control/stop`` or on SIGTERM/SIGINT. After a stop command it keeps
recording until every other process of the run (except the launcher) has gone (their tokens
vanish after they publish their final Stats) or ``linger_s`` passes, so the counters of every
process are in the file. Then it drains its queue and finishes the MCAP. Unless told not to, it
writes ``<out>/run.rrd`` as it records (a :class:`swarm.rrd.RrdStream` fed every half second
with the points received since, which are then forgotten, so its memory does not grow with the
run), the same as converting the MCAP afterwards, without reading it again.

It records every message it gets, hostile ones included (they are evidence), but only messages
that pass the checks every process makes (:class:`bus.messages.Decoder`: key, owner, run,
ranges, tick) count: stop the recording, feed the ``.rrd`` and the tick gaps; the rest are
counted per owner of their key (metadata ``rejected``). It never drops a message silently: it
counts what it wrote per key kind, the payloads that did not decode as their key's type, and
the ticks missing per key (a message lost before it
reached the recorder, e.g. by a publisher on ``DROP``) and the largest lag between a sample's
Zenoh timestamp and its arrival; all of it goes into the file (metadata ``gridswarm.recorder``)
and into a warning when something is missing or it fell behind.

Examples
--------
>>> cfg = RecorderConfig(run="r1", connect=("tcp/127.0.0.1:7447",), out=Path("/tmp/r1"))
>>> cfg.mcap_path.name, cfg.rrd_path.name
('run.mcap', 'run.rrd')
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import queue
import resource
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus import keys
from bus import messages as bm
from swarm.exceptions import RecordingError
from swarm.mcapio import McapRecording, RunMetadata, file_decoder

__all__ = [
    "LAG_WARN_S",
    "NICE",
    "RecorderConfig",
    "RecorderResult",
    "TickGaps",
    "main",
    "metadata_from_scenario",
    "register",
]

log = logging.getLogger(__name__)

LAG_WARN_S = 1.0
"""A sample that arrives later than this after its Zenoh timestamp means the recorder lags."""

NICE = 10
"""How much ``gridswarm recorder`` lowers its writing thread's CPU priority by default.

The recorder only has to keep up on average (a large queue, publishers on ``BLOCK``), while the
plant and the agents are a lockstep tick's critical path: on a machine with fewer cores than
processes they should get the CPU first (measured on 2 cores: see ``bench/bus.py``). Only the
writing thread: with the whole process lowered, the thread that stamps each sample's receive
time waited for the CPU too (``bench/lag.py``).
"""


@dataclass(frozen=True)
class RecorderConfig:
    """Parameters of one recorder.

    Attributes
    ----------
    run : str
        Run id; the recorder takes ``gs/<run>/**``.
    connect : tuple of str
        Router endpoint(s).
    out : Path
        Folder for ``run.mcap`` and ``run.rrd``.
    scenario : Path or None
        Scenario file: attached to the MCAP, and the run metadata is read from it.
    meta : mapping
        Metadata fields that override the scenario's (e.g. ``{"seed": 3, "mode": "realtime"}``).
    mode : str
        How to join the router: ``"peer"`` or ``"client"`` (default: the bus's default).
    rrd : bool
        Write ``run.rrd`` while recording (default True).
    viewer : str or None
        Also stream to a Rerun viewer while recording (``"spawn"`` or an address, see
        :class:`swarm.rrd.RrdStream`).
    force : bool
        Overwrite existing files.
    flush_s : float
        Longest time between MCAP flushes, s (default 1).
    capacity : int
        FIFO capacity, samples (default 65536).
    linger_s : float
        After a stop command, longest wait for the other processes to finish, s (default 10).
    quiet_s : float
        After they have gone, how long the queue must stay empty before finishing, s.
    config_timeout_s : float
        How long to keep asking the launcher's config queryable, s (0: do not ask).
    segment : int
        0 for the run's recorder (``run.mcap``); n > 0 for one started in its place during the
        run (``run.<n>.mcap``, no ``.rrd``: that is rebuilt from the segments at the end),
        which takes the current tick from the first message it accepts.
    nice : int
        How much the writing thread lowers its CPU priority once the session and the receiving
        thread are up (0: keep; on Linux a thread's own, so Zenoh's threads and the one that
        stamps each sample keep the normal priority).
    """

    run: str
    connect: tuple[str, ...]
    out: Path
    scenario: Path | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)
    mode: str = ""
    rrd: bool = True
    viewer: str | None = None
    force: bool = False
    flush_s: float = 1.0
    capacity: int = 1 << 16
    linger_s: float = 10.0
    quiet_s: float = 0.2
    config_timeout_s: float = 10.0
    segment: int = 0
    nice: int = 0

    @property
    def mcap_path(self) -> Path:
        """``<out>/run.mcap``, or ``<out>/run.<segment>.mcap``."""
        return Path(self.out) / ("run.mcap" if not self.segment else f"run.{self.segment}.mcap")

    @property
    def rrd_path(self) -> Path:
        """``<out>/run.rrd``."""
        return Path(self.out) / "run.rrd"


@dataclass
class RecorderResult:
    """What a recorder did: counts, lag, gaps and the files written."""

    mcap: Path
    rrd: Path | None = None
    messages: int = 0
    invalid: int = 0
    per_kind: dict[str, int] = field(default_factory=dict)
    gaps: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    max_lag_s: float = 0.0
    stopped_by: str = ""
    wall_s: float = 0.0
    rrd_s: float = 0.0
    max_rss_kb: int = 0
    """Peak resident memory of the recorder process, KiB (``getrusage``)."""


class TickGaps:
    """Count ticks missing per key: a key whose messages come once per tick should not skip.

    Examples
    --------
    >>> g = TickGaps()
    >>> for k in (0, 1, 2, 5, 6):
    ...     g.see("gs/r/plant/dg1/state", k)
    >>> g.missing
    {'gs/r/plant/dg1/state': 2}
    """

    KINDS = ("state", "setpoint")
    """Key kinds published every tick (consensus may be held back by impairments)."""

    def __init__(self) -> None:
        self._last: dict[str, int] = {}
        self.missing: dict[str, int] = {}

    def see(self, key: str, tick: int) -> None:
        """Note that ``key`` carried ``tick``."""
        last = self._last.get(key)
        if last is not None and tick > last + 1:
            self.missing[key] = self.missing.get(key, 0) + tick - last - 1
        if last is None or tick > last:
            self._last[key] = tick


def metadata_from_scenario(run: str, path: Path | None, meta: Mapping[str, Any]) -> RunMetadata:
    """The run metadata from a scenario file (if any) with ``meta`` overriding fields.

    For a recorder started by hand: under ``gridswarm run`` the launcher hands the metadata over
    (on ``gs/<run>/control/config``) and no file is read.
    """
    base = RunMetadata(run=run)
    if path is not None:
        from swarm.scenario import load_scenario

        base = RunMetadata.from_experiment(load_scenario(path), run, scenario=str(path))
    return base.merged(meta) if meta else base


def main(cfg: RecorderConfig, stop: threading.Event | None = None) -> RecorderResult:
    """Record one run until stopped; always finish the MCAP. Returns the counts.

    Parameters
    ----------
    cfg : RecorderConfig
        What to record and where.
    stop : threading.Event, optional
        Set it to stop like SIGTERM does (for embedding; the CLI wires signals to it).
    """
    from bus.session import DEFAULT_MODE, open_session

    keys.check_run(cfg.run)
    stop = stop or threading.Event()
    meta = metadata_from_scenario(cfg.run, cfg.scenario, cfg.meta)
    attachments = []
    if cfg.scenario is not None:
        attachments.append((Path(cfg.scenario).name, Path(cfg.scenario).read_bytes()))
    if cfg.mcap_path.exists() and not cfg.force:
        raise RecordingError(f"{cfg.mcap_path}: already exists (use --force to overwrite)")
    mode = cfg.mode or DEFAULT_MODE
    if cfg.rrd:
        from swarm import rrd

        rrd.preload()
    t0 = time.monotonic()
    from bus.buslog import log_to_bus

    with (open_session(list(cfg.connect), mode=mode) as session,  # type: ignore[arg-type]
          log_to_bus(session, cfg.run, "recorder", "main")):  # fmt: skip
        meta, extra = _with_config(session, cfg, meta)
        attachments += extra
        with McapRecording(
            cfg.mcap_path, meta, attachments=attachments, flush_s=cfg.flush_s, force=cfg.force
        ) as rec:
            with _rrd_stream(cfg, rec.metadata) as stream:
                loop = _Loop(session, cfg, rec, stop, stream)
                result = loop.run()
                t_rrd = time.monotonic()
                loop.finish_rrd()
            result.rrd = stream.path if stream.path is not None and stream.path.exists() else None
            result.rrd_s = time.monotonic() - t_rrd
        result.wall_s = time.monotonic() - t0
    result.max_rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    _say(result)
    return result


def register(subparsers: Any) -> None:
    """Add ``gridswarm recorder``."""
    p = subparsers.add_parser(
        "recorder", help="record every message of a run to MCAP (and .rrd)",
        description=__doc__.splitlines()[0],
    )  # fmt: skip
    p.add_argument("--run", required=True, help="run id")
    p.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                   help="router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")  # fmt: skip
    p.add_argument("--out", required=True, type=Path, help="folder for run.mcap and run.rrd")
    p.add_argument("--scenario", type=Path, help="scenario file (attached; metadata read from it)")
    p.add_argument("--meta-json", default="{}", metavar="JSON",
                   help='metadata overrides, e.g. \'{"seed": 3, "mode": "realtime"}\'')  # fmt: skip
    p.add_argument("--mode", choices=("peer", "client"), default="", help="how to join the router")
    p.add_argument("--no-rrd", action="store_true", help="do not write run.rrd at the end")
    p.add_argument("--viewer", metavar="ADDR",
                   help="stream live to a Rerun viewer: HOST:PORT, a URL or 'spawn'")  # fmt: skip
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p.add_argument("--config-timeout-s", type=float, default=10.0,
                   help="how long to ask the launcher for its config, s (0: never)")  # fmt: skip
    p.add_argument("--flush-s", type=float, default=1.0, help="longest time between flushes, s")
    p.add_argument("--linger-s", type=float, default=10.0,
                   help="after stop, longest wait for the others' final counters, s")  # fmt: skip
    p.add_argument("--capacity", type=_positive_int, default=RecorderConfig.capacity,
                   metavar="N", help="samples queued before publishers wait (default "
                   f"{RecorderConfig.capacity})")  # fmt: skip
    p.add_argument("--segment", type=int, default=0, metavar="N",
                   help="record into run.N.mcap, in place of a recorder that died (no .rrd)")
    p.add_argument("--nice", type=int, default=NICE, metavar="N",
                   help=f"lower the writing thread's CPU priority by N (default {NICE}; 0: keep)")
    p.set_defaults(func=_run)


# ---------------------------------------------------------------------------------------------


class _Loop:
    """The receive-and-write loop, on the main thread (so signals are seen)."""

    def __init__(
        self, session: Any, cfg: RecorderConfig, rec: McapRecording, stop: threading.Event,
        stream: Any,
    ) -> None:
        self.session = session
        self.cfg = cfg
        self.rec = rec
        self.stop = stop
        self.gaps = TickGaps()
        self.max_lag_ns = 0
        self.stop_key = keys.stop(cfg.run)
        self.stopped_by = ""
        self.stats_from: set[keys.Member] = set()
        self.stream = stream
        meta = rec.metadata
        # realtime agents compute on the newest state only, so their set points skip ticks
        # when they fall behind: only the plant's states come every tick there
        self.every_tick = bm.State if meta.mode == "realtime" else (bm.State, bm.Setpoint)
        for key in keys.logs(cfg.run, meta.n_dg) if meta.n_dg else ():  # the same in every run
            rec.declare(key)
        last = file_decoder(meta).last  # a file's checks, and live a tick window from the start
        self.decoder = bm.Decoder(cfg.run, n_dg=meta.n_dg, ts=meta.ts, last=last,
                                  now=None if cfg.segment else 0)
        self.collector = None
        if stream.active:
            from swarm.rrd import RrdCollector

            self.collector = RrdCollector()

    def run(self) -> RecorderResult:
        import zenoh

        from bus.liveliness import AliveWatcher, declare_alive

        cfg = self.cfg
        with (
            self.session.declare_subscriber(
                keys.all(cfg.run), zenoh.handlers.FifoChannel(cfg.capacity)
            ) as subscriber,
            _Inbox(subscriber, min(cfg.capacity, 2 * _BATCH_MAX)) as sub,
            AliveWatcher(self.session, keys.alive_all(cfg.run)) as watcher,
            declare_alive(self.session, keys.alive(cfg.run, "recorder", _member_id(cfg))),
        ):
            log.info("recording %s to %s", keys.all(cfg.run), cfg.mcap_path)
            _lower_priority(cfg.nice)  # this thread's: the inbox and Zenoh's threads keep theirs
            self._receive(sub, until=self._stop_requested)
            if self.stopped_by == "stop command":
                others = self._others(watcher)
                self._receive(sub, until=others, deadline=time.monotonic() + cfg.linger_s)
            self._drain(sub)
        self.rec.extra_final.update(self._final_extra())
        return RecorderResult(
            mcap=cfg.mcap_path,
            messages=self.rec.count,
            invalid=self.rec.invalid,
            per_kind=dict(self.rec.per_kind),
            gaps=dict(self.gaps.missing),
            rejected=dict(self.decoder.rejected),
            max_lag_s=self.max_lag_ns / 1e9,
            stopped_by=self.stopped_by,
        )

    def _stop_requested(self) -> bool:
        if self.stop.is_set() and not self.stopped_by:
            self.stopped_by = "signal"
        return bool(self.stopped_by)

    def _others(self, watcher: Any) -> Callable[[], bool]:
        """A predicate: True once no process but the launcher and recorders is alive and the
        final Stats of each that went are in (or :data:`_STATS_GRACE_S` passed without them:
        a process that was killed publishes none)."""
        mine = tuple(f"/alive/{role}/" for role in ("recorder", "launcher"))
        since: list[float] = []

        def gone() -> bool:
            if self.stop.is_set():
                return True
            if not all(any(part in key for part in mine) for key in list(watcher.present)):
                return False
            owed = {keys.member(k) for k in list(watcher.lost)
                    if not any(part in k for part in mine)} - self.stats_from  # fmt: skip
            if not owed:
                return True
            since.append(time.monotonic())
            return since[-1] - since[0] > _STATS_GRACE_S

        return gone

    def _receive(
        self, sub: Any, *, until: Callable[[], bool], deadline: float | None = None
    ) -> None:
        """Write samples until ``until()`` is true (checked when idle) or ``deadline`` passes.

        Works in batches: write everything queued, then sleep :data:`_IDLE` while the FIFO
        channel collects the next batch (waking per sample costs far more than the sample:
        about a tick of a lockstep run's CPU for every few messages). The channel holds
        :attr:`RecorderConfig.capacity` samples and a full one makes the publishers wait
        (``BLOCK``), so nothing is lost; each sample's receive time was read as it came in.
        """
        write, try_recv = self._write, sub.try_recv
        while True:
            n = 0
            for sample in iter(try_recv, None):
                write(sample)
                n += 1
                if n >= _BATCH_MAX:
                    break  # under load, look at the clock and the flags now and then
            if until() or (deadline is not None and time.monotonic() >= deadline):
                return
            self._push_rrd()
            if n >= _BATCH_MAX:
                continue
            self.rec.poll()
            time.sleep(_IDLE)

    def _push_rrd(self) -> None:
        """Hand the points collected so far to the ``.rrd`` stream, every ``every_s``."""
        if self.collector is not None and self.stream.due():
            self.stream.push(self.collector.drain(self.rec.metadata))

    def finish_rrd(self) -> None:
        """Send the last points and what is drawn over the whole run (events, links, limits)."""
        if self.collector is not None:
            meta = self.rec.metadata
            self.stream.push(self.collector.drain(meta))
            self.stream.finish(self.collector.drain(meta))

    def _drain(self, sub: Any) -> None:
        """Write what is still queued, until the queue stays empty for ``quiet_s``.

        Bounded by ``linger_s`` in all, so a publisher that never stops cannot keep it open.
        """
        quiet_until = time.monotonic() + self.cfg.quiet_s
        hard_end = time.monotonic() + max(self.cfg.linger_s, self.cfg.quiet_s)
        while time.monotonic() < min(quiet_until, hard_end):
            item = sub.try_recv()
            if item is None:
                time.sleep(_IDLE_MIN)
                continue
            self._write(item)
            quiet_until = time.monotonic() + self.cfg.quiet_s

    def _write(self, item: tuple[int, Any]) -> None:
        now, sample = item
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        ts = sample.timestamp
        pub = ts.get_time_as_ntp64().as_nanos() if ts is not None else now
        lag = now - pub
        if lag > self.max_lag_ns:
            if lag > LAG_WARN_S * 1e9 >= self.max_lag_ns:  # said at once, not only at the end
                log.warning("the recorder is falling behind: a message arrived %.2f s after it "
                            "was sent (the rest of the run waits for it: publishers block)",
                            lag / 1e9)
            self.max_lag_ns = lag
        msg = self.rec.write(key, data, log_time=now, publish_time=pub)  # evidence, all of it
        if msg is not None:  # only what passes every process's checks counts for the run
            msg = self.decoder.check(msg, key=key, data=data)
        else:
            self.decoder.decode_key(data, key)  # not its key's type, or no key of ours: counted
            return
        if msg is None:
            return
        stop = isinstance(msg, bm.Control) and msg.action == "stop" and key == self.stop_key
        if stop and not self.stopped_by:
            self.stopped_by = "stop command"
        if isinstance(msg, bm.Stats):
            self.stats_from.add(keys.Member(msg.role, msg.id))
        if isinstance(msg, self.every_tick):
            self.gaps.see(key, msg.tick)
        if self.collector is not None:
            self.collector.feed(now, msg)

    def _final_extra(self) -> dict[str, str]:
        return {
            "rejected": json.dumps(dict(sorted(self.decoder.rejected.items()))),
            "reject_reasons": json.dumps(dict(sorted(self.decoder.reasons.items()))),
            "gaps": json.dumps(self.gaps.missing),
            "max_lag_s": f"{self.max_lag_ns / 1e9:.6f}",
            "stopped_by": self.stopped_by or "end",
        }


class _Inbox:
    """Samples stamped with their receive time as they leave the subscriber's FIFO.

    A daemon thread blocks on the FIFO (Zenoh's ``recv`` lets go of the interpreter while it
    waits), reads the clock as soon as a sample is there, and puts ``(ns, sample)`` in a queue of
    ``capacity`` (a couple of the main thread's batches: the FIFO holds the rest) that the main
    thread empties in batches (:meth:`try_recv`). When the main thread
    falls behind, that queue fills, the thread waits, the FIFO fills and the publishers wait
    (``BLOCK``): nothing is lost, and nothing piles up in Zenoh's network buffers, where a
    publisher that closes its session would lose what it had not sent. The thread ends when the
    subscriber is undeclared (its FIFO closes).
    """

    def __init__(self, subscriber: Any, capacity: int) -> None:
        self._queue: queue.Queue[tuple[int, Any]] = queue.Queue(capacity)
        self._thread = threading.Thread(target=self._pump, args=(subscriber.handler,),
                                        name="recorder-inbox", daemon=True)  # fmt: skip
        self._thread.start()

    def __enter__(self) -> _Inbox:
        return self

    def __exit__(self, *exc: object) -> None:
        pass  # the thread ends with the subscriber (left after this, in the same with block)

    def _pump(self, fifo: Any) -> None:
        put, clock = self._queue.put, time.time_ns
        try:
            while True:
                sample = fifo.recv()
                put((clock(), sample))
        except Exception:  # zenoh.ZError: channel closed, the subscriber was undeclared
            return

    def try_recv(self) -> tuple[int, Any] | None:
        """The oldest waiting ``(receive time ns, sample)``, or None."""
        try:
            return self._queue.get_nowait()
        except queue.Empty:
            return None


_IDLE = 0.01
"""Sleep between batches [s]; a batch of a lockstep run is some ten ticks' messages."""
_SWITCH_S = 2e-4
"""The interpreter's thread switch interval in the recorder [s] (Python's default is 5 ms):
how long the inbox thread may wait for the main thread to let it read the clock."""
_IDLE_MIN = 2e-4
_STATS_GRACE_S = 2.0
"""After the others have gone, how long to wait for Stats still owed by one of them [s]."""
_BATCH_MAX = 4096


def _with_config(
    session: Any, cfg: RecorderConfig, meta: RunMetadata
) -> tuple[RunMetadata, list[tuple[str, bytes]]]:
    """Merge the launcher's config (``gs/<run>/control/config``) into the metadata.

    Asks until an answer comes or ``config_timeout_s`` passes (the launcher may declare its
    queryable after starting us). Its ``metadata`` section (a :class:`RunMetadata` record, built
    once by the launcher) is the run metadata (``--meta-json`` still wins), its ``scenario_text``
    (the scenario as it was resolved) and the whole document become attachments.
    """
    doc = _fetch_config(session, cfg.run, cfg.config_timeout_s)
    if doc is None:
        return meta, []
    attachments = [("config.json", json.dumps(doc, indent=1).encode())]
    fields = doc.get("metadata")
    if isinstance(fields, dict):
        record = {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in fields.items()}
        try:
            meta = RunMetadata.from_record({**record, "run": cfg.run}, keys.config(cfg.run))
        except RecordingError as exc:
            log.warning("%s; metadata from the command line only", exc)
        else:
            meta = meta.merged(dict(cfg.meta)) if cfg.meta else meta
    text = doc.get("scenario_text")
    if isinstance(text, str) and text and cfg.scenario is None:
        name = Path(str(doc.get("scenario") or "scenario")).stem or "scenario"
        attachments.insert(0, (f"{name}.toml", text.encode()))
    return meta, attachments


def _fetch_config(session: Any, run: str, timeout: float) -> dict | None:
    """The launcher's config, or None (logged) if none came in ``timeout`` s or it is unreadable."""
    from bus.session import fetch_json

    key = keys.config(run)
    try:
        doc = fetch_json(session, key, timeout, required=False)
    except ValueError as exc:  # JSON or payload problems only lose metadata
        log.warning("%s: unreadable config (%s)", key, exc)
        return None
    if doc is None and timeout > 0:
        log.warning("no answer on %s within %g s: metadata from the command line only",
                    key, timeout)  # fmt: skip
    return doc


def _rrd_stream(cfg: RecorderConfig, meta: RunMetadata) -> Any:
    """The ``.rrd`` written while recording: ``run.rrd`` unless ``--no-rrd``, and the viewer."""
    from swarm.rrd import RrdStream

    try:
        return RrdStream(cfg.run, cfg.rrd_path if cfg.rrd else None, viewer=cfg.viewer,
                         edges=meta.edges, pins=meta.pins, force=cfg.force, every_s=_RRD_EVERY_S)
    except RecordingError as exc:
        log.warning("run.rrd not written: %s", exc)
        return RrdStream(cfg.run, None, viewer=cfg.viewer, edges=meta.edges, pins=meta.pins,
                         every_s=_RRD_EVERY_S)


_RRD_EVERY_S = 0.5
"""How often the recorder hands its points to the ``.rrd`` stream [s] (bounds its memory)."""


def _say(result: RecorderResult) -> None:
    gaps = sum(result.gaps.values())
    if gaps:
        log.warning(
            "%d messages missing before they reached the recorder (tick gaps on %d keys)",
            gaps, len(result.gaps),
        )  # fmt: skip
    if result.max_lag_s > LAG_WARN_S:
        log.warning("recorder fell behind: largest lag %.2f s", result.max_lag_s)
    if result.invalid:
        log.warning("%d payloads did not decode as their key's type (kept as is)", result.invalid)
    if result.rejected:
        log.warning("%d messages failed the checks (recorded, left out of the .rrd): %s",
                    sum(result.rejected.values()), result.rejected)
    log.info(
        "recorded %d messages in %.2f s (%s) -> %s",
        result.messages, result.wall_s, result.stopped_by or "end", result.mcap,
    )  # fmt: skip


def _positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: expected an integer >= 1")
    return value


def _member_id(cfg: RecorderConfig) -> str:
    """The id in the liveliness token: ``main``, or ``segment<n>`` for a later segment (so the
    launcher tells the new recorder's token from the old one's, which outlives it by a lease)."""
    return "main" if not cfg.segment else f"segment{cfg.segment}"


def _lower_priority(nice: int) -> None:
    """Lower the calling thread's priority by ``nice`` (Linux: that thread's only)."""
    if nice > 0:
        try:
            os.nice(nice)
        except OSError as exc:  # not allowed here: record at the normal priority
            log.info("could not lower the priority (%s)", exc)


def _run(args: Any) -> int:
    try:
        meta = json.loads(args.meta_json)
    except json.JSONDecodeError as exc:
        raise RecordingError(f"--meta-json: not JSON ({exc.msg})") from None
    if not isinstance(meta, dict):
        raise RecordingError("--meta-json: expected a JSON object")
    cfg = RecorderConfig(
        run=args.run,
        connect=tuple(args.connect),
        out=args.out,
        scenario=args.scenario,
        meta=meta,
        mode=args.mode,
        rrd=not args.no_rrd and not args.segment,
        viewer=args.viewer,
        force=args.force,
        flush_s=args.flush_s,
        linger_s=args.linger_s,
        config_timeout_s=args.config_timeout_s,
        capacity=args.capacity,
        segment=args.segment,
        nice=args.nice,
    )
    sys.setswitchinterval(_SWITCH_S)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    result = main(cfg, stop)
    print(
        json.dumps({
            "mcap": str(result.mcap), "rrd": str(result.rrd) if result.rrd else None,
            "messages": result.messages, "invalid": result.invalid, "gaps": result.gaps,
            "rejected": result.rejected,
            "max_lag_s": result.max_lag_s, "stopped_by": result.stopped_by,
            "wall_s": round(result.wall_s, 6), "rrd_s": round(result.rrd_s, 6),
            "max_rss_kb": result.max_rss_kb,
        }),
        flush=True,
    )  # fmt: skip
    return 0
