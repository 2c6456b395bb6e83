"""The recorder's writer in a process of its own, fed through a pipe by the receiving process.

The receiving process (``gridswarm recorder``, :mod:`gridswarm.recording.inlet`) takes every
sample, stamps it and passes its bytes on; this process (the writer, started by it and ended by
its handle) writes them to the MCAP, checks them, counts gaps and lag, feeds a live viewer and
says when it falls behind (:class:`gridswarm.recording.receiver.RecordLoop`). Two interpreters,
so the one that stamps never waits for the one that writes: with both in one process the writer
(niced, on a loaded machine) was descheduled while it held the interpreter, and the stamps
waited for it (``bench/lag.py``).

The data pipe carries, after one initial record (the pickled configuration, metadata and
attachments), frames of :data:`HEAD` (receive ns, publish ns, key length, payload length)
followed by the key and the payload; a frame with an empty key is a control record (JSON), the
last one says how the recording ended (``stopped_by``, ``stats_missing`` ...). The feedback pipe
carries length-prefixed JSON the other way: ``opened``, ``done`` (items written, whether behind),
``stop`` (the stop command was written), ``stats`` (a member's final Stats was written: the
receiving side confirms it with a token), ``log`` (the writer's log records, logged again by the
receiving side, so they reach its log and the bus), ``result`` (the counters, at the end).

Ends: the receiving side closes the data pipe after its last frame; the writer writes what it
still holds, finishes the MCAP and sends its result. A receiving process that dies closes the
pipe as well (the kernel does): the writer finishes the file the same way (``stopped_by``
``receiver lost``), so it never outlives its parent by more than its backlog. A writer that
dies is seen at once by the receiving side (the pipe breaks, its feedback ends); what it had
written is in the file, flushed every ``flush_s`` (``gridswarm recover``). SIGINT is ignored
here (a Ctrl-C reaches the receiving process, which ends this one in order); SIGTERM ends the
recording at once, the file finished.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from gridswarm.exceptions import RecordingError
from gridswarm.recording.mcap.writer import RunMetadata
from gridswarm.recording.receiver import HEAD, RecordLoop

__all__ = ["HEAD", "Feedback", "WriterProcess", "child", "read_feedback"]

log = logging.getLogger("gridswarm.recording.recorder")

_LEN = struct.Struct("<I")
PIPE_BYTES = 1 << 20
"""Asked-for size of the data pipe's kernel buffer (Linux caps it at ``pipe-max-size``)."""
_OPEN_S = 120.0
"""Longest wait for the writer to have started and opened the MCAP [s] (a loaded machine)."""
_FINISH_S = 120.0
"""Longest wait, once the data pipe is closed, for the writer to write what it holds and finish
the MCAP [s]; then it is ended (the file is recoverable)."""
_SWITCH_S = 2e-4
"""The writer process's thread switch interval [s] (the receiving process has the same)."""
_EXIT_S = 10.0
"""Longest wait for the writer process to exit after its result [s]."""


class Feedback:
    """The writer's side of the feedback pipe: length-prefixed JSON, one lock for all threads."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._lock = threading.Lock()

    def send(self, doc: dict[str, Any]) -> None:
        data = json.dumps(doc).encode()
        # a receiving side that is gone: the file is finished all the same
        with self._lock, contextlib.suppress(OSError):
            _write_all(self.fd, _LEN.pack(len(data)) + data)


class _FeedbackLog(logging.Handler):
    """The writer's log records, sent to the receiving process, which logs them again."""

    def __init__(self, feedback: Feedback) -> None:
        super().__init__()
        self.feedback = feedback

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = record.getMessage()
        except Exception:  # a bad format: say what there is
            text = str(record.msg)
        self.feedback.send({"log": [record.levelno, record.name, text]})


def read_feedback(buf: bytearray, chunk: bytes) -> list[dict[str, Any]]:
    """Append ``chunk`` to ``buf`` and take every whole message out of it.

    >>> b = bytearray()
    >>> read_feedback(b, _LEN.pack(9) + b'{"a": 1}x'[:8])
    []
    >>> read_feedback(b, b"}")
    [{'a': 1}]
    """
    buf += chunk
    out, pos = [], 0
    while len(buf) - pos >= _LEN.size:
        (n,) = _LEN.unpack_from(buf, pos)
        if len(buf) - pos - _LEN.size < n:
            break
        out.append(json.loads(bytes(buf[pos + _LEN.size:pos + _LEN.size + n])))
        pos += _LEN.size + n
    del buf[:pos]
    return out


