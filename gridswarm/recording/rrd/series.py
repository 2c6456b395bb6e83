"""What a run's ``.rrd`` draws: the data, gathered from arrays or recorded messages, no Rerun.

:mod:`gridswarm.recording.rrd.writer` (and :mod:`gridswarm.recording.rrd.check`, which reads a
file back) alone call the Rerun SDK; :mod:`gridswarm.recording.rrd.layout` decides how things
look (colours, the graph's drawing, the event log's order); this module holds what is drawn:
:class:`RrdInput` (per DG a :class:`DgSeries` of measured states and a :class:`SetpointSeries`,
the :class:`RrdEvent` log, the link history as :class:`LinkCut`, the :class:`Trip` of each DG,
the processes' :class:`LogLine`, the references and :class:`RelayLimits`), built from aligned
arrays (:meth:`RrdInput.from_arrays`; for ``gridswarm simulate`` :func:`simulation_input`) or,
batch by batch, from recorded messages (:class:`RrdCollector`), with the text-log level of each
event (:func:`event_level`).

References
----------
Talebi, Manaffam, Jain, Behal, arXiv:1608.08465, Section II (the quantities plotted) and
Section V (the relay limits quoted in the case studies).

Examples
--------
>>> data = RrdInput.from_arrays("demo", np.arange(3) * 1e-3, v_od=np.full((3, 2), 380.0),
...     omega=np.full((3, 2), 314.16), p=np.zeros((3, 2)), q=np.zeros((3, 2)),
...     edges=((1, 2), (2, 1)), pins=(1,))
>>> [s.dg for s in data.states], data.pins
([1, 2], (1,))
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from bus import messages as bm
from bus.exceptions import BusError
from bus.keys import PLANT, Link
from gridswarm.exceptions import RecordingError

if TYPE_CHECKING:
    from gridswarm.experiment.engine import SimResult
    from gridswarm.experiment.run_metadata import RunMetadata
    from gridswarm.experiment.scenario import Experiment

__all__ = [
    "LIMITS",
    "DgSeries",
    "LinkCut",
    "LogLine",
    "RelayLimits",
    "RrdCollector",
    "RrdEvent",
    "RrdInput",
    "Series",
    "SetpointSeries",
    "Trip",
    "event_level",
    "link_change",
    "simulation_input",
]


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
class Series:
    """What every series has: the DG and the simulated time of each sample.

    Attributes
    ----------
    dg : int
        DG number, 1-based.
    t : numpy.ndarray
        Simulated time, s, shape (K,).
    """

    dg: int
    t: np.ndarray


@dataclass(frozen=True)
class DgSeries(Series):
    """One DG's measured state over time (one entry per plant State message or sample).

    Attributes
    ----------
    v_od, omega, p, q : numpy.ndarray
        d-axis output voltage (V), angular frequency (rad/s), filtered active (W) and reactive
        (var) power, shape (K,) each.
    wall_ns : numpy.ndarray or None
        Wall-clock time of each sample, integer ns since the Unix epoch, shape (K,); None for
        samples that have none (``gridswarm simulate``): they go on ``sim_time`` only.
    """

    v_od: np.ndarray
    omega: np.ndarray
    p: np.ndarray
    q: np.ndarray
    wall_ns: np.ndarray | None = None


@dataclass(frozen=True)
class SetpointSeries(Series):
    """One agent's set points over time: V_n (V) and omega_n (rad/s), shape (K,) each, and the
    wall-clock time of each (as :attr:`DgSeries.wall_ns`)."""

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
class LogLine(RrdEvent):
    """One log record of process ``member`` (``"agent/dg3"``): a text entry as an event's is,
    at simulated time ``t`` (s); ``wall_ns`` is when it was received."""

    member: str = ""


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


def simulation_input(exp: Experiment, result: SimResult, run_id: str) -> RrdInput:
    """What the ``.rrd`` of ``gridswarm simulate`` draws, from its in-memory result.

    Parameters
    ----------
    exp : gridswarm.experiment.scenario.Experiment
        The resolved scenario (graph, pins, events).
    result : gridswarm.experiment.engine.SimResult
        ``traj`` (a ``gridswarm.experiment.metrics.Trajectory``) and the set points ``omega_n``,
        ``v_n``.
    run_id : str
        The run id (the Rerun recording id).
    """
    traj = result.traj
    cuts: list[LinkCut] = []
    down: set[tuple[int, int]] = set()
    for ev in traj.events:  # the same records a swarm run logs: scheduled and [[link]] cuts
        if link_change(ev.kind, ev.link, down):
            cuts.append(LinkCut(float(ev.t), frozenset(down)))
    from gridswarm.experiment.events import event_text

    events = tuple(RrdEvent(float(ev.t), event_text(ev), event_level(ev.kind))
                   for ev in traj.events)  # fmt: skip
    return RrdInput.from_arrays(
        run_id, traj.t, v_od=traj.v_od, omega=traj.omega, p=traj.p, q=traj.q,
        v_n=result.v_n, omega_n=result.omega_n, edges=exp.edges, pins=exp.pins,
        events=events, cuts=cuts, tripped=traj.tripped, v_ref=traj.v_ref,
        omega_ref=traj.omega_ref,
    )  # fmt: skip


class RrdCollector:
    """Gather what the ``.rrd`` draws from recorded messages, batch by batch.

    The series are kept only until :meth:`drain` hands them out, so a recorder that drains
    every so often holds a bounded amount whatever the run's length; events and the link
    history (a few per run) are kept for :meth:`RrdStream.finish`.

    Examples
    --------
    >>> from gridswarm.experiment.run_metadata import RunMetadata
    >>> c = RrdCollector()
    >>> c.feed(5, bm.Setpoint(run="r", tick=0, t=0.0, sender="agent/dg1", dg=1, omega_n=314.0,
    ...                       v_n=381.0))
    >>> c.drain(RunMetadata(run="r")).setpoints[0].v_n.tolist()
    [381.0]
    >>> c.drain(RunMetadata(run="r")).setpoints
    ()
    """

    def __init__(self) -> None:
        self._states: dict[int, list[list[float]]] = {}  # columns: log time, t, values ...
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
        if isinstance(msg, bm.State):
            self._state(log_time, msg)
        elif isinstance(msg, bm.Setpoint):
            cols = self._setpoints.get(msg.dg)
            if cols is None:
                cols = self._setpoints[msg.dg] = [[] for _ in range(4)]
            for col, value in zip(cols, (log_time, msg.t, msg.v_n, msg.omega_n), strict=True):
                col.append(value)
        elif isinstance(msg, bm.Log):
            self._logs.append(LogLine(self._now_t, f"{msg.name}: {msg.message}",
                                      _LOG_LEVELS.get(msg.level, "INFO"), log_time,
                                      member=msg.sender))  # fmt: skip
        elif isinstance(msg, bm.Event):
            from gridswarm.experiment.events import event_text

            self._events.append(RrdEvent(msg.t, event_text(msg), event_level(msg.kind),
                                         log_time))  # fmt: skip
            if msg.kind == "trip" and msg.dg is not None:
                self._trip(msg.dg, msg.t, log_time)
            if link_change(msg.kind, msg.link, self._cut):
                self._history.append(LinkCut(msg.t, frozenset(self._cut), log_time))

    def _state(self, log_time: int, msg: bm.State) -> None:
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

    def drain(self, meta: RunMetadata) -> RrdInput:
        """The :class:`RrdInput` of the points and events fed since the previous call, then
        forget them (the link history is kept whole: :meth:`RrdStream.finish` draws it).

        ``meta`` is the run's :class:`gridswarm.experiment.run_metadata.RunMetadata` (graph, pins,
        references).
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


_LOG_LEVELS = {1: "DEBUG", 2: "INFO", 3: "WARN", 4: "ERROR", 5: "CRITICAL"}
"""Rerun text-log level of each ``foxglove.LogLevel``."""
_WARN_KINDS = frozenset(
    {"drop", "drops", "cut", "late", "missed_deadline", "loss", "reject", "lost"})
_ERROR_KINDS = frozenset({"trip"})


def event_level(kind: str) -> str:
    """The text-log level of an event of ``kind``: a trip is an error, a loss a warning.

    >>> event_level("trip"), event_level("drops"), event_level("load")
    ('ERROR', 'WARN', 'INFO')
    """
    if kind in _ERROR_KINDS:
        return "ERROR"
    if kind in _WARN_KINDS:
        return "WARN"
    return "INFO"


def link_change(kind: str, link: str | None, cut: set[tuple[int, int]]) -> bool:
    """Update the set of cut consensus links from a cut/restore event; True if it changed.

    >>> cut = set()
    >>> link_change("cut", "2->3", cut), cut, link_change("cut", "plant->3", cut)
    (True, {(2, 3)}, False)
    """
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
