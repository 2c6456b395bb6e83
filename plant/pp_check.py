"""pandapower's balanced AC power flow of an imported system, against a settled state.

The check of an imported system (:mod:`plant.pp_import`): the state the islanded microgrid
settles in (every DG's P and Q at its bus, every bus voltage magnitude) must be what pandapower's
own Newton-Raphson power flow (``runpp``) finds for the same model, built not from the system
file but from the source network again:

- the network is rebuilt from the file's ``[source]``; the file's ``[[bus]] source`` lists map
  its buses onto the network's; transformers, external grids, generators, static generators and
  storage are taken out (the cut), and pandapower's own topology handles switches and the parts
  that are no longer supplied;
- every load a shunt of its ``p_mw``, ``q_mvar`` (times ``scaling``) at the bus's ``vn_kv``:
  constant impedance referred to the one voltage base of the system file. pandapower's own
  voltage-dependent loads (``const_z_p_percent = 100``) are not used: pandapower 3.5.6 scales
  the whole net demand of a bus by ``vm^2``, static generators at that bus included, while
  ``res_load`` reports ``p_mw vm^2`` (a 2-bus net, 20 kW at 100 % Z and a 10 kW sgen at the
  same bus, at 0.970 pu: the line carries 9.40 kW, not 8.81); lines without shunt
  capacitance and conductance, their reactance at the settled frequency
  (``x * omega / (2 pi f_hz)``);
- the virtual node resistor ``r_n`` of every bus as a shunt;
- DG ``slack``'s bus the slack, at the voltage magnitude the plant settled in; every other DG a
  P/Q injection with its powers taken at the bus side of its coupling impedance
  (``P - rc |i|^2``, ``Q - omega lc |i|^2``).

The comparison: the voltage magnitude at every bus, and the slack's P and Q.
"""

from __future__ import annotations

import copy
import logging
import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

from plant.exceptions import ModelError
from plant.pp_import import require
from plant.systems import System

__all__ = ["PQ_TOL_PCT", "V_TOL_PCT", "Comparison", "Settled", "bus_side", "compare"]

log = logging.getLogger(__name__)

V_TOL_PCT = 0.05
"""Largest voltage-magnitude difference at any bus (% of pandapower's)."""
PQ_TOL_PCT = 1.0
"""Largest difference of the slack's P and Q (% of pandapower's, see :class:`Comparison`)."""


@dataclass(frozen=True)
class Settled:
    """A settled state of the plant: per DG the powers at its bus, per bus the voltage.

    Attributes
    ----------
    p_bus, q_bus : ndarray
        Active and reactive power each DG delivers to its bus (W, var).
    v_bus : ndarray
        Bus voltage magnitudes, bus 1 first (V).
    omega : float
        The common frequency (rad/s).
    """

    p_bus: np.ndarray
    q_bus: np.ndarray
    v_bus: np.ndarray
    omega: float


@dataclass(frozen=True)
class Comparison:
    """The plant against pandapower, and whether it is within tolerance.

    Attributes
    ----------
    v_sim, v_pp : ndarray
        Bus voltage magnitudes (V), the plant's and pandapower's.
    p_sim, q_sim, p_pp, q_pp : float
        The slack DG's powers at its bus (W, var).
    slack : int
        The slack DG (1-based).
    q_scale : float
        What the slack's Q difference is a percentage of: ``|Q|``, or ``|S|`` when Q is less
        than a tenth of ``|S|`` (a percentage of almost nothing measures nothing).
    iterations : int
        Newton-Raphson iterations of ``runpp``.
    runpp_s : float
        Wall time of ``runpp`` (s).
    extra_buses : int
        Buses pandapower supplies from the slack that the system file does not have (0).
    """

    v_sim: np.ndarray
    v_pp: np.ndarray
    p_sim: float
    q_sim: float
    p_pp: float
    q_pp: float
    slack: int
    q_scale: float
    iterations: int
    runpp_s: float
    extra_buses: int

    @property
    def dv_pct(self) -> np.ndarray:
        """Per bus ``100 (V_sim - V_pp) / V_pp``."""
        return 100.0 * (self.v_sim - self.v_pp) / self.v_pp

    @property
    def dp_pct(self) -> float:
        """``100 (P_sim - P_pp) / |P_pp|``."""
        return 100.0 * (self.p_sim - self.p_pp) / max(abs(self.p_pp), 1e-9)

    @property
    def dq_pct(self) -> float:
        """``100 (Q_sim - Q_pp) / q_scale``."""
        return 100.0 * (self.q_sim - self.q_pp) / max(self.q_scale, 1e-9)

    @property
    def ok(self) -> bool:
        """Every difference within :data:`V_TOL_PCT` / :data:`PQ_TOL_PCT`, no extra bus."""
        return bool(np.max(np.abs(self.dv_pct)) <= V_TOL_PCT and abs(self.dp_pct) <= PQ_TOL_PCT
                    and abs(self.dq_pct) <= PQ_TOL_PCT and self.extra_buses == 0)


def bus_side(system: System, p: np.ndarray, q: np.ndarray, i_od: np.ndarray,
             i_oq: np.ndarray, v_bus: np.ndarray, omega: float) -> Settled:
    """The powers at the bus side of each DG's coupling impedance ``rc + j omega lc``.

    ``p``, ``q`` are measured at the inverter's capacitor, ``i_od``, ``i_oq`` its output
    current: in steady state the coupling impedance takes ``rc |i|^2`` and ``omega lc |i|^2``.
    """
    i2 = np.asarray(i_od) ** 2 + np.asarray(i_oq) ** 2
    rc = np.array([d.rc for d in system.dgs])
    lc = np.array([d.lc for d in system.dgs])
    return Settled(np.asarray(p) - rc * i2, np.asarray(q) - omega * lc * i2,
                   np.asarray(v_bus, dtype=float), float(omega))