class WriterProcess:
    """The receiving side's handle on the writer process; a context manager that ends it.

    Started at once (its imports overlap the session's start); :meth:`open` hands it what to
    write and waits until the MCAP is open; :meth:`poll` reads its feedback; :meth:`finish`
    closes the data pipe and waits for its result. Leaving the ``with`` block ends the process
    by its handle whatever happened (terminate, then kill, each wait bounded).
    """

    def __init__(self, on_message: Callable[[dict[str, Any]], None]) -> None:
        self.on_message = on_message
        data_r, self.data_fd = os.pipe()
        fb_r, fb_w = os.pipe()
        with contextlib.suppress(OSError):
            fcntl.fcntl(self.data_fd, 1031, PIPE_BYTES)  # F_SETPIPE_SZ
        self.done = 0
        """Items the writer has taken so far (its ``done`` feedback)."""
        self.behind = False
        self.result: dict[str, Any] | None = None
        self.error = ""
        self.ended = False  # its feedback pipe closed: it has exited (or is about to)
        self._buf = bytearray()
        argv = [sys.executable, "-m", "gridswarm.recording.writer_process", str(data_r), str(fb_w)]
        try:
            self.proc = subprocess.Popen(argv, pass_fds=(data_r, fb_w), stdin=subprocess.DEVNULL,
                                         stdout=subprocess.DEVNULL)  # fmt: skip
        finally:
            os.close(data_r)
            os.close(fb_w)
        self.fb_fd = fb_r

    def __enter__(self) -> WriterProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self._close_data()
        self.stop(_EXIT_S)
        with contextlib.suppress(OSError):
            os.close(self.fb_fd)

    def open(self, init: dict[str, Any]) -> None:
        """Send the configuration; return once the MCAP is open (RecordingError if it is not)."""
        blob = pickle.dumps(init)
        _write_all(self.data_fd, _LEN.pack(len(blob)) + blob)
        os.set_blocking(self.data_fd, False)
        deadline = time.monotonic() + _OPEN_S
        while "opened" not in init and not self.ended and time.monotonic() < deadline:
            for msg in self.poll(0.5, keep=True):
                if "opened" in msg:
                    init["opened"] = msg["opened"]
        if self.error:
            raise RecordingError(self.error)
        if "opened" not in init:
            why = "ended" if self.ended else f"did not open the MCAP within {_OPEN_S:g} s"
            raise RecordingError(f"the recorder's writer process {why} "
                                 f"(exit code {self.proc.poll()})")  # fmt: skip

    def poll(self, timeout: float, *, keep: bool = False) -> list[dict[str, Any]]:
        """Read the writer's feedback for up to ``timeout`` s; handle it (and, with ``keep``,
        also return it)."""
        if self.ended:
            return []
        ready, _, _ = select.select([self.fb_fd], [], [], timeout)
        if not ready:
            return []
        try:
            chunk = os.read(self.fb_fd, 1 << 16)
        except OSError:
            chunk = b""
        if not chunk:
            self.ended = True
            return []
        msgs = read_feedback(self._buf, chunk)
        for msg in msgs:
            self._handle(msg)
        return msgs if keep else []

    def _handle(self, msg: dict[str, Any]) -> None:
        if "done" in msg:
            self.done, self.behind = int(msg["done"]), bool(msg.get("behind"))
        elif "log" in msg:
            level, name, text = msg["log"]
            logging.getLogger(str(name)).log(int(level), "%s", text)
        elif "result" in msg:
            self.result = msg["result"]
        elif "error" in msg:
            self.error = str(msg["error"])
        self.on_message(msg)

    def alive(self) -> bool:
        """False once the writer has gone (its feedback ended, or the process exited)."""
        return not self.ended and self.proc.poll() is None

    def send_end(self, doc: dict[str, Any], timeout: float, before: bytes = b"") -> bool:
        """Send ``before`` (frames that still waited) and the last control record, and close
        the data pipe; False if it could not all be sent within ``timeout`` s (a writer gone or
        stuck). Feedback is read meanwhile."""
        data = json.dumps(doc).encode()
        view = memoryview(before + HEAD.pack(0, 0, 0, len(data)) + data)
        deadline = time.monotonic() + timeout
        try:
            while view and time.monotonic() < deadline and self.alive():
                r, w, _ = select.select([self.fb_fd], [self.data_fd], [], 0.2)
                if r:
                    self.poll(0)
                if w:
                    with contextlib.suppress(BlockingIOError):
                        view = view[os.write(self.data_fd, view):]
        except OSError:  # a broken pipe: the writer is gone
            pass
        self._close_data()
        return not view

    def wait_result(self, timeout: float = _FINISH_S) -> dict[str, Any] | None:
        """Read feedback until the writer's result (or its end, or ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        while self.result is None and not self.ended and time.monotonic() < deadline:
            self.poll(min(0.5, max(deadline - time.monotonic(), 0.0)))
        if self.result is None and not self.ended:
            log.error("the recorder's writer did not finish within %g s: ended (run.mcap "
                      "holds what it had written; gridswarm recover reads it)", timeout)
        return self.result

    def stop(self, timeout: float) -> int | None:
        """Wait up to ``timeout`` s for the writer to exit, then end it by its handle."""
        for end in (None, self.proc.terminate, self.proc.kill):
            if end is not None:
                end()
            try:
                return self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                continue
        return self.proc.poll()

    def _close_data(self) -> None:
        if self.data_fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self.data_fd)
            self.data_fd = -1


def _rrd_stream(cfg: Any, meta: RunMetadata) -> Any:
    """What is streamed while recording: to the viewer, if one was asked for (else nothing).

    ``run.rrd`` is not written here: the Rerun SDK keeps an index entry of every chunk a file
    sink writes until the file closes (for the file's footer), about 1.6 KB a chunk, two chunks
    a second per series when fed every half second, which grew the recorder with the run
    (57 MB over ten minutes at 200 Hz). :func:`_rrd_from_recording` writes it at the end.
    """
    from gridswarm.recording.rrd.writer import RrdStream

    return RrdStream(cfg.run, None, viewer=cfg.viewer, edges=meta.edges, pins=meta.pins,
                     every_s=_RRD_EVERY_S)  # fmt: skip


_RRD_EVERY_S = 0.5
"""How often the recorder hands its points to a live viewer [s] (bounds its memory)."""


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _read_exact(fd: int, n: int) -> bytes:
    out = bytearray()
    while len(out) < n:
        chunk = os.read(fd, n - len(out))
        if not chunk:
            raise EOFError("the receiving process closed the pipe")
        out += chunk
    return bytes(out)


def child(data_fd: int, fb_fd: int) -> int:
    """The writer process: read the configuration, open the MCAP, write until the pipe ends."""
    from gridswarm.recording.mcap.writer import McapRecording

    # the pipe's reader wakes for every write of the receiving side and waits for the
    # interpreter each time: with Python's 5 ms switch interval it fell behind a busy writer
    sys.setswitchinterval(_SWITCH_S)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the receiving process ends this one
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    feedback = Feedback(fb_fd)
    try:
        (n,) = _LEN.unpack(_read_exact(data_fd, _LEN.size))
        init = pickle.loads(_read_exact(data_fd, n))  # from our own parent, over its own pipe
    except EOFError:
        return 1
    root = logging.getLogger()
    root.handlers[:] = [_FeedbackLog(feedback)]
    root.setLevel(init["level"])
    cfg = init["cfg"]
    if cfg.rrd and cfg.viewer:
        from gridswarm.recording.rrd import writer as rrd

        rrd.preload()
    try:
        with McapRecording(cfg.mcap_path, init["meta"], attachments=init["attachments"],
                           flush_s=cfg.flush_s, force=cfg.force) as rec:  # fmt: skip
            feedback.send({"opened": time.time_ns()})
            with _rrd_stream(cfg, rec.metadata) as stream:
                loop = RecordLoop(cfg, rec, stop, stream, feedback)
                result = loop.run(data_fd)
                loop.finish_rrd()
    except (RecordingError, OSError) as exc:
        feedback.send({"error": str(exc)})
        return 2
    feedback.send({"result": result})
    return 0


if __name__ == "__main__":
    sys.exit(child(int(sys.argv[1]), int(sys.argv[2])))
