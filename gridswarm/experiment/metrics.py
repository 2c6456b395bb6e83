"""The run report: settling, convergence rate, overshoot, sharing and relay-limit checks.

One pure function, :func:`build_report`, turns a :class:`Trajectory` (what the plant's state
messages hold, tick by tick, from islanding on) into the report that ``gridswarm simulate``,
``gridswarm run`` and ``gridswarm report`` all write, so the three agree by construction.
:meth:`Trajectory.from_records` builds the trajectory from a recording's messages
(:func:`gridswarm.recording.readback.read_trajectory` from an MCAP file, in the
recording room: this module reads no file). The run's events that the report analyses, and how
each is said, are :mod:`gridswarm.experiment.events`.

References
----------
Talebi et al., arXiv:1608.08465, Section V: the convergence rate ``ln(0.01)/t_ss`` (quoted as its
magnitude) with the settling time of a 1% band.
"""

from __future__ import annotations

import logging
import math
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from bus import messages as bm
from bus.exceptions import BusError
from bus.keys import Link
from gridswarm.exceptions import RecordingError
from gridswarm.experiment.events import divergence, run_events
from gridswarm.experiment.run_metadata import RunMetadata

__all__ = [
    "RELAY_OMEGA",
    "RELAY_V_PU",
    "Trajectory",
    "build_report",
    "event_metrics",
    "final_graph",
    "reference_lost",
    "settling_time",
]

RELAY_V_PU = (0.88, 1.1)
"""Voltage relay limits, per unit of the voltage reference."""
RELAY_OMEGA = (295.3, 317.3)
"""Frequency relay limits, rad/s."""
_BAND = 0.01

log = logging.getLogger(__name__)
_FLOOR = 1e-2  # an event's scale is at least this part of the islanding's (its band 1e-4)


class Record(Protocol):
    """A recorded message as :meth:`Trajectory.from_records` reads it (e.g.
    :class:`gridswarm.recording.mcap.reader.Recorded`): the decoded message, or None."""

    @property
    def msg(self) -> bm.Message | None: ...


@dataclass(frozen=True)
class Trajectory:
    """Per-DG measurements sampled every control period from islanding (t = 0) on.

    Attributes
    ----------
    t : ndarray, shape (K,)
        Simulated time of each sample, s.
    v_od, omega, p, q : ndarray, shape (K, N)
        d-axis output voltage (V), angular frequency (rad/s), active (W) and reactive (var) power.
    mp : ndarray, shape (N,)
        Active-power droop coefficients, rad/s/W (for the sharing error).
    v_ref, omega_ref : float
        References, V and rad/s.
    tripped : ndarray of bool, shape (K, N), optional
        True where a DG has tripped; those samples are left out of every figure of merit.
    events : tuple of bus.messages.Event
        The run's event records in time order: the scenario's events as the plant applied them,
        live link commands, and the receivers' per-link summaries of drops and delays.
    edges : tuple of (int, int)
        The communication graph's links ``(j, i)`` (DG j sends to DG i), for
        ``reference_lost``.
    commands : tuple of bus.messages.LinkCommand
        The live link commands sent to the run (``gridswarm link``), as recorded.
    acks : tuple of bus.messages.LinkAck
        The members' acknowledgements of them (which member applied which, at which tick).
    """

    t: np.ndarray
    v_od: np.ndarray
    omega: np.ndarray
    p: np.ndarray
    q: np.ndarray
    mp: np.ndarray
    v_ref: float = 380.0
    omega_ref: float = 2.0 * math.pi * 50.0
    tripped: np.ndarray | None = None
    events: tuple[bm.Event, ...] = field(default=())
    edges: tuple[tuple[int, int], ...] = field(default=())
    commands: tuple[bm.LinkCommand, ...] = field(default=())
    acks: tuple[bm.LinkAck, ...] = field(default=())

    @property
    def n_dg(self) -> int:
        """Number of DGs."""
        return self.v_od.shape[1]

    def alive(self) -> np.ndarray:
        """Boolean (K, N): samples of DGs that have not tripped."""
        if self.tripped is None:
            return np.ones(self.v_od.shape, dtype=bool)
        return ~self.tripped

    @classmethod
    def from_records(cls, records: Iterable[Record], meta: RunMetadata,
                     source: str = "<recording>") -> Trajectory:
        """The trajectory held by a recording's State and Event messages.

        One row per tick at which every DG's state was recorded (ticks in order), columns DG
        1..N; ``mp``, ``v_ref``, ``omega_ref`` and the graph's edges come from the run
        metadata, events from the Event messages (in time order), live commands and their
        acknowledgements from the LinkCommand and LinkAck messages. Records of other types
        are ignored.

        Raises
        ------
        RecordingError
            If the records hold no complete tick of states.
        """
        rows: dict[int, dict[int, bm.State]] = defaultdict(dict)
        events: list[bm.Event] = []
        commands: list[bm.LinkCommand] = []
        acks: list[bm.LinkAck] = []
        for rec in records:
            if isinstance(rec.msg, bm.State):  # the first of a tick counts, not a later copy
                rows[rec.msg.tick].setdefault(rec.msg.dg, rec.msg)
            elif isinstance(rec.msg, bm.Event):
                events.append(rec.msg)
            elif isinstance(rec.msg, bm.LinkCommand):
                commands.append(rec.msg)
            elif isinstance(rec.msg, bm.LinkAck):
                acks.append(rec.msg)
        n = meta.n_dg or max((dg for row in rows.values() for dg in row), default=0)
        ticks = sorted(k for k, row in rows.items() if len(row) == n and n > 0)
        if not ticks:
            raise RecordingError(
                f"{source}: no tick with the state of every DG ({n}) in this recording"
            )
        grid = {name: np.empty((len(ticks), n)) for name in ("v_od", "omega", "p", "q")}
        tripped = np.zeros((len(ticks), n), dtype=bool)
        t = np.empty(len(ticks))
        for r, k in enumerate(ticks):
            row = rows[k]
            t[r] = row[1].t
            for dg in range(1, n + 1):
                st = row[dg]
                for name in grid:
                    grid[name][r, dg - 1] = getattr(st, name)
                tripped[r, dg - 1] = st.tripped
        mp = np.array(meta.mp, dtype=float) if len(meta.mp) == n else np.full(n, np.nan)
        return cls(
            t=t, v_od=grid["v_od"], omega=grid["omega"], p=grid["p"], q=grid["q"], mp=mp,
            v_ref=meta.v_ref, omega_ref=meta.omega_ref,
            tripped=tripped if tripped.any() else None,
            events=tuple(sorted(events, key=lambda e: e.t)),
            edges=tuple((int(j), int(i)) for j, i in meta.edges),
            commands=tuple(commands), acks=tuple(acks),
        )  # fmt: skip


