"""Rerun ``.rrd`` files of a run: every Rerun call of the project lives in this module.

A run's ``.rrd`` is derived data (the MCAP is the record) laid out for a person to look at:

- ``voltage/dg<i>``, ``frequency/dg<i>``: each DG's d-axis output voltage v_od (V) and angular
  frequency omega (rad/s), with the references and the relay limits as reference lines under
  ``voltage/limits`` and ``frequency/limits`` (0.88-1.1 p.u. of 380 V; 295.3-317.3 rad/s);
- ``power/P/dg<i>``, ``power/Q/dg<i>``: filtered active and reactive power (W, var);
- ``setpoint/V_n/dg<i>``, ``setpoint/omega_n/dg<i>``: the secondary control's droop set points;
- ``graph``: the communication graph (an edge j -> i when DG j sends to DG i), pinned DGs drawn
  red, the links in service updated whenever a cut starts or ends (``graph/cut`` holds the cut
  ones);
- ``events``: load steps, cuts, drops, missed deadlines, restarts, as text entries.

Every series is logged in batches with ``send_columns`` on two timelines, ``sim_time`` (simulated
seconds since islanding) and ``wall_time`` (when it happened). A blueprint stored in the file
opens it laid out: voltage, frequency, power (and set points), the graph and the event log.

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
    "RelayLimits",
    "RrdCollector",
    "RrdEvent",
    "RrdInput",
    "RrdStream",
    "SetpointSeries",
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
        Wall-clock time of each sample, integer ns since the Unix epoch, shape (K,); None lets
        :func:`write_rrd` place the samples at ``RrdInput.start_wall_ns + t``.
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
    """

    t: float
    cut: frozenset[tuple[int, int]]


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
    v_ref, omega_ref : float
        References drawn as lines, V and rad/s.
    limits : RelayLimits
        Relay limits drawn as lines.
    start_wall_ns : int
        Wall-clock time of ``t = 0`` for series without their own ``wall_ns``.
    """

    run: str
    states: tuple[DgSeries, ...]
    setpoints: tuple[SetpointSeries, ...] = ()
    edges: tuple[tuple[int, int], ...] = ()
    pins: tuple[int, ...] = ()
    events: tuple[RrdEvent, ...] = ()
    cuts: tuple[LinkCut, ...] = ()
    v_ref: float = 380.0
    omega_ref: float = 2.0 * math.pi * 50.0
    limits: RelayLimits = field(default_factory=RelayLimits)
    start_wall_ns: int = 0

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
        v_ref: float = 380.0,
        omega_ref: float = 2.0 * math.pi * 50.0,
        start_wall_ns: int = 0,
    ) -> RrdInput:
        """Build the input from aligned arrays: ``t`` of shape (K,), the rest (K, N).

        Column ``i - 1`` belongs to DG ``i``. ``edges`` may be a ``networkx.DiGraph``'s edges.
        """
        t = np.asarray(t, dtype=float)
        arrays = [np.asarray(a, dtype=float) for a in (v_od, omega, p, q)]
        for name, a in zip(("v_od", "omega", "p", "q"), arrays, strict=True):
            if a.ndim != 2 or a.shape[0] != t.shape[0]:
                raise RecordingError(f"{name}: expected shape ({t.shape[0]}, N), got {a.shape}")
        n = arrays[0].shape[1]
        states = tuple(
            DgSeries(i + 1, t, *(a[:, i] for a in arrays)) for i in range(n)
        )
        setpoints: tuple[SetpointSeries, ...] = ()
        if v_n is not None and omega_n is not None:
            vn, wn = np.asarray(v_n, dtype=float), np.asarray(omega_n, dtype=float)
            setpoints = tuple(SetpointSeries(i + 1, t, vn[:, i], wn[:, i]) for i in range(n))
        return cls(
            run=run,
            states=states,
            setpoints=setpoints,
            edges=tuple((int(j), int(i)) for j, i in edges),
            pins=tuple(int(x) for x in pins),
            events=tuple(events),
            cuts=tuple(cuts),
            v_ref=v_ref,
            omega_ref=omega_ref,
            start_wall_ns=int(start_wall_ns),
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
    from swarm.mcapio import iter_messages, read_metadata

    meta = read_metadata(mcap)
    collector = RrdCollector()
    with RrdStream(meta.run, path, edges=meta.edges, pins=meta.pins, force=force) as stream:
        for n, rec in enumerate(iter_messages(mcap, kinds=("state", "setpoint", "event")), 1):
            collector.feed(rec.log_time, rec.msg)
            if n % batch == 0:
                stream.push(collector.drain(meta))
        stream.push(collector.drain(meta))
        stream.finish(collector.drain(meta))
    assert stream.path is not None
    return stream.path


def blueprint() -> Any:
    """The layout stored in every file: voltage, frequency; power/set points, graph, events."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="/voltage", name="Voltage v_od (V)"),
                rrb.TimeSeriesView(origin="/frequency", name="Frequency omega (rad/s)"),
            ),
            rrb.Horizontal(
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="/power", name="Power P (W), Q (var)"),
                    rrb.TimeSeriesView(origin="/setpoint", name="Set points"),
                ),
                rrb.GraphView(origin="/graph", name="Communication graph"),
                rrb.TextLogView(origin="/events", name="Events"),
            ),
        ),
        collapse_panels=True,
    )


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


