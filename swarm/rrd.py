"""Rerun ``.rrd`` files of a run: every Rerun call of the project lives in this module.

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

A DG keeps one colour in every view; the relay limits are red, which no DG uses, and grey means
out of service. A DG's series end where it trips (the plant's zeros after a trip are not drawn).

Series are logged in batches with ``send_columns`` on two timelines: ``sim_time`` (simulated
seconds since islanding) and ``wall_time`` (when it happened, for data that has a real wall
time: a message's receive time; never start + sim_time). The reference lines and relay limits
are on ``sim_time`` only. A blueprint stored in the file opens it laid out, on ``sim_time``:
voltage and frequency, P and Q, V_n and omega_n in separate views, the graph and the event log.

Files are written by an :class:`RrdStream`, fed batches of points: the recorder drains an
:class:`RrdCollector` into one as messages arrive (to the file and to a live viewer), and
:func:`rrd_from_mcap` rebuilds a file from an MCAP the same way, so neither holds a whole run in
memory. :func:`write_rrd` writes one in-memory :class:`RrdInput` (``gridswarm simulate``, see
:meth:`RrdInput.from_arrays`). :func:`repair_rrd` salvages a truncated file.

References
----------
Talebi, Manaffam, Jain, Behal, arXiv:1608.08465, Section II (the quantities plotted) and
Section V (the relay limits quoted in the case studies).

Examples
--------
>>> import numpy as np
>>> data = RrdInput.from_arrays("demo", np.arange(3) * 1e-3, v_od=np.full((3, 2), 380.0),
...     omega=np.full((3, 2), 314.16), p=np.zeros((3, 2)), q=np.zeros((3, 2)),
...     edges=((1, 2), (2, 1)), pins=(1,))
>>> [s.dg for s in data.states], data.pins
([1, 2], (1,))
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm.exceptions import RecordingError

__all__ = [
    "APPLICATION_ID",
    "LIMITS",
    "DgSeries",
    "LinkCut",
    "LogLine",
    "RelayLimits",
    "RrdCollector",
    "RrdEvent",
    "RrdInput",
    "RrdStream",
    "SetpointSeries",
    "Trip",
    "has_display",
    "preload",
    "repair_rrd",
    "rrd_from_mcap",
    "verify_rrd",
    "write_rrd",
    "write_simulation",
]

log = logging.getLogger(__name__)

APPLICATION_ID = "gridswarm"
"""Rerun application id of every file written here (the recording id is the run id)."""
TIMELINE = "sim_time"
"""The timeline a file opens on (simulated time since islanding); the other is ``wall_time``."""


@dataclass(frozen=True)
class RelayLimits:
    """Protective relay limits drawn as reference lines.

    Attributes
    ----------
    v_nominal : float
        Nominal voltage, V (default 380).
    v_low_pu, v_high_pu : float
        Voltage band in per unit of ``v_nominal`` (default 0.88-1.1).
    omega_low, omega_high : float
        Angular frequency band, rad/s (default 295.3-317.3).
    """

    v_nominal: float = 380.0
    v_low_pu: float = 0.88
    v_high_pu: float = 1.1
    omega_low: float = 295.3
    omega_high: float = 317.3

    @property
    def v_low(self) -> float:
        """Lower voltage limit, V."""
        return self.v_low_pu * self.v_nominal

    @property
    def v_high(self) -> float:
        """Upper voltage limit, V."""
        return self.v_high_pu * self.v_nominal


LIMITS = RelayLimits()
"""The relay limits of the paper's case studies."""


@dataclass(frozen=True)
class DgSeries:
    """One DG's measured state over time (one entry per plant State message or sample).

    Attributes
    ----------
    dg : int
        DG number, 1-based.
    t : numpy.ndarray
        Simulated time, s, shape (K,).
    v_od, omega, p, q : numpy.ndarray
        d-axis output voltage (V), angular frequency (rad/s), filtered active (W) and reactive
        (var) power, shape (K,) each.
    wall_ns : numpy.ndarray or None
        Wall-clock time of each sample, integer ns since the Unix epoch, shape (K,); None for
        samples that have none (``gridswarm simulate``): they go on ``sim_time`` only.
    """

    dg: int
    t: np.ndarray
    v_od: np.ndarray
    omega: np.ndarray
    p: np.ndarray
    q: np.ndarray
    wall_ns: np.ndarray | None = None


