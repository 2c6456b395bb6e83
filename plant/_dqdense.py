"""The dq model's small dense path: each ROS2 step as two products with fixed matrices (private).

On a few DGs (``ring5``: 78 integrated states) a step of :class:`plant._rosenbrock.Ros2` costs
numpy's per-call overhead, not arithmetic: two right-hand sides (a product with
:class:`plant._dq.DQModel`'s matrix ``M`` over the vector ``z(y)`` of the states and their
products), three products with ``W^-1`` and a dozen small ufunc calls between them. This module
takes the same ROS2 step, with the same step control, but folds ``W^-1`` into ``M``. With
``G = W^-1 M`` and ``B = (I - 2 W^-1) G`` (``W = I - gamma h J``, kept per step length while the
Jacobian is)::

    h k1  = h G z(y)                            y1 = y + h k1
    y_new = y + (h G + h/2 B) z(y) + h/2 G z(y1)
    err   = W^-1 B z(y) + W^-1 G z(y1)          (Shampine's filtered error, W^-1 (h/2)(k1 + k2))

which is :class:`~plant._rosenbrock.Ros2`'s step written out (``k2 = W^-1 (f(y1) - 2 k1)``,
``y_new = y1 + h/2 (k1 + k2)``): a step is one product with ``P1 = [h G; h G + h/2 B; W^-1 B]``
over ``z(y)``, one with ``P2 = [h/2 G; W^-1 G]`` over ``z(y1)``, and the products ``z`` of the
two states, written into buffers of their own (the state lives in its ``z``, so nothing is
copied). The products of ``z`` that do not depend on the set points are shared with the
measurement, which is one more product (:meth:`DenseRos2.outputs`). The numbers are
:class:`~plant._rosenbrock.Ros2`'s to round-off (sums in another order), the steps the same.
"""

from __future__ import annotations

import math

import numpy as np

from plant._dq import ILD, IOD, IOQ, VOD, VOQ, DQModel, P, Q
from plant._rosenbrock import _GAMMA, MAX_SUBSTEPS, _inverse, level_steps
from plant.exceptions import IntegrationError, StepLimitError

__all__ = ["FUSE_AFTER", "DenseRos2"]


_ZERO = np.zeros(1)
FUSE_AFTER = 2
"""Steps of one length with one Jacobian taken as Ros2 writes them (with ``W^-1`` alone) before
``P1`` and ``P2`` are built: they cost about three inverses, which a step length visited a few
times (the deep levels of a chunk that reaches the step floor) would not pay back."""
_MAX = np.maximum.reduce
_SUM = np.add.reduce
_MUL, _ADD, _SUB = np.multiply, np.add, np.subtract
_COS, _SIN, _ABS = np.cos, np.sin, np.abs


class _Layout:
    """This path's vector ``z``: the model's, with the frequency products split.

    ``z = [full state | rot | P x (i_ld, i_lq, v_od, v_oq) | P_1 x tail | omega_n x (i_ld,
    i_lq, v_od, v_oq) | omega_n,1 x tail | pq | omega_n, V_n]`` and, after it (no column of the
    matrices), ``(cos, sin)`` of each DG's angle. ``rot`` and ``pq`` are the model's blocks
    (:meth:`plant._dq.DQModel._build_features`); its products ``omega x y`` with ``omega =
    omega_n - mP P`` become ``omega_n x y - mP (P x y)``, so that every product of the first
    round is one gathered pair of entries of ``z`` (one fancy index, one multiply) and those
    without the set points (``rot``, ``P x``) stay valid across a change of the set points.
    ``tail`` is the output currents, the lines and loads (what turns with DG1's frequency).
    """

    def __init__(self, model: DQModel):
        n, nf = model.n, model.n_full
        ar = np.arange(n)
        nt = nf - IOD * n  # the tail
        tail = IOD * n + np.arange(nt)
        self.o_rot = o_rot = nf
        o_pw = o_rot + 8 * n
        o_p1 = o_pw + 4 * n
        self.o_b = o_b = o_p1 + nt
        o_w1 = o_b + 4 * n
        self.o_pq = o_pq = o_w1 + nt
        self.o_sp = o_sp = o_pq + 8 * n
        self.nz = nz = o_sp + 2 * n
        self.o_cs = o_cs = nz
        self.width = nz + 2 * n
        ilvo = (ILD + np.arange(4)[:, None]) * n + ar  # (4, n)
        rot_l = (o_cs + np.arange(2)[:, None, None] * n + ar).repeat(4, axis=1)  # (2, 4, n)
        rot_r = np.broadcast_to((VOD + np.arange(4)[:, None]) * n + ar, (2, 4, n))
        self.i_a = np.stack((  # rot, P x (i_ld .. v_oq), P_1 x tail
            np.concatenate((rot_l.ravel(), np.broadcast_to(P * n + ar, (4, n)).ravel(),
                            np.full(nt, P * n))),
            np.concatenate((rot_r.ravel(), ilvo.ravel(), tail))))
        self.i_b = np.stack((  # omega_n x (i_ld .. v_oq), omega_n,1 x tail
            np.concatenate((np.broadcast_to(o_sp + ar, (4, n)).ravel(), np.full(nt, o_sp))),
            np.concatenate((ilvo.ravel(), tail))))
        # the model's columns -> this layout's, with the weight of each
        mo_rot, mo_w, mo_pq, mo_w1, mo_sp = model.feature_layout
        mp = model.g["mp"]
        src, dst, wt = [np.arange(nf)], [np.arange(nf)], [np.ones(nf)]

        def move(a: int, b: int, count: int, w: float | np.ndarray = 1.0) -> None:
            src.append(a + np.arange(count))
            dst.append(b + np.arange(count))
            wt.append(np.broadcast_to(w, (count,)).astype(float))

        move(mo_rot, o_rot, 8 * n)
        move(mo_pq, o_pq, 8 * n)
        move(mo_sp, o_sp, 2 * n)
        move(mo_w, o_b, 4 * n)  # omega x y = omega_n x y - mP (P x y)
        move(mo_w, o_pw, 4 * n, np.tile(-mp, 4))
        move(mo_w1, o_w1, nt)
        move(mo_w1, o_p1, nt, -mp[0])
        self.src = np.concatenate(src).astype(np.intp)
        self.dst = np.concatenate(dst).astype(np.intp)
        self.wt = np.concatenate(wt)

    def matrix(self, m: np.ndarray) -> np.ndarray:
        """``m`` (over the model's ``z``) over this layout's ``z``."""
        out = np.zeros((m.shape[0], self.nz))
        np.add.at(out.T, self.dst, (m[:, self.src] * self.wt).T)
        return out


class _Row:
    """One vector ``z`` (a state and its products) and fixed views into it."""

    __slots__ = ("a", "b", "cs0", "cs1", "cv4", "delta", "err", "io4", "pq", "y", "y_err",
                 "z", "zf")

    def __init__(self, zf: np.ndarray, n: int, nf: int, lay: _Layout):
        self.zf, self.z, self.y = zf, zf[: lay.nz], zf[1:nf]
        self.delta = zf[:n]
        self.cs0, self.cs1 = zf[lay.o_cs : lay.o_cs + n], zf[lay.o_cs + n :]
        self.a, self.b = zf[lay.o_rot : lay.o_b], zf[lay.o_b : lay.o_pq]
        self.cv4 = zf[lay.o_rot : lay.o_rot + 8 * n].reshape(2, 4, n)[:, :2, None, :]
        self.io4 = zf[IOD * n : (IOQ + 1) * n].reshape(1, 1, 2, n)
        self.pq = zf[lay.o_pq : lay.o_sp].reshape(2, 2, 2, n)
        # scratch after the state: a step's error estimate, next to its new state (one abs)
        self.err, self.y_err = zf[nf : 2 * nf - 1], zf[1 : 2 * nf - 1]


class DenseRos2:
    """:class:`plant._rosenbrock.Ros2` over a dense :class:`~plant._dq.DQModel`, holding the state.

    Parameters
    ----------
    model : DQModel
        The model (dense: ``model.sparse`` False).
    rtol, atol, chunk, jac_every, max_substeps
        As :class:`~plant._rosenbrock.Ros2`'s (``atol`` per integrated state).

    Attributes
    ----------
    level, n_steps, n_rejected, n_jac : int
        As :class:`~plant._rosenbrock.Ros2`'s.
    fun, jac : callable
        The model's right-hand side and Jacobian over ``y`` (for the Radau reference).
    """

    def __init__(self, model: DQModel, rtol: float, atol: np.ndarray | float, chunk: float,
                 jac_every: int = 1, max_substeps: int = MAX_SUBSTEPS):
        if model.sparse:
            raise ValueError("DenseRos2 needs a dense model")
        self.model = model
        self.fun, self.jac = model.rhs, model.jac
        self.rtol, self.atol = rtol, atol
        self.chunk = chunk
        self.level = self.n_steps = self.n_rejected = self.n_jac = 0
        self.jac_every = max(1, int(jac_every))
        self.max_substeps = max(1, int(max_substeps))
        self._age = self.jac_every
        self._jac = np.zeros((0, 0))  # set at the first chunk
        self._mats: dict[float, list] = {}  # per step: W^-1, (P1, P2) or None, uses
        n, nf = model.n, model.n_full
        self._n, self._nf, self._r = n, nf, nf - 1
        self._lay = lay = _Layout(model)
        self._o_sp = lay.o_sp
        self._m = lay.matrix(np.asarray(model._mz_red))
        self._zz = zz = np.zeros((3, lay.width))
        zz[:, lay.o_sp : lay.nz] = model._z[model.feature_layout[-1] :]  # the set points
        self._cur, self._mid, self._new = (_Row(zz[i], n, nf, lay) for i in range(3))
        self._a_ok = self._b_ok = False  # products of the state in _cur (not / with set points)
        self._abs = np.zeros(2 * self._r)  # |y| (and scratch), |y_new| and |err|
        self._abs_next = np.zeros(2 * self._r)
        self._abs_ok = False  # _abs holds |y| of the state in _cur
        self._tmp, self._y0 = np.zeros(self._r), np.zeros(self._r)
        # rtol, atol and atol / rtol of the last chunk
        self._a_r: tuple[float, object, np.ndarray | float] = (math.nan, None, 1.0)
        self._out = _output_matrix(model, lay)

    # ------------------------------------------------------------------ state, set points

    @property
    def yf(self) -> np.ndarray:
        """The full state vector (a copy; DG1's delta first, zero)."""
        return self._cur.zf[: self._nf].copy()

    @yf.setter
    def yf(self, yf: np.ndarray) -> None:
        self._cur.zf[: self._nf] = yf
        self._cur.zf[0] = 0.0
        self._a_ok = self._b_ok = self._abs_ok = False

    def set_setpoints(self, omega_n: np.ndarray, v_n: np.ndarray) -> None:
        """Per-DG droop set points (rad/s, V) into every buffer (the model gets them with the
        next Jacobian)."""
        o, n = self._o_sp, self._n
        self._zz[:, o : o + n] = omega_n
        self._zz[:, o + n : o + 2 * n] = v_n
        self._b_ok = False

    # ------------------------------------------------------------------ products

    def _feat_a(self, r: _Row) -> None:
        """The products of ``z`` that do not involve the set points."""
        _COS(r.delta, r.cs0)
        _SIN(r.delta, r.cs1)
        g = r.zf[self._lay.i_a]
        _MUL(g[0], g[1], r.a)
        _MUL(r.cv4, r.io4, r.pq)

    def _feat_b(self, r: _Row) -> None:
        """The products with the frequency set points."""
        g = r.zf[self._lay.i_b]
        _MUL(g[0], g[1], r.b)

    def outputs(self) -> dict[str, np.ndarray]:
        """What the plant measures (:meth:`plant._dq.DQModel.outputs`, and ``omega`` and
        ``vw``, ``v_od`` and ``omega`` side by side), from one product over ``z``."""
        cur = self._cur
        if not self._a_ok:
            self._feat_a(cur)
            self._a_ok = True
        o = self._out.dot(cur.z)
        n, nb = self._n, self.model.n_bus
        return {"v_od": o[:n], "omega": o[n : 2 * n], "p": o[2 * n : 3 * n],
                "q": o[3 * n : 4 * n], "v_oq": o[4 * n : 5 * n], "i_od": o[5 * n : 6 * n],
                "i_oq": o[6 * n : 7 * n], "v_bus": np.hypot(o[7 * n : 7 * n + nb], o[7 * n + nb :]),
                "vw": o[: 2 * n]}

    # ------------------------------------------------------------------ integration

    def advance(self, dt: float) -> None:
        """Integrate the state ``dt`` seconds (``dt >= 0``) with the set points held."""
        if dt <= 0.0:
            return
        if dt <= self.chunk:  # one control period: one chunk
            self._chunk(dt)
            return
        n_chunks = max(1, math.ceil(dt / self.chunk - 1e-9))
        for _ in range(n_chunks):
            self._chunk(dt / n_chunks)

    def _fresh_jacobian(self) -> None:
        n, o_sp, row = self._n, self._o_sp, self._zz[0]
        self.model.set_setpoints(row[o_sp : o_sp + n], row[o_sp + n : o_sp + 2 * n])
        self._jac = self.jac(self._cur.y)
        self.n_jac += 1
        self._mats = {}
        self._age = 0

    def _fused(self, h: float, w_inv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``P1 = [h G; h/2 B]`` and ``P2 = h/2 G`` for a step of ``h``."""
        r = self._r
        gm = np.concatenate((w_inv, w_inv @ w_inv)) @ self._m  # G, W^-1 G
        g = gm[:r]
        return np.concatenate((h * g, (0.5 * h) * (g - 2.0 * gm[r:]))), (0.5 * h) * g

    def _chunk(self, big_h: float) -> None:
        """One chunk; on an error the state is the one at its start (as Ros2's caller keeps)."""
        np.copyto(self._y0, self._cur.y)
        try:
            self._steps(big_h)
        except (IntegrationError, StepLimitError):
            self.yf = np.concatenate((_ZERO, self._y0))
            raise

    def _steps(self, big_h: float) -> None:
        """Ros2's step control over one chunk (the same levels, the same decisions)."""
        if self._age >= self.jac_every:
            self._fresh_jacobian()
        self._age += 1
        if self._a_r[0] != self.rtol or self._a_r[1] is not self.atol:
            self._a_r = (self.rtol, self.atol, self.atol / self.rtol)
        if not self._abs_ok:
            _ABS(self._cur.y, self._abs[: self._r])
            self._abs_ok = True
        level_steps(self, big_h, self._step, self._accept)

    def _accept(self, h: float) -> None:
        """Keep the step just taken: ``_new`` becomes ``_cur``."""
        if not math.isfinite(_SUM(self._tmp)):  # max(|y|, |y_new|) + atol / rtol
            raise IntegrationError(f"non-finite state after a step of {h:g} s")
        self._cur, self._new = self._new, self._cur
        self._abs, self._abs_next = self._abs_next, self._abs
        self._a_ok = self._b_ok = False

    def _solver(self, h: float) -> list:
        """``[W^-1, (P1, P2) or None, uses]`` for a step of ``h`` with this Jacobian."""
        pm = self._mats.get(h)
        if pm is None:  # W^-1 now; P1, P2 once the step length recurs (FUSE_AFTER)
            pm = self._mats[h] = [_inverse(np.eye(self._r) - (_GAMMA * h) * self._jac), None, 0]
        if pm[1] is None:
            pm[2] += 1
            if pm[2] > FUSE_AFTER:
                pm[1] = self._fused(h, pm[0])
        return pm

    def _step(self, h: float) -> float:
        """One ROS2 step of ``h`` from ``_cur`` into ``_new``: its error ratio (``_tmp`` then
        holds ``max(|y|, |y_new|) + atol / rtol``)."""
        r, tmp = self._r, self._tmp
        pm = self._solver(h)
        cur, mid, new = self._cur, self._mid, self._new
        if not self._a_ok:
            self._feat_a(cur)
        if not self._b_ok:
            self._feat_b(cur)
        self._a_ok = self._b_ok = True
        if pm[1] is not None:
            p1, p2 = pm[1]
            u = p1.dot(cur.z)  # h k1 | h/2 B z(y)
            _ADD(cur.y, u[:r], mid.y)  # y1 = y + h k1
            self._feat_a(mid)
            self._feat_b(mid)
            g = p2.dot(mid.z)  # h/2 G z(y1)
            _ADD(g, u[r:], g)  # h/2 (k1 + k2)
        else:  # Ros2's step as written (W k1 = f(y), W k2 = f(y1) - 2 k1)
            k1 = pm[0].dot(self._m.dot(cur.z))
            _ADD(cur.y, _MUL(k1, h, tmp), mid.y)
            self._feat_a(mid)
            self._feat_b(mid)
            f2 = self._m.dot(mid.z)
            g = pm[0].dot(_SUB(f2, _MUL(k1, 2.0, tmp), f2))
            _MUL(_ADD(g, k1, g), 0.5 * h, g)
        _ADD(mid.y, g, new.y)  # y_new = y1 + h/2 (k1 + k2)
        np.dot(pm[0], g, out=new.err)  # W^-1 h/2 (k1 + k2)
        abs_next = self._abs_next
        _ABS(new.y_err, abs_next)  # |y_new| | |err|
        abs_err = abs_next[r:]
        _ADD(np.maximum(self._abs[:r], abs_next[:r], out=tmp), self._a_r[2], tmp)
        np.divide(abs_err, tmp, abs_err)
        return float(_MAX(abs_err)) / self.rtol if r else 0.0


def _output_matrix(model: DQModel, lay: _Layout) -> np.ndarray:
    """The rows of :meth:`DenseRos2.outputs` over ``z``: v_od, omega, P, Q, v_oq, i_od, i_oq
    (each N) and the bus voltages D, Q (each the bus count)."""
    n, nf, nb = model.n, model.n_full, model.n_bus
    out = np.zeros((7 * n + 2 * nb, lay.nz))
    ar = np.arange(n)

    def rot(a: int, b: int) -> np.ndarray:  # (cos, sin)[a] x (v_od, v_oq, i_oD, i_oQ)[b]
        return lay.o_rot + (4 * a + b) * n + ar

    for row, col in enumerate((VOD, None, P, Q, VOQ)):
        if col is not None:
            out[row * n + ar, col * n + ar] = 1.0
    out[n + ar, lay.o_sp + ar] = 1.0  # omega = omega_n - mP P
    out[n + ar, P * n + ar] = -model.g["mp"]
    out[5 * n + ar, rot(0, 2)] = 1.0  # i_od = c i_oD + s i_oQ
    out[5 * n + ar, rot(1, 3)] = 1.0
    out[6 * n + ar, rot(0, 3)] = 1.0  # i_oq = c i_oQ - s i_oD
    out[6 * n + ar, rot(1, 2)] = -1.0
    out[7 * n :, :nf] = model._m_bus
    return out
