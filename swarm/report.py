"""The run report: settling, convergence rate, overshoot, sharing and relay-limit checks.

One pure function, :func:`build_report`, turns a :class:`Trajectory` (what the plant's state
messages hold, tick by tick, from islanding on) into the report that ``gridswarm simulate``,
``gridswarm run`` and ``gridswarm report`` all write, so the three agree by construction.
:meth:`Trajectory.from_records` builds the trajectory from a recording's messages
(:func:`read_trajectory` from an MCAP file).

References
----------
Talebi et al., arXiv:1608.08465, Section V: the convergence rate ``ln(0.01)/t_ss`` (quoted as its
magnitude) with the settling time of a 1% band.
"""

from __future__ import annotations

import math
import os
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from bus import messages as bm
from swarm.exceptions import RecordingError
from swarm.mcapio import Recorded, RunMetadata, iter_messages, read_metadata

__all__ = [
    "RELAY_OMEGA",
    "RELAY_V_PU",
    "Trajectory",
    "build_report",
    "event_text",
    "read_trajectory",
    "settling_time",
]

RELAY_V_PU = (0.88, 1.1)
"""Voltage relay limits, per unit of the voltage reference."""
RELAY_OMEGA = (295.3, 317.3)
"""Frequency relay limits, rad/s."""
_BAND = 0.01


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
    events : tuple of (float, str)
        Time and text of each event (for plots and the log).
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
    events: tuple[tuple[float, str], ...] = field(default=())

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
    def from_records(cls, records: Iterable[Recorded], meta: RunMetadata,
                     source: str = "<recording>") -> Trajectory:
        """The trajectory held by a recording's State and Event messages.

        One row per tick at which every DG's state was recorded (ticks in order), columns DG
        1..N; ``mp``, ``v_ref`` and ``omega_ref`` come from the run metadata, events from the
        Event messages (``(t, text)``, see :func:`event_text`). Records of other types are
        ignored.

        Raises
        ------
        RecordingError
            If the records hold no complete tick of states.
        """
        rows: dict[int, dict[int, bm.State]] = defaultdict(dict)
        events: list[tuple[float, str]] = []
        for rec in records:
            if isinstance(rec.msg, bm.State):
                rows[rec.msg.tick][rec.msg.dg] = rec.msg
            elif isinstance(rec.msg, bm.Event):
                events.append((rec.msg.t, event_text(rec.msg)))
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
            events=tuple(sorted(events, key=lambda e: e[0])),
        )  # fmt: skip


def read_trajectory(path: str | os.PathLike[str]) -> Trajectory:
    """The :class:`Trajectory` of a recorded run (``run.mcap``), from the file alone.

    Raises
    ------
    RecordingError
        Not a finished recording of ours, or no complete tick of states in it.
    """
    meta = read_metadata(path)
    return Trajectory.from_records(iter_messages(path, kinds=("state", "event")), meta,
                                   str(path))


def event_text(ev: bm.Event) -> str:
    """One line saying what an event was: its kind, link or DG, value and text.

    >>> event_text(bm.Event(run="r", tick=0, t=0.0, sender="plant/main", kind="cut",
    ...                     link="2->3", text="link 2->3 cut"))
    'cut 2->3: link 2->3 cut'
    """
    where = ev.link or (f"DG{ev.dg}" if ev.dg is not None else "")
    parts = [ev.kind]
    if where:
        parts.append(where)
    text = " ".join(parts)
    if ev.value is not None:
        text += f" ({ev.value:g})"
    if ev.text:
        text += f": {ev.text}"
    return text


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

    Settling time: the last time after t = 0 that a DG's error exceeds 1% of the largest error
    of any DG at t = 0 (voltage error ``v_od - V_ref``, frequency error ``omega - omega_ref``);
    the run's value is the largest over the DGs. Rate: ``ln(100) / t_settle`` (1/s), as the paper
    computes it. Overshoot: the largest excursion past the reference, opposite in sign to the
    DG's own error at t = 0, as a fraction of the largest error at t = 0. ``sharing_error``: the
    spread (max - min) of ``mP_i P_i`` over the running DGs at the end, rad/s.
    ``relay_violations``: every DG that leaves 0.88-1.1 p.u. voltage or 295.3-317.3 rad/s, with
    the first and last time outside and the extreme value.

    Returns
    -------
    dict
        JSON-ready; ``None`` marks a quantity that did not settle within the run.
    """
    alive = traj.alive()
    e_v = np.where(alive, traj.v_od - traj.v_ref, 0.0)
    e_w = np.where(alive, traj.omega - traj.omega_ref, 0.0)
    scale_v = float(np.max(np.abs(e_v[0]))) if len(traj.t) else 0.0
    scale_w = float(np.max(np.abs(e_w[0]))) if len(traj.t) else 0.0
    names = [f"DG{i + 1}" for i in range(traj.n_dg)]
    per_dg = {}
    for i, name in enumerate(names):
        per_dg[name] = {
            "final": {
                "v_od": float(traj.v_od[-1, i]),
                "omega": float(traj.omega[-1, i]),
                "P": float(traj.p[-1, i]),
                "Q": float(traj.q[-1, i]),
            },
            "tripped": bool(not alive[-1, i]),
            "t_settle_v": settling_time(traj.t, e_v[:, i], scale_v),
            "t_settle_f": settling_time(traj.t, e_w[:, i], scale_w),
            "overshoot_v": _overshoot(e_v[:, i], scale_v),
            "overshoot_f": _overshoot(e_w[:, i], scale_w),
        }
    t_v = _worst([d["t_settle_v"] for d in per_dg.values()])
    t_f = _worst([d["t_settle_f"] for d in per_dg.values()])
    t_end = float(traj.t[-1]) if len(traj.t) else 0.0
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
    }
    if messages is not None:
        report["messages"] = messages
    return report


def _overshoot(err: np.ndarray, scale: float) -> float:
    if scale <= 0.0 or err.size == 0:
        return 0.0
    sign = np.sign(err[0]) or 1.0
    past = np.max(-sign * err)
    return float(max(past, 0.0) / scale)


def _worst(values: list[float | None]) -> float | None:
    if any(v is None for v in values):
        return None
    return max(values) if values else None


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
