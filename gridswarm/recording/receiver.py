"""The recorder's receive-and-write loop: what happens to a sample between Zenoh and ``run.mcap``.

- :class:`SampleQueue`: a thread of its own takes each sample from the subscriber's FIFO channel as
  it comes (Zenoh's ``recv`` lets go of the interpreter while it waits), and then every sample
  the FIFO already holds while it has the interpreter (each hand-over of the interpreter to the
  writer's thread and back costs up to a switch interval, so one sample per hand-over fell
  behind a busy writer); for each it reads the clock at once (the sample's ``log_time``,
  whatever the writer's backlog), copies the key, the payload and
  the Zenoh timestamp out of it and lets the sample go, and queues the copy in a queue of
  :attr:`RecorderConfig.capacity` entries. Copying matters: a Zenoh sample keeps the receive
  buffer it arrived in alive (about 8 KiB a sample when messages come one per batch, measured),
  so a FIFO of 65,536 waiting samples held about half a gigabyte. The FIFO itself is kept small
  (:data:`FIFO_SAMPLES`), so the memory of what waits is bounded whatever the run's length.
- :class:`RecordLoop`: the main thread's loop. It writes the queue to the MCAP in batches
  (everything queued, then a short sleep: a wake-up per sample would cost more than the
  sample), checks each message as every process does (:class:`bus.decoder.Decoder`), feeds the
  ``.rrd``, counts tick gaps (:class:`TickGaps`), and says at once when it falls behind: when a
  sample arrives more than :data:`LAG_WARN_S` after it was sent, or its queue is full (the
  publishers, on ``BLOCK``, then wait for it: nothing is lost, the run is slowed), it logs a
  warning and writes a ``behind`` event into the recording, and a ``caught_up`` event when it
  has; every such spell goes into the file's ``gridswarm.recorder`` metadata (``behind``).
- The end: after a stop command it goes on until every other member of the run has gone and
  the final Stats of every member it saw are written, or ``linger_s`` passes (extended while it
  is still catching up); for each Stats it writes it declares the token
  :func:`bus.keys.recorded` of its member, which the member waits for before it closes its
  session (:func:`bus.liveliness.wait_recorded`), so a process's last messages cannot be lost
  in its session's buffers while the recorder lags. A member whose Stats never came is named
  (metadata ``stats_missing``). A session that has lost its router (a router closes the session
  of a receiver that holds up a blocking message for 5 s, its ``wait_before_close``) is said at
  once and, once it has been without one for ``linger_s``, ends the recording (``stopped_by``
  ``router lost``, metadata ``router_lost``): no stop command can reach it any more.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from bus import keys
from bus import messages as bm
from bus.decoder import Decoder
from bus.realtime import elevate, ordinary
from gridswarm.recording.mcap.writer import McapRecording, file_decoder

__all__ = ["FIFO_SAMPLES", "LAG_WARN_S", "Item", "RecordLoop", "SampleQueue", "TickGaps"]

log = logging.getLogger("gridswarm.recording.recorder")

LAG_WARN_S = 1.0
"""A sample that arrives later than this after its Zenoh timestamp means the recorder lags."""

FIFO_SAMPLES = 256
"""Capacity of the subscriber's FIFO channel, samples: Zenoh samples wait there only until the
inbox thread has copied them out (each one holds its receive buffer)."""

Item = tuple[int, str, bytes, int]
"""A received sample as the inbox hands it on: ``(receive ns, key, payload, publish ns)``."""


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


class SampleQueue:
    """Samples copied out and stamped with their receive time as they leave the FIFO.

    See the module docstring. When the writer falls behind, the queue fills, the thread waits
    (counted in :attr:`full` and :attr:`blocked_ns`), the FIFO fills and the publishers wait
    (``BLOCK``): nothing is lost, and nothing piles up in Zenoh's network buffers, where a
    publisher that closes its session would lose what it had not sent. The thread ends when the
    subscriber is undeclared (its FIFO closes).
    """

    _KEYS_MAX = 4096
    """Distinct keys whose text is shared between samples (a flood of made-up keys is not)."""

    def __init__(self, subscriber: Any, capacity: int) -> None:
        self._queue: queue.Queue[Item] = queue.Queue(capacity)
        self.capacity = capacity
        self.full = 0
        """How often the queue was found full (each time the thread, and the publishers, wait)."""
        self.blocked_ns = 0
        """Nanoseconds the thread waited for room in the queue."""
        self._closed = False
        self._names: dict[str, str] = {}
        self._thread = threading.Thread(target=self._pump, args=(subscriber.handler,),
                                        name="recorder-inbox", daemon=True)  # fmt: skip
        self._thread.start()

    def _wait_for_room(self, item: Item, now: int) -> None:
        self.full += 1
        while not self._closed:
            try:
                self._queue.put(item, timeout=0.1)
                break
            except queue.Full:
                continue
        self.blocked_ns += time.time_ns() - now

    def __enter__(self) -> SampleQueue:
        return self

    def __exit__(self, *exc: object) -> None:
        # the thread ends with the subscriber (left after this, in the same with block); until
        # then what still comes is let go, so that a thread waiting for room cannot hold up the
        # subscriber's undeclaration (and the session's close)
        self._closed = True
        while self.try_recv() is not None:
            pass

    def _pump(self, fifo: Any) -> None:
        put_nowait, clock, take, more = self._queue.put_nowait, time.time_ns, self._copy, \
            fifo.try_recv  # fmt: skip
        try:
            while True:
                sample = fifo.recv()  # lets go of the interpreter while it waits
                # then everything the FIFO holds, while this thread has the interpreter: each
                # hand-over of it to the writer's thread and back costs up to a switch interval
                while sample is not None:
                    now = clock()
                    item = take(sample, now)
                    del sample  # its receive buffer goes back to Zenoh now
                    try:
                        put_nowait(item)
                    except queue.Full:
                        self._wait_for_room(item, now)
                    sample = more()
        except Exception:  # zenoh.ZError: channel closed, the subscriber was undeclared
            return

    def _copy(self, sample: Any, now: int) -> Item:
        """``(receive ns, key, payload, publish ns)`` of a sample, its key's text shared."""
        key = str(sample.key_expr)
        names = self._names
        key = names.get(key) or (names.setdefault(key, key)
                                 if len(names) < self._KEYS_MAX else key)  # fmt: skip
        ts = sample.timestamp
        return (now, key, sample.payload.to_bytes(),
                ts.get_time_as_ntp64().as_nanos() if ts is not None else now)

    def try_recv(self) -> Item | None:
        """The oldest waiting item, or None."""
        try:
            return self._queue.get_nowait()
        except queue.Empty:
            return None

    def recv(self, timeout: float) -> Item | None:
        """The oldest waiting item, waiting up to ``timeout`` s for one; None if none came."""
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def pending(self) -> int:
        """Items waiting (approximate, as :meth:`queue.Queue.qsize`)."""
        return self._queue.qsize()


