"""Stability limits of the sampled loop (:mod:`gridswarm.analysis.sampled_loop`): period, delays and
gains.

Each limit is found by bisection on the loop's spectral radius: the largest control period
``ts`` for the scenario's gains, the largest uniform delay on the consensus links and on the
measurement path, and the gains ``c_v``, ``c_w``, ``c_p`` beyond which the loop goes unstable
at the scenario's ``ts``.

Every search is bounded: in evaluations (:data:`MAX_EVALS`), and the delay searches in the size
of the loop's matrix (:data:`MAX_STATES`; each tick of delay adds a register per DG and
quantity, and the eigenvalues of a dense matrix cost its size cubed). A search that stops
before finding its limit says why in :attr:`Limits.notes`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from agents.control import ControlGains
from gridswarm.analysis.sampled_loop import (
    MARGINAL,
    DiscretePlant,
    Loop,
    closed_loop,
    discrete_plant,
    loop_spec,
    operating_point,
)
from gridswarm.experiment.scenario import Experiment
from plant.linear import Linearisation

MAX_STATES = 1200
"""Largest loop (states) a delay search builds: the eigenvalues of a dense matrix that size
took 1.6 s on an idle core, 6 s on a loaded one (measured); a search computes up to about
2 log2 of its ticks of them."""
MAX_EVALS = 64
"""Spectral radii one search computes at most (bracketing and bisection)."""
TS_SEARCHED = 1.0
"""The period search goes up to this (s), or 1000 times the scenario's period if longer."""

__all__ = [
    "MAX_EVALS",
    "MAX_STATES",
    "TS_SEARCHED",
    "Limits",
    "limits",
    "spectral_radius",
]