@dataclass(frozen=True)
class SetpointSeries:
    """One agent's set points over time: V_n (V) and omega_n (rad/s), shape (K,) each."""

    dg: int
    t: np.ndarray
    v_n: np.ndarray
    omega_n: np.ndarray
    wall_ns: np.ndarray | None = None


@dataclass(frozen=True)
class RrdEvent:
    """A text entry of the event log at simulated time ``t`` (s).

    ``level`` is a Rerun text-log level (``"INFO"``, ``"WARN"``, ``"ERROR"``, ``"DEBUG"``).
    """

    t: float
    text: str
    level: str = "INFO"
    wall_ns: int | None = None


@dataclass(frozen=True)
class LinkCut:
    """From simulated time ``t`` (s) on, the directed links in ``cut`` (pairs ``(j, i)``) are down.

    A sequence of these describes the graph's history: each replaces the previous set.
    ``wall_ns`` is when it happened (integer ns since the epoch), if known.
    """

    t: float
    cut: frozenset[tuple[int, int]]
    wall_ns: int | None = None


@dataclass(frozen=True)
class LogLine:
    """One log record of process ``member`` (``"agent/dg3"``) at simulated time ``t`` (s).

    ``level`` is a Rerun text-log level; ``wall_ns`` is when it was received.
    """

    member: str
    t: float
    text: str
    level: str = "INFO"
    wall_ns: int | None = None


@dataclass(frozen=True)
class Trip:
    """DG ``dg`` tripped at simulated time ``t`` (s) (``wall_ns``: when, if known)."""

    dg: int
    t: float
    wall_ns: int | None = None


@dataclass(frozen=True)
class RrdInput:
    """Everything :func:`write_rrd` draws.

    Attributes
    ----------
    run : str
        Run id; becomes the Rerun recording id.
    states : tuple of DgSeries
        Measured state per DG.
    setpoints : tuple of SetpointSeries
        Set points per agent (may be empty).
    edges : tuple of (int, int)
        Communication links ``(j, i)``: DG j sends to DG i.
    pins : tuple of int
        Pinned DGs, 1-based.
    events : tuple of RrdEvent
        Event log entries.
    cuts : tuple of LinkCut
        Link state changes, in time order.
    trips : tuple of Trip
        DGs that tripped (their series end there).
    first_wall_ns : int or None
        Wall-clock time of the run's first sample, when it has one: the graph's first drawing
        is placed there on ``wall_time``.
    logs : tuple of LogLine
        Processes' log records (sent with the series, batch by batch).
    v_ref, omega_ref : float
        References drawn as lines, V and rad/s.
    limits : RelayLimits
        Relay limits drawn as lines.
    """

    run: str
    states: tuple[DgSeries, ...]
    setpoints: tuple[SetpointSeries, ...] = ()
    edges: tuple[tuple[int, int], ...] = ()
    pins: tuple[int, ...] = ()
    events: tuple[RrdEvent, ...] = ()
    cuts: tuple[LinkCut, ...] = ()
    trips: tuple[Trip, ...] = ()
    v_ref: float = 380.0
    omega_ref: float = 2.0 * math.pi * 50.0
    limits: RelayLimits = field(default_factory=RelayLimits)
    first_wall_ns: int | None = None
    logs: tuple[LogLine, ...] = ()

    @property
    def dgs(self) -> tuple[int, ...]:
        """Every DG number that appears in a series, an edge or the pins, sorted."""
        found = {s.dg for s in self.states} | {s.dg for s in self.setpoints} | set(self.pins)
        found |= {n for e in self.edges for n in e}
        return tuple(sorted(found))

    @classmethod
    def from_arrays(
        cls,
        run: str,
        t: np.ndarray,
        *,
        v_od: np.ndarray,
        omega: np.ndarray,
        p: np.ndarray,
        q: np.ndarray,
        v_n: np.ndarray | None = None,
        omega_n: np.ndarray | None = None,
        edges: Iterable[tuple[int, int]] = (),
        pins: Sequence[int] = (),
        events: Iterable[RrdEvent] = (),
        cuts: Iterable[LinkCut] = (),
        tripped: np.ndarray | None = None,
        v_ref: float = 380.0,
        omega_ref: float = 2.0 * math.pi * 50.0,
    ) -> RrdInput:
        """Build the input from aligned arrays: ``t`` of shape (K,), the rest (K, N).

        Column ``i - 1`` belongs to DG ``i``. ``edges`` may be a ``networkx.DiGraph``'s edges.
        ``tripped`` (K, N) marks the samples after a DG's trip: its series end at its first.
        The series have no wall-clock times (``sim_time`` only).
        """
        t = np.asarray(t, dtype=float)
        arrays = [np.asarray(a, dtype=float) for a in (v_od, omega, p, q)]
        for name, a in zip(("v_od", "omega", "p", "q"), arrays, strict=True):
            if a.ndim != 2 or a.shape[0] != t.shape[0]:
                raise RecordingError(f"{name}: expected shape ({t.shape[0]}, N), got {a.shape}")
        n = arrays[0].shape[1]
        ends = [len(t)] * n
        trips = []
        if tripped is not None:
            for i in range(n):
                hit = np.flatnonzero(np.asarray(tripped)[:, i])
                if len(hit):
                    ends[i] = int(hit[0])
                    trips.append(Trip(i + 1, float(t[ends[i]])))
        states = tuple(
            DgSeries(i + 1, t[: ends[i]], *(a[: ends[i], i] for a in arrays)) for i in range(n)
        )
        setpoints: tuple[SetpointSeries, ...] = ()
        if v_n is not None and omega_n is not None:
            vn, wn = np.asarray(v_n, dtype=float), np.asarray(omega_n, dtype=float)
            setpoints = tuple(
                SetpointSeries(i + 1, t[: ends[i]], vn[: ends[i], i], wn[: ends[i], i])
                for i in range(n)
            )
        return cls(
            run=run,
            states=states,
            setpoints=setpoints,
            edges=tuple((int(j), int(i)) for j, i in edges),
            pins=tuple(int(x) for x in pins),
            events=tuple(events),
            cuts=tuple(cuts),
            trips=tuple(trips),
            v_ref=v_ref,
            omega_ref=omega_ref,
        )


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
        Overwrite an existing file (otherwise :class:`~swarm.exceptions.RecordingError`).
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
    from swarm.mcapread import iter_messages, read_metadata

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


