"""The modes of the sampled loop (:mod:`gridswarm.analysis.sampled_loop`) and the convergence rates
they predict.

The eigenvalues ``z`` of the loop's matrix ``F`` are the modes: ``s = ln(z) / ts`` is the
equivalent continuous eigenvalue, ``rate = -Re(s)`` the decay rate (1/s; positive decays),
damping ``-Re(s) / |s|``, and participation factors ``|l_k r_k|`` (left and right eigenvectors)
name the states that make up each mode.

The predicted voltage (frequency) rate is that of the slowest mode the voltages (frequencies)
show in the paper's 1% settling band: the response of the loop to a small load step (every load
1% up), summed mode by mode, and the decay of its envelope (the largest ``|v_od|`` or
``|omega|`` deviation of any DG from then on) from 1% to 0.1% of its peak. Near-equal modes
whose shares cancel are thus counted as the sum they make, not one by one. The response is
followed for a time in seconds, long enough for the slowest decaying mode to fall to 1e-5 of its
size, whatever the control period (at most :data:`HORIZON_S` and :data:`HORIZON_TICKS`, and
the analysis says so in its ``notes`` when either bound cuts it short). An unstable loop
predicts no rate.
:func:`step_rates` measures the same on ``gridswarm simulate``'s response to the same step.

References
----------
Talebi et al., arXiv:1608.08465, Section III (eqs. 8-9: the consensus rate phi, which this
analysis generalises to the whole loop);
Kundur, *Power System Stability and Control*, Section 12.2 (modes, participation factors).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from agents.control import ControlGains
from gridswarm.analysis.sampled_loop import (
    MARGINAL,
    DiscretePlant,
    Loop,
    discrete_plant,
    loop_spec,
    operating_point,
)
from gridswarm.analysis.sparse_loop import SPARSE_ABOVE, loop_operator, slow_modes
from gridswarm.experiment.scenario import Experiment
from plant.linear import Linearisation

__all__ = [
    "BAND",
    "HORIZON_S",
    "HORIZON_TICKS",
    "Analysis",
    "Mode",
    "analyse",
    "envelope_rate",
    "horizon",
    "modes",
    "shifted_point",
    "step_experiments",
    "step_rates",
]

BAND = 0.01  # a mode counts for a rate when it exceeds this share of the response's peak
_LOAD_STEP = 0.01  # the small disturbance: every load 1% up (impedance / 1.01)
HORIZON_S = 600.0
"""Longest modal response followed (s): a mode slower than ~0.025 1/s has no rate here."""
HORIZON_TICKS = 10**8
"""... and in control periods (the response is sampled at ~6000 ticks whatever its length)."""
N_SLOW = 24
"""Modes the sparse path (:func:`analyse` with ``sparse``) finds: the slowest."""
_FALL = 1e-5  # the response is followed until its slowest decaying mode falls to this share


@dataclass(frozen=True)
class Mode:
    """One eigenvalue of the sampled loop (for a complex pair, the one with ``Im z >= 0``)."""

    z: complex
    rate: float
    freq_hz: float
    damping: float
    participation: dict[str, float]
    obs_v: float
    obs_f: float

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {
            "z": [self.z.real, self.z.imag], "abs_z": abs(self.z), "rate": _finite(self.rate),
            "freq_hz": self.freq_hz, "damping": self.damping, "obs_v": self.obs_v,
            "obs_f": self.obs_f, "participation": self.participation,
        }


@dataclass(frozen=True)
class Analysis:
    """The modes of one loop and what they predict.

    ``rate_v`` / ``rate_f`` are None when the loop is unstable or the output's response does not
    fall through the band within the horizon; ``notes`` says why, one line each.
    """

    ts: float
    stable: bool
    radius: float
    rate_v: float | None
    rate_f: float | None
    limited_by_v: list[str]
    limited_by_f: list[str]
    modes: list[Mode]
    n_states: int
    notes: tuple[str, ...] = ()

    @property
    def limited_by(self) -> list[str]:
        """The states that participate most in the slower of the two predicted rates' modes."""
        if self.rate_f is not None and (self.rate_v is None or self.rate_f < self.rate_v):
            return self.limited_by_f
        return self.limited_by_v


