"""Rerun ``.rrd`` files of a run, written and read back: the only module of the project that
calls Rerun (what a read-back file's chunks mean is :mod:`gridswarm.recording.rrd.check`'s).

A run's ``.rrd`` is derived data (the MCAP is the record) laid out for a person to look at:

- ``voltage/dg<i>``, ``frequency/dg<i>``: each DG's d-axis output voltage v_od (V) and angular
  frequency omega (rad/s), with the references and the relay limits as reference lines under
  ``voltage/limits`` and ``frequency/limits`` (0.88-1.1 p.u. of 380 V; 295.3-317.3 rad/s);
- ``power/P/dg<i>``, ``power/Q/dg<i>``: filtered active and reactive power (W, var);
- ``setpoint/V_n/dg<i>``, ``setpoint/omega_n/dg<i>``: the secondary control's droop set points;
- ``graph/nodes``, ``graph/links``, ``graph/cut``: the communication graph drawn in 2D (an arrow
  j -> i when DG j sends to DG i, in DG j's colour), pinned DGs drawn larger, redrawn whenever a
  link is cut or restored (a cut link is a grey dashed line) or a DG trips (grey, with its links);
- ``events``: the run's events (load steps, cuts, restores, trips, restarts ...) in time order,
  each once;
- ``logs/<role>/<id>``: every process's log records (:class:`bus.messages.Log`), on
  ``wall_time`` when the recorder received them and on ``sim_time`` at the plant's simulated
  time of that moment (the last state received before).

What is drawn is gathered by :mod:`gridswarm.recording.rrd.series` and how it looks (one colour per
DG, the relay limits in red, grey for out of service, the graph's drawing, the event log's order) is
decided by :mod:`gridswarm.recording.rrd.layout`; this module sends it (and is the only one that
calls the Rerun SDK). A DG's series end where it trips (the plant's zeros after a trip are not
drawn).

Series are logged in batches with ``send_columns`` on two timelines: ``sim_time`` (simulated
seconds since islanding) and ``wall_time`` (when it happened, for data that has a real wall
time: a message's receive time; never start + sim_time). The reference lines and relay limits
are on ``sim_time`` only. A blueprint stored in the file opens it laid out, on ``sim_time``:
voltage and frequency, P and Q, V_n and omega_n in separate views, the graph and the event log.

Files are written by an :class:`RrdStream`, fed batches of points: :func:`rrd_from_mcap`
writes a run's file from its MCAP in batches (the recorder, when its recording ends, and after
a failover), and the recorder drains an :class:`gridswarm.recording.rrd.series.RrdCollector` into
one fed to a live viewer as messages arrive, so neither holds a whole run in memory.
:func:`write_rrd` writes one in-memory :class:`gridswarm.recording.rrd.series.RrdInput` (``gridswarm
simulate``: :func:`write_simulation`).
:func:`gridswarm.recording.rrd.check.verify_rrd` checks a file and
:func:`gridswarm.recording.rrd.check.repair_rrd` salvages a truncated one.

Examples
--------
>>> import tempfile, pathlib
>>> import numpy as np
>>> from gridswarm.recording.rrd.check import verify_rrd
>>> from gridswarm.recording.rrd.series import RrdInput
>>> data = RrdInput.from_arrays("demo", np.arange(3) * 1e-3, v_od=np.full((3, 2), 380.0),
...     omega=np.full((3, 2), 314.16), p=np.zeros((3, 2)), q=np.zeros((3, 2)),
...     edges=((1, 2), (2, 1)), pins=(1,))
>>> with tempfile.TemporaryDirectory() as tmp:
...     path = write_rrd(data, pathlib.Path(tmp) / "demo.rrd")
...     verify_rrd(path)  # opens as a Rerun recording: no error (gridswarm.recording.rrd.check)
"""

from __future__ import annotations

import contextlib
import errno
import importlib.abc
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gridswarm.exceptions import RecordingError
from gridswarm.files import disk_trouble, distinct_output, write_failure

# Rerun's file writer logs its own failure (a full disk) to stderr, in two or three lines, before
# it reaches us: we raise it as one line naming the file and the cause, so those stay quiet
# (read once, when Rerun is first imported; a RUST_LOG of the user's own is kept)
os.environ.setdefault("RUST_LOG", "warn,re_log_encoding=off,re_sdk::recording_stream=off,"
                                  "re_sdk::log_sink=off")