def compare(net, bus_sources: list[list[int]], system: System, state: Settled,
            slack: int = 1, *, shunt: bool = True) -> Comparison:
    """Run pandapower's power flow of ``net`` as the module docstring says, and compare.

    Parameters
    ----------
    net : pandapowerNet
        The source network as rebuilt (not changed).
    bus_sources : list of list of int
        For bus k + 1 of the system, the network's buses it stands for.
    system : System
        The system file's system (DG buses, ``r_n``).
    state : Settled
        The plant's settled state.
    slack : int
        The DG (1-based) whose bus is the slack.
    shunt : bool
        Model the virtual node resistor as a shunt (False only to show what leaving it out
        does).

    Raises
    ------
    ModelError
        A mapping that does not fit the network, a power flow that does not converge.
    """
    pp = require()
    if len(bus_sources) != system.n_bus or not all(bus_sources):
        raise ModelError(f"[[bus]] source: {system.n_bus} buses need their network buses; "
                         "is this an imported system file?")
    if not 1 <= slack <= system.n_dg:
        raise ModelError(f"--slack: DG {slack} does not exist ({system.n_dg} DGs)")
    flow = _flow_net(pp, net, bus_sources, system, state, slack, shunt)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pp.runpp(flow, algorithm="nr", init="flat", tolerance_mva=1e-10,
                     max_iteration=50, calculate_voltage_angles=True, numba=False)
    except Exception as exc:
        raise ModelError(f"pandapower's power flow failed: {type(exc).__name__}: "
                         f"{str(exc).strip().splitlines()[0] if str(exc).strip() else ''}"
                         ) from None
    dt = time.perf_counter() - t0
    vn = [float(flow.bus.vn_kv.at[src[0]]) * 1e3 for src in bus_sources]
    v_pp = np.array([float(flow.res_bus.vm_pu.at[src[0]]) * v
                     for src, v in zip(bus_sources, vn, strict=True)])
    known = {b for src in bus_sources for b in src}
    live = {int(b) for b in flow.res_bus.index[np.isfinite(flow.res_bus.vm_pu.to_numpy())]}
    eg = flow.res_ext_grid
    p_pp, q_pp = float(eg.p_mw.iloc[0]) * 1e6, float(eg.q_mvar.iloc[0]) * 1e6
    k = slack - 1
    s_pp = math.hypot(p_pp, q_pp)
    return Comparison(
        v_sim=state.v_bus, v_pp=v_pp, p_sim=float(state.p_bus[k]), q_sim=float(state.q_bus[k]),
        p_pp=p_pp, q_pp=q_pp, slack=slack,
        q_scale=abs(q_pp) if abs(q_pp) >= 0.1 * s_pp else s_pp,
        iterations=int(flow._ppc["iterations"]) if flow._ppc is not None else -1,
        runpp_s=dt, extra_buses=len(live - known),
    )


# --------------------------------------------------------------------------------- private

_SOURCES = ("ext_grid", "gen", "sgen", "storage", "trafo", "trafo3w", "ward", "xward")


def _flow_net(pp, net, bus_sources, system: System, state: Settled, slack: int, shunt: bool):
    """The network of the check: cut, loads at constant impedance, DGs as slack and P/Q."""
    flow = copy.deepcopy(net)
    for table in _SOURCES:
        if table in flow and len(flow[table]):
            flow[table] = flow[table].iloc[0:0]
    ln = flow.line
    f_hz = float(flow.f_hz)
    ln["c_nf_per_km"] = 0.0
    if "g_us_per_km" in ln:
        ln["g_us_per_km"] = 0.0
    ln["x_ohm_per_km"] = ln["x_ohm_per_km"] * (state.omega / (2.0 * math.pi * f_hz))
    if "shunt" in flow and len(flow.shunt):
        flow.shunt = flow.shunt.iloc[0:0]
    ld = flow.load
    for k in ld.index:  # each load a shunt: exactly constant impedance, referred to vn_kv
        if bool(ld.in_service.at[k]):
            bus = int(ld.bus.at[k])
            scale = float(ld.scaling.at[k]) if "scaling" in ld else 1.0
            pp.create_shunt(flow, bus, p_mw=float(ld.p_mw.at[k]) * scale,
                            q_mvar=float(ld.q_mvar.at[k]) * scale,
                            vn_kv=float(flow.bus.vn_kv.at[bus]))
    flow.load = ld.iloc[0:0]
    for k, src in enumerate(bus_sources):
        bus = src[0]
        if bus not in flow.bus.index:
            raise ModelError(f"bus[{k}].source: bus {bus} is not in the network")
        vn = float(flow.bus.vn_kv.at[bus])
        if shunt:
            pp.create_shunt(flow, bus, q_mvar=0.0, p_mw=vn * vn / system.r_n, vn_kv=vn)
    for k, b in enumerate(system.dg_bus, start=1):
        bus = bus_sources[b - 1][0]
        if k == slack:
            vm = float(state.v_bus[b - 1]) / (float(flow.bus.vn_kv.at[bus]) * 1e3)
            pp.create_ext_grid(flow, bus, vm_pu=vm, va_degree=0.0)
        else:
            pp.create_sgen(flow, bus, p_mw=float(state.p_bus[k - 1]) * 1e-6,
                           q_mvar=float(state.q_bus[k - 1]) * 1e-6)
    return flow