def modes(f: np.ndarray, names: list[str], ts: float,
          outputs: dict[str, np.ndarray] | None = None,
          disturbance: np.ndarray | None = None) -> list[Mode]:
    """Eigen-decompose a loop matrix into :class:`Mode` s, slowest first.

    ``outputs`` maps ``"v"`` and ``"f"`` to output maps (rows: one per DG) and ``disturbance``
    is an initial deviation; each mode's ``obs_v`` / ``obs_f`` is then its largest share of a
    DG's output in the response to that deviation, over the response's largest excursion.
    """
    return _modes(f, names, ts, outputs, disturbance)[0]


def analyse(exp: Experiment, *, ts: float | None = None, gains: ControlGains | None = None,
            pins: tuple[int, ...] | None = None, delay_ticks: int = 0, meas_ticks: int = 0,
            act_ticks: int = 0, point: Linearisation | None = None,
            shifted: Linearisation | None = None, plant: DiscretePlant | None = None,
            sparse: bool | None = None) -> Analysis:
    """The modes of a scenario's sampled loop and the rates they predict.

    Parameters
    ----------
    exp : Experiment
        The scenario.
    ts : float, optional
        Control period (default the scenario's).
    gains : ControlGains, optional
        Gains (default the scenario's; ``ts`` overrides theirs).
    pins : tuple of int, optional
        Pinned DGs (default the scenario's).
    delay_ticks, meas_ticks : int
        Fixed extra ticks of delay on every consensus link and on the measurement path.
    act_ticks : {0, 1}
        Ticks of actuation delay (1: realtime mode,
        :class:`gridswarm.analysis.sampled_loop.LoopSpec`).
    point : Linearisation, optional
        The operating point (default :func:`operating_point`), to share it between calls.
    shifted : Linearisation, optional
        The operating point after the small load step (default: solved here).
    plant : DiscretePlant, optional
        ``point`` sampled at this ``ts`` (default: discretised here).
    sparse : bool, optional
        Only the :data:`N_SLOW` slowest modes, from the loop as an operator
        (:mod:`gridswarm.analysis.sparse_loop`; no dense ``Phi``, no dense eigenvalues).
        Default: when the loop has more than
        :data:`~gridswarm.analysis.sparse_loop.SPARSE_ABOVE` states and no ``plant`` is given.
    """
    gains = exp.gains if gains is None else gains
    if ts is not None:
        gains = dataclasses.replace(gains, ts=ts)
    point = operating_point(exp) if point is None else point
    spec = loop_spec(exp, pins=pins, gains=gains, delay_ticks=delay_ticks,
                     meas_ticks=meas_ticks, act_ticks=act_ticks)
    notes: list[str] = []
    if sparse is None:
        sparse = plant is None and _loop_size(point, spec) > SPARSE_ABOVE
    if sparse:
        op, loop = loop_operator(point, spec)
        names = loop.names()
        eig = slow_modes(op, N_SLOW)
        notes.append(f"sparse: the {eig[0].size} of the loop's {op.size} modes nearest z = 1 "
                     f"(shift-invert ARPACK on the sampled loop as an operator); the response "
                     f"and the rates from them alone")
        size = op.size
    else:
        plant = discrete_plant(point, gains.ts) if plant is None else plant
        loop = Loop(plant, spec)
        f, names = loop.matrix()
        eig = scipy.linalg.eig(f, left=True, right=True)
        size = f.shape[0]
    shifted = shifted_point(exp) if shifted is None else shifted
    dist = _disturbance(point, shifted, loop)
    mo = loop.measured()
    n = exp.n_dg
    ms, resp = _decomposed(eig, names, gains.ts, {"v": mo[:n], "f": mo[n : 2 * n]}, dist)
    radius = max(abs(m.z) for m in ms)
    stable = bool(radius < 1.0 + MARGINAL)
    notes += list(dict.fromkeys(r[2] for r in resp.values() if r[2]))
    if not stable:  # a growing response has no rate; name the mode that grows
        top = max(ms, key=lambda m: abs(m.z))
        notes.append(f"unstable: the mode at |z| = {abs(top.z):.6g} grows; no rate predicted")
        by = list(top.participation)
        return Analysis(gains.ts, False, radius, None, None, by, by, ms, size, tuple(notes))
    rate_v, by_v = _predicted(ms, resp["v"][:2], gains.ts, "obs_v")
    rate_f, by_f = _predicted(ms, resp["f"][:2], gains.ts, "obs_f")
    return Analysis(gains.ts, True, radius, rate_v, rate_f, by_v, by_f, ms, size, tuple(notes))


