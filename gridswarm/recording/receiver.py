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
  It is what the receiving process's inbox was until the writer moved to a process of its own
  (:mod:`gridswarm.recording.inlet` has that one, :class:`PipeQueue` the writer's side of the
  pipe); it is kept for readers that record within one process.
- :class:`PipeQueue`: in the writer process (:mod:`gridswarm.recording.writer_process`), the
  frames of the pipe from the receiving process, each a stamped sample, in a queue of
  :attr:`RecorderConfig.capacity` entries (when it is full the pipe fills, and then the
  receiving process and the publishers wait: nothing is lost).
- :class:`RecordLoop`: the writer process's loop. It writes the queue to the MCAP in batches
  (everything queued, then a short sleep: a wake-up per sample would cost more than the
  sample), checks each message as every process does (:class:`bus.decoder.Decoder`), feeds a
  live viewer, counts tick gaps (:class:`TickGaps`), and says at once when it falls behind: when
  a sample arrives more than :data:`LAG_WARN_S` after it was sent, or its queue is full (the
  publishers, on ``BLOCK``, then wait for it: nothing is lost, the run is slowed), it logs a
  warning and writes a ``behind`` event into the recording, and a ``caught_up`` event when it
  has; every such spell goes into the file's ``gridswarm.recorder`` metadata (``behind``).
  It tells the receiving process how far it is, when it wrote a stop command and each final
  Stats (which that process then confirms with the token :func:`bus.keys.recorded` the member
  waits for before it closes its session), and it ends when the pipe does, with the receiving
  side's word on how the recording ended (``stopped_by``, ``stats_missing``, ``router_lost``).
- The end, the watch on the members and on the router: :mod:`gridswarm.recording.inlet`.
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import os
import queue
import select
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

from bus import keys
from bus import messages as bm
from bus.decoder import Decoder
from bus.realtime import elevate, ordinary
from gridswarm.recording.mcap.writer import McapRecording, file_decoder

__all__ = ["FIFO_SAMPLES", "LAG_WARN_S", "Item", "PipeQueue", "RecordLoop", "SampleQueue",
           "TickGaps"]

log = logging.getLogger("gridswarm.recording.recorder")

LAG_WARN_S = 1.0
"""A sample that arrives later than this after its Zenoh timestamp means the recorder lags."""

FIFO_SAMPLES = 256
"""Capacity of the subscriber's FIFO channel, samples: Zenoh samples wait there only until the
inbox thread has copied them out (each one holds its receive buffer)."""

HEAD = struct.Struct("<qqHI")
"""A frame's head on the pipe from the receiving process to the writer: receive ns, publish ns,
key length (0: a control record, JSON), payload length; then the key and the payload."""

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


