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
and ``n(y)`` the frequency and power products and the rotation of ``v_o``. :meth:`DQModel.rhs`
evaluates all of it as one matrix-vector product ``M z(y)`` over a vector ``z`` of the states
and their products (a dozen ufunc calls in all, no temporaries), because at a few states per DG
numpy's per-call overhead, not arithmetic, is what a right-hand side costs.

References
----------
Pogaku et al., IEEE TPEL 22(2), 2007, Section III (eqs. 1-27); Talebi et al., eqs. (ndg), (PQ).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from plant._blocks import BlockPlan, csr_dot, join_blocks
from plant.params import LoadParams
from plant.systems import System

__all__ = ["DENSE_MAX", "NS", "DQModel"]

_ZERO1 = np.zeros(1)

NS = 13
(D, P, Q, PHD, PHQ, GAD, GAQ, ILD, ILQ, VOD, VOQ, IOD, IOQ) = range(NS)

# frequency-product terms: row state, multiplied state, sign (x' += sign * omega * y)
_W_ROWS = np.array([ILD, ILQ, VOD, VOQ])
_W_COLS = np.array([ILQ, ILD, VOQ, VOD])
_W_SIGN = np.array([1.0, -1.0, 1.0, -1.0])

DENSE_MAX = 400
"""Largest number of integrated states kept as dense matrices (``sparse=None``): below it a
dense product and a dense ``W^-1`` cost less than scipy's sparse calls, above it the dense
inverse and products grow as N^2 (measured with ``bench/plant.py --sizes``, plant step per
0.5 ms period: ``ring:20``, 319 states, dense 303 us and sparse 362 us; ``ring:30``, 479
states, dense 597 us and sparse 449 us; ``ring:40`` dense is 5x slower than sparse)."""


class _Coo:
    """Triplets of a sparse matrix, added to like ``m[rows, cols] += vals`` (broadcast)."""

    def __init__(self, shape: tuple[int, int]):
        self.shape = shape
        self._r: list[np.ndarray] = []
        self._c: list[np.ndarray] = []
        self._v: list[np.ndarray] = []

    def add(self, rows, cols, vals) -> None:
        r, c, v = np.broadcast_arrays(np.asarray(rows), np.asarray(cols),
                                      np.asarray(vals, dtype=float))
        self._r.append(r.ravel())
        self._c.append(c.ravel())
        self._v.append(v.ravel())

    def add_sparse(self, m: sp.spmatrix | sp.sparray, row0: int = 0, col0: int = 0,
                   rows: np.ndarray | None = None, cols: np.ndarray | None = None,
                   scale: float = 1.0) -> None:
        """Add ``scale * m`` with its rows/columns mapped through ``rows``/``cols``."""
        c = sp.coo_matrix(m)
        r = c.row if rows is None else np.asarray(rows)[c.row]
        k = c.col if cols is None else np.asarray(cols)[c.col]
        self.add(r + row0, k + col0, scale * c.data)

    def csr(self) -> sp.csr_matrix:
        """The matrix, duplicates summed, explicit zeros dropped."""
        if self._r:
            r, c, v = (np.concatenate(x) for x in (self._r, self._c, self._v))
        else:
            r = c = np.zeros(0, dtype=int)
            v = np.zeros(0)
        m = sp.coo_matrix((v, (r, c)), shape=self.shape).tocsr()
        m.sum_duplicates()
        m.eliminate_zeros()
        return m