def shifted_point(exp: Experiment) -> Linearisation:
    """The operating point once every load has stepped up 1% (impedance divided by 1.01)."""
    system = exp.system
    loads = tuple(dataclasses.replace(ld, r=ld.r / (1 + _LOAD_STEP), l=ld.l / (1 + _LOAD_STEP))
                  for ld in system.loads)
    return operating_point(exp, dataclasses.replace(system, loads=loads))


def step_rates(exp: Experiment, *, t_step: float = 0.5, after: float = 0.8, rtol: float = 1e-6,
               ts: float | None = None, band: tuple[float, float] = (1e-3, 1e-2)
               ) -> tuple[float, float]:
    """Voltage and frequency rates ``gridswarm simulate`` shows after the small load step.

    Two simulations of the scenario (islanding, then at ``t_step`` every load 1% up, the same
    step :func:`analyse` predicts for; and the same run without it), the step's response is
    their difference, and a rate is the slope of the log of that response's envelope (the
    largest ``|deviation|`` of any DG from then on) while it falls from ``band[1]`` to
    ``band[0]`` of its peak: the decay of the slowest mode that is still visible in the
    paper's 1% band. ``rtol`` tightens the plant's integrator, whose error otherwise shows at
    these levels.
    """
    from gridswarm.experiment.engine import simulate

    base, step = step_experiments(exp, t_step=t_step, after=after, ts=ts)
    a = simulate(step, plant_options={"rtol": rtol}).traj
    b = simulate(base, plant_options={"rtol": rtol}).traj
    k0 = round(t_step / step.gains.ts)
    t = a.t[k0:] - a.t[k0]
    rate_v, rate_f = (envelope_rate(t, getattr(a, k)[k0:] - getattr(b, k)[k0:], *band)
                      for k in ("v_od", "omega"))
    return rate_v, rate_f


def step_experiments(exp: Experiment, *, t_step: float, after: float,
                     ts: float | None = None) -> tuple[Experiment, Experiment]:
    """The scenario without its events, run to ``t_step + after``: as is, and with the load step
    (a parallel branch of 100 times each load's impedance at its bus, i.e. every load 1% up).

    The experiment's system, pins and gains are kept as they are (they may differ from its
    file's), with the control period ``ts`` if given.
    """
    import msgspec

    from gridswarm.experiment.scenario import EventSpec, resolve

    sc = exp.scenario
    run = msgspec.structs.replace(sc.run, duration=t_step + after,
                                  ts=sc.run.ts if ts is None else ts)
    base = msgspec.structs.replace(sc, run=run, event=[], link=[])
    ev = [EventSpec(t=t_step, kind="load_on", bus=ld.bus, r=ld.r / _LOAD_STEP,
                    l=ld.l / _LOAD_STEP) for ld in exp.system.loads]
    step = msgspec.structs.replace(base, event=ev)
    gains = dataclasses.replace(exp.gains, ts=run.ts)
    a, b = (dataclasses.replace(resolve(s, exp.text, exp.path), system=exp.system, pins=exp.pins,
                                gains=gains)  # overrides made in Python too
            for s in (base, step))
    return a, b


