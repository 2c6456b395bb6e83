"""Small-signal view of the dq plant: its linearisation and its zero-order-hold discretisation.

What the plant alone contributes to an eigenvalue analysis of the sampled closed loop: the
analytic Jacobians of the dq model (:mod:`plant._dq`) over the integrated states and over the
droop set points, the measured outputs the secondary control uses (``v_od``, ``P``, ``Q``), the
name of every state, the droop steady state for given set points, and the exact discretisation
of the linear model over one control period with the set points held (zero-order hold):
``x_{k+1} = Phi x_k + Gamma u_k``, ``Phi = e^{A ts}``, ``Gamma = int_0^ts e^{A s} ds B``, both
from one matrix exponential of the augmented matrix ``[[A, B], [0, 0]]``.

The integrated state is the dq model's full state without DG1's angle (identically zero: DG1's
frame is the common frame), so a linearisation has ``13 N - 1 + 2 (lines + RL loads)`` states.

References
----------
Pogaku, Prodanovic, Green, IEEE TPEL 22(2), 2007, Section IV (small-signal model); Franklin,
Powell, Workman, *Digital Control of Dynamic Systems*, 3rd ed., Section 4.3 (ZOH equivalent).

Examples
--------
>>> from plant.systems import bidram4
>>> lin = linearise(bidram4())
>>> lin.a.shape, lin.names[:2], lin.names[-1]
((61, 61), ['DG2.delta', 'DG3.delta'], 'load 3 i_Q')
>>> bool(np.max(np.linalg.eigvals(lin.a).real) < 0)   # droop control alone is stable
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from plant import _dq
from plant._dq import NS, DQModel
from plant.systems import System

__all__ = ["STATE_NAMES", "Linearisation", "discretise", "linearise", "state_names"]

STATE_NAMES = ("delta", "P", "Q", "phi_d", "phi_q", "gamma_d", "gamma_q", "i_ld", "i_lq",
               "v_od", "v_oq", "i_oD", "i_oQ")
"""Names of a DG's 13 dq-model states, in the model's order."""


@dataclass(frozen=True)
class Linearisation:
    """The dq plant linearised at one operating point, over the integrated states.

    Attributes
    ----------
    a : ndarray or scipy.sparse.csc_matrix, shape (nx, nx)
        ``df/dx``, 1/s (sparse when :func:`linearise` was asked for it).
    b : ndarray, shape (nx, 2 N)
        ``df/du`` over the set points ``u = [omega_n (rad/s), V_n (V)]``.
    c : ndarray, shape (3 N, nx)
        The measured outputs ``[v_od (V), P (W), Q (var)]`` per DG (exactly linear: states).
    x0 : ndarray, shape (nx,)
        The operating point.
    u0 : ndarray, shape (2 N,)
        The set points at the operating point.
    names : list of str
        One name per state: ``DG3.v_od``, ``line 2-3 i_D``, ``load 1 i_Q``.
    mp : ndarray, shape (N,)
        Active-power droop gains (the measured frequency is ``omega_n - mP P``).
    nq : ndarray, shape (N,)
        Reactive-power droop gains.
    f0 : ndarray, shape (nx,)
        ``f(x0, u0)``: zero at an equilibrium (what a steady-state solver drives to zero).
    """

    a: np.ndarray | sp.csc_matrix
    b: np.ndarray
    c: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    names: list[str]
    mp: np.ndarray
    nq: np.ndarray
    f0: np.ndarray

    @property
    def n_dg(self) -> int:
        """Number of DGs."""
        return self.mp.size


def linearise(system: System, omega_n: np.ndarray | None = None, v_n: np.ndarray | None = None,
              x0: np.ndarray | None = None, *, sparse: bool = False) -> Linearisation:
    """Linearise the dq plant of ``system`` (its own loads, every DG running).

    Parameters
    ----------
    system : System
        The microgrid.
    omega_n, v_n : ndarray, optional
        Set points (rad/s, V); default each DG's nominal ones.
    x0 : ndarray, optional
        Operating point over the integrated states; default the droop steady state for the set
        points.
    sparse : bool
        ``a`` as a ``scipy.sparse`` CSC matrix (a few dozen nonzeros per DG, linear in N), for
        sparse eigenvalue solvers on large systems; ``b`` and ``c`` stay dense (2 N and 3 N
        columns and rows). Default: dense ``a``, as :func:`discretise` takes it.

    Returns
    -------
    Linearisation
    """
    model = DQModel(system, system.loads, np.ones(system.n_dg, dtype=bool), sparse=sparse)
    w = np.array([d.omega_n for d in system.dgs]) if omega_n is None else np.asarray(omega_n)
    v = np.array([d.v_n for d in system.dgs]) if v_n is None else np.asarray(v_n)
    w, v = np.array(w, dtype=float), np.array(v, dtype=float)
    model.set_setpoints(w, v)
    if x0 is None:
        from plant.phasor import dq_steady_state

        yf = dq_steady_state(model, system, system.loads, w, v)
    else:
        yf = np.concatenate(([0.0], x0))
    n = model.n
    c = np.zeros((3 * n, model.n_full - 1))
    for row, st in enumerate((_dq.VOD, _dq.P, _dq.Q)):
        c[row * n : (row + 1) * n, model.idx(st) - 1] = np.eye(n)
    return Linearisation(
        a=model.jac(yf[1:]) if sparse else model.jac_full(yf)[1:, 1:],
        b=model.jac_setpoints(yf)[1:], c=c, x0=yf[1:].copy(),
        u0=np.concatenate((w, v)), names=state_names(model), mp=model.g["mp"].copy(),
        nq=model.g["nq"].copy(), f0=model.rhs(yf[1:].copy()),
    )


def discretise(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold equivalent of ``x' = A x + B u`` over one period ``ts``.

    Returns ``(Phi, Gamma)`` with ``x_{k+1} = Phi x_k + Gamma u_k`` exact for ``u`` held.

    Examples
    --------
    >>> phi, gam = discretise(np.array([[-2.0]]), np.array([[2.0]]), 0.5)
    >>> round(float(phi[0, 0]), 6), round(float(gam[0, 0]), 6)   # e^-1, 1 - e^-1
    (0.367879, 0.632121)
    """
    nx, nu = b.shape
    aug = np.zeros((nx + nu, nx + nu))
    aug[:nx, :nx] = a * ts
    aug[:nx, nx:] = b * ts
    e = scipy.linalg.expm(aug)
    return e[:nx, :nx], e[:nx, nx:]


def state_names(model: DQModel) -> list[str]:
    """The name of every integrated state of ``model`` (DG1's angle left out)."""
    n = model.n
    names = [f"DG{i + 1}.{STATE_NAMES[k]}" for k in range(NS) for i in range(n)]
    lines = [f"line {f + 1}-{t + 1}" for f, t in zip(model.l_from, model.l_to, strict=True)]
    loads = [f"load {b + 1}" for b in model.d_bus]
    names += [f"{ln} i_D" for ln in lines] + [f"{ln} i_Q" for ln in lines]
    names += [f"{ld} i_D" for ld in loads] + [f"{ld} i_Q" for ld in loads]
    return names[1:]