def _rows_divided(m: sp.csr_matrix, d: np.ndarray, n_cols: int) -> sp.csr_matrix:
    """``m`` with row ``i`` divided by ``d[i]`` (a division, as the dense ``m / d[:, None]``)."""
    out = sp.csr_matrix(m, shape=(d.size, n_cols), copy=True)
    out.data /= np.repeat(d, np.diff(out.indptr))
    return out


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
    sparse : bool, optional
        Keep the right-hand side's matrix, the Jacobian and the output map in ``scipy.sparse``
        form (every cost then linear in N at a fixed number of lines per bus); default: above
        :data:`DENSE_MAX` integrated states. Both forms compute the same numbers to round-off.
    """

    def __init__(self, system: System, loads: tuple[LoadParams, ...], active: np.ndarray,
                 sparse: bool | None = None):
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
        rz = [ld for ld in loads if ld.l == 0.0]
        np.add.at(gsh, np.array([ld.bus - 1 for ld in rz], dtype=int),
                  np.array([1.0 / ld.r for ld in rz], dtype=float))
        self.r_eff = 1.0 / gsh
        self.o_line = NS * n
        self.o_load = NS * n + 2 * self.nl
        self.n_full = self.o_load + 2 * self.nd
        self.sparse = self.n_full - 1 > DENSE_MAX if sparse is None else bool(sparse)
        """Matrices in ``scipy.sparse`` form (the right-hand side's, the Jacobian, the outputs);
        dense ndarrays otherwise (see :data:`DENSE_MAX`)."""
        self._build_network()
        self._build_linear()
        self._build_features()
        self._build_outputs()

    # ------------------------------------------------------------------ building

    def idx(self, state: int) -> np.ndarray:
        """Full-vector indices of one DG state for all DGs."""
        return state * self.n + np.arange(self.n)

    def block_plan(self) -> BlockPlan:
        """The per-DG blocks of the integrated state ``y = full[1:]`` for the block solver
        (:mod:`plant._blocks`): each DG's states ``delta`` to ``v_oq``, less DG1's ``delta``
        (not a state) and DG1's ``P`` (every angle and the common frame's turning depend on
        it, so it stays with the coupled currents), and with them its output current ``i_oD``,
        ``i_oQ`` when no other DG is at its bus, and then the currents of the RL loads at its
        bus too (they meet only that DG's output current, the lines at the bus and DG1's
        ``P``): on ``ring:100`` that leaves 201 coupled states instead of 301, a third the
        cost of their Schur complement's inverse."""
        n = self.n
        # a DG's output current joins its block when no other DG shares its bus (the currents
        # at one bus are coupled through its voltage)
        alone = np.unique(self.dg_bus).size == n
        last = IOQ if alone else VOQ
        groups = np.arange(last + 1)[None, :] * n + np.arange(n)[:, None] - 1
        groups[0, D] = groups[0, P] = -1
        if alone and self.nd:
            owner = np.full(self.n_bus, -1)
            owner[self.dg_bus] = np.arange(n)
            k = self.o_load - 1 + np.arange(self.nd)  # y indices of the loads' i_D; i_Q nd on
            groups = join_blocks(groups, owner[self.d_bus], np.stack((k, k + self.nd), axis=1))
        return BlockPlan(groups, self.n_full - 1)

    def _build_network(self) -> None:
        """``m`` (bus voltages from the currents into each bus), its line and load rows."""
        n, nl, nd, nb = self.n, self.nl, self.nd, self.n_bus
        nz = n + nl + nd
        m = _Coo((nb, nz))
        m.add(self.dg_bus, np.arange(n), self.r_eff[self.dg_bus] * self.active)
        m.add(self.l_from, n + np.arange(nl), -self.r_eff[self.l_from])
        m.add(self.l_to, n + np.arange(nl), self.r_eff[self.l_to])
        m.add(self.d_bus, n + nl + np.arange(nd), -self.r_eff[self.d_bus])
        self.m = m.csr()
        inc = _Coo((nl, nb))
        inc.add(np.arange(nl), self.l_from, 1.0)
        inc.add(np.arange(nl), self.l_to, -1.0)
        self.inc = inc.csr()
        # line rows: (v_from - v_to) / L; load rows: v_bus / L
        self.m_line = _rows_divided(self.inc @ self.m, self.l_l, nz)
        self.m_load = _rows_divided(self.m[self.d_bus], self.d_l, nz)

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
        a = _Coo((nf, nf))
        ar = np.arange(n)
        rows = (np.arange(NS)[None, :, None] * n + ar[:, None, None]) * np.ones((1, 1, NS), int)
        cols = (np.arange(NS)[None, None, :] * n + ar[:, None, None]) * np.ones((1, NS, 1), int)
        a.add(rows, cols, lin)
        # delta_i' = omega_i - omega_1 (P-dependent part; the set points are in b)
        act = self.active
        a.add(self.idx(D), self.idx(P), -g["mp"] * act)
        a.add(self.idx(D), P * n, g["mp"][0] * act)
        self.a_loc = a.csr()
        # the network in the common frame: output inductors, lines, loads, bus resistors
        net = _Coo((nf, nf))
        ol, od, nl, nd = self.o_line, self.o_load, self.nl, self.nd
        cz_d = np.concatenate((self.idx(IOD), ol + np.arange(nl), od + np.arange(nd)))
        cz_q = np.concatenate((self.idx(IOQ), ol + nl + np.arange(nl), od + nd + np.arange(nd)))
        kc = act / g["lc"]
        mb = sp.csr_matrix(sp.diags(kc) @ self.m[self.dg_bus])
        net.add_sparse(mb, rows=self.idx(IOD), cols=cz_d, scale=-1.0)
        net.add_sparse(mb, rows=self.idx(IOQ), cols=cz_q, scale=-1.0)
        net.add(self.idx(IOD), self.idx(IOD), -(act * g["rc"] / g["lc"]))
        net.add(self.idx(IOQ), self.idx(IOQ), -(act * g["rc"] / g["lc"]))
        il = np.arange(nl)
        net.add_sparse(self.m_line, row0=ol, cols=cz_d)
        net.add_sparse(self.m_line, row0=ol + nl, cols=cz_q)
        net.add(ol + il, ol + il, -(self.l_r / self.l_l))
        net.add(ol + nl + il, ol + nl + il, -(self.l_r / self.l_l))
        idd = np.arange(nd)
        net.add_sparse(self.m_load, row0=od, cols=cz_d)
        net.add_sparse(self.m_load, row0=od + nd, cols=cz_q)
        net.add(od + idd, od + idd, -(self.d_r / self.d_l))
        net.add(od + nd + idd, od + nd + idd, -(self.d_r / self.d_l))
        self.a_net = net.csr()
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
        if not self.sparse:  # jac_full works on dense copies
            self._a_loc_d, self._a_net_d = self.a_loc.toarray(), self.a_net.toarray()

    def _build_features(self) -> None:
        """The right-hand side as one matrix over a vector of products (see :meth:`rhs`).

        ``f = M z`` with ``z = [y | (cos, sin) x (v_od, v_oq, i_oD, i_oQ) | omega x (i_ld, i_lq,
        v_od, v_oq) | (cos, sin) x (v_od, v_oq) x (i_oD, i_oQ) | omega_1 x (i_oD, i_oQ, lines,
        loads) | omega_n | V_n]``; the products are DG by DG (cos and sin of the DG's own
        delta, omega = omega_n - mP P its own frequency). Each block is one ufunc call into a
        preallocated buffer; ``M`` holds every coefficient (``A_loc``, ``A_net``, the frame
        rotations of ``v_o`` and ``i_o``, the power products, the set-point terms ``b``) and
        never changes while the topology holds. It has a few dozen nonzeros per DG, and is
        kept sparse (CSR) on large systems.
        """
        n, g, act, nf = self.n, self.g, self.active, self.n_full
        ar = np.arange(n)
        o_io = IOD * n  # i_oD, i_oQ, lines and loads: the contiguous tail that turns with omega_1
        o_rot, o_w = nf, nf + 8 * n
        o_pq, o_w1 = o_w + 4 * n, o_w + 12 * n
        o_sp = o_w1 + nf - o_io
        nz = o_sp + 2 * n

        def rot(a: int, b: int) -> np.ndarray:  # (cos, sin)[a] x (v_od, v_oq, i_oD, i_oQ)[b]
            return o_rot + (4 * a + b) * n + ar

        def pq(a: int, b: int, c: int) -> np.ndarray:  # (cos, sin)[a] (v_od, v_oq)[b] i_o[c]
            return o_pq + (4 * a + 2 * b + c) * n + ar

        mz = _Coo((nf, nz))
        cd, cq = self.idx(IOD), self.idx(IOQ)
        a_loc = self.a_loc.tocsc()
        loc_d, loc_q = a_loc[:, cd], a_loc[:, cq]
        keep = np.ones(nf)
        keep[cd] = keep[cq] = 0.0  # the inverter sees its current in its own frame:
        mz.add_sparse(a_loc @ sp.diags(keep))  # i_od = c i_oD + s i_oQ, i_oq = c i_oQ - s i_oD
        mz.add_sparse(self.a_net)
        mz.add_sparse(loc_d, cols=rot(0, 2))
        mz.add_sparse(loc_d, cols=rot(1, 3))
        mz.add_sparse(loc_q, cols=rot(0, 3))
        mz.add_sparse(loc_q, cols=rot(1, 2), scale=-1.0)
        k = act / g["lc"]  # v_o in the common frame: v_oD = c v_od - s v_oq, v_oQ = s v_od + c v_oq
        mz.add(cd, rot(0, 0), k)
        mz.add(cd, rot(1, 1), -k)
        mz.add(cq, rot(1, 0), k)
        mz.add(cq, rot(0, 1), k)
        for rs, cs, sg in zip(_W_ROWS, _W_COLS, _W_SIGN, strict=True):  # x' += sign omega y
            mz.add(self.idx(rs), o_w + (cs - ILD) * n + ar, sg * act)
        wc = g["omega_c"] * act  # P = v_od i_od + v_oq i_oq, Q = v_oq i_od - v_od i_oq, eq. (PQ)
        for a, b, c, s_p, s_q in ((0, 0, 0, 1, 0), (1, 0, 1, 1, 0), (0, 1, 1, 1, 0),
                                  (1, 1, 0, -1, 0), (0, 1, 0, 0, 1), (1, 1, 1, 0, 1),
                                  (0, 0, 1, 0, -1), (1, 0, 0, 0, 1)):
            mz.add(self.idx(P), pq(a, b, c), s_p * wc)
            mz.add(self.idx(Q), pq(a, b, c), s_q * wc)
        rd, rq = self._w1_d, self._w1_q
        mz.add(rd, o_w1 + rq - o_io, self._w1_act)
        mz.add(rq, o_w1 + rd - o_io, -self._w1_act)
        d_rows = self.idx(D)
        mz.add(d_rows, o_sp + ar, act)  # delta_i' = omega_n,i - omega_n,1 + ...
        mz.add(d_rows, o_sp, -act)
        mz.add(self.idx(PHD), o_sp + n + ar, act)
        mz.add(self.idx(GAD), o_sp + n + ar, g["kpv"] * act)
        mz.add(self.idx(ILD), o_sp + n + ar, g["kpc"] * g["kpv"] / g["lf"] * act)
        self._mz = mz_s = mz.csr()
        self._o_sp = o_sp
        self.feature_layout = (o_rot, o_w, o_pq, o_w1, o_sp)  # z's blocks, for plant._dqdense
        red = mz_s[1:]
        self._mz_red: np.ndarray | sp.csr_matrix = red if self.sparse else red.toarray()
        self._mz_dot = csr_dot(red) if self.sparse else self._mz_red.dot
        # buffers and fixed views into them: rhs() fills z without allocating
        self._z = z = np.zeros(nz)
        self._yb = yb = z[:nf]  # the state block of z is the input buffer
        self._cs = cs = np.zeros((2, n))
        self._mpp = np.zeros(n)
        self._om = om = np.zeros(n)
        self._v_y = yb[1:]
        self._v_delta = yb[:n]
        self._v_p = yb[P * n : (P + 1) * n]
        self._v_voio = yb[VOD * n : (IOQ + 1) * n].reshape(1, 4, n)
        self._v_io4 = yb[o_io : (IOQ + 1) * n].reshape(1, 1, 2, n)
        self._v_ilvo = yb[ILD * n : (VOQ + 1) * n].reshape(4, n)
        self._v_tail = yb[o_io:]
        self._v_cs0, self._v_cs1, self._v_cs3 = cs[0], cs[1], cs[:, None, :]
        self._v_om4, self._v_om0 = om[None, :], om[:1]
        self._z_rot = rotb = z[o_rot:o_w].reshape(2, 4, n)
        self._z_cv4 = rotb[:, :2, None, :]
        self._z_w = z[o_w:o_pq].reshape(4, n)
        self._z_pq = z[o_pq:o_w1].reshape(2, 2, 2, n)
        self._z_w1 = z[o_w1:o_sp]
        self._z_wn, self._z_vn = z[o_sp : o_sp + n], z[o_sp + n :]
        self._mp = g["mp"]
        self._z_wn[:] = g["omega_n"]
        self._z_vn[:] = g["v_n"]

    def _build_outputs(self) -> None:
        """One matrix from the full state to the bus voltages (D rows, then Q rows)."""
        nl, nd, nb = self.nl, self.nd, self.n_bus
        ol, od = self.o_line, self.o_load
        cols_d = np.concatenate((self.idx(IOD), ol + np.arange(nl), od + np.arange(nd)))
        cols_q = np.concatenate((self.idx(IOQ), ol + nl + np.arange(nl), od + nd + np.arange(nd)))
        out = _Coo((2 * nb, self.n_full))
        out.add_sparse(self.m, cols=cols_d)
        out.add_sparse(self.m, row0=nb, cols=cols_q)
        m_bus = out.csr()
        self._m_bus: np.ndarray | sp.csr_matrix = m_bus if self.sparse else m_bus.toarray()
        self._m_bus_dot = csr_dot(m_bus) if self.sparse else self._m_bus.dot
        self._o_meas = np.concatenate([self.idx(k) for k in (VOD, VOQ, P, Q, D, IOD, IOQ)])

    def set_setpoints(self, omega_n: np.ndarray, v_n: np.ndarray) -> None:
        """Set per-DG droop set points (rad/s, V); they enter every later evaluation."""
        self._z_wn[:] = omega_n
        self._z_vn[:] = v_n

    @property
    def omega_n(self) -> np.ndarray:
        """The frequency set points in force (rad/s, a copy)."""
        return self._z_wn.copy()

    # ------------------------------------------------------------------ evaluation

    def local_current(self, yf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Output currents (d, q) in each DG's own frame."""
        n = self.n
        x = yf[: NS * n].reshape(NS, n)
        c, s = np.cos(x[D]), np.sin(x[D])
        return c * x[IOD] + s * x[IOQ], c * x[IOQ] - s * x[IOD]

    def bus_voltages(self, yf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bus voltages (D, Q) in the common frame."""
        v = self._m_bus.dot(yf)
        return v[: self.n_bus], v[self.n_bus :]

    def outputs(self, yf: np.ndarray) -> dict[str, np.ndarray]:
        """What the plant measures: v_od, v_oq, P, Q, i_od, i_oq per DG and bus |v| (fresh)."""
        x = yf[self._o_meas].reshape(7, self.n)  # v_od v_oq P Q delta i_oD i_oQ
        c, s, i_d, i_q = np.cos(x[4]), np.sin(x[4]), x[5], x[6]
        vb = self._m_bus_dot(yf)
        nb = self.n_bus
        return {"v_od": x[0], "v_oq": x[1], "p": x[2], "q": x[3],
                "i_od": c * i_d + s * i_q, "i_oq": c * i_q - s * i_d,
                "v_bus": np.hypot(vb[:nb], vb[nb:])}

    def rhs_full(self, yf: np.ndarray) -> np.ndarray:
        """Time derivative of the full state vector.

        Examples
        --------
        The Jacobian (written out term by term in :meth:`jac_full`) agrees with finite
        differences of the right-hand side.

        >>> from plant.systems import ring5
        >>> s = ring5()
        >>> m = DQModel(s, s.loads, np.ones(5, dtype=bool))
        >>> rng = np.random.default_rng(1)
        >>> y = m.scales() * rng.uniform(-1.0, 1.0, m.n_full)
        >>> y[0] = 0.0
        >>> h = 1e-7 * m.scales()
        >>> fd = np.column_stack([(m.rhs_full(y + h[j] * e) - m.rhs_full(y - h[j] * e))
        ...                       / (2 * h[j]) for j, e in enumerate(np.eye(m.n_full))])
        >>> jac = m.jac_full(y)
        >>> bool(np.max(np.abs(fd - jac) * m.scales()) < 1e-6 * np.max(np.abs(jac) * m.scales()))
        True
        >>> bool(np.allclose(m.rhs(y[1:]), m.rhs_full(y)[1:], rtol=1e-12, atol=1e-6))
        True
        """
        self._yb[:] = yf
        self._features_of_buffer()
        f = self._mz.dot(self._z)
        self._yb[0] = 0.0  # rhs() leaves DG1's delta alone
        return f

    def rhs(self, y: np.ndarray) -> np.ndarray:
        """Time derivative of the integrated states ``y = full[1:]`` (DG1's delta is zero)."""
        self._v_y[:] = y
        self._features_of_buffer()
        return self._mz_dot(self._z)

    def _features_of_buffer(self) -> None:
        """Fill ``z`` from the state in its first block, one ufunc call per block."""
        mul = np.multiply  # outputs passed by position: the cheapest call there is
        np.cos(self._v_delta, self._v_cs0)
        np.sin(self._v_delta, self._v_cs1)
        mul(self._v_cs3, self._v_voio, self._z_rot)
        mul(self._mp, self._v_p, self._mpp)
        np.subtract(self._z_wn, self._mpp, self._om)  # omega = omega_n - mP P, eq. (ndg)
        mul(self._v_om4, self._v_ilvo, self._z_w)
        mul(self._z_cv4, self._v_io4, self._z_pq)
        mul(self._v_tail, self._v_om0, self._z_w1)

    def jac_full(self, yf: np.ndarray) -> np.ndarray:
        """Analytic Jacobian of :meth:`rhs_full` (a dense ndarray whatever the model's form)."""
        if self.sparse:
            return self.jac_sparse(yf).toarray()
        return self._jac_dense(yf)

    def jac(self, y: np.ndarray) -> np.ndarray | sp.csc_matrix:
        """Jacobian of :meth:`rhs` over ``y = full[1:]``, in the model's form (CSC if sparse)."""
        yf = np.concatenate((_ZERO1, y))
        if self.sparse:
            return self.jac_sparse(yf)[1:, 1:].tocsc()
        return self._jac_dense(yf)[1:, 1:]

    def _local_terms(self, yf: np.ndarray) -> tuple[np.ndarray, ...]:
        """cos, sin of each DG's angle, its local output current, its frequency, v_od, v_oq."""
        n = self.n
        x = yf[: NS * n].reshape(NS, n)
        c, s = np.cos(x[D]), np.sin(x[D])
        iod = c * x[IOD] + s * x[IOQ]
        ioq = c * x[IOQ] - s * x[IOD]
        omega = self.omega_n - self.g["mp"] * x[P]
        return x, c, s, iod, ioq, omega

    def _local_values(self, x, iod, ioq, omega) -> np.ndarray:
        """The state-dependent local entries at ``(_jr, _jc)``."""
        mp, wc = self.g["mp"], self.g["omega_c"]
        vals = []
        for cs, sg in zip(_W_COLS, _W_SIGN, strict=True):
            vals += [sg * omega, -sg * mp * x[cs]]
        vod, voq = x[VOD], x[VOQ]
        vals += [wc * iod, wc * ioq, wc * vod, wc * voq]
        vals += [-wc * ioq, wc * iod, wc * voq, -wc * vod]
        return np.concatenate(vals) * np.tile(self.active, len(vals))

    def _jac_dense(self, yf: np.ndarray) -> np.ndarray:
        n, g = self.n, self.g
        x, c, s, iod, ioq, omega = self._local_terms(yf)
        mp = g["mp"]
        jac = self._a_loc_d.copy()
        jac[self._jr, self._jc] += self._local_values(x, iod, ioq, omega)
        vod, voq = x[VOD], x[VOQ]
        act = self.active
        # columns IOD/IOQ so far mean the local current: chain rule to the common-frame states
        cd, cq = self.idx(IOD), self.idx(IOQ)
        jd, jq = jac[:, cd], jac[:, cq]
        jac[:, D * n : (D + 1) * n] += jd * ioq - jq * iod
        jac[:, cd] = jd * c - jq * s
        jac[:, cq] = jd * s + jq * c
        jac += self._a_net_d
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

    def jac_sparse(self, yf: np.ndarray) -> sp.csr_matrix:
        """Analytic Jacobian of :meth:`rhs_full` as a sparse matrix: the terms of the dense
        one, with the chain rule to the common-frame currents as a product ``J_loc T``."""
        n, g, nf = self.n, self.g, self.n_full
        x, c, s, iod, ioq, omega = self._local_terms(yf)
        mp = g["mp"]
        loc = _Coo((nf, nf))
        loc.add_sparse(self.a_loc)
        loc.add(self._jr, self._jc, self._local_values(x, iod, ioq, omega))
        cd, cq, dd = self.idx(IOD), self.idx(IOQ), self.idx(D)
        t = _Coo((nf, nf))
        ones = np.ones(nf)
        ones[cd] = ones[cq] = 0.0
        t.add(np.arange(nf), np.arange(nf), ones)
        t.add(cd, dd, ioq)
        t.add(cq, dd, -iod)
        t.add(cd, cd, c)
        t.add(cq, cd, -s)
        t.add(cd, cq, s)
        t.add(cq, cq, c)
        out = _Coo((nf, nf))
        out.add_sparse(loc.csr() @ t.csr())
        out.add_sparse(self.a_net)
        vod, voq = x[VOD], x[VOQ]
        k = self.active / g["lc"]
        out.add(cd, self.idx(VOD), k * c)
        out.add(cd, self.idx(VOQ), -k * s)
        out.add(cd, dd, -k * (s * vod + c * voq))
        out.add(cq, self.idx(VOD), k * s)
        out.add(cq, self.idx(VOQ), k * c)
        out.add(cq, dd, k * (c * vod - s * voq))
        w1 = omega[0] * self._w1_act
        rd, rq = self._w1_d, self._w1_q
        out.add(rd, rq, w1)
        out.add(rq, rd, -w1)
        out.add(rd, P * n, -mp[0] * self._w1_act * yf[rq])
        out.add(rq, P * n, mp[0] * self._w1_act * yf[rd])
        return out.csr()

    def jac_setpoints(self, yf: np.ndarray) -> np.ndarray:
        """Analytic Jacobian of :meth:`rhs_full` over the set points ``[omega_n (N), V_n (N)]``.

        ``omega_n`` enters through each DG's frequency ``omega = omega_n - mP P`` (the rotation
        terms, the angle and, for DG1, the turning of the common frame); ``V_n`` through the
        voltage loop's reference.

        Examples
        --------
        >>> from plant.systems import bidram4
        >>> s = bidram4()
        >>> m = DQModel(s, s.loads, np.ones(4, dtype=bool))
        >>> y = m.scales() * np.random.default_rng(2).uniform(-1.0, 1.0, m.n_full)
        >>> y[0] = 0.0
        >>> w0, v0 = np.full(4, 314.0), np.full(4, 380.0)
        >>> def f(u):
        ...     m.set_setpoints(u[:4], u[4:])
        ...     return m.rhs_full(y)
        >>> u0 = np.concatenate((w0, v0))
        >>> fd = np.column_stack([(f(u0 + 1e-3 * e) - f(u0 - 1e-3 * e)) / 2e-3
        ...                       for e in np.eye(8)])
        >>> m.set_setpoints(w0, v0)
        >>> bool(np.allclose(fd, m.jac_setpoints(y), rtol=1e-7, atol=1e-6 * np.abs(fd).max()))
        True
        """
        n = self.n
        jb = self._mz[:, self._o_sp :].toarray()
        x = yf[: NS * n].reshape(NS, n)
        act = self.active
        ar = np.arange(n)
        for rs, cs, sg in zip(_W_ROWS, _W_COLS, _W_SIGN, strict=True):  # x' += sign omega y
            jb[self.idx(rs), ar] += sg * act * x[cs]
        rd, rq = self._w1_d, self._w1_q  # the common frame turns with omega_1
        jb[rd, 0] += self._w1_act * yf[rq]
        jb[rq, 0] -= self._w1_act * yf[rd]
        return jb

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