from gridswarm.recording.rrd.layout import (
    OFF_COLOR,
    RGB,
    color,
    event_log,
    graph_frames,
    reference_lines,
)
from gridswarm.recording.rrd.series import LogLine, RrdCollector, RrdInput, simulation_input

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb
    from rerun.sinks import LogSinkLike

    from gridswarm.experiment.engine import SimResult
    from gridswarm.experiment.scenario import Experiment

__all__ = [
    "APPLICATION_ID",
    "TIMELINE",
    "RrdStream",
    "blueprint",
    "has_display",
    "preload",
    "read_chunks",
    "rewrite_chunks",
    "rrd_from_mcap",
    "write_rrd",
    "write_simulation",
]

log = logging.getLogger(__name__)

APPLICATION_ID = "gridswarm"
"""Rerun application id of every file written here (the recording id is the run id)."""
TIMELINE = "sim_time"
"""The timeline a file opens on (simulated time since islanding); the other is ``wall_time``."""


def write_rrd(
    data: RrdInput, path: str | os.PathLike[str], *, force: bool = False, viewer: str | None = None
) -> Path:
    """Write ``data`` as a laid-out Rerun recording to ``path`` (and optionally to a viewer).

    Parameters
    ----------
    data : RrdInput
        What to draw.
    path : path-like
        The ``.rrd`` to write; its folder is created.
    force : bool
        Overwrite an existing file (otherwise :class:`~gridswarm.exceptions.RecordingError`).
    viewer : str or None
        Also stream to a Rerun viewer: ``"spawn"`` starts a local one (only where a display
        exists, else a warning and file only), anything else is a viewer address
        (``HOST:PORT`` or a ``rerun+http://.../proxy`` URL).

    Returns
    -------
    pathlib.Path
        The file written.
    """
    with RrdStream(data.run, path, viewer=viewer, edges=data.edges, pins=data.pins,
                   force=force) as stream:  # fmt: skip
        stream.push(data)
        stream.finish(data)
    assert stream.path is not None
    return stream.path


def rrd_from_mcap(
    mcap: str | os.PathLike[str], path: str | os.PathLike[str], *, force: bool = False,
    batch: int = 20_000,
) -> Path:
    """Rebuild the ``.rrd`` of a run from its MCAP alone, ``batch`` messages at a time.

    Memory stays bounded by the batch, whatever the length of the run.
    """
    from gridswarm.recording.mcap.reader import iter_messages, read_metadata

    distinct_output(path, mcap)  # never over the recording it is made from
    meta = read_metadata(mcap)
    collector = RrdCollector()
    with RrdStream(meta.run, path, edges=meta.edges, pins=meta.pins, force=force) as stream:
        kinds = ("state", "setpoint", "event", "log")
        for n, rec in enumerate(iter_messages(mcap, kinds=kinds), 1):
            collector.feed(rec.log_time, rec.msg)
            if n % batch == 0:
                stream.push(collector.drain(meta))
        stream.push(collector.drain(meta))
        stream.finish(collector.drain(meta))
    assert stream.path is not None
    return stream.path


def blueprint() -> rrb.Blueprint:
    """The layout stored in every file, opening on ``sim_time``.

    Left: voltage | frequency, P | Q, V_n | omega_n (one quantity and unit per view); right:
    the communication graph above the event log and the processes' log records.
    """
    preload()
    import rerun.blueprint as rrb

    def series(origin: str, name: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, name=name)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Horizontal(series("/voltage", "Voltage v_od (V)"),
                               series("/frequency", "Frequency omega (rad/s)")),
                rrb.Horizontal(series("/power/P", "Active power P (W)"),
                               series("/power/Q", "Reactive power Q (var)")),
                rrb.Horizontal(series("/setpoint/V_n", "Set point V_n (V)"),
                               series("/setpoint/omega_n", "Set point omega_n (rad/s)")),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(
                    origin="/graph", name="Communication graph",
                    visual_bounds=rrb.VisualBounds2D(x_range=[-280, 280], y_range=[-280, 280]),
                ),
                rrb.Tabs(rrb.TextLogView(origin="/events", name="Events"),
                         rrb.TextLogView(origin="/logs", name="Process logs")),
            ),
            column_shares=[3, 1.4],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=True,
    )  # fmt: skip