@dataclass(frozen=True)
class Limits:
    """Stability limits of a loop, each found by bisection on the spectral radius.

    ``None`` where no limit was found inside the range searched (``searched``, the top of each
    range: seconds for ``ts`` and the delays, the gain itself for a gain); ``notes`` says why,
    one line for each limit not found.
    """

    ts_max: float | None
    delay_max: float | None
    delay_max_plant: float | None
    gain_max: dict[str, float | None] = field(default_factory=dict)
    searched: dict[str, float] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)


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

    ``ts_max`` is searched up to :data:`TS_SEARCHED` (or 1000 times the scenario's period if
    longer), and from 1/1000 of the scenario's period when that one is unstable; the delay and
    gain limits are those at the scenario's period, ``None`` when it is unstable there. Delays
    are whole ticks on the lockstep bus (``round(delay / ts)`` ticks on top of the one
    period every neighbour value is old, :mod:`bus.impair`): with ``d`` the largest stable
    number of ticks, every delay below ``(d + 0.5) ts`` is stable and the next tick is not, so
    that is the limit reported. Delays are searched up to ``control.stale_after`` (beyond it a
    neighbour's value is dropped, not used late) and as far as the loop stays within
    :data:`MAX_STATES` states; gains up to 1000 times the scenario's.
    ``act_ticks = 1`` gives the limits of realtime mode (one period of actuation delay).
    """
    point = operating_point(exp) if point is None else point
    g0 = exp.gains

    def stable_at(**kw) -> bool:
        gains = kw.pop("gains", g0)
        return spectral_radius(exp, point, gains=gains, pins=pins, act_ticks=act_ticks,
                               **kw) < 1.0 + MARGINAL

    notes: dict[str, str] = {}
    size0 = Loop(_no_plant(point), loop_spec(exp, pins=pins, gains=g0, act_ticks=act_ticks)).size
    if size0 > MAX_STATES:  # each radius would be a dense eigenvalue problem of that size
        why = (f"not searched: the loop has {size0} states, more than {MAX_STATES} (each step "
               f"of a search is the dense eigenvalues of a loop that size)")
        keys = ("ts", "delay", "delay_plant", "c_v", "c_w", "c_p")
        return Limits(ts_max=None, delay_max=None, delay_max_plant=None,
                      gain_max={k: None for k in keys[3:]}, searched={},
                      notes=dict.fromkeys(keys, why))
    ts_max, searched = _ts_limit(lambda t: stable_at(gains=dataclasses.replace(g0, ts=t)),
                                 g0.ts, notes)
    stable = stable_at()
    max_ticks = exp.max_age - 1 if max_ticks is None else max_ticks
    n = exp.n_dg
    delays: dict[str, float | None] = {}
    for key, kw, per_tick in (("delay", "delay_ticks", 3 * n),
                              ("delay_plant", "meas_ticks", 4 * n)):

        def delay_ok(d: int, kw: str = kw) -> bool:
            return stable_at(**{kw: d})

        delays[key] = _delay_limit(delay_ok, stable, g0.ts, max_ticks,
                                   (MAX_STATES - size0) // per_tick, key, searched, notes)
    gain_max: dict[str, float | None] = {}
    for name in ("c_v", "c_w", "c_p"):
        base = getattr(g0, name) or 1.0

        def gain_ok(c: float, name: str = name) -> bool:
            return stable_at(gains=dataclasses.replace(g0, **{name: c}))

        gain_max[name] = _bisect(gain_ok, base, base * 1e3) if stable else None
        searched[name] = base * 1e3
        if gain_max[name] is None:
            notes[name] = ("unstable at the scenario's gains: no gain limit" if not stable else
                           f"stable up to {base * 1e3:g} (1000 times the scenario's)")
    return Limits(ts_max=ts_max, delay_max=delays["delay"],
                  delay_max_plant=delays["delay_plant"], gain_max=gain_max, searched=searched,
                  notes=notes)


def _no_plant(point: Linearisation) -> DiscretePlant:
    """``point`` as a DiscretePlant without ``Phi``, ``Gamma``: for the loop's bookkeeping."""
    empty = np.zeros((0, 0))
    return DiscretePlant(empty, empty, point.c, point.mp, point.nq, point.names)


def _delay_limit(ok: Callable[[int], bool], stable: bool, ts: float, max_ticks: int, fits: int,
                 key: str, searched: dict[str, float], notes: dict[str, str]) -> float | None:
    """The delay limit (s) from the largest stable number of ticks, searched up to
    ``max_ticks`` (the stale age) or ``fits`` (the most :data:`MAX_STATES` allows)."""
    top = max(0, min(max_ticks, fits))
    searched[key] = top * ts
    d = _ticks(ok, top) if stable else None
    if d is not None and d < top:
        return (d + 0.5) * ts
    if not stable:
        notes[key] = "unstable at the scenario's period: no delay limit"
    elif top < max_ticks:
        notes[key] = (f"stable up to {top} ticks ({top * ts * 1e3:.4g} ms), where the search "
                      f"stopped: a longer delay makes the loop more than {MAX_STATES} states "
                      f"(control.stale_after would allow {max_ticks})")
    else:
        notes[key] = (f"stable up to control.stale_after ({top} ticks): an older neighbour "
                      f"value is dropped, not used late")
    return None


def _ts_limit(ok: Callable[[float], bool], ts: float, notes: dict[str, str]
              ) -> tuple[float | None, dict[str, float]]:
    """The largest stable period, and the top of the range searched (``{"ts": s}``)."""
    hi = max(ts * 1e3, TS_SEARCHED)
    lo = ts
    for _ in range(MAX_EVALS):  # unstable at its own period: look below, to ts / 1000
        if lo <= ts * 1e-3 or ok(lo):
            break
        lo /= 2.0
    if not ok(lo):
        notes["ts"] = f"unstable at every period from {lo:.3g} s to {ts:.3g} s"
        return None, {"ts": hi}
    found = _bisect(ok, lo, hi)
    if found is None:
        notes["ts"] = f"stable up to {hi:g} s"
    return found, {"ts": hi}


def _radius(f: np.ndarray) -> float:
    """Largest |eigenvalue| (dense: ARPACK was slower here, the slow modes cluster near 1)."""
    return float(np.max(np.abs(scipy.linalg.eigvals(f))))


def _bisect(ok: Callable[[float], bool], lo: float, hi: float, rel: float = 1e-4) -> float | None:
    """Largest x in [lo, hi] with ok(x), given ok(lo); None if ok(hi) (no limit found)."""
    x, evals = lo, 0
    while x < hi and evals < MAX_EVALS:  # bracket by doubling
        nxt = min(2.0 * x, hi)
        evals += 1
        if not ok(nxt):
            lo, hi = x, nxt
            break
        x = nxt
    else:
        return None
    while hi - lo > rel * lo and evals < MAX_EVALS:
        mid = 0.5 * (lo + hi)
        evals += 1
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
    if lo < max_ticks < lo + step and ok(max_ticks):  # stable at the top of the range
        return max_ticks
    hi = min(lo + step, max_ticks + 1)
    while hi - lo > 1:  # log2(max_ticks) steps
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo
