"""Quasi-static phasor variant of the plant, and the droop steady state of both models.

Per DG the droop and the power filters stay dynamic (states delta, P, Q; DG1's delta is the
reference and not a state), the inner voltage loop is taken as ideal (``v_o = V_n - nQ Q`` on
the d axis, ``v_oq = 0``, eq. (ndg)), and the network, including the coupling inductors, the
RL lines and loads and the virtual bus resistors, is algebraic: Kron-reduced to the DG
terminals at the common frequency omega_1: the reduction and its derivative in omega are
computed at omega_y and used to first order, ``Y(omega_1) = Y(omega_y) + (omega_1 - omega_y)
dY/domega``, refreshed whenever omega_1 has moved by more than ``omega_tol`` (0.05 rad/s), so the
steady state matches the dq model's to about 1e-8.
Integrated with classical RK4 at steps of at most ``h_max``. Select it with
``Simulator(system, model="phasor")`` (``[plant] model = "phasor"`` in a scenario).

:func:`phasor_steady_state` solves the droop equilibrium by Newton's method;
:func:`dq_steady_state` lifts it to the 13 dq states per DG and polishes it with Newton on the
dq model itself, which is how ``initialise(initial="steady")`` starts.

References
----------
Talebi et al., arXiv 1608.08465, eqs. (ndg), (PQ); Pogaku et al., IEEE TPEL 22(2), 2007.

Examples
--------
>>> from plant.systems import bidram4
>>> from plant.model import Simulator
>>> sim = Simulator(bidram4(), model="phasor")
>>> sim.initialise(initial="steady", warmup=0.0)
>>> m = sim.measure()
>>> bool(np.ptp(m.omega) < 1e-9)
True
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from plant import _dq
from plant.exceptions import IntegrationError, ModelError
from plant.params import LoadParams
from plant.systems import System

__all__ = ["DENSE_MAX_DG", "PhasorEngine", "bus_admittance", "dq_steady_state", "network",
           "phasor_steady_state"]

DENSE_MAX_DG = 60
"""Most DGs for which the phasor engine keeps the Kron-reduced network as a dense matrix
(``sparse=None``); above, it keeps a sparse LU of the bus admittances instead and solves for the
bus voltages in every evaluation (the reduced network is dense: its cost grows as N^2 a product
and N^3 a reduction)."""

log = logging.getLogger(__name__)


def network(
    system: System, loads: tuple[LoadParams, ...], active: np.ndarray, omega: float
) -> tuple[np.ndarray, np.ndarray]:
    """Kron-reduced admittance at the DG terminals and the bus-voltage map, at ``omega``.

    Returns
    -------
    y_red : ndarray, complex, (N, N)
        ``I_dg = y_red @ V_dg`` (common frame; rows and columns of tripped DGs are zero).
    m_bus : ndarray, complex, (n_bus, N)
        ``V_bus = m_bus @ V_dg``.
    """
    nb, n = system.n_bus, system.n_dg
    ybb = np.zeros((nb, nb), dtype=complex)
    ybb[np.arange(nb), np.arange(nb)] = 1.0 / system.r_n
    a, b, y = _line_admittances(system, omega)
    rows, cols = np.stack((a, b, a, b), axis=1).ravel(), np.stack((a, b, b, a), axis=1).ravel()
    np.add.at(ybb, (rows, cols), np.stack((y, y, -y, -y), axis=1).ravel())  # line by line
    if loads:
        lb = np.array([ld.bus - 1 for ld in loads])
        np.add.at(ybb, (lb, lb), _load_admittances(loads, omega))
    yc = _coupling(system, active, omega)
    bus = np.array(system.dg_bus) - 1
    ybt = np.zeros((nb, n), dtype=complex)
    ybt[bus, np.arange(n)] = -yc
    np.add.at(ybb, (bus, bus), yc)
    m_bus = -np.linalg.solve(ybb, ybt)
    y_red = np.diag(yc) + ybt.T @ m_bus
    return y_red, m_bus


def _line_admittances(system: System, omega: float):
    a = np.array([ln.from_bus - 1 for ln in system.lines], dtype=int)
    b = np.array([ln.to_bus - 1 for ln in system.lines], dtype=int)
    # Python's complex division, as it always was (numpy's rounds differently in the last bit)
    return a, b, np.array([1.0 / (ln.r + 1j * omega * ln.l) for ln in system.lines])


def _load_admittances(loads: tuple[LoadParams, ...], omega: float) -> np.ndarray:
    return np.array([1.0 / (ld.r + 1j * omega * ld.l) for ld in loads], dtype=complex)


def _coupling(system: System, active: np.ndarray, omega: float) -> np.ndarray:
    return np.array([1.0 / (d.rc + 1j * omega * d.lc) for d in system.dgs]) * np.asarray(
        active, dtype=bool)


def bus_admittance(system: System, loads: tuple[LoadParams, ...], active: np.ndarray,
                   omega: float) -> tuple[sp.csc_matrix, np.ndarray]:
    """The bus admittance matrix with the coupling inductors to ground (sparse) and the
    coupling admittances ``yc`` at ``omega``: ``V_bus = Y^-1 S (yc V_dg)`` with ``S`` the DG's
    bus, and ``I_dg = yc (V_dg - V_bus[bus])``, the Kron reduction of :func:`network` without
    forming it (it is dense)."""
    nb = system.n_bus
    a, b, y = _line_admittances(system, omega)
    yc = _coupling(system, active, omega)
    bus = np.array(system.dg_bus) - 1
    lb = np.array([ld.bus - 1 for ld in loads], dtype=int)
    yl = _load_admittances(loads, omega) if loads else np.zeros(0, dtype=complex)
    rows = np.concatenate((np.arange(nb), a, b, a, b, lb, bus))
    cols = np.concatenate((np.arange(nb), a, b, b, a, lb, bus))
    vals = np.concatenate((np.full(nb, 1.0 / system.r_n, dtype=complex), y, y, -y, -y, yl, yc))
    ybb = sp.coo_matrix((vals, (rows, cols)), shape=(nb, nb)).tocsc()
    ybb.sum_duplicates()
    return ybb, yc


class PhasorEngine:
    """The phasor model behind :class:`plant.model.Simulator` (same engine interface as dq).

    Parameters
    ----------
    system : System
    h_max : float
        Longest RK4 step (s).
    omega_tol : float
        Refresh the network reduction when omega_1 moved by more than this (rad/s).
    sparse : bool, optional
        Keep sparse LU factors of the bus admittances at omega_y and omega_y + d omega (one
        block-diagonal factorisation) and solve for the bus voltages in each evaluation, instead
        of the dense Kron-reduced matrices: every cost linear in N. Default: above
        :data:`DENSE_MAX_DG` DGs. The same numbers to round-off.
    """

    def __init__(self, system: System, h_max: float = 1e-3, omega_tol: float = 0.05,
                 sparse: bool | None = None):
        self.system = system
        self.sparse = system.n_dg > DENSE_MAX_DG if sparse is None else bool(sparse)
        self._bus = np.array(system.dg_bus) - 1
        self.h_max, self.omega_tol = h_max, omega_tol
        g = {k: np.array([getattr(d, k) for d in system.dgs], dtype=float)
             for k in ("mp", "nq", "omega_c", "omega_n")}
        self.g = g
        n = system.n_dg
        self.x = np.zeros((3, n))
        self.loads: tuple[LoadParams, ...] = system.loads
        self.active = np.ones(n, dtype=bool)
        self.omega_n = g["omega_n"].copy()
        self.v_n = np.array([d.v_n for d in system.dgs], dtype=float)
        self._omega_y = np.nan
        self._net: object = None  # the network in force (replaced at every refresh)
        self._meas: dict = {}
        self._meas_key: tuple | None = None
        self._inj_at: np.ndarray | None = None  # where each DG injects (one DG per bus)
        self._inj_same = False  # DG i at bus i, one each: the injections need no scatter
        self._term: tuple = ()  # the last _terminal's inputs and result (see _terminal)
        self._act_f = self.active.astype(float)  # the running flag as 0.0 / 1.0
        self._wc_act = g["omega_c"] * self._act_f
        self._at2 = np.concatenate((self._bus, system.n_bus + self._bus))  # bus voltages, both

    # -------------------------------------------------------------- engine interface

    def rebuild(self, loads, active, keep) -> None:
        self.loads = tuple(loads)
        self.set_active(active)
        self._refresh(force=True)

    def set_active(self, active: np.ndarray) -> None:
        """Which DGs run (the others inject nothing); the network is refreshed by the caller."""
        self.active = np.asarray(active, dtype=bool).copy()
        self._act_f = self.active.astype(float)
        self._wc_act = self.g["omega_c"] * self._act_f
        self._term = ()

    def reset_rest(self) -> None:
        self.x = np.zeros_like(self.x)
        self._refresh(force=True)

    def reset_steady(self) -> None:
        self.x = phasor_steady_state(
            self.system, self.loads, self.active, self.omega_n, self.v_n
        )
        self._refresh(force=True)

    def set_setpoints(self, omega_n, v_n) -> None:
        self.omega_n = np.array(omega_n, dtype=float)
        self.v_n = np.array(v_n, dtype=float)

    def advance(self, dt: float) -> None:
        if dt <= 0.0:
            return
        n_steps = max(1, int(np.ceil(dt / self.h_max - 1e-9)))
        h = dt / n_steps
        x = self.x
        for _ in range(n_steps):
            self._refresh()
            k1 = self.rhs(x)
            k2 = self.rhs(x + 0.5 * h * k1)
            k3 = self.rhs(x + 0.5 * h * k2)
            k4 = self.rhs(x + h * k3)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            self.x = x
        if not np.all(np.isfinite(x)):
            raise IntegrationError("phasor model: non-finite state")

    def warm_up(self, dt: float) -> None:
        """The warm-up: fixed steps, as :meth:`advance`."""
        self.advance(dt)

    def measure(self) -> dict:
        # cached: the plant measures once for its envelope and once for its reply, and every
        # input (the state, the set points, the network) is replaced, never changed in place
        key = (self.x, self.v_n, self.omega_n, self._net)
        if self._meas_key is not None and all(a is b for a, b in zip(key, self._meas_key,
                                                                          strict=True)):
            return self._meas
        v, i, vb, e = self._terminal(self.x)  # the next step's first stage reuses it
        rot = np.conj(e)  # exp(-j delta)
        io = i * rot
        u = v * rot
        self._meas = {"v_od": u.real, "v_oq": u.imag, "p": self.x[1].copy(),
                      "q": self.x[2].copy(), "i_od": io.real, "i_oq": io.imag,
                      "v_bus": np.abs(self._bus_voltages(self.x, v, vb))}
        self._meas_key = key
        return self._meas

    def _m_bus(self, x: np.ndarray) -> np.ndarray:
        dw = self.omega_n[0] - self.g["mp"][0] * x[1, 0] - self._omega_y
        return self.m_bus + dw * self.dm_bus

    def _bus_voltages(self, x: np.ndarray, v: np.ndarray, vb: np.ndarray | None) -> np.ndarray:
        """Bus voltages at the terminal voltages ``v`` (either form; ``vb``: the sparse
        form's solve at ``v``, from :meth:`_terminal`)."""
        if vb is None:
            return self._m_bus(x) @ v
        dw = self.omega_n[0] - self.g["mp"][0] * x[1, 0] - self._omega_y
        nb = self.system.n_bus
        return vb[:nb] + dw * ((vb[nb:] - vb[:nb]) / self._dw)

    # -------------------------------------------------------------- model

    def rhs(self, x: np.ndarray) -> np.ndarray:
        """Time derivative of ``x = [delta, P, Q]`` (shape (3, N)).

        A few whole-array calls: ``P`` and ``Q`` rows as one (2, N) operation on the complex
        power's real and imaginary parts, ``omega_c`` times the running flag kept as one array
        (0 or 1 times a product is that product, or zero: the same numbers).
        """
        v, i, _, _ = self._terminal(x)
        s = v * np.conj(i)
        out = np.empty_like(x)
        omega = self.omega_n - self.g["mp"] * x[1]
        np.multiply(omega - omega[0], self._act_f, out=out[0])
        pq = s.view(float).reshape(-1, 2).T  # [Re s; Im s], (2, N)
        np.multiply(np.subtract(pq, x[1:], out=out[1:]), self._wc_act, out=out[1:])
        return out

    def _terminal(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None,
                                                 np.ndarray]:
        """Terminal voltages and currents (common frame), the sparse form's bus solve, and
        ``exp(j delta)``.

        The last result is kept with its inputs (the state, the set points and the network,
        each replaced, never changed in place): the measurement after a step and the next
        step's first stage ask for the same state, and with the set points held (the plant
        alone, a silent swarm) the second bus solve is saved.
        """
        term = self._term
        if term and term[0] is x and term[1] is self.v_n and term[2] is self.omega_n \
                and term[3] is self._net:
            return term[4]
        u = (self.v_n - self.g["nq"] * x[2]) * self._act_f
        e = np.empty(x.shape[1], dtype=complex)  # exp(j delta), the same numbers, 2/3 the time
        np.cos(x[0], out=e.real)
        np.sin(x[0], out=e.imag)
        v = u * e
        dw = self.omega_n[0] - self.g["mp"][0] * x[1, 0] - self._omega_y
        if self.sparse:  # I = yc (v - V_bus[bus]) at omega_y and omega_y + d omega, one solve
            yc12 = self._yc12
            if self._inj_same:  # DG i at bus i: the injections of both frequencies, in order
                vb = self._lu.solve(np.multiply(yc12, v).reshape(-1))
                vb2 = vb.reshape(2, -1)
            else:
                if self._inj_at is None:
                    inj = self._inj @ v
                else:  # one DG per bus: the injections are a scatter
                    inj = self._inj_buf
                    inj[self._inj_at] = np.multiply(yc12, v).reshape(-1)
                vb = self._lu.solve(inj)
                vb2 = vb[self._at2].reshape(2, -1)
            i12 = np.multiply(yc12, np.subtract(v, vb2))  # both omegas
            i1, i2 = i12[0], i12[1]
            out = v, i1 + dw * ((i2 - i1) / self._dw), vb, e
        else:
            out = v, self.y_red @ v + dw * (self.dy_red @ v), None, e
        self._term = (x, self.v_n, self.omega_n, self._net, out)
        return out

    def _refresh(self, force: bool = False) -> None:
        """Re-reduce the network at omega_1 (with its first derivative in omega)."""
        w1 = float(self.omega_n[0] - self.g["mp"][0] * self.x[1, 0])
        if force or not abs(w1 - self._omega_y) <= self.omega_tol:
            dw = 1e-3
            if self.sparse:
                self._factor(w1, dw)
                return
            self.y_red, self.m_bus = network(self.system, self.loads, self.active, w1)
            y2, m2 = network(self.system, self.loads, self.active, w1 + dw)
            self.dy_red, self.dm_bus = (y2 - self.y_red) / dw, (m2 - self.m_bus) / dw
            self._omega_y = w1
            self._net = self.y_red


    def _factor(self, w1: float, dw: float) -> None:
        """Sparse LU of ``Y(w1) (+) Y(w1 + dw)`` and the map from the terminal voltages to
        the injections ``S yc V`` of both."""
        sysm, n = self.system, self.system.n_dg
        y1, yc1 = bus_admittance(sysm, self.loads, self.active, w1)
        y2, yc2 = bus_admittance(sysm, self.loads, self.active, w1 + dw)
        try:
            self._lu = spla.splu(sp.block_diag((y1, y2), format="csc"))
        except RuntimeError as exc:
            raise IntegrationError(f"phasor model: singular network ({exc})") from None
        nb, ar = sysm.n_bus, np.arange(n)
        self._inj = sp.csr_matrix(
            (np.concatenate((yc1, yc2)), (np.concatenate((self._bus, nb + self._bus)),
                                          np.concatenate((ar, ar)))), shape=(2 * nb, n))
        self._yc1, self._yc2, self._dw = yc1, yc2, dw
        unique = np.unique(self._bus).size == n
        self._inj_at = np.concatenate((self._bus, nb + self._bus)) if unique else None
        self._inj_same = unique and nb == n and bool(np.all(self._bus == ar))
        self._inj_buf = np.zeros(2 * nb, dtype=complex)
        self._yc12 = np.stack((yc1, yc2))  # (2, N): both frequencies' coupling admittances
        self._omega_y = w1
        self._net = self._lu


def phasor_steady_state(
    system: System,
    loads: tuple[LoadParams, ...],
    active: np.ndarray,
    omega_n: np.ndarray,
    v_n: np.ndarray,
    tol: float = 1e-10,
) -> np.ndarray:
    """Droop equilibrium ``[delta, P, Q]`` (shape (3, N)) by Newton's method.

    All DGs turn at one frequency, ``omega_n_i - mP_i P_i = omega_1``, with ``P``, ``Q`` the
    powers the network draws at the terminal voltages ``V_n_i - nQ_i Q_i``.
    """
    eng = PhasorEngine(system)
    eng.loads = tuple(loads)
    eng.set_active(active)
    eng.set_setpoints(omega_n, v_n)
    n = system.n_dg
    x = np.zeros((3, n))
    x[2] = 0.0
    scale = np.concatenate((np.full(n, 1.0), np.full(2 * n, 1e4)))
    for _outer in range(20):
        eng.x = x
        eng._refresh(force=True)
        w_y = eng._omega_y
        x = _newton(eng, x, scale, tol)
        w1 = float(eng.omega_n[0] - eng.g["mp"][0] * x[1, 0])
        if abs(w1 - w_y) < 1e-12:
            return x
    raise ModelError("initial = 'steady': the droop steady state did not converge")


def dq_steady_state(model, system: System, loads, omega_n, v_n) -> np.ndarray:
    """The droop steady state of the dq model (full state vector), see the module docstring."""
    x = phasor_steady_state(system, loads, model.active.astype(bool), omega_n, v_n)
    n = model.n
    g = model.g
    act = model.active
    delta, p, q = x
    omega = float(omega_n[0] - g["mp"][0] * p[0])
    y_red, m_bus = network(system, loads, model.active.astype(bool), omega)
    u = (v_n - g["nq"] * q) * act
    v = u * np.exp(1j * delta)
    i = y_red @ v
    io = i * np.exp(-1j * delta)
    vo = u.astype(complex)
    il = io + 1j * omega * g["cf"] * vo
    w0 = g["omega_n"]
    phid = (il.real - g["f"] * io.real + w0 * g["cf"] * vo.imag) / g["kiv"]
    phiq = (il.imag - g["f"] * io.imag - w0 * g["cf"] * vo.real) / g["kiv"]
    vi = vo + g["rf"] * il + 1j * omega * g["lf"] * il
    gad = (vi.real + w0 * g["lf"] * il.imag) / g["kic"]
    gaq = (vi.imag - w0 * g["lf"] * il.real) / g["kic"]
    yf = np.zeros(model.n_full)
    xs = yf[: _dq.NS * n].reshape(_dq.NS, n)
    rows = {_dq.D: delta - delta[0], _dq.P: p, _dq.Q: q, _dq.PHD: phid, _dq.PHQ: phiq,
            _dq.GAD: gad, _dq.GAQ: gaq, _dq.ILD: il.real, _dq.ILQ: il.imag,
            _dq.VOD: vo.real, _dq.VOQ: vo.imag, _dq.IOD: i.real, _dq.IOQ: i.imag}
    for k, val in rows.items():
        xs[k] = val * act
    vb = m_bus @ v * np.exp(-1j * delta[0])
    for off, k, frm, to, r, l_ in _branches(model):
        cur = (vb[frm] - (vb[to] if to is not None else 0.0)) / (r + 1j * omega * l_)
        yf[off] = cur.real
        yf[off + k] = cur.imag
    return _dq_newton(model, yf)


# ------------------------------------------------------------------ private


def _branches(model):
    ol, od = model.o_line, model.o_load
    for j in range(model.nl):
        yield (ol + j, model.nl, model.l_from[j], model.l_to[j], model.l_r[j], model.l_l[j])
    for j in range(model.nd):
        yield (od + j, model.nd, model.d_bus[j], None, model.d_r[j], model.d_l[j])


def _newton(eng: PhasorEngine, x: np.ndarray, scale: np.ndarray, tol: float) -> np.ndarray:
    n = x.shape[1]

    def resid(z):
        xx = np.concatenate(([0.0], z)).reshape(3, n)
        return eng.rhs(xx).reshape(-1)[1:] / scale[1:] / np.concatenate(
            (np.ones(n - 1), np.repeat(eng.g["omega_c"], 2)))

    z = x.reshape(-1)[1:].copy()
    act_mask = np.concatenate((eng.active[1:], eng.active, eng.active))
    for _ in range(50):
        r = resid(z)
        if np.max(np.abs(r)) < tol:
            break
        jac = np.empty((len(z), len(z)))
        for k in range(len(z)):
            h = 1e-6 * max(1.0, abs(z[k]))
            d = np.zeros_like(z)
            d[k] = h
            jac[:, k] = (resid(z + d) - resid(z - d)) / (2 * h)
        jac[~act_mask, :] = 0.0
        jac[~act_mask, ~act_mask] = 1.0
        step = np.linalg.solve(jac, -r)
        lam = 1.0
        r0 = np.max(np.abs(r))
        while lam > 1e-4 and not np.max(np.abs(resid(z + lam * step))) < r0:
            lam *= 0.5
        z = z + lam * step
    else:
        raise ModelError("initial = 'steady': the droop steady state did not converge")
    return np.concatenate(([0.0], z)).reshape(3, n)


def _dq_newton(model, yf: np.ndarray) -> np.ndarray:
    y = yf[1:].copy()
    scale = model.scales()[1:]
    for _ in range(20):
        full = np.concatenate(([0.0], y))
        f = model.rhs_full(full)[1:]
        if model.sparse:
            jac_s = model.jac(y).tocsr()
            frozen = np.diff(jac_s.indptr) == 0  # the rows of a tripped DG's frozen states
            dy = spla.spsolve((jac_s + sp.diags(frozen.astype(float))).tocsc(), -f)
        else:
            jac = model.jac_full(full)[1:, 1:]
            frozen = np.all(jac == 0.0, axis=1)
            jac[frozen, frozen] = 1.0
            dy = np.linalg.solve(jac, -f)
        y = y + dy
        if np.max(np.abs(dy) / scale) < 1e-10:
            break
    else:
        log.warning("dq steady state: Newton did not reach 1e-10 (last step %.3g)",
                    float(np.max(np.abs(dy) / scale)))
    return np.concatenate(([0.0], y))