def has_display() -> bool:
    """Whether a local viewer window could open here (a display on Linux; always on macOS/Windows).

    >>> isinstance(has_display(), bool)
    True
    """
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def preload() -> None:
    """Import the Rerun SDK now (about half a second), not when a run ends and its file is due.

    The SDK hands its columns to pyarrow, and pyarrow imports pandas on its first conversion
    when pandas is installed (0.5-2.5 s; the ``grids`` extra brings it), though nothing here
    uses it. Unless pandas is imported already, pyarrow is made to decide once, in this call,
    that there is none; pandas stays importable for everyone else. Every function of this
    module that uses the SDK calls this first; a second call costs nothing.

    Examples
    --------
    >>> preload()
    >>> "rerun" in sys.modules
    True
    """
    if "rerun" in sys.modules:
        return
    if "pandas" in sys.modules:
        import rerun

        return
    hide = _NoPandas()
    sys.meta_path.insert(0, hide)
    try:
        import pyarrow as pa

        pa.array([0.0])  # pyarrow's one look for pandas, answered "none"
        import rerun  # noqa: F401
    finally:
        sys.meta_path.remove(hide)


def preload_in_background() -> threading.Thread:
    """Start :func:`preload` on a thread of its own and return it, for a process whose start
    should not wait for the import (the recorder: its ``run.rrd`` is due only at the end).

    An import that fails there fails again, with its message, where the SDK is used. The thread
    is not a daemon: the interpreter does not exit in the middle of the import.
    """
    thread = threading.Thread(target=preload, name="rerun-import")
    thread.start()
    return thread


# --------------------------------------------------------------------------------------------


HEADROOM = 1024 * 1024
"""Free space (bytes) a file sink needs before it is opened: Rerun's writer that meets a full disk
while it opens (the file's header and the blueprint) never returns, so a disk with less than
this free is refused first (``ENOSPC``, naming the file)."""

FLUSH_S = 120.0
"""Longest wait for Rerun's file writer to take what was logged. Always a finite bound: when the
writer's thread has stopped (a full disk), a flush without one never returns, one with a bound
raises at once ("File-writer thread shut down prematurely")."""

def read_chunks(path: str | os.PathLike[str]) -> int | None:
    """Read every chunk of the ``.rrd`` at ``path``: their number, or None when it holds no
    recording. Damage raises the reader's own error types (:func:`gridswarm.recording.rrd.check.
    verify_rrd` turns them into one line)."""
    preload()
    from rerun.chunk import RrdReader

    reader = RrdReader(Path(path))
    if not reader.recordings():
        return None
    return sum(1 for _ in reader.stream())


def rewrite_chunks(src: str | os.PathLike[str], tmp: str | os.PathLike[str],
                   dst: str | os.PathLike[str]) -> int | None:
    """Write the chunks of the first recording of ``src`` (a file whose footer may be missing)
    anew into ``tmp``, with a footer and the blueprint; return their number (None: no recording
    in ``src``; 0: none readable, nothing written). A write the disk refuses is the
    :class:`OSError` of ``dst`` (:func:`gridswarm.files.write_failure`)."""
    import warnings

    preload()
    import rerun as rr
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer": expected for a cut file
        reader = RrdReader(Path(src))
        stores = reader.recordings()
        if not stores:
            return None
        store = stores[0]
        chunks = list(reader.stream(store=store))
    if not chunks:
        return 0
    _check_room(Path(dst))
    rec = rr.RecordingStream(store.application_id, recording_id=store.recording_id,
                             send_properties=False)  # fmt: skip
    try:
        rec.save(str(tmp), default_blueprint=blueprint())
        rec.send_chunks(chunks)
        rec.flush(timeout_sec=FLUSH_S)
    except RuntimeError as exc:  # the file writer could not write: the disk's cause
        raise write_failure(Path(dst), str(exc)) from None
    finally:
        rec.disconnect()
    return len(chunks)