def blueprint() -> Any:
    """The layout stored in every file, opening on ``sim_time``.

    Left: voltage | frequency, P | Q, V_n | omega_n (one quantity and unit per view); right:
    the communication graph above the event log and the processes' log records.
    """
    import rerun.blueprint as rrb

    def series(origin: str, name: str) -> Any:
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

    Examples
    --------
    >>> preload()
    >>> "rerun" in sys.modules
    True
    """
    import rerun  # noqa: F401


def verify_rrd(path: str | os.PathLike[str]) -> None:
    """Check that ``path`` opens as a Rerun recording; raise RecordingError naming the problem."""
    from rerun.chunk import RrdReader

    p = Path(path)
    _check_input(p)
    try:
        reader = RrdReader(p)
        if not reader.recordings():
            raise RecordingError(f"{p}: no recording in this .rrd")
        for _ in reader.stream():
            pass
    except RecordingError:
        raise
    except Exception as exc:  # the reader raises its own types for every kind of damage
        raise RecordingError(f"{p}: not a readable .rrd ({_first_line(exc)})") from exc


def repair_rrd(
    path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, *, force: bool = False
) -> tuple[Path, int]:
    """Salvage every whole chunk of a (possibly truncated) ``.rrd`` into a valid file.

    The file is walked frame by frame (a 12-byte stream header, then frames of a 16-byte
    header and a payload); a frame cut short by the end of the file and everything after it
    are left out, the rest is read back and written anew with a footer and the blueprint.

    Parameters
    ----------
    path : path-like
        The damaged file.
    out : path-like or None
        Where to write; default ``<stem>.recovered.rrd`` beside ``path``.
    force : bool
        Overwrite ``out`` if it exists.

    Returns
    -------
    (pathlib.Path, int)
        The file written and the number of chunks it holds.
    """
    from rerun.chunk import RrdReader

    src = Path(path)
    _check_input(src)
    dst = Path(out) if out is not None else src.with_name(src.stem + ".recovered.rrd")
    if dst.exists() and not force:
        raise RecordingError(f"{dst}: already exists (use --force to overwrite)")
    data = src.read_bytes()
    if data[:4] != _RRD_MAGIC:
        raise RecordingError(f"{src}: not an .rrd file")
    whole = _complete_prefix(data)
    tmp_in = dst.with_name(dst.name + ".in")
    tmp_in.write_bytes(data[:whole])
    tmp = dst.with_name(dst.name + ".part")
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "no footer": expected for a cut file
            reader = RrdReader(tmp_in)
            stores = reader.recordings()
            if not stores:
                raise RecordingError(f"{src}: no recording in the readable part")
            store = stores[0]
            chunks = list(reader.stream(store=store))
        if not chunks:
            raise RecordingError(f"{src}: no readable chunk")
        import rerun as rr

        rec = rr.RecordingStream(
            store.application_id, recording_id=store.recording_id, send_properties=False
        )
        rec.save(str(tmp), default_blueprint=blueprint())
        try:
            rec.send_chunks(chunks)
            rec.flush()
        finally:
            rec.disconnect()
        os.replace(tmp, dst)
    except RecordingError:
        raise
    except Exception as exc:  # the reader's own error types
        raise RecordingError(f"{src}: cannot salvage ({_first_line(exc)})") from exc
    finally:
        tmp_in.unlink(missing_ok=True)
        tmp.unlink(missing_ok=True)
    return dst, len(chunks)


# --------------------------------------------------------------------------------------------


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


_RRD_MAGIC = b"RRF2"
_STREAM_HEADER = 12
_FRAME_HEADER = 16


def _complete_prefix(data: bytes) -> int:
    """Length of the longest prefix of ``data`` made of whole frames (see :func:`repair_rrd`).

    >>> import struct
    >>> one = struct.pack("<QQ", 2, 3) + b"abc"
    >>> _complete_prefix(b"RRF2" + bytes(8) + one + one[:-1])
    31
    """
    import struct

    off, end = 0, len(data)
    while off < end:
        if data[off : off + 4] == _RRD_MAGIC:  # a stream header (files may be concatenated)
            if off + _STREAM_HEADER > end:
                break
            off += _STREAM_HEADER
            continue
        if off + _FRAME_HEADER > end:
            break
        kind, length = struct.unpack_from("<QQ", data, off)
        if kind > 16 or off + _FRAME_HEADER + length > end:
            break
        off += _FRAME_HEADER + length
    return off


def _check_input(p: Path) -> None:
    if not p.exists():
        raise RecordingError(f"{p}: no such file")
    if not p.is_file():
        raise RecordingError(f"{p}: not a file")
    if p.stat().st_size == 0:
        raise RecordingError(f"{p}: empty file")


def _viewer_sinks(viewer: str | None) -> list[Any]:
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


def _time_columns(t: np.ndarray, wall_ns: np.ndarray | None) -> list[Any]:
    """``sim_time`` always; ``wall_time`` only for samples that have real wall times."""
    import rerun as rr

    t_ns = np.round(np.asarray(t, dtype=float) * 1e9).astype(np.int64)
    out = [rr.TimeColumn(TIMELINE, duration=t_ns.astype("timedelta64[ns]"))]
    if wall_ns is not None:
        wall = np.asarray(wall_ns, dtype=np.int64)
        out.append(rr.TimeColumn("wall_time", timestamp=wall.astype("datetime64[ns]")))
    return out


_PALETTE = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189), (140, 86, 75),
    (227, 119, 194), (188, 189, 34), (23, 190, 207), (0, 0, 128), (128, 128, 0),
)  # fmt: skip
"""One colour per DG (cycled); no red (the relay limits) and no grey (out of service)."""
LIMIT_COLOR = (230, 0, 0)
REFERENCE_COLOR = (30, 30, 30)
OFF_COLOR = (185, 185, 185)


def _color(dg: int) -> tuple[int, int, int]:
    return _PALETTE[(dg - 1) % len(_PALETTE)]


def _send_series(
    rec: Any, entity: str, name: str, color: tuple[int, ...], times: list[Any], values: np.ndarray,
    width: float = 1.5, styled: set[str] | None = None,
) -> None:
    import rerun as rr

    if styled is None or entity not in styled:
        rec.log(entity, rr.SeriesLines(names=name, colors=[color], widths=width), static=True)
        if styled is not None:
            styled.add(entity)
    if len(values):
        rec.send_columns(
            entity, indexes=times, columns=rr.Scalars.columns(scalars=np.asarray(values, float))
        )


def _log_series(rec: Any, data: RrdInput, styled: set[str] | None = None) -> tuple[float, float]:
    """Send every state and set point series; return the simulated time range covered."""
    t_lo, t_hi = math.inf, -math.inf
    for s in data.states:
        times = _time_columns(s.t, s.wall_ns)
        c, d = _color(s.dg), s.dg
        _send_series(rec, f"voltage/dg{d}", f"DG{d} v_od", c, times, s.v_od, styled=styled)
        _send_series(rec, f"frequency/dg{d}", f"DG{d} omega", c, times, s.omega, styled=styled)
        _send_series(rec, f"power/P/dg{d}", f"DG{d} P", c, times, s.p, styled=styled)
        _send_series(rec, f"power/Q/dg{d}", f"DG{d} Q", c, times, s.q, styled=styled)
        if len(s.t):
            t_lo, t_hi = min(t_lo, float(s.t[0])), max(t_hi, float(s.t[-1]))
    for s in data.setpoints:
        times = _time_columns(s.t, s.wall_ns)
        c, d = _color(s.dg), s.dg
        _send_series(rec, f"setpoint/V_n/dg{d}", f"DG{d} V_n", c, times, s.v_n, styled=styled)
        _send_series(rec, f"setpoint/omega_n/dg{d}", f"DG{d} omega_n", c, times, s.omega_n,
                     styled=styled)  # fmt: skip
    return t_lo, t_hi


def _log_all(rec: Any, data: RrdInput) -> None:
    t_lo, t_hi = _log_series(rec, data)
    if t_lo <= t_hi:
        _log_references(rec, data, t_lo, t_hi)
    _log_graph(rec, data)
    _log_events(rec, data)


def _log_references(rec: Any, data: RrdInput, t_lo: float, t_hi: float) -> None:
    times = _time_columns(np.array([t_lo, t_hi]), None)  # sim_time only: no wall time is real
    lim = data.limits
    red, grey = LIMIT_COLOR, REFERENCE_COLOR
    lines = (
        ("voltage/limits/low", f"relay low {lim.v_low_pu:g} p.u.", red, lim.v_low),
        ("voltage/limits/high", f"relay high {lim.v_high_pu:g} p.u.", red, lim.v_high),
        ("voltage/limits/ref", "V_ref", grey, data.v_ref),
        ("frequency/limits/low", f"relay low {lim.omega_low:g} rad/s", red, lim.omega_low),
        ("frequency/limits/high", f"relay high {lim.omega_high:g} rad/s", red, lim.omega_high),
        ("frequency/limits/ref", "omega_ref", grey, data.omega_ref),
    )
    for entity, name, color, value in lines:
        _send_series(rec, entity, name, color, times, np.array([value, value]), width=1.0)


def _node_positions(dgs: Sequence[int]) -> dict[int, np.ndarray]:
    n = max(len(dgs), 1)
    return {
        d: np.array([200.0 * math.sin(2 * math.pi * k / n), -200.0 * math.cos(2 * math.pi * k / n)])
        for k, d in enumerate(dgs)
    }


def _graph_history(data: RrdInput) -> list[tuple[float, int | None, frozenset, frozenset]]:
    """``(t, wall_ns, cut links, tripped DGs)`` at the start and at every change, in time order.

    The first state is at the earliest sample (its wall time is that sample's, when it has one).
    """
    t0, wall0 = 0.0, data.first_wall_ns
    firsts = [(float(s.t[0]), s.wall_ns) for s in data.states if len(s.t)]
    if firsts:
        t0, w = min(firsts, key=lambda x: x[0])
        if wall0 is None and w is not None:
            wall0 = int(w[0])
    changes = sorted(
        [(c.t, 0, c.wall_ns, c) for c in data.cuts]
        + [(tr.t, 1, tr.wall_ns, tr) for tr in data.trips],
        key=lambda x: (x[0], x[1]),
    )
    cut: frozenset = frozenset()
    tripped: frozenset = frozenset()
    out = [(min(t0, changes[0][0]) if changes else t0, wall0, cut, tripped)]
    for t, _, wall, change in changes:
        if isinstance(change, LinkCut):
            cut = change.cut
        else:
            tripped = tripped | {change.dg}
        if out and out[-1][0] == t:
            out.pop()
        out.append((t, wall, cut, tripped))
    return out


def _arrow(a: np.ndarray, b: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Origin and vector of an arrow from node a to node b, off the node discs, shifted right.

    The shift keeps the two directions of a two-way link apart.
    """
    d = b - a
    u = d / max(float(np.hypot(*d)), 1e-9)
    shift = np.array([-u[1], u[0]]) * 6.0
    start, end = a + u * r + shift, b - u * (r + 3.0) + shift
    return start, end - start


def _dashes(a: np.ndarray, b: np.ndarray, dash: float = 10.0) -> list[list[list[float]]]:
    """Line strips that draw a dashed line from a to b."""
    length = float(np.hypot(*(b - a)))
    n = max(int(length // (2 * dash)), 1)
    u = (b - a) / max(length, 1e-9)
    return [[list(a + u * 2 * dash * k), list(a + u * (2 * dash * k + dash))] for k in range(n)]


def _log_graph(rec: Any, data: RrdInput) -> None:
    import rerun as rr

    dgs = data.dgs
    if not dgs:
        return
    pins = set(data.pins)
    pos = _node_positions(dgs)
    r_pin, r_node = 22.0, 15.0
    history = _graph_history(data)
    nodes, links, cuts = [], [], []
    for _t, _wall, cut, tripped in history:
        nodes.append([
            (pos[d], r_pin if d in pins else r_node, OFF_COLOR if d in tripped else _color(d),
             f"DG{d}" + (" tripped" if d in tripped else " pinned" if d in pins else ""))
            for d in dgs
        ])  # fmt: skip
        row, dashed = [], []
        for j, i in data.edges:
            if (j, i) in cut:
                dashed += _dashes(pos[j], pos[i])
                continue
            o, v = _arrow(pos[j], pos[i], r_pin if j in pins or i in pins else r_node)
            row.append((o, v, OFF_COLOR if j in tripped or i in tripped else _color(j)))
        links.append(row)
        cuts.append(dashed)
    for timed in (True, False):
        rows = [k for k, h in enumerate(history) if (h[1] is not None) == timed]
        if not rows:
            continue
        t = np.array([history[k][0] for k in rows])
        wall = np.array([history[k][1] for k in rows], dtype=np.int64) if timed else None
        times = _time_columns(t, wall)
        flat = [n for k in rows for n in nodes[k]]
        rec.send_columns("graph/nodes", indexes=times, columns=rr.Points2D.columns(
            positions=[n[0] for n in flat], radii=[n[1] for n in flat],
            colors=[n[2] for n in flat], labels=[n[3] for n in flat],
            show_labels=[True] * len(flat),
        ).partition([len(nodes[k]) for k in rows]))  # fmt: skip
        flat = [e for k in rows for e in links[k]]
        rec.send_columns("graph/links", indexes=times, columns=rr.Arrows2D.columns(
            origins=[e[0] for e in flat], vectors=[e[1] for e in flat],
            colors=[e[2] for e in flat], radii=[1.5] * len(flat),
        ).partition([len(links[k]) for k in rows]))  # fmt: skip
        flat = [d for k in rows for d in cuts[k]]
        rec.send_columns("graph/cut", indexes=times, columns=rr.LineStrips2D.columns(
            strips=flat, colors=[OFF_COLOR] * len(flat), radii=[1.5] * len(flat),
        ).partition([len(cuts[k]) for k in rows]))  # fmt: skip


def _log_events(rec: Any, data: RrdInput) -> None:
    import rerun as rr

    events = _event_log(data.events)
    for timed in (True, False):
        part = [e for e in events if (e.wall_ns is not None) == timed]
        if not part:
            continue
        t = np.array([e.t for e in part], dtype=float)
        wall = np.array([e.wall_ns for e in part], dtype=np.int64) if timed else None
        cols = rr.TextLog.columns(text=[e.text for e in part], level=[e.level for e in part])
        rec.send_columns("events", indexes=_time_columns(t, wall), columns=cols)


def _log_lines(rec: Any, lines: Sequence[LogLine]) -> None:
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


def _event_log(events: Iterable[RrdEvent]) -> list[RrdEvent]:
    """The events in time order, each once: a repeat of the same text at the same time, and a
    second report of a DG's trip (its agent's, after the plant's), are left out.

    >>> e = [RrdEvent(0.2, "trip DG5: tripped"), RrdEvent(0.1, "cut 2->3"),
    ...      RrdEvent(0.2005, "trip DG5: its agent stops"), RrdEvent(0.1, "cut 2->3")]
    >>> [x.text for x in _event_log(e)]
    ['cut 2->3', 'trip DG5: tripped']
    """
    out, seen = [], set()
    for e in sorted(events, key=lambda e: e.t):
        head = e.text.split(":", 1)[0]
        key = head if head.startswith("trip ") else (round(e.t * 1e9), e.text)
        if key not in seen:
            seen.add(key)
            out.append(e)
    return out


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
        self._rec: Any = None
        self._tmp: Path | None = None
        if self.path is None and not viewer:
            return  # nothing to feed: not even the import (seconds on a busy machine)
        import rerun as rr

        sinks: list[Any] = []
        if self.path is not None:
            if self.path.exists() and not force:
                raise RecordingError(f"{self.path}: already exists (use --force to overwrite)")
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = self.path.with_name(self.path.name + ".part")
            sinks.append(rr.FileSink(str(self._tmp)))
        if viewer:
            sinks += _viewer_sinks(viewer)
        if not sinks:
            return
        self._rec = rr.RecordingStream(APPLICATION_ID, recording_id=run, send_properties=False)
        self._rec.set_sinks(*sinks, default_blueprint=blueprint())
        self._rec.send_recording_name(f"gridswarm {run}")
        _log_graph(self._rec, RrdInput(run=run, states=(), edges=tuple(edges), pins=tuple(pins)))

    def __enter__(self) -> RrdStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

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
            self._rec.flush()
        finally:
            self._rec.disconnect()
            self._rec = None
        if self._tmp is not None and self.path is not None and self._tmp.exists():
            os.replace(self._tmp, self.path)


class RrdCollector:
    """Gather what the ``.rrd`` draws from recorded messages, batch by batch.

    The series are kept only until :meth:`drain` hands them out, so a recorder that drains
    every so often holds a bounded amount whatever the run's length; events and the link
    history (a few per run) are kept for :meth:`RrdStream.finish`.

    Examples
    --------
    >>> from bus import messages as bm
    >>> from swarm.mcapio import RunMetadata
    >>> c = RrdCollector()
    >>> c.feed(5, bm.Setpoint(run="r", tick=0, t=0.0, sender="agent/dg1", dg=1, omega_n=314.0,
    ...                       v_n=381.0))
    >>> c.drain(RunMetadata(run="r")).setpoints[0].v_n.tolist()
    [381.0]
    >>> c.drain(RunMetadata(run="r")).setpoints
    ()
    """

    def __init__(self) -> None:
        self._states: dict[int, list[list[float]]] = {}
        self._setpoints: dict[int, list[list[float]]] = {}
        self._events: list[RrdEvent] = []
        self._cut: set[tuple[int, int]] = set()
        self._history: list[LinkCut] = []
        self._trips: dict[int, Trip] = {}
        self._first_ns: int | None = None
        self._logs: list[LogLine] = []
        self._now_t = 0.0

    def feed(self, log_time: int, msg: object) -> None:
        """Take one decoded message (anything but a State, Setpoint, Event or Log is ignored).

        A tripped DG's states are not drawn: the first one (or the trip event, if earlier)
        marks its trip.
        """
        from bus import messages as bm

        if isinstance(msg, bm.State):
            self._state(log_time, msg)
        elif isinstance(msg, bm.Setpoint):
            cols = self._setpoints.get(msg.dg)
            if cols is None:
                cols = self._setpoints[msg.dg] = [[] for _ in range(4)]
            for col, value in zip(cols, (log_time, msg.t, msg.v_n, msg.omega_n), strict=True):
                col.append(value)
        elif isinstance(msg, bm.Log):
            self._logs.append(LogLine(msg.sender, self._now_t, f"{msg.name}: {msg.message}",
                                      _LOG_LEVELS.get(msg.level, "INFO"), log_time))  # fmt: skip
        elif isinstance(msg, bm.Event):
            from swarm.report import event_text

            self._events.append(RrdEvent(msg.t, event_text(msg), _event_level(msg.kind),
                                         log_time))  # fmt: skip
            if msg.kind == "trip" and msg.dg is not None:
                self._trip(msg.dg, msg.t, log_time)
            if _link_change(msg.kind, msg.link, self._cut):
                self._history.append(LinkCut(msg.t, frozenset(self._cut), log_time))

    def _state(self, log_time: int, msg: Any) -> None:
        self._now_t = max(self._now_t, msg.t)
        if msg.tripped:
            self._trip(msg.dg, msg.t, log_time)
            return
        cols = self._states.get(msg.dg)
        if cols is None:
            cols = self._states[msg.dg] = [[] for _ in range(6)]
        if self._first_ns is None:
            self._first_ns = int(log_time)
        for col, value in zip(cols, (log_time, msg.t, msg.v_od, msg.omega, msg.p, msg.q),
                              strict=True):  # fmt: skip
            col.append(value)

    def _trip(self, dg: int, t: float, log_time: int) -> None:
        if dg not in self._trips or t < self._trips[dg].t:
            self._trips[dg] = Trip(dg, t, log_time)

    def drain(self, meta: Any) -> RrdInput:
        """The :class:`RrdInput` of the points and events fed since the previous call, then
        forget them (the link history is kept whole: :meth:`RrdStream.finish` draws it).

        ``meta`` is the run's :class:`swarm.mcapio.RunMetadata` (graph, pins, references).
        """
        states = tuple(
            DgSeries(dg, np.array(t), np.array(v), np.array(om), np.array(p), np.array(q),
                     np.array(w, dtype=np.int64))
            for dg, (w, t, v, om, p, q) in sorted(self._states.items())
        )  # fmt: skip
        setpoints = tuple(
            SetpointSeries(dg, np.array(t), np.array(vn), np.array(wn),
                           np.array(w, dtype=np.int64))
            for dg, (w, t, vn, wn) in sorted(self._setpoints.items())
        )  # fmt: skip
        events, logs = tuple(self._events), tuple(self._logs)
        self._states.clear()
        self._setpoints.clear()
        self._events.clear()  # kept for the whole run, they grew with its length
        self._logs.clear()
        return RrdInput(
            run=meta.run, states=states, setpoints=setpoints, edges=meta.edges, pins=meta.pins,
            events=events, cuts=tuple(self._history),
            trips=tuple(self._trips.values()), v_ref=meta.v_ref, omega_ref=meta.omega_ref,
            first_wall_ns=self._first_ns, logs=logs,
        )  # fmt: skip


def write_simulation(
    exp: Any, result: Any, path: str | os.PathLike[str], run_id: str, viewer: str | None = None
) -> Path:
    """Write the ``.rrd`` of ``gridswarm simulate`` from its in-memory result.

    Parameters
    ----------
    exp : swarm.scenario.Experiment
        The resolved scenario (graph, pins, events).
    result : swarm.simulate.SimResult
        ``traj`` (a ``swarm.report.Trajectory``) and the set points ``omega_n``, ``v_n``.
    path : path-like
        The ``.rrd`` to write (overwritten: it belongs to this fresh run folder).
    run_id : str
        The run id (the Rerun recording id).
    viewer : str or None
        Also stream to a Rerun viewer (``--viewer``: ``"spawn"`` or an address).
    """
    traj = result.traj
    cuts: list[LinkCut] = []
    down: set[tuple[int, int]] = set()
    for ev in traj.events:  # the same records a swarm run logs: scheduled and [[link]] cuts
        if _link_change(ev.kind, ev.link, down):
            cuts.append(LinkCut(float(ev.t), frozenset(down)))
    from swarm.report import event_text

    events = tuple(RrdEvent(float(ev.t), event_text(ev), _event_level(ev.kind))
                   for ev in traj.events)
    data = RrdInput.from_arrays(
        run_id, traj.t, v_od=traj.v_od, omega=traj.omega, p=traj.p, q=traj.q,
        v_n=result.v_n, omega_n=result.omega_n, edges=exp.graph.edges, pins=exp.pins,
        events=events, cuts=cuts, tripped=traj.tripped, v_ref=traj.v_ref,
        omega_ref=traj.omega_ref,
    )  # fmt: skip
    return write_rrd(data, path, force=True, viewer=viewer)


_LOG_LEVELS = {1: "DEBUG", 2: "INFO", 3: "WARN", 4: "ERROR", 5: "CRITICAL"}
"""Rerun text-log level of each ``foxglove.LogLevel``."""
_WARN_KINDS = frozenset(
    {"drop", "drops", "cut", "late", "missed_deadline", "loss", "reject", "lost"})
_ERROR_KINDS = frozenset({"trip"})


def _event_level(kind: str) -> str:
    if kind in _ERROR_KINDS:
        return "ERROR"
    if kind in _WARN_KINDS:
        return "WARN"
    return "INFO"


def _link_change(kind: str, link: str | None, cut: set[tuple[int, int]]) -> bool:
    """Update the set of cut consensus links from a cut/restore event; True if it changed."""
    from bus.exceptions import BusError
    from bus.keys import PLANT, Link

    if kind not in ("cut", "restore") or not link:
        return False
    try:
        src, dst = Link.parse(link)
    except BusError:
        return False
    if PLANT in (src, dst):
        return False
    before = len(cut)
    if kind == "cut":
        cut.add((src, dst))
    else:
        cut.discard((src, dst))
    return len(cut) != before
