"""The averaged inverter dq model: right-hand side and analytic Jacobian (private).

State layout ("full" vector, type-major so every block is contiguous)::

    [ delta(N) P(N) Q(N) phi_d(N) phi_q(N) gamma_d(N) gamma_q(N)
      i_ld(N) i_lq(N) v_od(N) v_oq(N) i_oD(N) i_oQ(N) | line i_D(nl) i_Q(nl) | load i_D i_Q ]

DG1's ``delta`` (index 0) is identically zero and is dropped: the integrator works on
``y = full[1:]``. The output current through the coupling inductor is kept in the common frame
(``i_oD + j i_oQ = (i_od + j i_oq) e^{j delta}``, an exact change of variables), so that the
whole stiff part of the model, the bus nodes through ``r_N`` feeding the coupling inductors,
lines and loads, is linear with constant coefficients; the rotations then only touch the
non-stiff inverter states, and a Jacobian may be reused over many steps. The right-hand side is
``f = A_loc y_loc + A_net y + b + n(y)``: ``y_loc`` is ``y`` with the output current turned into
the DG's frame, ``A_loc`` the inverter's linear part, ``A_net`` the network, ``b`` the set points
and ``n(y)`` the frequency and power products and the rotation of ``v_o``.

References
----------
Pogaku et al., IEEE TPEL 22(2), 2007, Section III (eqs. 1-27); Talebi et al., eqs. (ndg), (PQ).
"""

from __future__ import annotations

import numpy as np

from plant.params import LoadParams
from plant.systems import System

__all__ = ["NS", "DQModel"]

NS = 13
(D, P, Q, PHD, PHQ, GAD, GAQ, ILD, ILQ, VOD, VOQ, IOD, IOQ) = range(NS)

# frequency-product terms: row state, multiplied state, sign (x' += sign * omega * y)
_W_ROWS = np.array([ILD, ILQ, VOD, VOQ])
_W_COLS = np.array([ILQ, ILD, VOQ, VOD])
_W_SIGN = np.array([1.0, -1.0, 1.0, -1.0])