class PipeQueue:
    """In the writer process: the frames of the data pipe, read as the writer asks for them.

    No thread: the writer's loop reads the pipe itself (without waiting) whenever what it has
    read is written, so the writer process has one thread and its interpreter is never handed
    over (a reader thread woken for every write of the receiving side waited for the
    interpreter each time, and fell far behind). What the writer has not taken yet waits in
    the pipe and, beyond it, in the receiving process (up to ``capacity`` messages); beyond
    that the receiving process says so in a control record (counted in :attr:`full`: a spell
    behind) and the publishers wait. At the pipe's end :attr:`eof` is set; :attr:`end` is the
    receiving side's last control record (how the recording ended), None if it ended without
    one (it died).
    """

    _KEYS_MAX = 4096
    _READ = 1 << 20

    def __init__(self, fd: int, capacity: int) -> None:
        os.set_blocking(fd, False)
        self.fd = fd
        self.capacity = capacity
        self.full = 0
        self.blocked_ns = 0
        self.eof = False
        self.end: dict[str, Any] | None = None
        self._buf = bytearray()
        self._items: collections.deque[Item] = collections.deque()
        self._names: dict[str, str] = {}

    def __enter__(self) -> PipeQueue:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def _fill(self) -> None:
        """Read what the pipe holds (never waits) and parse every whole frame of it."""
        if self.eof:
            return
        try:
            chunk = os.read(self.fd, self._READ)
        except BlockingIOError:
            return
        except OSError as exc:
            log.error("the recorder's writer could not read its pipe: %s", exc)
            chunk = b""
        if not chunk:
            self.eof = True
            return
        buf = self._buf
        buf += chunk
        size, unpack, append, names = HEAD.size, HEAD.unpack_from, self._items.append, \
            self._names  # fmt: skip
        pos, n = 0, len(buf)
        while n - pos >= size:
            now, pub, kl, pl = unpack(buf, pos)
            k0 = pos + size
            if k0 + kl + pl > n:
                break
            pos = k0 + kl + pl
            if not kl:  # the receiving side's word: how it ended, or a full backlog
                doc = json.loads(bytes(buf[k0:pos]))
                if "full" in doc:
                    self.full += 1
                else:
                    self.end = doc
                continue
            key = buf[k0:k0 + kl].decode(errors="replace")
            key = names.setdefault(key, key) if len(names) < self._KEYS_MAX else key
            append((now, key, bytes(buf[k0 + kl:pos]), pub))
        del buf[:pos]

    def try_recv(self) -> Item | None:
        """The oldest item read, reading the pipe first if none is left; None if none."""
        items = self._items
        if not items:
            self._fill()
        return items.popleft() if items else None

    def recv(self, timeout: float) -> Item | None:
        """The oldest item, waiting up to ``timeout`` s for the pipe; None if none came."""
        deadline = time.monotonic() + timeout
        while (item := self.try_recv()) is None and not self.eof:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            select.select([self.fd], [], [], left)
        return item

    def pending(self) -> int:
        """Items read and not yet taken."""
        return len(self._items)