def _time_columns(t: np.ndarray, wall_ns: np.ndarray | None, start_wall_ns: int) -> list[Any]:
    import rerun as rr

    t_ns = np.round(np.asarray(t, dtype=float) * 1e9).astype(np.int64)
    if wall_ns is None:
        wall = t_ns + np.int64(start_wall_ns)
    else:
        wall = np.asarray(wall_ns, dtype=np.int64)
    return [
        rr.TimeColumn("sim_time", duration=t_ns.astype("timedelta64[ns]")),
        rr.TimeColumn("wall_time", timestamp=wall.astype("datetime64[ns]")),
    ]


_PALETTE = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)  # fmt: skip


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
        times = _time_columns(s.t, s.wall_ns, data.start_wall_ns)
        c, d = _color(s.dg), s.dg
        _send_series(rec, f"voltage/dg{d}", f"DG{d} v_od", c, times, s.v_od, styled=styled)
        _send_series(rec, f"frequency/dg{d}", f"DG{d} omega", c, times, s.omega, styled=styled)
        _send_series(rec, f"power/P/dg{d}", f"DG{d} P", c, times, s.p, styled=styled)
        _send_series(rec, f"power/Q/dg{d}", f"DG{d} Q", c, times, s.q, 1.0, styled=styled)
        if len(s.t):
            t_lo, t_hi = min(t_lo, float(s.t[0])), max(t_hi, float(s.t[-1]))
    for s in data.setpoints:
        times = _time_columns(s.t, s.wall_ns, data.start_wall_ns)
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
    times = _time_columns(np.array([t_lo, t_hi]), None, data.start_wall_ns)
    lim = data.limits
    red, grey = (200, 30, 30), (90, 90, 90)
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


def _node_positions(dgs: Sequence[int]) -> list[tuple[float, float]]:
    n = max(len(dgs), 1)
    return [
        (200.0 * math.sin(2 * math.pi * k / n), -200.0 * math.cos(2 * math.pi * k / n))
        for k in range(len(dgs))
    ]


def _log_graph(rec: Any, data: RrdInput) -> None:
    import rerun as rr

    dgs = data.dgs
    if not dgs:
        return
    pins = set(data.pins)
    ids = [f"dg{d}" for d in dgs]
    labels = [f"DG{d} (pinned)" if d in pins else f"DG{d}" for d in dgs]
    colors = [(214, 39, 40) if d in pins else (31, 119, 180) for d in dgs]
    radii = [18.0 if d in pins else 12.0 for d in dgs]
    pos = _node_positions(dgs)
    rec.log(
        "graph",
        rr.GraphNodes(ids, positions=pos, labels=labels, colors=colors, radii=radii,
                      show_labels=True),
        static=True,
    )  # fmt: skip
    rec.log(
        "graph/cut",
        rr.GraphNodes(ids, positions=pos, colors=[(170, 170, 170)] * len(ids), radii=4.0,
                      show_labels=False),
        static=True,
    )  # fmt: skip
    edges = list(data.edges)
    history = [LinkCut(0.0, frozenset())] if not data.cuts or data.cuts[0].t > 0 else []
    history += list(data.cuts)
    t = np.array([h.t for h in history])
    times = _time_columns(t, None, data.start_wall_ns)
    up = [[(f"dg{j}", f"dg{i}") for j, i in edges if (j, i) not in h.cut] for h in history]
    down = [[(f"dg{j}", f"dg{i}") for j, i in sorted(h.cut)] for h in history]
    for entity, batches in (("graph", up), ("graph/cut", down)):
        flat = [e for b in batches for e in b]
        cols = rr.GraphEdges.columns(edges=flat, graph_type=["directed"] * len(flat)).partition(
            [len(b) for b in batches]
        )
        rec.send_columns(entity, indexes=times, columns=cols)