class DQModel:
    """Compiled matrices of the dq model for one topology.

    Parameters
    ----------
    system : System
        Parameters; its ``loads`` are ignored in favour of ``loads``.
    loads : sequence of LoadParams
        The loads connected now; those with ``l > 0`` carry two current states each.
    active : ndarray of bool
        DGs not tripped. A tripped DG injects nothing and its states are frozen.
    """

    def __init__(self, system: System, loads: tuple[LoadParams, ...], active: np.ndarray):
        n = system.n_dg
        self.n = n
        self.active = np.asarray(active, dtype=float)
        g = {k: np.array([getattr(d, k) for d in system.dgs], dtype=float)
             for k in ("mp", "nq", "kpv", "kiv", "kpc", "kic", "rf", "lf", "cf", "rc", "lc",
                       "f", "omega_c", "v_n", "omega_n")}
        self.g = g
        self.dg_bus = np.array(system.dg_bus) - 1
        nb = system.n_bus
        self.n_bus = nb
        lines = system.lines
        self.nl = len(lines)
        self.l_from = np.array([ln.from_bus - 1 for ln in lines], dtype=int)
        self.l_to = np.array([ln.to_bus - 1 for ln in lines], dtype=int)
        self.l_r = np.array([ln.r for ln in lines], dtype=float)
        self.l_l = np.array([ln.l for ln in lines], dtype=float)
        rl = [ld for ld in loads if ld.l > 0.0]
        self.nd = len(rl)
        self.d_bus = np.array([ld.bus - 1 for ld in rl], dtype=int)
        self.d_r = np.array([ld.r for ld in rl], dtype=float)
        self.d_l = np.array([ld.l for ld in rl], dtype=float)
        gsh = np.full(nb, 1.0 / system.r_n)
        for ld in loads:
            if ld.l == 0.0:
                gsh[ld.bus - 1] += 1.0 / ld.r
        self.r_eff = 1.0 / gsh
        self.o_line = NS * n
        self.o_load = NS * n + 2 * self.nl
        self.n_full = self.o_load + 2 * self.nd
        self._build_network()
        self._build_linear()
        self.b = np.zeros(self.n_full)

    # ------------------------------------------------------------------ building

    def idx(self, state: int) -> np.ndarray:
        """Full-vector indices of one DG state for all DGs."""
        return state * self.n + np.arange(self.n)

    def _build_network(self) -> None:
        n, nl, nd, nb = self.n, self.nl, self.nd, self.n_bus
        nz = n + nl + nd
        m = np.zeros((nb, nz))
        m[self.dg_bus, np.arange(n)] = self.r_eff[self.dg_bus] * self.active
        m[self.l_from, n + np.arange(nl)] -= self.r_eff[self.l_from]
        m[self.l_to, n + np.arange(nl)] += self.r_eff[self.l_to]
        m[self.d_bus, n + nl + np.arange(nd)] -= self.r_eff[self.d_bus]
        self.m = m
        inc = np.zeros((nl, nb))
        inc[np.arange(nl), self.l_from] += 1.0
        inc[np.arange(nl), self.l_to] -= 1.0
        self.inc = inc
        self.m_line = (inc @ m) / self.l_l[:, None]  # line rows: (v_from - v_to) / L
        self.m_load = m[self.d_bus] / self.d_l[:, None]  # load rows: v_bus / L

    def _build_linear(self) -> None:
        g, n = self.g, self.n
        w0 = g["omega_n"]
        lin = np.zeros((n, NS, NS))  # per-DG linear block; IOD/IOQ columns = local frame
        lin[:, P, P] = -g["omega_c"]
        lin[:, Q, Q] = -g["omega_c"]
        lin[:, PHD, Q] = -g["nq"]
        lin[:, PHD, VOD] = -1.0
        lin[:, PHQ, VOQ] = -1.0
        ild_ref = np.zeros((n, NS))  # gradient of i_ld* over the local states
        ild_ref[:, IOD] = g["f"]
        ild_ref[:, VOQ] = -w0 * g["cf"]
        ild_ref[:, Q] = -g["kpv"] * g["nq"]
        ild_ref[:, VOD] = -g["kpv"]
        ild_ref[:, PHD] = g["kiv"]
        ilq_ref = np.zeros((n, NS))
        ilq_ref[:, IOQ] = g["f"]
        ilq_ref[:, VOD] = w0 * g["cf"]
        ilq_ref[:, VOQ] = -g["kpv"]
        ilq_ref[:, PHQ] = g["kiv"]
        lin[:, GAD] = ild_ref
        lin[:, GAD, ILD] -= 1.0
        lin[:, GAQ] = ilq_ref
        lin[:, GAQ, ILQ] -= 1.0
        vid = g["kpc"][:, None] * ild_ref
        vid[:, ILD] -= g["kpc"]
        vid[:, ILQ] -= w0 * g["lf"]
        vid[:, GAD] += g["kic"]
        viq = g["kpc"][:, None] * ilq_ref
        viq[:, ILQ] -= g["kpc"]
        viq[:, ILD] += w0 * g["lf"]
        viq[:, GAQ] += g["kic"]
        lin[:, ILD] = vid / g["lf"][:, None]
        lin[:, ILD, ILD] -= g["rf"] / g["lf"]
        lin[:, ILD, VOD] -= 1.0 / g["lf"]
        lin[:, ILQ] = viq / g["lf"][:, None]
        lin[:, ILQ, ILQ] -= g["rf"] / g["lf"]
        lin[:, ILQ, VOQ] -= 1.0 / g["lf"]
        lin[:, VOD, ILD] = 1.0 / g["cf"]
        lin[:, VOD, IOD] = -1.0 / g["cf"]
        lin[:, VOQ, ILQ] = 1.0 / g["cf"]
        lin[:, VOQ, IOQ] = -1.0 / g["cf"]
        lin *= self.active[:, None, None]
        nf = self.n_full
        a = np.zeros((nf, nf))
        ar = np.arange(n)
        rows = (np.arange(NS)[None, :, None] * n + ar[:, None, None]) * np.ones((1, 1, NS), int)
        cols = (np.arange(NS)[None, None, :] * n + ar[:, None, None]) * np.ones((1, NS, 1), int)
        a[rows, cols] = lin
        # delta_i' = omega_i - omega_1 (P-dependent part; the set points are in b)
        act = self.active
        a[self.idx(D), self.idx(P)] = -g["mp"] * act
        a[self.idx(D), P * n] += g["mp"][0] * act
        self.a_loc = a
        # the network in the common frame: output inductors, lines, loads, bus resistors
        net = np.zeros((nf, nf))
        ol, od, nl, nd = self.o_line, self.o_load, self.nl, self.nd
        cz_d = np.concatenate((self.idx(IOD), ol + np.arange(nl), od + np.arange(nd)))
        cz_q = np.concatenate((self.idx(IOQ), ol + nl + np.arange(nl), od + nd + np.arange(nd)))
        kc = (act / g["lc"])[:, None]
        mb = self.m[self.dg_bus]
        net[np.ix_(self.idx(IOD), cz_d)] -= kc * mb
        net[np.ix_(self.idx(IOQ), cz_q)] -= kc * mb
        net[self.idx(IOD), self.idx(IOD)] -= act * g["rc"] / g["lc"]
        net[self.idx(IOQ), self.idx(IOQ)] -= act * g["rc"] / g["lc"]
        il = np.arange(nl)
        net[np.ix_(ol + il, cz_d)] += self.m_line
        net[np.ix_(ol + nl + il, cz_q)] += self.m_line
        net[ol + il, ol + il] -= self.l_r / self.l_l
        net[ol + nl + il, ol + nl + il] -= self.l_r / self.l_l
        idd = np.arange(nd)
        net[np.ix_(od + idd, cz_d)] += self.m_load
        net[np.ix_(od + nd + idd, cz_q)] += self.m_load
        net[od + idd, od + idd] -= self.d_r / self.d_l
        net[od + nd + idd, od + nd + idd] -= self.d_r / self.d_l
        self.a_net = net
        # state-dependent local Jacobian entries (row, col), in the order of jac_full's values
        r_list, c_list = [], []
        for rs, cs in zip(_W_ROWS, _W_COLS, strict=True):
            r_list += [self.idx(rs), self.idx(rs)]
            c_list += [self.idx(cs), self.idx(P)]
        for rs in (P, Q):
            for cs in (VOD, VOQ, IOD, IOQ):
                r_list.append(self.idx(rs))
                c_list.append(self.idx(cs))
        self._jr = np.concatenate(r_list)
        self._jc = np.concatenate(c_list)
        # rows that turn with omega_1: (row, partner column, sign)
        self._w1_d = np.concatenate((self.idx(IOD), ol + il, od + idd))
        self._w1_q = np.concatenate((self.idx(IOQ), ol + nl + il, od + nd + idd))
        self._w1_act = np.concatenate((act, np.ones(nl + nd)))

    def set_setpoints(self, omega_n: np.ndarray, v_n: np.ndarray) -> None:
        """Rebuild ``b`` for per-DG droop set points (rad/s, V)."""
        g, act = self.g, self.active
        b = np.zeros(self.n_full)
        b[self.idx(D)] = (omega_n - omega_n[0]) * act
        b[self.idx(PHD)] = v_n * act
        b[self.idx(GAD)] = g["kpv"] * v_n * act
        b[self.idx(ILD)] = g["kpc"] * g["kpv"] * v_n / g["lf"] * act
        b[0] = 0.0
        self.b = b
        self.omega_n = np.array(omega_n, dtype=float)

    # ------------------------------------------------------------------ evaluation

    def local_current(self, yf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Output currents (d, q) in each DG's own frame."""
        n = self.n
        x = yf[: NS * n].reshape(NS, n)
        c, s = np.cos(x[D]), np.sin(x[D])
        return c * x[IOD] + s * x[IOQ], c * x[IOQ] - s * x[IOD]

    def bus_voltages(self, yf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bus voltages (D, Q) in the common frame."""
        ol, od, nl, nd, n = self.o_line, self.o_load, self.nl, self.nd, self.n
        zd = np.concatenate((yf[IOD * n : (IOD + 1) * n], yf[ol : ol + nl], yf[od : od + nd]))
        zq = np.concatenate((yf[IOQ * n : (IOQ + 1) * n], yf[ol + nl : od], yf[od + nd :]))
        return self.m @ zd, self.m @ zq

    def rhs_full(self, yf: np.ndarray) -> np.ndarray:
        """Time derivative of the full state vector."""
        n, g = self.n, self.g
        x = yf[: NS * n].reshape(NS, n)
        c, s = np.cos(x[D]), np.sin(x[D])
        iod = c * x[IOD] + s * x[IOQ]
        ioq = c * x[IOQ] - s * x[IOD]
        y_loc = yf.copy()
        y_loc[IOD * n : (IOD + 1) * n] = iod
        y_loc[IOQ * n : (IOQ + 1) * n] = ioq
        f = self.a_loc @ y_loc + self.a_net @ yf + self.b
        omega = self.omega_n - g["mp"] * x[P]
        fx = f[: NS * n].reshape(NS, n)
        act = self.active
        fx[_W_ROWS] += (_W_SIGN[:, None] * (omega * act)) * x[_W_COLS]
        wc = g["omega_c"] * act
        vod, voq = x[VOD], x[VOQ]
        fx[P] += wc * (vod * iod + voq * ioq)
        fx[Q] += wc * (voq * iod - vod * ioq)
        k = act / g["lc"]
        fx[IOD] += k * (c * vod - s * voq)
        fx[IOQ] += k * (s * vod + c * voq)
        w1 = omega[0] * self._w1_act
        f[self._w1_d] += w1 * yf[self._w1_q]
        f[self._w1_q] -= w1 * yf[self._w1_d]
        return f

    def jac_full(self, yf: np.ndarray) -> np.ndarray:
        """Analytic Jacobian of :meth:`rhs_full`."""
        n, g = self.n, self.g
        x = yf[: NS * n].reshape(NS, n)
        c, s = np.cos(x[D]), np.sin(x[D])
        iod = c * x[IOD] + s * x[IOQ]
        ioq = c * x[IOQ] - s * x[IOD]
        omega = self.omega_n - g["mp"] * x[P]
        mp, wc = g["mp"], g["omega_c"]
        jac = self.a_loc.copy()
        vals = []
        for cs, sg in zip(_W_COLS, _W_SIGN, strict=True):
            vals += [sg * omega, -sg * mp * x[cs]]
        vod, voq = x[VOD], x[VOQ]
        vals += [wc * iod, wc * ioq, wc * vod, wc * voq]
        vals += [-wc * ioq, wc * iod, wc * voq, -wc * vod]
        act = self.active
        jac[self._jr, self._jc] += np.concatenate(vals) * np.tile(act, len(vals))
        # columns IOD/IOQ so far mean the local current: chain rule to the common-frame states
        cd, cq = self.idx(IOD), self.idx(IOQ)
        jd, jq = jac[:, cd], jac[:, cq]
        jac[:, D * n : (D + 1) * n] += jd * ioq - jq * iod
        jac[:, cd] = jd * c - jq * s
        jac[:, cq] = jd * s + jq * c
        jac += self.a_net
        k = act / g["lc"]
        ar = np.arange(n)
        jac[cd, self.idx(VOD)] += k * c
        jac[cd, self.idx(VOQ)] -= k * s
        jac[cd, ar] -= k * (s * vod + c * voq)
        jac[cq, self.idx(VOD)] += k * s
        jac[cq, self.idx(VOQ)] += k * c
        jac[cq, ar] += k * (c * vod - s * voq)
        w1 = omega[0] * self._w1_act
        rd, rq = self._w1_d, self._w1_q
        jac[rd, rq] += w1
        jac[rq, rd] -= w1
        jac[rd, P * n] -= mp[0] * self._w1_act * yf[rq]
        jac[rq, P * n] += mp[0] * self._w1_act * yf[rd]
        return jac

    def scales(self) -> np.ndarray:
        """Nominal magnitude of every full-vector state, for absolute tolerances."""
        sc = np.empty(self.n_full)
        n = self.n
        per = {D: 0.1, P: 1e4, Q: 1e4, PHD: 0.05, PHQ: 0.05, GAD: 0.05, GAQ: 0.05,
               ILD: 50.0, ILQ: 50.0, VOD: 380.0, VOQ: 380.0, IOD: 50.0, IOQ: 50.0}
        for k, v in per.items():
            sc[k * n : (k + 1) * n] = v
        sc[self.o_line :] = 50.0
        return sc