def settling_time(t: np.ndarray, err: np.ndarray, scale: float) -> float | None:
    """Last time ``|err|`` exceeds ``0.01 * scale``; ``None`` if it is still outside at the end.

    Examples
    --------
    >>> t = np.linspace(0.0, 1.0, 101)
    >>> settling_time(t, np.exp(-10 * t), 1.0)  # exp(-10 t) = 0.01 at t = 0.46
    0.46
    >>> settling_time(t, np.ones(101), 1.0) is None
    True
    """
    if scale <= 0.0:
        return 0.0
    outside = np.flatnonzero(np.abs(err) > _BAND * scale)
    if outside.size == 0:
        return 0.0
    if outside[-1] == len(t) - 1:
        return None
    return float(t[outside[-1]])


def build_report(
    traj: Trajectory,
    *,
    run: str,
    scenario: str,
    pins: tuple[int, ...] | list[int],
    wall_s: float,
    messages: dict | None = None,
) -> dict:
    """Compute the report of one run.

    Settling time: the last time after t = 0 and before the first event that a DG's error
    exceeds 1% of the largest error of any DG at t = 0 (voltage error ``v_od - V_ref``,
    frequency error ``omega - omega_ref``); the run's value is the largest over the DGs. Rate:
    ``ln(100) / t_settle`` (1/s), as the paper computes it. Overshoot: the largest excursion
    past the reference, opposite in sign to the DG's own error at t = 0, as a fraction of the
    largest error at t = 0 (before the first event too). ``sharing_error``: the spread
    (max - min) of ``mP_i P_i`` over the running DGs at the end, rad/s. ``relay_violations``:
    every DG that leaves 0.88-1.1 p.u. voltage or 295.3-317.3 rad/s, with the first and last
    time outside and the extreme value.

    ``events``: the islanding at t = 0 and every event of the run (see :func:`run_events`),
    each with its own analysis (:func:`event_metrics`) from its time to the next event's.
    ``reference_lost``: the DGs that no running pinned DG reaches in the communication graph
    in force at the end (:func:`final_graph`; the selector's reachability);
    ``reference_error``: each running DG's final ``|v_od - v_ref|`` (V) and
    ``|omega - omega_ref|`` (rad/s). ``diverged``: where the run left the plant's physical
    envelope (:func:`divergence`), None if it did not. A DG that has tripped is left out of
    every figure of merit from its trip on.

    Returns
    -------
    dict
        JSON-ready; ``None`` marks a quantity that did not settle within the run.
    """
    alive = traj.alive()
    e_v = np.where(alive, traj.v_od - traj.v_ref, 0.0)
    e_w = np.where(alive, traj.omega - traj.omega_ref, 0.0)
    events = _windows(run_events(traj.events, traj.commands, traj.acks))
    t_next = events[0]["t_next"]  # the islanding transient lasts until the next event
    k_end = len(traj.t) if t_next is None else _index_at(traj.t, t_next) + 1
    island = slice(0, k_end)
    scale_v = float(np.max(np.abs(e_v[0]))) if len(traj.t) else 0.0
    scale_w = float(np.max(np.abs(e_w[0]))) if len(traj.t) else 0.0
    names = [f"DG{i + 1}" for i in range(traj.n_dg)]
    per_dg = {}
    t_island = traj.t[island]
    settle_v: list[float | None] = []
    settle_f: list[float | None] = []
    for i, name in enumerate(names):
        settle_v.append(settling_time(t_island, e_v[island, i], scale_v))
        settle_f.append(settling_time(t_island, e_w[island, i], scale_w))
        per_dg[name] = {
            "final": {
                "v_od": float(traj.v_od[-1, i]),
                "omega": float(traj.omega[-1, i]),
                "P": float(traj.p[-1, i]),
                "Q": float(traj.q[-1, i]),
            },
            "tripped": bool(not alive[-1, i]),
            "t_settle_v": settle_v[-1],
            "t_settle_f": settle_f[-1],
            "overshoot_v": _overshoot(e_v[island, i], scale_v),
            "overshoot_f": _overshoot(e_w[island, i], scale_w),
        }
    t_v = _worst(settle_v)
    t_f = _worst(settle_f)
    t_end = float(traj.t[-1]) if len(traj.t) else 0.0
    lost = reference_lost(traj, pins)
    report = {
        "run": run,
        "scenario": scenario,
        "pins": [int(p) for p in pins],
        "t_end": t_end,
        "wall_s": float(wall_s),
        "rtf": float(t_end / wall_s) if wall_s > 0 else None,
        "dg": per_dg,
        "t_settle_v": t_v,
        "t_settle_f": t_f,
        "rate_v": _rate(t_v),
        "rate_f": _rate(t_f),
        "sharing_error": _sharing(traj, alive),
        "relay_violations": _violations(traj, alive, names),
        "events": [{**ev, **event_metrics(traj, ev["t"], ev.get("t_next"), ev["kind"])}
                   for ev in events],
        "reference_lost": lost,
        "reference_error": {
            name: None if not alive[-1, i] else {
                "v": float(abs(traj.v_od[-1, i] - traj.v_ref)),
                "f": float(abs(traj.omega[-1, i] - traj.omega_ref)),
            } for i, name in enumerate(names)
        },
    }
    report["diverged"] = divergence(traj.events)
    if messages is not None:
        report["messages"] = messages
    return report