def _log_events(rec: Any, data: RrdInput) -> None:
    import rerun as rr

    if not data.events:
        return
    events = sorted(data.events, key=lambda e: e.t)
    t = np.array([e.t for e in events], dtype=float)
    wall = None
    if all(e.wall_ns is not None for e in events):
        wall = np.array([e.wall_ns for e in events], dtype=np.int64)
    times = _time_columns(t, wall, data.start_wall_ns)
    cols = rr.TextLog.columns(text=[e.text for e in events], level=[e.level for e in events])
    rec.send_columns("events", indexes=times, columns=cols)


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
        import rerun as rr

        self.path = Path(path) if path is not None else None
        self.every_s = every_s
        self._next = 0.0
        self._styled: set[str] = set()
        self._span = (math.inf, -math.inf)
        self._rec: Any = None
        self._tmp: Path | None = None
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
        """Send the series of ``batch`` (points not sent before)."""
        if self._rec is None:
            return
        self._next = time.monotonic() + self.every_s
        lo, hi = _log_series(self._rec, batch, self._styled)
        self._span = (min(self._span[0], lo), max(self._span[1], hi))

    def finish(self, final: RrdInput) -> None:
        """Send what is drawn over the whole run: reference lines, link history, events."""
        if self._rec is None:
            return
        lo, hi = self._span
        if lo <= hi:
            _log_references(self._rec, final, lo, hi)
        _log_graph(self._rec, final)
        _log_events(self._rec, final)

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
        self._start_ns: int | None = None

    def feed(self, log_time: int, msg: object) -> None:
        """Take one decoded message (anything but a State, Setpoint or Event is ignored)."""
        from bus import messages as bm

        if isinstance(msg, bm.State):
            cols = self._states.get(msg.dg)
            if cols is None:
                cols = self._states[msg.dg] = [[] for _ in range(6)]
            if self._start_ns is None:
                self._start_ns = int(log_time - round(msg.t * 1e9))
            for col, value in zip(cols, (log_time, msg.t, msg.v_od, msg.omega, msg.p, msg.q),
                                  strict=True):  # fmt: skip
                col.append(value)
        elif isinstance(msg, bm.Setpoint):
            cols = self._setpoints.get(msg.dg)
            if cols is None:
                cols = self._setpoints[msg.dg] = [[] for _ in range(4)]
            for col, value in zip(cols, (log_time, msg.t, msg.v_n, msg.omega_n), strict=True):
                col.append(value)
        elif isinstance(msg, bm.Event):
            from swarm.report import event_text

            self._events.append(RrdEvent(msg.t, event_text(msg), _event_level(msg.kind),
                                         log_time))  # fmt: skip
            if _link_change(msg.kind, msg.link, self._cut):
                self._history.append(LinkCut(msg.t, frozenset(self._cut)))

    def drain(self, meta: Any) -> RrdInput:
        """The :class:`RrdInput` of the points fed since the previous call, then forget them.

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
        self._states.clear()
        self._setpoints.clear()
        return RrdInput(
            run=meta.run, states=states, setpoints=setpoints, edges=meta.edges, pins=meta.pins,
            events=tuple(self._events), cuts=tuple(self._history), v_ref=meta.v_ref,
            omega_ref=meta.omega_ref,
            start_wall_ns=self._start_ns if self._start_ns is not None else meta.created_ns,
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
        events=events, cuts=cuts, v_ref=traj.v_ref, omega_ref=traj.omega_ref,
        start_wall_ns=time.time_ns(),
    )  # fmt: skip
    return write_rrd(data, path, force=True, viewer=viewer)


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