class RecordLoop:
    """The receive-and-write loop, on the main thread (so signals are seen); see the module.

    Parameters
    ----------
    session : zenoh.Session
        The recorder's session.
    cfg : gridswarm.recording.recorder.RecorderConfig
        What to record.
    rec : McapRecording
        The open MCAP.
    stop : threading.Event
        Set by a signal.
    stream : gridswarm.recording.rrd.writer.RrdStream
        What is fed while recording: a live viewer, if any (``run.rrd`` is written at the end).
    startup : dict, optional
        Wall times (ns) of the process's start-up steps; ``ready`` is added once it records,
        and the whole goes into the file (metadata ``startup``).
    """

    def __init__(self, session: Any, cfg: Any, rec: McapRecording, stop: threading.Event,
                 stream: Any, startup: dict[str, int] | None = None) -> None:  # fmt: skip
        self.startup = startup if startup is not None else {}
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
        self.ident = "main" if not cfg.segment else f"segment{cfg.segment}"
        self.event_key = keys.event(cfg.run, "recorder", self.ident)
        self.behind: list[dict[str, float]] = []  # spells of lagging: start, s, largest lag
        self._spell: dict[str, float] | None = None
        self._last_lag = 0
        self._next_gauge = 0.0
        self._full_seen = 0
        self._acks: dict[keys.Member, Any] = {}  # liveliness tokens: Stats recorded
        self.stats_missing: list[str] = []
        self.router_lost: list[float] = []
        """Wall times (s since the epoch) at which the session was found without its router."""
        self._unlinked_since: float | None = None
        self._next_router_check = 0.0
        self._closed_links = _ClosedLinks()
        self._closed_seen = 0
        self._last_rx = 0.0
        meta = rec.metadata
        # realtime agents compute on the newest state only, so their set points skip ticks
        # when they fall behind: only the plant's states come every tick there
        self.realtime = meta.mode == "realtime"
        self.every_tick = bm.State if self.realtime else (bm.State, bm.Setpoint)
        for key in keys.logs(cfg.run, meta.n_dg) if meta.n_dg else ():  # the same in every run
            rec.declare(key)
        last = file_decoder(meta).last  # a file's checks, and live a tick window from the start
        self.decoder = Decoder(cfg.run, n_dg=meta.n_dg, ts=meta.ts, last=last,
                                  now=None if cfg.segment else 0)
        self.on_stop: Callable[[], object] | None = None
        """Called once the recording is told to stop (the Rerun SDK's import starts there)."""
        self.collector = None
        if stream.active:
            from gridswarm.recording.rrd.series import RrdCollector

            self.collector = RrdCollector()

    def run(self) -> dict[str, Any]:
        """Record until stopped; the counters (the fields of
        ``gridswarm.recording.recorder.RecorderResult``)."""
        import zenoh

        from bus.liveliness import AliveWatcher, declare_alive

        cfg = self.cfg
        try:
            with (
                self.session.declare_subscriber(
                    keys.all(cfg.run), zenoh.handlers.FifoChannel(FIFO_SAMPLES)
                ) as subscriber,
                _stamp(self.startup, "subscribed"),
                SampleQueue(subscriber, cfg.capacity) as sub,
                AliveWatcher(self.session, keys.alive_all(cfg.run)) as watcher,
                declare_alive(self.session, keys.alive(cfg.run, "recorder", self.ident)),
                self._closed_links.watching(self.session),
            ):
                self.startup["ready"] = time.time_ns()
                log.info("recording %s to %s", keys.all(cfg.run), cfg.mcap_path)
                _prioritise(self.realtime, cfg.nice)
                self.sub = sub
                self._receive(sub, until=self._stop_requested)
                if self.on_stop is not None:
                    self.on_stop()
                if self.stopped_by == "stop command":
                    self._receive(sub, until=self._others(watcher))
                self._drain(sub)
                self._end_spell(time.time_ns())
        finally:
            for token in self._acks.values():
                token.undeclare()
        self.rec.extra_final.update(self._final_extra())
        return {
            "messages": self.rec.count, "invalid": self.rec.invalid,
            "per_kind": dict(self.rec.per_kind), "gaps": dict(self.gaps.missing),
            "rejected": dict(self.decoder.rejected), "max_lag_s": self.max_lag_ns / 1e9,
            "stopped_by": self.stopped_by, "behind": list(self.behind),
            "stats_missing": list(self.stats_missing),
        }  # fmt: skip

    def _stop_requested(self) -> bool:
        if self.stop.is_set() and not self.stopped_by:
            self.stopped_by = "signal"
        return bool(self.stopped_by)

    def _others(self, watcher: Any) -> Callable[[], bool]:
        """A predicate for after the stop command: True once no process but the launcher and
        recorders is alive and the final Stats of every member seen are written; or, for Stats
        still owed then, :data:`_STATS_GRACE_S` after the queue was first seen empty (a process
        that was killed publishes none); or ``linger_s`` after the stop, extended while the
        recorder is still catching up or a member is still there (up to :data:`_LINGER_MAX`
        times ``linger_s``).

        No wall-clock judgment decides that a member's Stats will not come while that member
        is alive: it holds its token until the Stats is confirmed (:func:`keys.recorded`). A
        quiet spell of the queue was such a judgment, and a recorder starved of CPU (niced, on
        a loaded machine) could see one while the Stats still waited in its subscriber."""
        mine = tuple(f"/alive/{role}/" for role in ("recorder", "launcher"))
        t_stop = time.monotonic()
        linger = self.cfg.linger_s
        idle_since: list[float] = []

        def others(tokens: set[str]) -> set[keys.Member]:
            return {keys.member(k) for k in tokens if not any(part in k for part in mine)}

        def gone() -> bool:
            if self.stop.is_set():
                return True
            now = time.monotonic()
            present = others(set(watcher.present))
            owed = (present | others(set(watcher.lost))) - self.stats_from
            if not present and not owed:
                return True
            catching_up = self._spell is not None or self.sub.pending() > 0
            if not catching_up:
                idle_since.append(now)
            # a member still there waits for its Stats to be confirmed: give it time
            longer = catching_up or bool(present)
            over = now - t_stop > (linger * _LINGER_MAX if longer else linger)
            waited = not present and bool(idle_since) and now - idle_since[0] > _STATS_GRACE_S
            if over or waited:
                self.stats_missing = sorted(map(str, owed))
                if owed:
                    log.warning("finishing without the final counters of %s (%s)",
                                ", ".join(self.stats_missing),
                                "still running" if present else "gone without them")
                return True
            return False

        return gone

    def _receive(self, sub: SampleQueue, *, until: Callable[[], bool]) -> None:
        """Write items until ``until()`` is true (checked between batches).

        Works in batches: write everything queued, then sleep :data:`_IDLE` while the FIFO
        channel collects the next batch (waking per sample costs far more than the sample:
        about a tick of a lockstep run's CPU for every few messages).
        """
        write, try_recv = self._write, sub.try_recv
        while True:
            n = 0
            for item in iter(try_recv, None):
                write(item)
                n += 1
                if n >= _BATCH_MAX:
                    break  # under load, look at the clock and the flags now and then
            self._watch_backlog(sub, n)
            if n:
                self._last_rx = time.monotonic()
            if until():
                return
            self._push_rrd()
            self.rec.poll()  # also while behind: what is written reaches the OS every flush_s
            if time.monotonic() >= self._next_gauge:
                self._gauge(sub)
            if self._router_lost():
                return
            if n >= _BATCH_MAX:
                continue
            time.sleep(_IDLE)

    def _router_lost(self) -> bool:
        """True once the session has had no router for ``linger_s`` (checked every
        :data:`_ROUTER_CHECK_S`): the recording then ends, and says why.

        A router closes the session of a receiver that holds up a blocking message for longer
        than its ``congestion_control/block/wait_before_close`` (5 s by default): a recorder
        starved of CPU for that long lost its router, and with it every message after (the
        publishers, no longer held up, went on), the stop command included, and waited for
        that stop for ever."""
        now = time.monotonic()
        if now < self._next_router_check:
            return False
        self._next_router_check = now + _ROUTER_CHECK_S
        try:
            linked = bool(self.session.info.routers_zid()) or bool(self.session.info.peers_zid())
        except Exception:  # a closed session
            linked = False
        closed = self._closed_links.count
        if closed > self._closed_seen or (not linked and self._unlinked_since is None):
            self._closed_seen = closed
            self._unlinked_since = now
            log.error("the recorder lost its router (a router closes the session of a "
                      "receiver that holds it up for longer than its wait_before_close): "
                      "messages sent until it has it again are not recorded")  # fmt: skip
            self.router_lost.append(round(time.time(), 3))
        since = self._unlinked_since
        if since is None:
            return False
        if linked and self._last_rx > since:  # samples flow again
            log.warning("the recorder has its router again after %.1f s: what was sent "
                        "in between is missing", self._last_rx - since)  # fmt: skip
            self._unlinked_since = None
            return False
        if now - max(since, self._last_rx) < self.cfg.linger_s:
            return False
        self.stopped_by = self.stopped_by or "router lost"
        log.error("%s for %.0f s after its router was lost: the recording ends here",
                  "nothing received" if linked else "no router", now - since)  # fmt: skip
        return True

    def _gauge(self, sub: SampleQueue) -> None:
        """Log (INFO) how much it holds, every :data:`_GAUGE_S`: resident memory, Python's
        allocated blocks, items waiting, messages written."""
        import sys

        self._next_gauge = time.monotonic() + _GAUGE_S
        rss = 0
        with contextlib.suppress(OSError, ValueError, IndexError):
            for line in open("/proc/self/status").read().splitlines():  # noqa: SIM115
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1])
        log.info("gauge: rss %d KiB, %d Python blocks, %d waiting, %d written", rss,
                 sys.getallocatedblocks(), sub.pending(), self.rec.count)

    def _watch_backlog(self, sub: SampleQueue, n: int) -> None:
        """Say at once when the queue was full; end a spell of lagging once it is empty."""
        if sub.full > self._full_seen:
            if self._full_seen == 0 or self._spell is None:
                log.warning("the recorder cannot keep up: its queue of %d messages is full and "
                            "the publishers wait for it", sub.capacity)  # fmt: skip
            self._full_seen = sub.full
            self._begin_spell(time.time_ns(), 0, "queue full")
        elif (n < _BATCH_MAX and self._spell is not None and sub.pending() == 0
              and self._last_lag < _LAG_WARN_NS // 4):
            self._end_spell(time.time_ns())

    def _begin_spell(self, now: int, lag: int, why: str) -> None:
        spell = self._spell
        if spell is not None:
            spell["max_lag_s"] = max(spell["max_lag_s"], lag / 1e9)
            return
        self._spell = {"t_wall": now / 1e9, "s": 0.0, "max_lag_s": lag / 1e9}
        what = (f"a message arrived {lag / 1e9:.2f} s after it was sent" if lag
                else f"its queue of {self.cfg.capacity} messages is full")
        text = f"the recorder is falling behind ({why}): {what}; the publishers wait for it"
        if lag:
            log.warning("%s", text)
        self._event(now, "behind", lag / 1e9, text)

    def _end_spell(self, now: int) -> None:
        spell, self._spell = self._spell, None
        if spell is None:
            return
        spell["s"] = round(now / 1e9 - spell["t_wall"], 3)
        self.behind.append(spell)
        text = (f"the recorder caught up after {spell['s']:.2f} s behind (largest lag "
                f"{spell['max_lag_s']:.2f} s)")
        log.warning("%s", text)
        self._event(now, "caught_up", spell["max_lag_s"], text)

    def _event(self, now: int, kind: str, value: float, text: str) -> None:
        """An event of the recorder's own, written straight into the file (it publishes nothing)."""
        tick = self.decoder.now or 0
        head = bm.header(self.cfg.run, tick, self.rec.metadata.ts or 0.0,
                         bm.sender("recorder", self.ident))
        ev = bm.Event(**head, kind=kind, value=value, text=text)
        msg = self.rec.write(self.event_key, bm.encode(ev), log_time=now, publish_time=now)
        if msg is not None and self.collector is not None:
            self.collector.feed(now, msg)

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

    def _drain(self, sub: SampleQueue) -> None:
        """Write what is still queued, until the queue stays empty for ``quiet_s``.

        Bounded by ``linger_s`` in all, so a publisher that never stops cannot keep it open.
        """
        quiet_until = time.monotonic() + self.cfg.quiet_s
        hard_end = time.monotonic() + max(self.cfg.linger_s, self.cfg.quiet_s)
        while (now := time.monotonic()) < min(quiet_until, hard_end):
            item = sub.recv(min(quiet_until, hard_end) - now)
            if item is None:
                continue
            self._write(item)
            quiet_until = time.monotonic() + self.cfg.quiet_s

    def _write(self, item: Item) -> None:
        now, key, data, pub = item
        lag = self._last_lag = now - pub
        if lag > self.max_lag_ns:
            self.max_lag_ns = lag
        if lag > _LAG_WARN_NS:
            self._begin_spell(now, lag, "late messages")
        msg = self.rec.write(key, data, log_time=now, publish_time=pub)  # evidence, all of it
        if msg is not None:  # only what passes every process's checks counts for the run
            msg = self.decoder.check(msg, key=key, data=data)
        else:
            self.decoder.decode_key(data, key)  # not its key's type, or no key of ours: counted
            return
        if msg is None:
            return
        if isinstance(msg, bm.Control):
            stop = msg.action == "stop" and key == self.stop_key
            if stop and not self.stopped_by:
                self.stopped_by = "stop command"
        elif isinstance(msg, bm.Stats):
            self._recorded(keys.Member(msg.role, msg.id))
        if isinstance(msg, self.every_tick):
            self.gaps.see(key, msg.tick)
        if self.collector is not None:
            self.collector.feed(now, msg)

    def _recorded(self, member: keys.Member) -> None:
        """A member's final Stats is written: say so with a token it waits for."""
        self.stats_from.add(member)
        if member not in self._acks:
            try:
                self._acks[member] = self.session.liveliness().declare_token(
                    keys.recorded(self.cfg.run, member.role, member.id))
            except Exception as exc:  # a closed session, a refusal: the member times out
                log.info("could not confirm %s's final counters: %s", member, exc)

    def _final_extra(self) -> dict[str, str]:
        return {
            "rejected": json.dumps(dict(sorted(self.decoder.rejected.items()))),
            "reject_reasons": json.dumps(dict(sorted(self.decoder.reasons.items()))),
            "gaps": json.dumps(self.gaps.missing),
            "max_lag_s": f"{self.max_lag_ns / 1e9:.6f}",
            "stopped_by": self.stopped_by or "end",
            "behind": json.dumps(self.behind),
            "blocked_s": f"{self.sub.blocked_ns / 1e9:.6f}",
            "stats_missing": json.dumps(self.stats_missing),
            "router_lost": json.dumps(self.router_lost),
            "startup": json.dumps(self.startup),
        }


class _ClosedLinks:
    """Counts the session's transports to a router that closed (a router that closed the
    session, even one the session at once reconnects to: what was sent in between is lost)."""

    def __init__(self) -> None:
        self.count = 0

    def _seen(self, event: Any) -> None:
        # only a router's: in peer mode a member that ends (or is killed) closes its own link
        if "DELETE" in str(event.kind) and "ROUTER" in str(event.transport.whatami).upper():
            self.count += 1

    @contextlib.contextmanager
    def watching(self, session: Any) -> Iterator[None]:
        """Count while the ``with`` block runs (nothing, where Zenoh has no such listener)."""
        declare = getattr(session.info, "declare_transport_events_listener", None)
        if declare is None:
            yield
            return
        listener = declare(self._seen, history=False)
        try:
            yield
        finally:
            listener.undeclare()


def _prioritise(realtime: bool, nice: int) -> None:
    """Call on the writing thread once the receiving one is up. Realtime: ``SCHED_FIFO`` for the
    receiving side (Zenoh's threads and the inbox's, as the plant and agents have it), this
    thread back to ``SCHED_OTHER``; either way this thread lowered by ``nice``."""
    if realtime:
        elevate("recorder")  # every thread: a recorder far behind blocks the publishers
    ordinary("recorder's writer", nice)  # this thread's only


@contextlib.contextmanager
def _stamp(times: dict[str, int], name: str) -> Iterator[None]:
    """Note the wall time (ns) as ``times[name]``, inside a ``with`` list."""
    times[name] = time.time_ns()
    yield


_LAG_WARN_NS = int(LAG_WARN_S * 1e9)
_IDLE = 0.01
"""Sleep between batches [s]; a batch of a lockstep run is some ten ticks' messages."""
_STATS_GRACE_S = 2.0
"""After the others have gone and the queue is empty, how long to wait for Stats still owed
by one of them [s] (a member waits for its Stats to be confirmed before it goes)."""
_LINGER_MAX = 3
"""After a stop, how many times ``linger_s`` the recorder waits while it is catching up."""
_ROUTER_CHECK_S = 1.0
"""How often the recorder checks that its session still has its router [s]."""
_BATCH_MAX = 4096
_GAUGE_S = 30.0
"""How often the recorder logs its gauge (INFO) [s]."""