def event_metrics(traj: Trajectory, t0: float, t1: float | None, kind: str = "") -> dict:
    """What followed one event, from ``t0`` to the next event's time ``t1`` (None: the end).

    ``per_dg``, for each DG running after the event: ``settle_v`` and ``settle_f``, the
    seconds after ``t0`` until its deviation from the reference stays within 1% of the event's
    largest deviation (that of every DG over the window; the band is at least 1e-4 of the
    islanding transient's largest error, below which a deviation is numerical noise; for the
    islanding itself the largest error at t = 0, as the top-level ``t_settle_*``), None if
    it is still outside at ``t1``; ``max_dev_v`` (V), ``max_dev_f`` (rad/s); the rates
    ``ln(100) / settle`` (1/s). The event's own ``settle_*`` and ``rate_*`` are the slowest
    DG's. A DG that has tripped is left out from its trip on (and out of ``per_dg`` when it
    runs for less than two samples of the window, as at its own trip).
    """
    k0 = _index_at(traj.t, t0)
    k1 = len(traj.t) if t1 is None else _index_at(traj.t, t1) + 1
    window = slice(k0, max(k1, k0 + 1))
    t = np.round(traj.t[window] - traj.t[k0], 12)
    alive = traj.alive()[window]
    dev_v = np.where(alive, traj.v_od[window] - traj.v_ref, 0.0)
    dev_f = np.where(alive, traj.omega[window] - traj.omega_ref, 0.0)
    first = traj.alive()[0]
    island_v = float(np.max(np.abs(np.where(first, traj.v_od[0] - traj.v_ref, 0.0))))
    island_f = float(np.max(np.abs(np.where(first, traj.omega[0] - traj.omega_ref, 0.0))))
    if kind == "islanding":
        scale_v, scale_f = island_v, island_f
    else:  # a band under 1e-4 of the islanding transient's largest error is numerical noise
        scale_v = max(float(np.max(np.abs(dev_v))), _FLOOR * island_v)
        scale_f = max(float(np.max(np.abs(dev_f))), _FLOOR * island_f)
    per_dg = {}
    for i in np.flatnonzero(alive.sum(axis=0) >= min(2, len(t))):
        sv = settling_time(t, dev_v[:, i], scale_v)
        sf = settling_time(t, dev_f[:, i], scale_f)
        per_dg[f"DG{i + 1}"] = {
            "settle_v": sv, "settle_f": sf,
            "max_dev_v": float(np.max(np.abs(dev_v[:, i]))),
            "max_dev_f": float(np.max(np.abs(dev_f[:, i]))),
            "rate_v": _rate(sv), "rate_f": _rate(sf),
        }  # fmt: skip
    settle_v = _worst([d["settle_v"] for d in per_dg.values()])
    settle_f = _worst([d["settle_f"] for d in per_dg.values()])
    return {"settle_v": settle_v, "settle_f": settle_f, "rate_v": _rate(settle_v),
            "rate_f": _rate(settle_f), "per_dg": per_dg}