def _check_room(path: Path) -> None:
    """Raise the :class:`OSError` a write of ``path`` would meet (a read-only disk, or less than
    :data:`HEADROOM` free) before a Rerun file sink is opened on it."""
    if (trouble := disk_trouble(path)) is not None:
        raise trouble
    try:
        st = os.statvfs(path.parent)
    except OSError:
        return  # not there yet or not ours to ask: the sink says what is wrong
    if st.f_bavail * st.f_frsize < HEADROOM:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))


def _viewer_sinks(viewer: str | None) -> list[LogSinkLike]:
    import rerun as rr

    if viewer is None:
        return []
    if viewer == "spawn":
        if not has_display():
            log.warning("no display here (DISPLAY unset): not spawning a viewer; writing the file")
            return []
        rr.spawn(connect=False)
        return [rr.GrpcSink()]
    return [rr.GrpcSink(_viewer_url(viewer))]


def _viewer_url(addr: str) -> str:
    """``HOST:PORT`` -> ``rerun+http://HOST:PORT/proxy``; URLs pass unchanged.

    >>> _viewer_url("127.0.0.1:9876")
    'rerun+http://127.0.0.1:9876/proxy'
    >>> _viewer_url("rerun://h:1/proxy")
    'rerun://h:1/proxy'
    """
    if "://" in addr:
        return addr
    return f"rerun+http://{addr}/proxy"


def _time_columns(t: np.ndarray, wall_ns: np.ndarray | None) -> list[rr.TimeColumn]:
    """``sim_time`` always; ``wall_time`` only for samples that have real wall times."""
    import rerun as rr

    t_ns = np.round(np.asarray(t, dtype=float) * 1e9).astype(np.int64)
    out = [rr.TimeColumn(TIMELINE, duration=t_ns.astype("timedelta64[ns]"))]
    if wall_ns is not None:
        wall = np.asarray(wall_ns, dtype=np.int64)
        out.append(rr.TimeColumn("wall_time", timestamp=wall.astype("datetime64[ns]")))
    return out


def _send_series(
    rec: rr.RecordingStream, entity: str, name: str, rgb: RGB, times: list[rr.TimeColumn],
    values: np.ndarray, width: float = 1.5, styled: set[str] | None = None,
) -> None:
    import rerun as rr

    if styled is None or entity not in styled:
        rec.log(entity, rr.SeriesLines(names=name, colors=[rgb], widths=width), static=True)
        if styled is not None:
            styled.add(entity)
    if len(values):
        rec.send_columns(
            entity, indexes=times, columns=rr.Scalars.columns(scalars=np.asarray(values, float))
        )


def _log_series(
    rec: rr.RecordingStream, data: RrdInput, styled: set[str] | None = None
) -> tuple[float, float]:
    """Send every state and set point series; return the simulated time range covered."""
    t_lo, t_hi = math.inf, -math.inf
    for s in data.states:
        times = _time_columns(s.t, s.wall_ns)
        c, d = color(s.dg), s.dg
        _send_series(rec, f"voltage/dg{d}", f"DG{d} v_od", c, times, s.v_od, styled=styled)
        _send_series(rec, f"frequency/dg{d}", f"DG{d} omega", c, times, s.omega, styled=styled)
        _send_series(rec, f"power/P/dg{d}", f"DG{d} P", c, times, s.p, styled=styled)
        _send_series(rec, f"power/Q/dg{d}", f"DG{d} Q", c, times, s.q, styled=styled)
        if len(s.t):
            t_lo, t_hi = min(t_lo, float(s.t[0])), max(t_hi, float(s.t[-1]))
    for sp in data.setpoints:
        times = _time_columns(sp.t, sp.wall_ns)
        c, d = color(sp.dg), sp.dg
        _send_series(rec, f"setpoint/V_n/dg{d}", f"DG{d} V_n", c, times, sp.v_n, styled=styled)
        _send_series(rec, f"setpoint/omega_n/dg{d}", f"DG{d} omega_n", c, times, sp.omega_n,
                     styled=styled)  # fmt: skip
    return t_lo, t_hi


def _log_references(rec: rr.RecordingStream, data: RrdInput, t_lo: float, t_hi: float) -> None:
    times = _time_columns(np.array([t_lo, t_hi]), None)  # sim_time only: no wall time is real
    for entity, name, rgb, value in reference_lines(data):
        _send_series(rec, entity, name, rgb, times, np.array([value, value]), width=1.0)