def envelope_rate(t: np.ndarray, dev: np.ndarray, lo: float = 1e-3, hi: float = 1e-2) -> float:
    """Decay rate (1/s) of ``max_i |dev[:, i]|``'s envelope between ``hi`` and ``lo`` of its peak.

    Examples
    --------
    >>> t = np.linspace(0.0, 1.5, 6001)
    >>> dev = (np.exp(-8 * t) * np.cos(200 * t) - np.exp(-300 * t))[:, None]
    >>> round(envelope_rate(t, dev), 1)
    8.0
    """
    e = np.max(np.abs(dev), axis=1)
    env = np.maximum.accumulate(e[::-1])[::-1]
    peak = env[0]
    top = np.zeros(e.size, dtype=bool)  # where the envelope steps down: the later peaks
    top[:-1] = env[:-1] > env[1:]
    keep = (env <= hi * peak) & (env >= lo * peak) & top
    if np.count_nonzero(keep) < 3:
        raise ValueError("envelope_rate: the response does not fall through the band")
    return float(-np.polyfit(t[keep], np.log(env[keep]), 1)[0])


def _modes(f, names, ts, outputs, disturbance):
    """:func:`modes` and the modal response of each output to the disturbance (ticks x DGs)."""
    return _decomposed(scipy.linalg.eig(f, left=True, right=True), names, ts, outputs,
                       disturbance)


def _loop_size(point: Linearisation, spec) -> int:
    empty = np.zeros((0, 0))
    return Loop(DiscretePlant(empty, empty, point.c, point.mp, point.nq, point.names),
                spec).size


def _decomposed(eig, names, ts, outputs, disturbance):
    """:func:`_modes` from the eigenvalues and left and right eigenvectors ``(w, vl, vr)``."""
    w, vl, vr = eig
    keep = w.imag >= -1e-12 * np.maximum(1.0, np.abs(w))
    denom = np.sum(vl.conj() * vr, axis=0)
    part = np.abs(vl.conj() * vr / denom)
    part /= np.maximum(part.sum(axis=0), 1e-300)
    obs = {"v": np.zeros(w.size), "f": np.zeros(w.size)}
    resp = {}
    if outputs is not None and disturbance is not None:
        coef = (vl.conj().T @ disturbance) / denom
        for key, c_out in outputs.items():
            amp = np.abs(c_out @ vr) * np.abs(coef)  # per DG, per mode
            resp[key] = _response(c_out, vr, coef, w, ts)
            peak = float(np.max(np.abs(resp[key][1])))
            obs[key] = np.max(amp, axis=0) / peak if peak > 0 else amp.max(axis=0) * 0.0
    out = []
    for k in np.flatnonzero(keep):
        z = complex(w[k])
        s = complex(np.log(z)) / ts if z != 0 else complex(-math.inf, 0.0)
        rate = -s.real
        damping = 1.0 if z == 0 or abs(s) == 0 else -s.real / abs(s)
        order = np.argsort(part[:, k])[::-1][:6]
        pf = {names[i]: round(float(part[i, k]), 4) for i in order if part[i, k] >= 0.02}
        out.append(Mode(z, rate, abs(s.imag) / (2 * math.pi), damping, pf,
                        float(obs["v"][k]), float(obs["f"][k])))
    out.sort(key=lambda m: m.rate)
    return out, resp


def _disturbance(point: Linearisation, new: Linearisation, loop: Loop) -> np.ndarray:
    """Initial deviation after the small load step: old equilibrium minus the new one."""

    def state(lin: Linearisation) -> np.ndarray:
        n = lin.n_dg
        q = lin.c[2 * n :] @ lin.x0
        return loop.state_of(lin.x0, lin.u0[:n], lin.u0[n:] - lin.nq * q)

    return state(point) - state(new)


