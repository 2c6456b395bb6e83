"""A ``.rrd`` written by a process of its own, started early: the Rerun SDK's import (the
largest part of a short command's fixed cost) runs beside the command's own work.

``gridswarm simulate`` starts a :class:`RrdAside` as its first act. The child imports the SDK and
the writer (:func:`gridswarm.recording.rrd.writer.preload`) while the parent loads the scenario;
told the file, the run and its graph (:meth:`RrdAside.open`) it opens the file's stream (the
layout, the graph's first drawing) while the parent simulates; then it takes one
:class:`gridswarm.recording.rrd.series.RrdInput` (:meth:`RrdAside.send`: a pickle on its stdin,
from a thread of the parent, so the parent never waits on the pipe), writes it as
:func:`gridswarm.recording.rrd.writer.write_rrd` would (to ``<path>.part``, renamed when whole)
and answers with one JSON line on its stdout::

    parent:  start - load scenario - open(path, run) - simulate - send(data) - report - result()
    child:   start - import rerun, the writer --- open the stream --- write, rename - answer

A failure of the child is the parent's, of the same kind: an :class:`OSError` (a full
or read-only disk: its number, text and file), a :class:`gridswarm.exceptions.RecordingError`, or
for anything else (a bug) a :class:`RuntimeError` carrying the child's traceback. A child that gets
no data (the parent failed, or was interrupted, before it had any) ends at the end of its stdin
without writing anything; :meth:`RrdAside.close` ends it by its handle and removes what a write
it never answered left (the ``.part``, or the file). The child runs in a session of its own (a
Ctrl-C at the terminal reaches the parent alone, which ends it) and stops when its parent's pipe
closes, so it never outlives the command by more than the write it was given.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import pickle
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO, NamedTuple

from gridswarm.exceptions import RecordingError

if TYPE_CHECKING:
    from gridswarm.recording.rrd.series import RrdInput

__all__ = ["ANSWER_S", "RrdAside", "main"]

log = logging.getLogger(__name__)

ANSWER_S = 600.0
"""Longest wait for the child's answer once it has its data (its import and the write, on a
machine loaded to its limits); past it the child is ended and the write fails, saying so."""

_END_S = 5.0  # a child asked to end (SIGTERM) that has not within this is killed


class RrdAside:
    """The child process that writes one ``.rrd`` (see the module's docstring).

    Use it as a context manager; leaving the block ends the child if it still runs.

    Parameters
    ----------
    level : int
        The parent's logging level, for the child's own log records (to the same stderr).
    """

    def __init__(self, level: int = logging.WARNING) -> None:
        env = {**os.environ, "GRIDSWARM_LOG_LEVEL": str(level)}
        self._proc: subprocess.Popen[bytes] | None = subprocess.Popen(
            [sys.executable, "-m", "gridswarm.recording.rrd.aside"], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, env=env, start_new_session=True)  # fmt: skip
        self._feeder: threading.Thread | None = None
        self._path: Path | None = None
        self._done = False

    def __enter__(self) -> RrdAside:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self, run: str, path: str | os.PathLike[str], *, viewer: str | None = None,
             edges: Iterable[tuple[int, int]] = (), pins: Iterable[int] = ()) -> None:
        """Have the child open the recording of ``run`` at ``path`` (overwritten: a fresh run's
        folder) and, with ``viewer``, a viewer's stream (as
        :func:`gridswarm.recording.rrd.writer.write_rrd`), with the graph ``edges`` (``(j, i)``:
        DG j sends to DG i) and the pinned DGs; returns at once."""
        proc = self._proc
        if proc is None or proc.stdin is None or self._path is not None:
            raise RuntimeError("RrdAside.open: the child is gone or was opened already")
        self._path = Path(path)
        head = _Head(run, str(self._path), viewer, tuple((int(j), int(i)) for j, i in edges),
                     tuple(int(x) for x in pins))  # fmt: skip
        with contextlib.suppress(BrokenPipeError):  # a few hundred bytes: the pipe takes them
            proc.stdin.write(pickle.dumps(head, protocol=pickle.HIGHEST_PROTOCOL))
            proc.stdin.flush()

    def send(self, data: RrdInput) -> None:
        """Hand the child what to write (its ``edges`` and ``pins`` those given to
        :meth:`open`); returns at once."""
        proc = self._proc
        if proc is None or proc.stdin is None or self._path is None or self._feeder is not None:
            raise RuntimeError("RrdAside.send: not opened, the child gone, or sent already")
        blob = pickle.dumps(data, protocol=pickle.HIGHEST_PROTOCOL)
        stdin = proc.stdin

        def feed() -> None:
            try:
                with stdin:
                    stdin.write(blob)
            except (BrokenPipeError, ValueError):  # the child ended: its exit code says why
                pass

        self._feeder = threading.Thread(target=feed, name="rrd-aside-feed", daemon=True)
        self._feeder.start()

    def result(self, timeout: float = ANSWER_S) -> Path:
        """Wait for the child's answer (at most ``timeout`` s); the file it wrote, or its error
        raised here."""
        proc = self._proc
        if proc is None or self._feeder is None or self._path is None:
            raise RuntimeError("RrdAside.result: nothing was sent")
        deadline = time.monotonic() + timeout
        self._feeder.join(timeout)
        proc.stdin = None  # closed by the feeder (communicate would flush it)
        try:
            out, _ = proc.communicate(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            self.close()
            raise RecordingError(f"{self._path}: the .rrd writer gave no answer in {timeout:g} s"
                                 " (ended)") from None  # fmt: skip
        self._proc = None
        self._done = True
        return _answer(out, proc.returncode, self._path)

    def close(self) -> None:
        """End the child by its handle if it still runs, and remove the ``.part`` of a write it
        did not finish (idempotent)."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        with contextlib.suppress(OSError, ValueError):
            if proc.stdin is not None and self._feeder is None:
                proc.stdin.close()  # no data: the child ends by itself at the end of its stdin
        proc.terminate()
        try:
            proc.wait(_END_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        for stream in (proc.stdin, proc.stdout):
            with contextlib.suppress(OSError, ValueError):
                if stream is not None:
                    stream.close()
        if self._path is not None and not self._done:  # sent, never answered: not a run's file
            self._path.with_name(self._path.name + ".part").unlink(missing_ok=True)
            self._path.unlink(missing_ok=True)


def _answer(out: bytes, code: int, path: Path) -> Path:
    """The child's answer turned back into the file written or the error raised."""
    try:
        reply = json.loads(out.decode().strip().splitlines()[-1])
    except (ValueError, IndexError, UnicodeDecodeError):
        raise RuntimeError(f"{path}: the .rrd writer ended with code {code} and no answer "
                           "(its error is above)") from None  # fmt: skip
    if "written" in reply:
        return Path(reply["written"])
    if "errno" in reply:
        raise OSError(reply["errno"], reply["strerror"], reply["filename"])
    if "recording" in reply:
        raise RecordingError(reply["recording"])
    raise RuntimeError(f"{path}: the .rrd writer failed:\n{reply.get('bug', reply)}")


class _Head(NamedTuple):
    """What the child opens the stream with (:meth:`RrdAside.open`)."""

    run: str
    path: str
    viewer: str | None
    edges: tuple[tuple[int, int], ...]
    pins: tuple[int, ...]


class _NoData(Exception):
    """The parent's pipe ended before the data came: nothing is written."""


def _serve(head: _Head, stdin: BinaryIO) -> dict | None:
    """Open the stream ``head`` names, write the data read from ``stdin`` into it; the answer
    to send back (None: the parent sent no data, and the ``.part`` is gone again)."""
    from gridswarm.recording.rrd.series import RrdInput
    from gridswarm.recording.rrd.writer import RrdStream

    try:
        with RrdStream(head.run, head.path, viewer=head.viewer, edges=head.edges, pins=head.pins,
                       force=True) as stream:  # fmt: skip
            data = _read(stdin)
            if data is None:
                raise _NoData
            if not isinstance(data, RrdInput):
                raise TypeError(f"expected the run's RrdInput, got {type(data).__name__}")
            if (data.run, data.edges, data.pins) != (head.run, head.edges, head.pins):
                raise RuntimeError(f"the data of {data.run!r} is not what was opened: "
                                   f"{(head.run, head.edges, head.pins)}")  # fmt: skip
            stream.push(data)
            stream.finish(data)
        return {"written": str(stream.path)}
    except _NoData:
        return None
    except OSError as exc:
        return {"errno": exc.errno, "strerror": exc.strerror, "filename": exc.filename}
    except RecordingError as exc:
        return {"recording": str(exc)}
    except Exception:  # a bug: the parent raises it with this traceback
        return {"bug": traceback.format_exc()}


def main() -> int:
    """The child: import the writer, read one request from stdin, write, answer on stdout.

    An import that fails is answered as the failure of the write (after the request, so that a
    parent that sends nothing is not bothered by it).
    """
    level = os.environ.get("GRIDSWARM_LOG_LEVEL", "")
    logging.basicConfig(level=int(level) if level.isdigit() else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")  # fmt: skip
    failed: dict | None = None
    try:
        from gridswarm.recording.rrd.writer import preload

        preload()
    except Exception:
        failed = {"bug": traceback.format_exc()}
    stdin = sys.stdin.buffer
    head = _read(stdin)
    if head is None:
        return 0  # the parent had nothing to write
    if not isinstance(head, _Head):
        raise TypeError(f"expected what to open, got {type(head).__name__}")
    reply = failed if failed is not None else _serve(head, stdin)
    if reply is not None:
        sys.stdout.write(json.dumps(reply) + "\n")
        sys.stdout.flush()
    return 0


def _read(stdin: BinaryIO) -> object:
    """The next object the parent pickled onto ``stdin``; None at its end."""
    try:
        return pickle.load(stdin)  # our own parent's, over our own pipe
    except EOFError:
        return None


if __name__ == "__main__":  # the module under its own name, whose classes the parent pickles
    from gridswarm.recording.rrd.aside import main as _main

    raise SystemExit(_main())