def final_graph(traj: Trajectory) -> tuple[set[tuple[int, int]], set[int]]:
    """The links in force at the end of a run, and the DGs still running.

    The graph's links less those cut at the end (``cut`` / ``restore`` events in time order:
    scheduled, ``[[link]]`` windows and live), and less every link from or to a tripped DG.
    """
    cut: set[tuple[int, int]] = set()
    for ev in sorted(traj.events, key=lambda e: e.t):
        if ev.kind in ("cut", "restore") and ev.link:
            try:
                link = Link.parse(ev.link)
            except BusError:
                continue
            (cut.add if ev.kind == "cut" else cut.discard)(link)
    running = {int(i) + 1 for i in np.flatnonzero(traj.alive()[-1])} if len(traj.t) else set()
    links = {(j, i) for j, i in traj.edges
             if (j, i) not in cut and j in running and i in running}
    return links, running


def reference_lost(traj: Trajectory, pins: Iterable[int]) -> list[int]:
    """The running DGs that no running pinned DG reaches in the graph in force at the end.

    >>> t = np.zeros(1); x = np.zeros((1, 3))
    >>> traj = Trajectory(t=t, v_od=x, omega=x, p=x, q=x, mp=np.ones(3),
    ...                   edges=((1, 2), (2, 3), (3, 1)))
    >>> reference_lost(traj, [1])
    []
    >>> cut = bm.Event(run="r", tick=0, t=0.0, sender="plant/main", kind="cut", link="2->3")
    >>> from dataclasses import replace
    >>> reference_lost(replace(traj, events=(cut,)), [1])
    [3]
    """
    from selector.graphs import reached_by

    links, running = final_graph(traj)
    return sorted(running - reached_by(links, [p for p in pins if p in running]))


def _overshoot(err: np.ndarray, scale: float) -> float:
    if scale <= 0.0 or err.size == 0:
        return 0.0
    sign = np.sign(err[0]) or 1.0
    past = np.max(-sign * err)
    return float(max(past, 0.0) / scale)


def _windows(events: list[dict]) -> list[dict]:
    """Each event with ``t_next``: the time of the next event after it (None for the last).

    A live command that changed nothing (nobody confirmed it, or it matched no link) does not
    end the window of the event before it.
    """
    times = sorted({ev["t"] for ev in events if ev.get("links", True)})
    out = []
    for ev in events:
        later = [t for t in times if t > ev["t"]]
        out.append({**ev, "t_next": later[0] if later else None})
    return out


def _index_at(t: np.ndarray, when: float) -> int:
    """The first sample at or after ``when`` (the last one if none)."""
    k = int(np.searchsorted(t, when - 1e-12))
    return min(k, len(t) - 1)


def _worst(values: list[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    if len(known) < len(values):
        return None
    return max(known) if known else None


def _rate(t_settle: float | None) -> float | None:
    if t_settle is None or t_settle <= 0.0:
        return None
    return math.log(100.0) / t_settle


def _sharing(traj: Trajectory, alive: np.ndarray) -> float:
    running = alive[-1]
    if not running.any():
        return 0.0
    shares = traj.mp[running] * traj.p[-1, running]
    return float(np.max(shares) - np.min(shares))


def _violations(traj: Trajectory, alive: np.ndarray, names: list[str]) -> list[dict]:
    v_lo, v_hi = (limit * traj.v_ref for limit in RELAY_V_PU)
    found = []
    for kind, values, lo, hi in (
        ("voltage", traj.v_od, v_lo, v_hi),
        ("frequency", traj.omega, *RELAY_OMEGA),
    ):
        outside = alive & ((values < lo) | (values > hi))
        for i in np.flatnonzero(outside.any(axis=0)):
            idx = np.flatnonzero(outside[:, i])
            col = values[idx, i]
            extreme = col[np.argmax(np.maximum(lo - col, col - hi))]
            found.append({
                "dg": names[i],
                "kind": kind,
                "t_first": float(traj.t[idx[0]]),
                "t_last": float(traj.t[idx[-1]]),
                "extreme": float(extreme),
            })
    return found