def _log_graph(rec: rr.RecordingStream, data: RrdInput) -> None:
    import rerun as rr

    frames = graph_frames(data)
    for timed in (True, False):
        rows = [f for f in frames if (f.wall_ns is not None) == timed]
        if not rows:
            continue
        t = np.array([f.t for f in rows])
        wall = np.array([f.wall_ns for f in rows], dtype=np.int64) if timed else None
        times = _time_columns(t, wall)
        nodes = [n for f in rows for n in f.nodes]
        rec.send_columns("graph/nodes", indexes=times, columns=rr.Points2D.columns(
            positions=[n.position for n in nodes], radii=[n.radius for n in nodes],
            colors=[n.color for n in nodes], labels=[n.label for n in nodes],
            show_labels=[True] * len(nodes),
        ).partition([len(f.nodes) for f in rows]))  # fmt: skip
        links = [a for f in rows for a in f.links]
        rec.send_columns("graph/links", indexes=times, columns=rr.Arrows2D.columns(
            origins=[a.origin for a in links], vectors=[a.vector for a in links],
            colors=[a.color for a in links], radii=[1.5] * len(links),
        ).partition([len(f.links) for f in rows]))  # fmt: skip
        dashes = [d for f in rows for d in f.dashes]
        rec.send_columns("graph/cut", indexes=times, columns=rr.LineStrips2D.columns(
            strips=dashes, colors=[OFF_COLOR] * len(dashes), radii=[1.5] * len(dashes),
        ).partition([len(f.dashes) for f in rows]))  # fmt: skip


def _log_events(rec: rr.RecordingStream, data: RrdInput) -> None:
    import rerun as rr

    events = event_log(data.events)
    for timed in (True, False):
        part = [e for e in events if (e.wall_ns is not None) == timed]
        if not part:
            continue
        t = np.array([e.t for e in part], dtype=float)
        wall = np.array([e.wall_ns for e in part], dtype=np.int64) if timed else None
        cols = rr.TextLog.columns(text=[e.text for e in part], level=[e.level for e in part])
        rec.send_columns("events", indexes=_time_columns(t, wall), columns=cols)


def _log_lines(rec: rr.RecordingStream, lines: Sequence[LogLine]) -> None:
    """Send log records as text logs under ``logs/<role>/<id>``, on both timelines."""
    import rerun as rr

    by_member: dict[tuple[str, bool], list[LogLine]] = {}
    for line in lines:
        by_member.setdefault((line.member, line.wall_ns is not None), []).append(line)
    for (member, timed), part in sorted(by_member.items()):
        t = np.array([x.t for x in part], dtype=float)
        wall = np.array([x.wall_ns for x in part], dtype=np.int64) if timed else None
        cols = rr.TextLog.columns(text=[x.text for x in part], level=[x.level for x in part])
        rec.send_columns(f"logs/{member}", indexes=_time_columns(t, wall), columns=cols)


