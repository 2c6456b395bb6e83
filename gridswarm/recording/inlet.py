"""The recorder's receiving side: take every sample, stamp it, pass its bytes to the writer.

``gridswarm recorder`` is two processes (:mod:`gridswarm.recording.writer_process`). This is the
receiving one's loop, the process the launcher starts and ends:

- :class:`PipeInbox`: a thread takes each sample from the subscriber's FIFO channel as it comes
  (Zenoh's ``recv`` lets go of the interpreter while it waits), then every sample the FIFO
  already holds; for each it reads the clock at once (the sample's ``log_time``), copies the
  key, the payload and the Zenoh timestamp into a frame and lets the sample go; the frames of
  one such round go to the writer in one write to the pipe (which lets go of the interpreter
  too). Nothing else in this interpreter runs per message, so the stamps wait for nothing but
  the CPU. A full pipe (the writer behind by its whole queue and the pipe's buffer) makes the
  thread wait, the FIFO fill and the publishers wait (``BLOCK``): nothing is lost.
- :class:`Inlet`: the main thread. It holds what needs the session: the liveliness token that
  says the recorder is ready, the watch on the run's members, the tokens that confirm each
  member's final Stats once the writer says it is written (:func:`bus.keys.recorded`), the
  check that the session still has its router; and the end: after a stop command (the writer
  says when it wrote one) it waits until every other member has gone and their Stats are
  written, or ``linger_s`` passes (extended while the writer is catching up), then until no
  sample came for ``quiet_s``; then the subscriber goes, the writer is told how the recording
  ended (``stopped_by``, ``stats_missing``, ``router_lost``, ``startup``, ``blocked_s``), writes
  what it still holds, finishes the MCAP and sends its counters. A writer that dies is said at
  once (an error) and ends the recording (``stopped_by`` ``writer lost``): what it had written
  is in the file.
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import os
import select
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from bus import keys
from gridswarm.recording.receiver import FIFO_SAMPLES, HEAD, _prioritise
from gridswarm.recording.writer_process import WriterProcess

__all__ = ["Inlet", "PipeInbox"]

log = logging.getLogger("gridswarm.recording.recorder")


class PipeInbox:
    """Samples stamped as they leave the FIFO and written to the writer's pipe as frames.

    See the module docstring. What the pipe has no room for waits here, in order, up to
    ``capacity`` messages (each a copy of its key and payload): a writer that is slow for a
    moment (niced, on a loaded machine) then costs memory, not stamps; whoever has the
    interpreter next writes it on (this thread with its next samples, or the main thread,
    :meth:`flush`). Beyond ``capacity`` the thread waits (counted in :attr:`full`, and told to
    the writer, which starts a spell behind), the FIFO fills and the publishers wait (``BLOCK``):
    nothing is lost. :attr:`taken` counts the frames taken in; :attr:`blocked_ns` the time spent
    waiting. A pipe that breaks (the writer gone) is noted in :attr:`broken`, and what still
    comes is let go (so the subscriber's undeclaration is never held up by a full FIFO).
    """

    _KEYS_MAX = 4096
    _SEND_MAX = 1 << 16
    """Bytes gathered before a write, within one round (a FIFO of 256 samples holds less)."""

    def __init__(self, subscriber: Any, fd: int, capacity: int) -> None:
        self.fd = fd
        self.capacity = capacity
        self.taken = 0
        self.full = 0
        self.blocked_ns = 0
        self.lost = 0
        self.broken = ""
        self._closing = False
        self._lock = threading.Lock()
        self._backlog: collections.deque[list[Any]] = collections.deque()  # [view, frames]
        self.waiting = 0
        """Frames taken in and not yet in the pipe."""
        self._thread = threading.Thread(target=self._pump, args=(subscriber.handler,),
                                        name="recorder-inbox", daemon=True)  # fmt: skip
        self._thread.start()

    def __enter__(self) -> PipeInbox:
        return self

    def __exit__(self, *exc: object) -> None:
        pass  # the thread ends with the subscriber: see join()

    def join(self, timeout: float) -> bool:
        """Wait for the thread (after the subscriber went); False if it is still there."""
        self._closing = True
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _pump(self, fifo: Any) -> None:
        clock, more, head = time.time_ns, fifo.try_recv, HEAD.pack
        names: dict[str, bytes] = {}
        try:
            while True:
                sample = fifo.recv()  # lets go of the interpreter while it waits
                buf, n = bytearray(), 0
                while sample is not None:
                    now = clock()
                    key = str(sample.key_expr)
                    kb = names.get(key)
                    if kb is None:
                        kb = key.encode()
                        if len(names) < self._KEYS_MAX:
                            names[key] = kb
                    ts = sample.timestamp
                    pub = ts.get_time_as_ntp64().as_nanos() if ts is not None else now
                    data = sample.payload.to_bytes()
                    del sample  # its receive buffer goes back to Zenoh now
                    buf += head(now, pub, len(kb), len(data))
                    buf += kb
                    buf += data
                    n += 1
                    if len(buf) >= self._SEND_MAX:
                        self._send(buf, n)
                        buf, n = bytearray(), 0
                    sample = more()
                if n:
                    self._send(buf, n)
        except Exception:  # zenoh.ZError: channel closed, the subscriber was undeclared
            return

    def _send(self, buf: bytearray, n: int) -> None:
        self.taken += n
        if self.broken:
            self.lost += n
            return
        with self._lock:
            self._backlog.append([memoryview(buf), n])
            self.waiting += n
            self._flush()
            if self.waiting <= self.capacity or self.broken:
                return
            self.full += 1
            note = json.dumps({"full": time.time_ns()}).encode()
            self._backlog.append([memoryview(HEAD.pack(0, 0, 0, len(note)) + note), 0])
        t0 = time.time_ns()
        while not self.broken and not self._closing:
            select.select([], [self.fd], [], 0.2)
            with self._lock:
                self._flush()
                if self.waiting <= self.capacity:
                    break
        self.blocked_ns += time.time_ns() - t0

    def flush(self) -> None:
        """Write on what waits, as far as the pipe has room (never waits)."""
        if self.waiting and not self.broken:
            with self._lock:
                self._flush()

    def _flush(self) -> None:
        """With the lock: write the backlog's head on until the pipe is full."""
        backlog = self._backlog
        try:
            while backlog:
                entry = backlog[0]
                entry[0] = entry[0][os.write(self.fd, entry[0]):]
                if entry[0]:
                    return  # the pipe took part of it: it is full
                backlog.popleft()
                self.waiting -= entry[1]
        except BlockingIOError:
            return
        except OSError as exc:  # a broken pipe: the writer is gone
            self.broken = str(exc) or type(exc).__name__
            self.lost += self.waiting
            backlog.clear()
            self.waiting = 0

    def take_backlog(self) -> bytes:
        """What still waits, as one block of frames (once the thread has ended)."""
        with self._lock:
            out = b"".join(bytes(view) for view, _ in self._backlog)
            self._backlog.clear()
            self.waiting = 0
        return out


class Inlet:
    """The receiving process's loop, on its main thread (so signals are seen); see the module.

    Parameters
    ----------
    session : zenoh.Session
        The recorder's session.
    cfg : gridswarm.recording.recorder.RecorderConfig
        What to record.
    writer : WriterProcess
        The writer, its MCAP open.
    stop : threading.Event
        Set by a signal.
    startup : dict
        Wall times (ns) of the start-up steps; ``subscribed`` and ``ready`` are added here.
    realtime : bool
        A realtime run: the receiving threads get ``SCHED_FIFO`` (as the plant and agents).
    """

    def __init__(self, session: Any, cfg: Any, writer: WriterProcess, stop: threading.Event,
                 startup: dict[str, int], realtime: bool = False) -> None:  # fmt: skip
        self.session, self.cfg, self.writer, self.stop = session, cfg, writer, stop
        self.startup = startup
        self.realtime = realtime
        self.ident = "main" if not cfg.segment else f"segment{cfg.segment}"
        self.stopped_by = ""
        self.stats_from: set[keys.Member] = set()
        self.stats_missing: list[str] = []
        self.router_lost: list[float] = []
        self._acks: dict[keys.Member, Any] = {}
        self._unlinked_since: float | None = None
        self._next_router_check = 0.0
        self._closed_links = _ClosedLinks()
        self._closed_seen = 0
        self._last_rx = 0.0
        self._sent_seen = 0
        self.inbox: PipeInbox | None = None
        self.on_stop: Callable[[], object] | None = None
        """Called once the recording is told to stop (the Rerun SDK's import starts there)."""
        writer.on_message = self._feedback

    def _feedback(self, msg: dict[str, Any]) -> None:
        if "stop" in msg and not self.stopped_by:
            self.stopped_by = "stop command"
        elif "stats" in msg:
            role, ident = msg["stats"]
            self._recorded(keys.Member(str(role), str(ident)))

    def run(self) -> dict[str, Any]:
        """Record until stopped; the writer's counters with how it ended, or, if the writer was
        lost, what is known (``stopped_by`` ``writer lost``)."""
        import zenoh

        from bus.liveliness import AliveWatcher, declare_alive

        cfg = self.cfg
        try:
            with (
                self.session.declare_subscriber(
                    keys.all(cfg.run), zenoh.handlers.FifoChannel(FIFO_SAMPLES)
                ) as subscriber,
                _stamp(self.startup, "subscribed"),
                PipeInbox(subscriber, self.writer.data_fd, cfg.capacity) as inbox,
                AliveWatcher(self.session, keys.alive_all(cfg.run)) as watcher,
                declare_alive(self.session, keys.alive(cfg.run, "recorder", self.ident)),
                self._closed_links.watching(self.session),
            ):
                self.inbox = inbox
                self.startup["ready"] = time.time_ns()
                log.info("recording %s to %s", keys.all(cfg.run), cfg.mcap_path)
                if self.realtime:
                    _prioritise(True, 0)
                self._wait(until=self._stop_requested)
                if self.on_stop is not None:
                    self.on_stop()
                if self.stopped_by == "stop command":
                    self._wait(until=self._others(watcher))
                self._drain()
            if not inbox.join(_JOIN_S):
                log.warning("the recorder's receiving thread did not end within %g s", _JOIN_S)
            return self._finish(inbox)
        finally:
            for token in self._acks.values():
                token.undeclare()

    def _finish(self, inbox: PipeInbox) -> dict[str, Any]:
        """Tell the writer how it ended; its counters (or what is known, if it is lost)."""
        writer = self.writer
        end = {"stopped_by": self.stopped_by or "end", "stats_missing": self.stats_missing,
               "router_lost": self.router_lost, "startup": self.startup,
               "blocked_s": inbox.blocked_ns / 1e9}  # fmt: skip
        result = None
        backlog = inbox.take_backlog()
        if writer.alive() and writer.send_end(json.loads(json.dumps(end)), _END_S, backlog):
            result = writer.wait_result()
        if result is None:
            self.stopped_by = "writer lost"
            log.error("the recorder's writer process was lost (exit code %s; %d messages "
                      "received after it went): run.mcap holds what it had written "
                      "(gridswarm recover %s)", writer.proc.poll(), inbox.lost,
                      self.cfg.mcap_path)  # fmt: skip
            result = {"messages": writer.done}
        return {**result, "stopped_by": self.stopped_by or "end",
                "stats_missing": list(self.stats_missing)}

    def _wait(self, *, until: Callable[[], bool]) -> None:
        """Read the writer's feedback until ``until()`` (or the router, or the writer, is lost)."""
        while True:
            self._poll()
            sent = self.inbox.taken if self.inbox is not None else 0
            if sent != self._sent_seen:
                self._sent_seen, self._last_rx = sent, time.monotonic()
            if until():
                return
            if not self.writer.alive() or (self.inbox is not None and self.inbox.broken):
                self.stopped_by = "writer lost"
                log.error("the recorder's writer process ended (exit code %s) while "
                          "recording", self.writer.proc.poll())  # fmt: skip
                return
            if self._router_lost():
                return

    def _poll(self, timeout: float | None = None) -> None:
        """Read the writer's feedback; write on what waits for room in the pipe."""
        inbox = self.inbox
        timeout = _POLL_S if timeout is None else timeout
        waiting = inbox is not None and inbox.waiting > 0
        self.writer.poll(min(timeout, _FLUSH_S) if waiting else timeout)
        if inbox is not None:
            inbox.flush()

    def _stop_requested(self) -> bool:
        if self.stop.is_set() and not self.stopped_by:
            self.stopped_by = "signal"
        return bool(self.stopped_by)

    def _catching_up(self) -> bool:
        taken = self.inbox.taken if self.inbox is not None else 0
        return self.writer.behind or self.writer.done < taken

    def _others(self, watcher: Any) -> Callable[[], bool]:
        """A predicate for after the stop command: True once no process but the launcher and
        recorders is alive and the final Stats of every member seen are written; or, for Stats
        still owed then, :data:`_STATS_GRACE_S` after the writer was first seen caught up (a
        process that was killed publishes none); or ``linger_s`` after the stop, extended while
        the writer is still catching up or a member is still there (up to :data:`_LINGER_MAX`
        times ``linger_s``).

        No wall-clock judgment decides that a member's Stats will not come while that member
        is alive: it holds its token until the Stats is confirmed (:func:`keys.recorded`)."""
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
            catching_up = self._catching_up()
            if not catching_up:
                idle_since.append(now)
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

    def _drain(self) -> None:
        """Go on receiving until no sample came and the writer took nothing for ``quiet_s``,
        ``linger_s`` at most in all (extended while the writer is catching up, up to
        :data:`_LINGER_MAX` times): a receiving side held up by a writer that is behind is not
        quiet, and what it has not taken in when the subscriber goes is lost."""
        t0 = time.monotonic()
        seen = (-1, -1)
        quiet_until = t0

        def hard_end() -> float:
            linger = self.cfg.linger_s * (_LINGER_MAX if self._catching_up() else 1)
            return t0 + max(linger, self.cfg.quiet_s)

        while (now := time.monotonic()) < min(quiet_until, hard_end()) and self.writer.alive():
            self._poll(min(_POLL_S, max(quiet_until - now, 0.0)))
            state = (self.inbox.taken if self.inbox is not None else 0, self.writer.done)
            if state != seen or (self.inbox is not None and self.inbox.waiting):
                seen, quiet_until = state, time.monotonic() + self.cfg.quiet_s

    def _router_lost(self) -> bool:
        """True once the session has had no router for ``linger_s`` (checked every
        :data:`_ROUTER_CHECK_S`): the recording then ends, and says why.

        A router closes the session of a receiver that holds up a blocking message for longer
        than its ``congestion_control/block/wait_before_close`` (5 s by default): a recorder
        starved of CPU for that long lost its router, and with it every message after, the stop
        command included, and would wait for that stop for ever."""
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

    def _recorded(self, member: keys.Member) -> None:
        """A member's final Stats is written: say so with a token it waits for."""
        self.stats_from.add(member)
        if member not in self._acks:
            try:
                self._acks[member] = self.session.liveliness().declare_token(
                    keys.recorded(self.cfg.run, member.role, member.id))
            except Exception as exc:  # a closed session, a refusal: the member times out
                log.info("could not confirm %s's final counters: %s", member, exc)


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


@contextlib.contextmanager
def _stamp(times: dict[str, int], name: str) -> Iterator[None]:
    """Note the wall time (ns) as ``times[name]``, inside a ``with`` list."""
    times[name] = time.time_ns()
    yield


_POLL_S = 0.05
"""Longest wait for the writer's feedback before the flags and the clock are looked at [s]."""
_FLUSH_S = 0.005
"""While messages wait for room in the pipe, how often the main thread writes them on [s]."""
_JOIN_S = 10.0
"""Longest wait for the receiving thread once the subscriber has gone [s]."""
_END_S = 30.0
"""Longest wait to hand the writer the last record (a writer whose pipe stays full) [s]."""
_STATS_GRACE_S = 2.0
"""After the others have gone and the writer has caught up, how long to wait for Stats still
owed by one of them [s] (a member waits for its Stats to be confirmed before it goes)."""
_LINGER_MAX = 3
"""After a stop, how many times ``linger_s`` the recorder waits while it is catching up."""
_ROUTER_CHECK_S = 1.0
"""How often the recorder checks that its session still has its router [s]."""
