"""The pinned consensus as the agents run it: sampled every ``ts``, neighbour values late.

The paper's rate ``c phi`` (eqs. 8-9) is that of the continuous-time consensus ``e' = -c (L + gZ)
e``. The agents run it sampled: forward Euler with step ``ts``, each DG using its own error of
this period and its in-neighbours' errors of ``d`` periods ago (``d = 1`` on a network without
delay, more with a fixed link delay)::

    e_{k+1} = e_k - c ts ((D + g Z) e_k - A e_{k-d})

with ``L = D - A`` (``D`` the in-degrees). With ``d = 0`` this is ``I - c ts (L + gZ)``; with
``d > 0`` its modes are the eigenvalues of a block-companion matrix of size ``N (d + 1)``. It is
stable when the spectral radius is below 1; the equivalent continuous rate of the slowest mode
is ``-ln(radius) / ts``.

References
----------
Talebi et al., arXiv:1608.08465, Section II-B eqs. (4)-(6) (the consensus terms) and Section III
eqs. (8)-(9) (``L + gZ`` and phi).
"""

from __future__ import annotations

from collections.abc import Iterable

import networkx as nx
import numpy as np

from selector.exceptions import ParameterError
from selector.graphs import adjacency

__all__ = ["iteration_matrix", "sampled_radius", "sampled_rate"]


def iteration_matrix(G: nx.DiGraph, pins: Iterable[int], g: float, c: float, ts: float,
                     d: int = 0) -> np.ndarray:
    """The matrix of the sampled pinned consensus with neighbour values ``d`` ticks old.

    Parameters
    ----------
    G : networkx.DiGraph
        Communication graph on DGs 1..N.
    pins : iterable of int
        Pinned DGs (1-based).
    g : float
        Pinning gain.
    c : float
        Consensus gain, 1/s.
    ts : float
        Control period, s.
    d : int, optional
        Age of the neighbour values in ticks (0: this period's; 1: the undelayed network).

    Returns
    -------
    numpy.ndarray
        ``N (d + 1)`` square, acting on ``[e_k, e_{k-1}, ..., e_{k-d}]``.

    Raises
    ------
    ParameterError
        ``d < 0`` or ``ts <= 0``.

    References
    ----------
    Talebi et al., Section II-B, eq. (4) sampled with step ``ts``.

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> from selector.spectral import pinned_matrix
    >>> G = builtin("bidram4")
    >>> m = iteration_matrix(G, [1], 0.2, 400.0, 5e-4)
    >>> bool(np.allclose(m, np.eye(4) - 0.2 * pinned_matrix(G, [1], 0.2)))
    True
    >>> iteration_matrix(G, [1], 0.2, 400.0, 5e-4, d=2).shape
    (12, 12)
    """
    if d < 0 or ts <= 0:
        raise ParameterError(f"need d >= 0 and ts > 0, got d = {d}, ts = {ts}")
    a = adjacency(G)
    n = a.shape[0]
    z = np.zeros(n)
    z[[p - 1 for p in pins]] = 1.0
    own = np.eye(n) - c * ts * np.diag(a.sum(axis=1) + g * z)
    if d == 0:
        return own + c * ts * a
    out = np.zeros((n * (d + 1), n * (d + 1)))
    out[:n, :n] = own
    out[:n, n * d :] = c * ts * a
    out[n:, :-n] = np.eye(n * d)
    return out


def sampled_radius(G: nx.DiGraph, pins: Iterable[int], g: float, c: float, ts: float,
                   d: int = 0) -> float:
    """Spectral radius of :func:`iteration_matrix`: stable below 1.

    References
    ----------
    Talebi et al., Section III, eq. (9) (phi), here for the sampled, delayed iteration.

    Examples
    --------
    The paper's 5-bus graph pinned at DG3, c = 400: fine at 0.5 ms with one tick of age, and
    the undelayed sampled iteration has room up to ``ts < 2 / (c lambda_max)``.

    >>> from selector.graphs import builtin
    >>> G = builtin("ring5")
    >>> round(sampled_radius(G, [3], 0.2, 400.0, 5e-4, d=1), 4)
    0.9928
    >>> sampled_radius(G, [3], 0.2, 400.0, 2e-3, d=1) > 1   # too slow a period
    True
    """
    return float(np.max(np.abs(np.linalg.eigvals(iteration_matrix(G, pins, g, c, ts, d)))))


def sampled_rate(G: nx.DiGraph, pins: Iterable[int], g: float, c: float, ts: float,
                 d: int = 0) -> float | None:
    """Equivalent continuous rate of the slowest mode, ``-ln(radius) / ts`` (1/s); None when
    the iteration is not stable (radius >= 1: nothing converges, there is no rate).

    Tends to the paper's ``c phi`` as ``ts -> 0`` for a real slowest eigenvalue.

    References
    ----------
    Talebi et al., Section III, the rate ``c phi`` below eq. (9).

    Examples
    --------
    >>> from selector.graphs import builtin
    >>> from selector.spectral import phi
    >>> G = builtin("bidram4")
    >>> round(400 * phi(G, [1], 0.2), 2), round(sampled_rate(G, [1], 0.2, 400.0, 1e-6, d=1), 2)
    (38.0, 37.99)
    >>> sampled_rate(G, [1], 0.2, 400.0, 1e-2, d=1) is None   # too slow a period: unstable
    True
    """
    radius = sampled_radius(G, pins, g, c, ts, d)
    return float(-np.log(radius) / ts) if radius < 1.0 else None