class RrdStream:
    """A Rerun recording written as it goes: to a ``.rrd`` file, to a viewer, or both.

    :meth:`push` sends a batch of points (an :class:`RrdInput` of the points since the previous
    batch; see :meth:`RrdCollector.drain`), so nothing of a long run need stay in memory;
    :meth:`finish` sends the parts drawn over the whole run (events, link history, reference
    lines over the time range seen). The graph and the layout go first. The file is written as
    ``<path>.part`` and renamed at :meth:`close` (also on leaving the ``with`` block); where no
    viewer can be reached (``"spawn"`` without a display) the viewer is left out, said once.

    Parameters
    ----------
    run : str
        Run id (the Rerun recording id).
    path : path-like or None
        The ``.rrd`` to write (None: viewer only).
    viewer : str or None
        ``"spawn"`` or a viewer address, as for :func:`write_rrd`.
    edges, pins : tuple
        The communication graph and the pinned DGs.
    force : bool
        Overwrite an existing file.
    every_s : float
        Shortest time between two sends of :meth:`push` with ``force=False``, s.
    """

    def __init__(
        self, run: str, path: str | os.PathLike[str] | None = None, *, viewer: str | None = None,
        edges: Sequence[tuple[int, int]] = (), pins: Sequence[int] = (), force: bool = False,
        every_s: float = 0.0,
    ) -> None:  # fmt: skip
        self.path = Path(path) if path is not None else None
        self.every_s = every_s
        self._next = 0.0
        self._styled: set[str] = set()
        self._span = (math.inf, -math.inf)
        self._rec: rr.RecordingStream | None = None
        self._tmp: Path | None = None
        if self.path is None and not viewer:
            return  # nothing to feed: not even the import (seconds on a busy machine)
        preload()
        import rerun as rr

        sinks: list[LogSinkLike] = []
        if self.path is not None:
            if self.path.exists() and not force:
                raise RecordingError(f"{self.path}: already exists (use --force to overwrite)")
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = self.path.with_name(self.path.name + ".part")
            _check_room(self.path)
            sinks.append(rr.FileSink(str(self._tmp)))
        if viewer:
            sinks += _viewer_sinks(viewer)
        if not sinks:
            return
        self._rec = rr.RecordingStream(APPLICATION_ID, recording_id=run, send_properties=False)
        try:
            self._rec.set_sinks(*sinks, default_blueprint=blueprint())
        except RuntimeError as exc:  # the file sink could not create its file
            self._rec.disconnect()
            self._rec = None
            raise write_failure(self.path or "", str(exc)) from None
        self._rec.send_recording_name(f"gridswarm {run}")
        _log_graph(self._rec, RrdInput(run=run, states=(), edges=tuple(edges), pins=tuple(pins)))

    def __enter__(self) -> RrdStream:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:  # an error while feeding it: the file is not complete, it does not take its name
            self._abort()

    @property
    def active(self) -> bool:
        """Whether anything (a file or a viewer) is being fed."""
        return self._rec is not None

    def due(self) -> bool:
        """Whether ``every_s`` has passed since the last timed push."""
        return self._rec is not None and time.monotonic() >= self._next

    def push(self, batch: RrdInput) -> None:
        """Send the series and events of ``batch`` (points and events not sent before)."""
        if self._rec is None:
            return
        self._next = time.monotonic() + self.every_s
        lo, hi = _log_series(self._rec, batch, self._styled)
        _log_lines(self._rec, batch.logs)
        self._span = (min(self._span[0], lo), max(self._span[1], hi))
        _log_events(self._rec, batch)

    def finish(self, final: RrdInput) -> None:
        """Send what is drawn over the whole run: reference lines, link history (the events
        went with the batches, :meth:`push` the last one first)."""
        if self._rec is None:
            return
        lo, hi = self._span
        if lo <= hi:
            _log_references(self._rec, final, lo, hi)
        _log_graph(self._rec, final)

    def close(self) -> None:
        """Flush, disconnect and put the file in place (idempotent)."""
        if self._rec is None:
            return
        try:
            self._rec.flush(timeout_sec=FLUSH_S)
        except RuntimeError as exc:  # the file writer stopped (a full disk): no file, the cause
            failure = write_failure(self.path or "", str(exc))
            self._abort()
            raise failure from None
        finally:
            if self._rec is not None:
                self._rec.disconnect()
                self._rec = None
        if self._tmp is not None and self.path is not None and self._tmp.exists():
            os.replace(self._tmp, self.path)

    def _abort(self) -> None:
        """Disconnect and remove the part file (nothing takes the file's name)."""
        if self._rec is not None:
            with contextlib.suppress(RuntimeError):
                self._rec.disconnect()
            self._rec = None
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)


def write_simulation(
    exp: Experiment, result: SimResult, path: str | os.PathLike[str], run_id: str,
    viewer: str | None = None,
) -> Path:
    """Write the ``.rrd`` of ``gridswarm simulate``
    (:func:`gridswarm.recording.rrd.series.simulation_input`).

    The file at ``path`` is overwritten (it belongs to this fresh run folder); ``viewer`` also
    streams to a Rerun viewer (``--viewer``: ``"spawn"`` or an address).
    """
    data = simulation_input(exp, result, run_id)
    return write_rrd(data, path, force=True, viewer=viewer)


class _NoPandas(importlib.abc.MetaPathFinder):
    """An import finder under which ``import pandas`` fails (see :func:`preload`)."""

    def find_spec(self, name: str, path: object = None, target: object = None) -> None:
        if name == "pandas" or name.startswith("pandas."):
            raise ModuleNotFoundError(f"{name} is not used by the .rrd writer", name=name)
        return None