class RecordLoop:
    """The writer process's loop, on its main thread; see the module.

    Parameters
    ----------
    cfg : gridswarm.recording.recorder.RecorderConfig
        What to record.
    rec : McapRecording
        The open MCAP.
    stop : threading.Event
        Set by a signal (SIGTERM: the recording ends at once, the file finished).
    stream : gridswarm.recording.rrd.writer.RrdStream
        What is fed while recording: a live viewer, if any (``run.rrd`` is written at the end).
    feedback : gridswarm.recording.writer_process.Feedback
        Where the receiving process hears what was written (items, a stop command, Stats).
    """

    def __init__(self, cfg: Any, rec: McapRecording, stop: threading.Event, stream: Any,
                 feedback: Any) -> None:  # fmt: skip
        self.cfg = cfg
        self.rec = rec
        self.stop = stop
        self.feedback = feedback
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
        self.taken = 0
        """Items taken from the pipe and written."""
        self._reported: tuple[int, bool] = (0, False)
        self._next_report = 0.0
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
        self.collector = None
        if stream.active:
            from gridswarm.recording.rrd.series import RrdCollector

            self.collector = RrdCollector()

    def run(self, fd: int) -> dict[str, Any]:
        """Write what comes through the pipe ``fd`` until it ends; the counters (fields of
        ``gridswarm.recording.recorder.RecorderResult``; the receiving side adds how it
        ended)."""
        sub = self.sub = PipeQueue(fd, self.cfg.capacity)
        with sub:
            ordinary("recorder's writer", self.cfg.nice)  # the swarm gets the CPU first
            self._receive(sub, until=self._ended)
            self._end_spell(time.time_ns())
            self._report(force=True)
        end = sub.end
        if end is None and not self.stop.is_set():
            log.error("the recorder's receiving process ended without finishing the "
                      "recording: what it had passed on is written")  # fmt: skip
        self.rec.extra_final.update(self._final_extra(end or {}))
        return {
            "messages": self.rec.count, "invalid": self.rec.invalid,
            "per_kind": dict(self.rec.per_kind), "gaps": dict(self.gaps.missing),
            "rejected": dict(self.decoder.rejected), "max_lag_s": self.max_lag_ns / 1e9,
            "behind": list(self.behind),
        }  # fmt: skip

    def _ended(self) -> bool:
        """True once the pipe has ended and every item is written, or on SIGTERM."""
        eof = self.sub.eof  # read first: every item is queued before it is set
        return self.stop.is_set() or (eof and self.sub.pending() == 0)

    def _receive(self, sub: PipeQueue, *, until: Callable[[], bool]) -> None:
        """Write items until ``until()`` is true (checked between batches).

        Works in batches: write everything queued, then (unless the batch was large: it is
        behind) sleep :data:`_IDLE` while the pipe collects the next batch (waking per sample
        costs far more than the sample: about a tick of a lockstep run's CPU for every few
        messages).
        """
        write, try_recv = self._write, sub.try_recv
        while True:
            n = 0
            for item in iter(try_recv, None):
                write(item)
                n += 1
                if n >= _BATCH_MAX:
                    break  # under load, look at the clock and the flags now and then
            self.taken += n
            self._watch_backlog(sub, n)
            self._report()
            if until():
                return
            self._push_rrd()
            self.rec.poll()  # also while behind: what is written reaches the OS every flush_s
            if time.monotonic() >= self._next_gauge:
                self._gauge(sub)
            if n >= _BUSY:  # behind: what waits in the pipe is read at once
                continue
            time.sleep(_IDLE)

    def _report(self, force: bool = False) -> None:
        """Tell the receiving side how far it is (items written, behind or not), when that
        changed, at most every :data:`_REPORT_S` unless ``force``."""
        state = (self.taken, self._spell is not None)
        now = time.monotonic()
        if state != self._reported and (force or now >= self._next_report):
            self.feedback.send({"done": state[0], "behind": state[1]})
            self._reported, self._next_report = state, now + _REPORT_S

    def _gauge(self, sub: PipeQueue) -> None:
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

    def _watch_backlog(self, sub: PipeQueue, n: int) -> None:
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
                self.feedback.send({"stop": self.stopped_by})
        elif isinstance(msg, bm.Stats):
            self._recorded(keys.Member(msg.role, msg.id))
        if isinstance(msg, self.every_tick):
            self.gaps.see(key, msg.tick)
        if self.collector is not None:
            self.collector.feed(now, msg)

    def _recorded(self, member: keys.Member) -> None:
        """A member's final Stats is written: the receiving side confirms it with a token."""
        if member not in self.stats_from:
            self.stats_from.add(member)
            self._report(force=True)  # the Stats and all before it: written
            self.feedback.send({"stats": [member.role, member.id]})

    def _final_extra(self, end: dict[str, Any]) -> dict[str, str]:
        """The counters of the file's ``gridswarm.recorder`` metadata; ``end`` is how the
        receiving side ended it (empty if it died: ``stopped_by`` ``receiver lost``)."""
        stopped_by = str(end.get("stopped_by") or ("signal" if self.stop.is_set()
                                                   else "receiver lost"))  # fmt: skip
        return {
            "rejected": json.dumps(dict(sorted(self.decoder.rejected.items()))),
            "reject_reasons": json.dumps(dict(sorted(self.decoder.reasons.items()))),
            "gaps": json.dumps(self.gaps.missing),
            "max_lag_s": f"{self.max_lag_ns / 1e9:.6f}",
            "stopped_by": stopped_by,
            "behind": json.dumps(self.behind),
            "blocked_s": f"{float(end.get('blocked_s', 0.0)):.6f}",
            "stats_missing": json.dumps(end.get("stats_missing", [])),
            "router_lost": json.dumps(end.get("router_lost", [])),
            "startup": json.dumps(end.get("startup", {})),
        }


def _prioritise(realtime: bool, nice: int) -> None:
    """Call on the writing thread once the receiving one is up. Realtime: ``SCHED_FIFO`` for the
    receiving side (Zenoh's threads and the inbox's, as the plant and agents have it), this
    thread back to ``SCHED_OTHER``; either way this thread lowered by ``nice``."""
    if realtime:
        elevate("recorder")  # every thread: a recorder far behind blocks the publishers
    ordinary("recorder's writer", nice)  # this thread's only


_LAG_WARN_NS = int(LAG_WARN_S * 1e9)
_IDLE = 0.01
"""Sleep between batches [s]; a batch of a lockstep run is some ten ticks' messages."""
_REPORT_S = 0.02
"""Longest the writer waits to tell the receiving side how far it is [s] (when that changed)."""
_BATCH_MAX = 4096
_BUSY = 256
"""A batch at least this large means the writer is behind: no sleep before the next one."""
_GAUGE_S = 30.0
"""How often the recorder logs its gauge (INFO) [s]."""