def _response(c_out: np.ndarray, vr: np.ndarray, coef: np.ndarray, w: np.ndarray, ts: float
              ) -> tuple[np.ndarray, np.ndarray, str]:
    """The modal response ``sum_k C r_k coef_k z_k^t``: the ticks ``t`` (every one at first,
    then spaced out) and the outputs there (ticks x outputs), over :func:`horizon`; and the
    note that horizon makes ("" when none)."""
    amp = (c_out @ vr) * coef
    size = np.max(np.abs(amp), axis=0)
    live = (np.abs(w) > 1e-6) & (size > 1e-6 * max(float(size.max()), 1e-300))
    amp, zl = amp[:, live], w[live]
    ticks, note = horizon(np.abs(zl), ts)
    t = _grid(ticks)
    with np.errstate(over="ignore", invalid="ignore"):
        powers = np.exp(np.log(zl)[:, None] * t[None, :])  # z^t, cheaper than a complex power
        return t, (amp @ powers).real.T, note


def horizon(size: np.ndarray, ts: float, *, max_s: float = HORIZON_S,
            max_ticks: int = HORIZON_TICKS) -> tuple[int, str]:
    """Ticks to follow a response whose modes have ``|z| = size``, and a note if a bound binds.

    Long enough (1.3 times) for the slowest decaying mode to fall to 1e-5 of its size, a time
    in seconds whatever ``ts``; at least 200 ticks; at most ``max_s`` seconds and ``max_ticks``
    ticks. Neutral modes (``|z|`` within :data:`~gridswarm.analysis.sampled_loop.MARGINAL` of 1)
    neither decay nor set it; a growing one gives 50 ticks (enough to see it grow, there is no rate
    to find).

    Examples
    --------
    The same mode (rate 10 1/s) at three periods: the same time, about 1.5 s.

    >>> [round(horizon(np.array([np.exp(-10.0 * ts)]), ts)[0] * ts, 3) for ts in (1e-4, 1e-6)]
    [1.497, 1.497]
    >>> print(horizon(np.array([np.exp(-1e-3 * 1e-4)]), 1e-4)[1])  # doctest: +ELLIPSIS
    response horizon cut at 600 s (6e+06 ticks, the time bound): the slowest mode (rate ...
    """
    if size.size and float(size.max()) >= 1.0 + MARGINAL:
        return 50, ""
    decaying = size[size < 1.0 - MARGINAL]
    slow = float(decaying.max()) if decaying.size else 0.0
    if slow <= 0.0:
        return 200, ""
    rate = -math.log(slow) / ts
    need = 1.3 * math.log(1.0 / _FALL) / rate  # seconds
    cap_s = min(max_s, max_ticks * ts)
    if need <= cap_s:
        return max(200, math.ceil(need / ts)), ""
    ticks = max(200, int(cap_s / ts))
    bound = "time" if max_s <= max_ticks * ts else "tick"
    return ticks, (f"response horizon cut at {ticks * ts:g} s ({ticks:.3g} ticks, the {bound} "
                   f"bound): the slowest mode (rate {rate:.3g} 1/s) needs {need:.3g} s; a rate "
                   f"it sets is not found")


def _grid(horizon: int, dense: int = 2000, points: int = 4000) -> np.ndarray:
    """Every tick up to ``dense``, then about ``points`` evenly spaced ticks to ``horizon``."""
    head = np.arange(min(horizon, dense))
    if horizon <= dense:
        return head
    stride = max(1, (horizon - dense) // points)
    return np.concatenate((head, np.arange(dense, horizon, stride)))


def _predicted(ms: list[Mode], response: tuple[np.ndarray, np.ndarray], ts: float, key: str
               ) -> tuple[float | None, list[str]]:
    """The rate of the modal response's envelope between 1% and 0.1% of its peak, and the
    states of the mode nearest that rate among those the output sees (share >= 0.1%)."""
    ticks, resp = response
    if resp.size == 0 or not np.all(np.isfinite(resp)) or np.max(np.abs(resp)) == 0.0:
        return None, []
    try:
        rate = envelope_rate(ticks * ts, resp, 1e-3, BAND)
    except ValueError:
        return None, []
    seen = [m for m in ms if getattr(m, key) >= 1e-3 and math.isfinite(m.rate)]
    if not seen:
        return rate, []
    near = min(seen, key=lambda m: abs(m.rate - rate))
    return rate, list(near.participation)


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None
