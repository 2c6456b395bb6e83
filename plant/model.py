"""The plant simulator: the averaged inverter dq model (or its phasor variant) behind one API.

:class:`Simulator` advances a :class:`~plant.systems.System` in time with per-DG droop set points
held between calls, applies load steps and DG trips, and reports a :class:`Measurement` of every
DG. The dq model is Pogaku's averaged inverter (13 states per DG: delta, P, Q, phi_d, phi_q,
gamma_d, gamma_q, i_ld, i_lq, v_od, v_oq, i_od, i_oq; DG1's delta is identically zero and is not
a state), with RL lines and loads in DG1's rotating frame and bus voltages defined through a
virtual resistor ``r_n`` per bus. It is integrated with an adaptive L-stable Rosenbrock-W scheme
(:mod:`plant._rosenbrock`), one analytic Jacobian per control period.

Runs are deterministic: the same system, calls and arguments give bit-identical measurements.

References
----------
Talebi et al., arXiv 1608.08465, Section II, eqs. (ndg) and (PQ); Pogaku, Prodanovic, Green,
IEEE TPEL 22(2), 2007, Section III.

Examples
--------
>>> from plant.systems import bidram4
>>> sim = Simulator(bidram4())
>>> sim.initialise(initial="steady", warmup=0.0)
>>> m = sim.measure()
>>> sim.t, bool(abs(m.omega[0] - m.omega[3]) < 1e-9)
(0.0, True)
>>> sim.apply_event("load_on", bus=3, p=12000.0, q=1000.0)
>>> sim.advance(0.01)
>>> round(sim.t, 12)
0.01
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from plant import _dq
from plant._dq import NS, DQModel
from plant._dqdense import DenseRos2
from plant._rosenbrock import Ros2
from plant.envelope import ENVELOPE_OMEGA_PU, ENVELOPE_V_PU, HOLD_S, Divergence, describe
from plant.exceptions import DivergedError, IntegrationError, ModelError, StepLimitError
from plant.params import LoadParams, LoadSpec, load_from_spec
from plant.systems import System

__all__ = ["ENVELOPE_OMEGA_PU", "ENVELOPE_V_PU", "EVENT_KINDS", "HOLD_S", "Divergence",
           "Measurement", "Simulator", "describe"]

log = logging.getLogger(__name__)

EVENT_KINDS = ("load_on", "load_off", "dg_trip")
"""Event kinds :meth:`Simulator.apply_event` understands."""

_ZERO = np.zeros(1)
_ALL, _FINITE, _SUM = np.logical_and.reduce, np.isfinite, np.add.reduce


@dataclass(frozen=True, slots=True)
class Measurement:
    """What the plant reports at one instant, one array entry per DG (DG1 first).

    A tripped DG reports zeros (``tripped`` tells it apart).

    Attributes
    ----------
    t : float
        Simulated time (s); 0 is islanding.
    v_od, v_oq : ndarray
        Output (capacitor) voltage in the DG's own frame (V).
    omega : ndarray
        DG frequency omega_n - mP P (rad/s), eq. (ndg).
    p, q : ndarray
        Filtered active and reactive power (W, var), eq. (PQ).
    i_od, i_oq : ndarray
        Output current in the DG's own frame (A).
    tripped : ndarray of bool
        DGs disconnected by a ``dg_trip`` event.
    v_bus : ndarray
        Bus voltage magnitudes, bus 1 first (V).
    """

    t: float
    v_od: np.ndarray
    v_oq: np.ndarray
    omega: np.ndarray
    p: np.ndarray
    q: np.ndarray
    i_od: np.ndarray
    i_oq: np.ndarray
    tripped: np.ndarray
    v_bus: np.ndarray


class Simulator:
    """Advance a microgrid with droop set points held between calls.

    Parameters
    ----------
    system : System
        The microgrid (see :func:`plant.systems.build_system`).
    model : {"dq", "phasor"}, optional
        The averaged dq model (default: ``system.model``) or the quasi-static phasor variant
        (:mod:`plant.phasor`).
    rtol : float
        Relative tolerance of the dq integrator (absolute tolerances are ``rtol`` times each
        state's nominal size).
    chunk : float, optional
        Longest piece the dq integrator takes at once (s), default 5 ms (a call to
        :meth:`advance` shorter than that is one piece); the step length of the phasor
        variant, default 1 ms.
    jac_every : int
        Reuse one Jacobian of the dq model for up to this many pieces (refreshed earlier after a
        rejected step or an event). 1 = a fresh Jacobian every control period. The stiff part
        of the model (network, inductors) is linear with constant coefficients, so an old
        Jacobian only misses the slow rotation and power terms: the W-method stays second
        order and L-stable on the stiff part.
    warmup_rtol : float, optional
        Relative tolerance of the dq integrator during the warm-up of :meth:`initialise`
        (default ``10 * rtol``). Only the warm-up's end state is used, and the droop dynamics
        contract towards their equilibrium, so the start-up transient from rest needs no more:
        on ``ring5`` after 1 s the end state differs from the Radau reference by 4e-5 at
        ``warmup_rtol = 1e-3`` as at ``1e-4``, in a third of the steps.
    integrator : {"ros2", "radau"}
        ``"radau"`` integrates each :meth:`advance` with ``scipy.integrate.solve_ivp``
        (Radau, ``rtol = atol = ref_tol``, analytic Jacobian): the reference for validation.
    ref_tol : float
        Tolerance of the Radau reference.
    sparse : bool, optional
        The dq model's matrices and the integrator's factors in ``scipy.sparse`` form (every
        cost linear in N); default by size (:data:`plant._dq.DENSE_MAX` states). The same
        numbers to round-off either way. The phasor variant chooses by size on its own.

    Notes
    -----
    Every :meth:`advance` checks the physical envelope (:data:`ENVELOPE_V_PU`,
    :data:`ENVELOPE_OMEGA_PU`, :data:`HOLD_S`) and raises
    :class:`~plant.exceptions.DivergedError` when the run has left it, or when the integrator
    cannot follow the state (its step at the floor, a non-finite state): the one place both
    engines (``gridswarm simulate`` and the plant server) find a divergence, so they find the
    same one. The cost of a call is bounded whatever the state (the integrator's budget of
    substeps, :data:`plant._rosenbrock.MAX_SUBSTEPS` per chunk).
    """

    _omega_n: np.ndarray  # the set points in force, from the first set_setpoints on
    _v_n: np.ndarray
    _loads: list[tuple[LoadParams, bool]]  # (load, switched on by an event)

    def __init__(
        self, system: System, model: str | None = None, *, rtol: float = 1e-4,
        chunk: float | None = None, jac_every: int = 200, integrator: str = "ros2",
        ref_tol: float = 1e-9, warmup_rtol: float | None = None, sparse: bool | None = None,
    ):
        model = system.model if model is None else model
        self.system = system
        self.model = model
        if model == "dq":
            if integrator not in ("ros2", "radau"):
                raise ModelError(f"integrator: unknown {integrator!r}; valid: ros2, radau")
            self._engine: _Engine = _DQEngine(
                system, rtol=rtol, chunk=5e-3 if chunk is None else chunk, jac_every=jac_every,
                integrator=integrator, ref_tol=ref_tol,
                warmup_rtol=10.0 * rtol if warmup_rtol is None else warmup_rtol, sparse=sparse,
            )
        elif model == "phasor":
            from plant.phasor import PhasorEngine

            self._engine = PhasorEngine(system, h_max=1e-3 if chunk is None else chunk,
                                        sparse=sparse)
        else:
            raise ModelError(f"plant.model: unknown model {model!r}; valid: dq, phasor")
        self.n_dg = system.n_dg
        self._shape = (self.n_dg,)
        self.t = 0.0
        self.diverged: Divergence | None = None
        self._outside: tuple[float, float] | None = None  # (first, last) time outside
        self._v_max = ENVELOPE_V_PU * np.array([d.v_n for d in system.dgs], dtype=float)
        w_nom = np.array([d.omega_n for d in system.dgs], dtype=float)
        self._w_nom = w_nom
        self._w_lo, self._w_hi = (lim * w_nom for lim in ENVELOPE_OMEGA_PU)
        # v_od and omega side by side (the dq engine's "vw"): inside iff lo <= vw <= hi
        self._vw_lo = np.concatenate((-self._v_max, self._w_lo))
        self._vw_hi = np.concatenate((self._v_max, self._w_hi))
        self._omega_key: tuple[dict, np.ndarray, np.ndarray] | None = None
        self._reset_topology()
        self.set_setpoints(*self.nominal_setpoints())
        self._engine.reset_rest()

    # ------------------------------------------------------------------ public API

    @property
    def tripped(self) -> np.ndarray:
        """Boolean array, True for DGs disconnected by ``dg_trip``."""
        return ~self._active.copy()

    def nominal_setpoints(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-DG nominal droop set points ``(omega_n, V_n)`` from the system parameters."""
        return (np.array([d.omega_n for d in self.system.dgs], dtype=float),
                np.array([d.v_n for d in self.system.dgs], dtype=float))

    def initialise(self, initial: str = "rest", warmup: float = 1.0) -> None:
        """Start from rest (all states zero) or the droop steady state, then warm up.

        Loads return to the system's, trips are cleared, set points return to nominal, and
        primary droop control runs alone for ``warmup`` seconds. Afterwards ``t == 0.0``.
        """
        if initial not in ("rest", "steady"):
            raise ModelError(f"run.initial: must be 'rest' or 'steady', got {initial!r}")
        if not math.isfinite(warmup) or warmup < 0.0:
            raise ModelError(f"run.warmup: must be finite and >= 0, got {warmup}")
        self._reset_topology()
        self.set_setpoints(*self.nominal_setpoints())
        if initial == "rest":
            self._engine.reset_rest()
        else:
            self._engine.reset_steady()
        if warmup > 0.0:
            self._engine.warm_up(warmup)
        self.t = 0.0
        self.diverged, self._outside = None, None

    def set_setpoints(self, omega_n: np.ndarray, v_n: np.ndarray) -> None:
        """Set per-DG droop set points (rad/s, V); a tripped DG keeps its last ones."""
        w, v = np.array(omega_n, dtype=float), np.array(v_n, dtype=float)
        if w.shape != self._shape or v.shape != self._shape:
            w, v = w.reshape(-1), v.reshape(-1)
            if w.shape != self._shape or v.shape != self._shape:
                raise ModelError(f"set points: need {self.n_dg} values each, got {w.size}, "
                                 f"{v.size}")
        if not math.isfinite(_SUM(w) + _SUM(v)) and not (_ALL(_FINITE(w)) and _ALL(_FINITE(v))):
            raise ModelError("set points: must be finite")
        if self._any_tripped:
            w = np.where(self._active, w, self._omega_n)
            v = np.where(self._active, v, self._v_n)
        self._omega_n, self._v_n = w, v
        self._engine.set_setpoints(w, v)

    def setpoints(self) -> tuple[np.ndarray, np.ndarray]:
        """The set points in force ``(omega_n, V_n)`` (copies)."""
        return self._omega_n.copy(), self._v_n.copy()

    def advance(self, dt: float) -> None:
        """Integrate from ``t`` to ``t + dt`` with the set points held.

        Raises
        ------
        DivergedError
            The run has left the physical envelope, or the integrator cannot follow it (see
            the class); ``diverged`` says where. The state stays the last one reached.
        """
        if not math.isfinite(dt) or dt < 0.0:
            raise ModelError(f"advance: dt must be finite and >= 0, got {dt}")
        if self.diverged is not None:
            raise DivergedError(self.diverged)
        try:
            self._engine.advance(dt)
        except StepLimitError as exc:
            self._diverge(self.t + dt, self._worst_dg(), "step", exc.h)
        except IntegrationError:
            self._diverge(self.t + dt, self._worst_dg(), "state", None)
        self.t += dt
        self._watch()

    def run(self, duration: float, dt: float) -> list[Measurement]:
        """Advance ``duration`` seconds with the set points held, measuring every ``dt``.

        Returns the measurements at ``t + dt, t + 2 dt, ...`` (``round(duration / dt)`` of
        them). With ``integrator="radau"`` this is one continuous ``solve_ivp`` call sampled at
        those instants (no restarts), otherwise :meth:`advance` ``dt`` at a time.
        """
        n = round(duration / dt)
        if n < 1 or abs(n * dt - duration) > 1e-9 * max(1.0, duration):
            raise ModelError(f"run: duration {duration} is not a whole number of dt = {dt}")
        if isinstance(self._engine, _DQEngine) and self._engine.integrator == "radau":
            states = self._engine.radau_sampled(dt, n)
            out = []
            for _k, yf in enumerate(states, start=1):
                self._engine.yf = yf
                self.t = self.t + dt
                out.append(self.measure())
            return out
        out = []
        for _ in range(n):
            self.advance(dt)
            out.append(self.measure())
        return out

    def measure(self) -> Measurement:
        """The per-DG measurement at ``t`` (tripped DGs report zeros)."""
        m = self._engine.measure()
        act = self._active
        omega = self._omega(m)
        if self._any_tripped:
            m = {k: x if k in ("v_bus", "vw") else np.where(act, x, 0.0) for k, x in m.items()}
            omega = np.where(act, omega, 0.0)
        return Measurement(self.t, m["v_od"], m["v_oq"], omega, m["p"], m["q"], m["i_od"],
                           m["i_oq"], ~act, m["v_bus"])

    def apply_event(self, kind: str, **fields) -> None:
        """Apply an event now.

        ``"load_on"``: ``bus`` and either ``p`` + ``q`` (W, var at nominal voltage) or ``r`` +
        ``l`` (ohm, H). ``"load_off"``: ``bus``; removes the load most recently switched on at
        that bus (or, if none was, the system's last load there). ``"dg_trip"``: ``dg``
        (1-based); the DG disconnects, its states freeze, the rest keep running. A field ``t``
        and fields that are None are ignored.
        """
        fields = {k: v for k, v in fields.items() if v is not None and k != "t"}
        if kind == "load_on":
            self._load_on(fields)
        elif kind == "load_off":
            self._load_off(fields)
        elif kind == "dg_trip":
            self._dg_trip(fields)
        else:
            raise ModelError(f"event.kind: unknown event {kind!r}; valid: {', '.join(EVENT_KINDS)}")
        log.debug("t=%.6f: %s %s", self.t, kind, fields)

    def loads(self) -> tuple[LoadParams, ...]:
        """The loads connected now."""
        return tuple(ld for ld, _ in self._loads)

    # ------------------------------------------------------------------ private

    def _diverge(self, t: float, dg: int, quantity: str, value: float | None) -> None:
        ok = value is not None and math.isfinite(value)
        self.diverged = Divergence(t, dg, quantity, float(value) if value is not None and ok
                                   else None)
        log.info("diverged at t = %.4f s: %s", t, self.diverged.text)
        raise DivergedError(self.diverged)

    def _omega(self, m: dict) -> np.ndarray:
        """Each DG's frequency ``omega_n - mP P`` at the engine's measurement ``m`` (cached:
        the envelope and the measurement ask for it at the same state and set points)."""
        if "omega" in m:  # the dq engine measures it (its set points are the ones in force)
            return m["omega"]
        key = self._omega_key
        if key is not None and key[0] is m and key[1] is self._omega_n:
            return key[2]
        omega = self._omega_n - self._mp * m["p"]
        self._omega_key = (m, self._omega_n, omega)
        return omega

    def _envelope(self) -> tuple[np.ndarray, np.ndarray]:
        """Per running DG: ``v_od`` and ``omega`` now (tripped DGs: their nominal values)."""
        m = self._engine.measure()
        v, w = m["v_od"], self._omega(m)
        if self._any_tripped:
            v, w = np.where(self._active, v, 0.0), np.where(self._active, w, self._w_nom)
        return v, w

    def _worst_dg(self) -> int:
        """The DG whose voltage is farthest from the envelope's centre (1-based)."""
        v, _ = self._envelope()
        ratio = np.abs(v) / self._v_max
        return int(np.argmax(np.where(np.isfinite(ratio), ratio, np.inf))) + 1

    def _watch(self) -> None:
        """After a period: note the state outside the envelope; diverge once it stays out."""
        if not self._any_tripped:
            vw = self._engine.measure().get("vw")
            if vw is not None and _ALL(self._vw_lo <= vw) and _ALL(vw <= self._vw_hi):
                return  # inside (NaN is not), the case of nearly every period
        v, w = self._envelope()
        if _ALL(np.abs(v) <= self._v_max) and _ALL(w >= self._w_lo) and _ALL(w <= self._w_hi):
            return  # inside (NaN is not), the case of nearly every period: its fewest calls
        v_out = ~(np.abs(v) <= self._v_max)  # NaN is outside
        t = self.t
        if not (_ALL(_FINITE(v)) and _ALL(_FINITE(w))):
            bad = ~(_FINITE(v) & _FINITE(w))
            self._diverge(t, int(np.argmax(bad)) + 1, "v_od" if not _ALL(_FINITE(v)) else
                          "omega", None)
        first, last = self._outside or (t, t)
        if t - last > HOLD_S:  # back inside long enough: a new excursion
            first = t
        self._outside = (first, t)
        if t - first < HOLD_S - 1e-12:
            return
        if v_out.any():
            i = int(np.argmax(np.abs(v) / self._v_max))
            self._diverge(t, i + 1, "v_od", float(v[i]))
        i = int(np.argmax(np.abs(w / self._w_nom - 1.0)))
        self._diverge(t, i + 1, "omega", float(w[i]))

    def _reset_topology(self) -> None:
        self._active = np.ones(self.n_dg, dtype=bool)
        self._any_tripped = False
        self._mp = np.array([d.mp for d in self.system.dgs], dtype=float)
        self._loads = [(ld, False) for ld in self.system.loads]
        self._engine.rebuild(self.loads(), self._active, keep=None)

    def _bus(self, fields: dict, kind: str) -> int:
        bus = fields.get("bus")
        if not isinstance(bus, int | np.integer) or not 1 <= bus <= self.system.n_bus:
            raise ModelError(
                f"event.bus: {kind} needs a bus in 1..{self.system.n_bus}, got {bus!r}"
            )
        return int(bus)

    def _load_on(self, fields: dict) -> None:
        bus = self._bus(fields, "load_on")
        extra = set(fields) - {"bus", "p", "q", "r", "l"}
        if extra:
            raise ModelError(f"event: load_on takes bus, p, q or r, l; not {sorted(extra)}")
        spec = LoadSpec(bus=bus, **{k: float(fields[k]) for k in ("p", "q", "r", "l")
                                    if k in fields})
        load = load_from_spec(spec, v_n=self.system.dgs[0].v_n, key="event")
        old = list(range(len(self._loads)))
        self._loads.append((load, True))
        self._engine.rebuild(self.loads(), self._active, keep=[*old, None])

    def _load_off(self, fields: dict) -> None:
        bus = self._bus(fields, "load_off")
        extra = set(fields) - {"bus"}
        if extra:
            raise ModelError(f"event: load_off takes only bus, not {sorted(extra)}")
        at_bus = [k for k, (ld, _) in enumerate(self._loads) if ld.bus == bus]
        switched = [k for k in at_bus if self._loads[k][1]]
        if not at_bus:
            raise ModelError(f"event: load_off at bus {bus}: no load is connected there")
        gone = (switched or at_bus)[-1]
        keep = [k for k in range(len(self._loads)) if k != gone]
        del self._loads[gone]
        self._engine.rebuild(self.loads(), self._active, keep=keep)

    def _dg_trip(self, fields: dict) -> None:
        dg = fields.get("dg")
        extra = set(fields) - {"dg"}
        if extra:
            raise ModelError(f"event: dg_trip takes only dg, not {sorted(extra)}")
        if not isinstance(dg, int | np.integer) or not 1 <= dg <= self.n_dg:
            raise ModelError(f"event.dg: dg_trip needs a DG in 1..{self.n_dg}, got {dg!r}")
        if not self._active[dg - 1]:
            raise ModelError(f"event.dg: DG {dg} is already tripped")
        self._active[dg - 1] = False
        self._any_tripped = True
        self._engine.rebuild(self.loads(), self._active, keep=list(range(len(self._loads))))
        self._engine.set_setpoints(self._omega_n, self._v_n)


class _Engine(Protocol):
    """What a model behind :class:`Simulator` provides (the dq and the phasor engines)."""

    def rebuild(self, loads, active, keep) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def reset_rest(self) -> None:  # pragma: no cover
        raise NotImplementedError

    def reset_steady(self) -> None:  # pragma: no cover
        raise NotImplementedError

    def set_setpoints(self, omega_n, v_n) -> None:  # pragma: no cover
        raise NotImplementedError

    def advance(self, dt: float) -> None:  # pragma: no cover
        raise NotImplementedError

    def warm_up(self, dt: float) -> None:
        """Advance through the warm-up, where only the end state counts."""
        self.advance(dt)

    def measure(self) -> dict:  # pragma: no cover
        raise NotImplementedError


class _DQEngine(_Engine):
    """The dq model, its state and its integrator."""

    def __init__(self, system: System, rtol: float, chunk: float, jac_every: int = 1,
                 integrator: str = "ros2", ref_tol: float = 1e-9, warmup_rtol: float = 1e-3,
                 sparse: bool | None = None):
        self.system = system
        self.rtol, self.chunk, self.jac_every = rtol, chunk, jac_every
        self.warmup_rtol = warmup_rtol
        self.integrator, self.ref_tol = integrator, ref_tol
        self.sparse = sparse
        self._meas: dict | None = None
        self._meas_of: np.ndarray | None = None  # the state _meas was measured at
        self.model: DQModel  # built by the first rebuild (Simulator's constructor calls it)
        self.ros: Ros2 | DenseRos2
        self._dense: DenseRos2 | None = None  # the small dense path, holding the state
        self._yf = np.zeros(0)  # empty until the first rebuild
        self._loads: tuple[LoadParams, ...] = ()
        self._sp: tuple[np.ndarray, np.ndarray] | None = None
        self.level = 0

    @property
    def yf(self) -> np.ndarray:
        """The full state (DG1's delta first; a new array after every change)."""
        if self._dense is not None:
            return self._dense.yf
        return self._yf

    @yf.setter
    def yf(self, yf: np.ndarray) -> None:
        self._yf = yf
        if self._dense is not None:
            self._dense.yf = yf
        self._meas = None

    def rebuild(self, loads, active, keep) -> None:
        old_model = self.model if self._yf.size else None
        old_y = self.yf
        self._dense = None  # the new model gets a stepper of its own
        model = DQModel(self.system, loads, active, sparse=self.sparse)
        yf = np.zeros(model.n_full)
        if old_model is not None and keep is not None:
            nd0 = NS * model.n + 2 * model.nl
            yf[:nd0] = old_y[:nd0]
            old_rl = _rl_positions(self._loads)
            new_rl = _rl_positions(loads)
            for new_k, old_k in enumerate(keep):
                i, j = new_rl[new_k], None if old_k is None else old_rl[old_k]
                if i is None or j is None:
                    continue
                yf[model.o_load + i] = old_y[old_model.o_load + j]
                yf[model.o_load + model.nd + i] = old_y[old_model.o_load + old_model.nd + j]
            x = yf[: NS * model.n].reshape(NS, model.n)
            x[_dq.IOD] *= model.active  # an open breaker carries no current
            x[_dq.IOQ] *= model.active
        self.model, self.yf, self._loads = model, yf, tuple(loads)
        if self._sp is not None:
            model.set_setpoints(*self._sp)
        self._make_integrator()

    def _make_integrator(self) -> None:
        m = self.model
        self._meas = None
        if not m.sparse and self.integrator == "ros2":
            yf = self.yf
            self._dense = self.ros = DenseRos2(
                m, rtol=self.rtol, atol=self.rtol * m.scales()[1:], chunk=self.chunk,
                jac_every=self.jac_every)
            self._dense.yf = yf
            self.ros.level = self.level
            return
        self._dense = None
        self.ros = Ros2(
            m.rhs, m.jac,
            rtol=self.rtol, atol=self.rtol * m.scales()[1:], chunk=self.chunk,
            jac_every=self.jac_every, plan=m.block_plan() if m.sparse else None,
        )
        self.ros.level = self.level

    def reset_rest(self) -> None:
        self.yf = np.zeros(self.model.n_full)
        self.level = 0
        self._make_integrator()

    def reset_steady(self) -> None:
        from plant.phasor import dq_steady_state

        if self._sp is None:
            raise ModelError("dq engine: the steady state needs set points first")
        self.yf = dq_steady_state(self.model, self.system, self._loads, *self._sp)
        self.level = 0
        self._make_integrator()

    def set_setpoints(self, omega_n, v_n) -> None:
        self._sp = (omega_n, v_n)  # Simulator hands over arrays of its own
        self._meas = None  # omega = omega_n - mP P
        if self._dense is not None:
            self._dense.set_setpoints(omega_n, v_n)
        else:
            self.model.set_setpoints(omega_n, v_n)

    def advance(self, dt: float) -> None:
        if self.integrator == "radau":
            y = self._radau(dt)
            if not np.all(np.isfinite(y)):
                raise IntegrationError("dq model: non-finite state")
        elif self._dense is not None:
            self._meas = None
            self._dense.advance(dt)  # checks every step's state
            self.level = self._dense.level
            return
        else:
            ros = self.ros
            assert isinstance(ros, Ros2)
            y = ros.advance(self.yf[1:], dt)  # checks every step's state
        self.yf = np.concatenate((_ZERO, y))
        self.level = self.ros.level

    def warm_up(self, dt: float) -> None:
        if self.integrator == "radau":
            self.advance(dt)
            return
        ros, scales = self.ros, self.model.scales()[1:]
        ros.rtol, ros.atol = self.warmup_rtol, self.warmup_rtol * scales
        try:
            self.advance(dt)
        finally:
            ros.rtol, ros.atol = self.rtol, self.rtol * scales

    def _radau(self, dt: float) -> np.ndarray:
        from scipy.integrate import solve_ivp

        if dt <= 0.0:
            return self.yf[1:]
        res = solve_ivp(
            lambda _t, y: self.ros.fun(y), (0.0, dt), self.yf[1:], method="Radau",
            rtol=self.ref_tol, atol=self.ref_tol, jac=lambda _t, y: self.ros.jac(y),
        )
        if not res.success:
            raise IntegrationError(f"Radau reference failed: {res.message}")
        return res.y[:, -1]

    def radau_sampled(self, dt: float, n: int) -> list[np.ndarray]:
        """Full states at ``dt, 2 dt, ... n dt`` from one Radau call (the reference)."""
        from scipy.integrate import solve_ivp

        t_eval = dt * np.arange(1, n + 1)
        res = solve_ivp(
            lambda _t, y: self.ros.fun(y), (0.0, t_eval[-1]), self.yf[1:], method="Radau",
            rtol=self.ref_tol, atol=self.ref_tol, jac=lambda _t, y: self.ros.jac(y),
            t_eval=t_eval,
        )
        if not res.success:
            raise IntegrationError(f"Radau reference failed: {res.message}")
        return [np.concatenate(([0.0], res.y[:, k])) for k in range(n)]

    def measure(self) -> dict:
        if self._dense is not None:  # cached until the state or the set points change
            if self._meas is None:
                self._meas = self._dense.outputs()
            return self._meas
        yf = self._yf  # a new array after every change of the state: the outputs are cached
        if self._meas is None or self._meas_of is not yf:
            self._meas, self._meas_of = self.model.outputs(yf), yf
        return self._meas


def _rl_positions(loads) -> list[int | None]:
    """Index of each load among the loads that carry states (``l > 0``), else None."""
    out: list[int | None] = []
    k = 0
    for ld in loads:
        if ld.l > 0.0:
            out.append(k)
            k += 1
        else:
            out.append(None)
    return out
