"""Stability limits of the sampled loop (:mod:`swarm.loop`): period, delays and gains.

Each limit is found by bisection on the loop's spectral radius: the largest control period
``ts`` for the scenario's gains, the largest uniform delay on the consensus links and on the
measurement path, and the gains ``c_v``, ``c_w``, ``c_p`` beyond which the loop goes unstable
at the scenario's ``ts``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from agents.control import ControlGains
from plant.linear import Linearisation
from swarm.loop import MARGINAL, closed_loop, discrete_plant, loop_spec, operating_point
from swarm.scenario import Experiment

__all__ = [
    "Limits",
    "limits",
    "spectral_radius",
]


@dataclass(frozen=True)
class Limits:
    """Stability limits of a loop, each found by bisection on the spectral radius.

    ``None`` where no limit was found inside the range searched (``*_searched``).
    """

    ts_max: float | None
    delay_max: float | None
    delay_max_plant: float | None
    gain_max: dict[str, float | None] = field(default_factory=dict)
    searched: dict[str, float] = field(default_factory=dict)


def spectral_radius(exp: Experiment, point: Linearisation, *, gains: ControlGains,
                    pins: tuple[int, ...] | None = None, delay_ticks: int = 0,
                    meas_ticks: int = 0, act_ticks: int = 0) -> float:
    """The largest ``|z|`` of the loop (eigenvalues only, no vectors); ``act_ticks`` 1 for
    realtime's period of actuation delay."""
    spec = loop_spec(exp, pins=pins, gains=gains, delay_ticks=delay_ticks,
                     meas_ticks=meas_ticks, act_ticks=act_ticks)
    f, _ = closed_loop(discrete_plant(point, gains.ts), spec)
    return _radius(f)


def limits(exp: Experiment, point: Linearisation | None = None, *,
           pins: tuple[int, ...] | None = None, max_ticks: int | None = None,
           act_ticks: int = 0) -> Limits:
    """Largest stable ``ts``, uniform consensus-link delay, measurement delay and gains.

    ``ts_max`` is searched from 1/1000 to 1000 times the scenario's period (below it too
    when the scenario's own period is unstable); the delay and gain limits are those at the
    scenario's period, ``None`` when it is unstable there. Delays are whole ticks on the
    lockstep bus (``round(delay / ts)`` ticks on top of the one
    period every neighbour value is old, :mod:`bus.impair`): with ``d`` the largest stable
    number of ticks, every delay below ``(d + 0.5) ts`` is stable and the next tick is not, so
    that is the limit reported. Delays are searched up to ``control.stale_after`` (beyond it a
    neighbour's value is dropped, not used late); gains up to 1000 times the scenario's.
    ``act_ticks = 1`` gives the limits of realtime mode (one period of actuation delay).
    """
    point = operating_point(exp) if point is None else point
    g0 = exp.gains

    def stable_at(**kw) -> bool:
        gains = kw.pop("gains", g0)
        return spectral_radius(exp, point, gains=gains, pins=pins, act_ticks=act_ticks,
                               **kw) < 1.0 + MARGINAL

    searched: dict[str, float] = {"ts": g0.ts * 1e3}

    def ts_ok(t: float) -> bool:
        return stable_at(gains=dataclasses.replace(g0, ts=t))

    lo = g0.ts
    while not ts_ok(lo) and lo > g0.ts * 1e-3:  # unstable at its own period: look below
        lo /= 2.0
    ts_max = _bisect(ts_ok, lo, g0.ts * 1e3) if ts_ok(lo) else None
    max_ticks = exp.max_age - 1 if max_ticks is None else max_ticks
    d_c = _ticks(lambda d: stable_at(delay_ticks=d), max_ticks)
    d_p = _ticks(lambda d: stable_at(meas_ticks=d), max_ticks)
    searched["delay"] = max_ticks * g0.ts
    gain_max: dict[str, float | None] = {}
    for name in ("c_v", "c_w", "c_p"):
        base = getattr(g0, name) or 1.0

        def gain_ok(c: float, name: str = name) -> bool:
            return stable_at(gains=dataclasses.replace(g0, **{name: c}))

        gain_max[name] = _bisect(gain_ok, base, base * 1e3) if stable_at() else None
        searched[name] = base * 1e3
    return Limits(
        ts_max=ts_max,
        delay_max=None if d_c is None or d_c >= max_ticks else (d_c + 0.5) * g0.ts,
        delay_max_plant=None if d_p is None or d_p >= max_ticks else (d_p + 0.5) * g0.ts,
        gain_max=gain_max, searched=searched,
    )


def _radius(f: np.ndarray) -> float:
    """Largest |eigenvalue| (dense: ARPACK was slower here, the slow modes cluster near 1)."""
    return float(np.max(np.abs(scipy.linalg.eigvals(f))))


def _bisect(ok: Callable[[float], bool], lo: float, hi: float, rel: float = 1e-4) -> float | None:
    """Largest x in [lo, hi] with ok(x), given ok(lo); None if ok(hi) (no limit found)."""
    x = lo
    while x < hi:  # bracket by doubling
        nxt = min(2.0 * x, hi)
        if not ok(nxt):
            lo, hi = x, nxt
            break
        x = nxt
    else:
        return None
    while hi - lo > rel * lo:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def _ticks(ok: Callable[[int], bool], max_ticks: int) -> int | None:
    """Largest d in [0, max_ticks] with ok(d) (stability is lost once, as delay grows); None if
    not even 0 is."""
    if not ok(0):
        return None
    lo, step = 0, 1
    while lo + step <= max_ticks and ok(lo + step):
        lo += step
        step *= 2
    hi = min(lo + step, max_ticks + 1)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo
