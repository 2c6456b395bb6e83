"""The plant's physical envelope: how far a state may stray before a run has diverged, and the
record of where it did.

:meth:`plant.model.Simulator.advance` checks the envelope after every control period and raises
:class:`plant.exceptions.DivergedError` carrying a :class:`Divergence`; both engines (``simulate``
and the swarm's plant) report that record alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["ENVELOPE_OMEGA_PU", "ENVELOPE_V_PU", "HOLD_S", "Divergence", "describe"]

ENVELOPE_V_PU = 3.0
"""The physical envelope of the output voltage: ``|v_od|`` at most 3 times the DG's nominal
voltage (2.7 times the upper relay limit, 1.1 p.u.); beyond it the run has diverged."""
ENVELOPE_OMEGA_PU = (0.5, 1.5)
"""The envelope of the frequency, per unit of the DG's nominal one (the relays trip at 0.94 and
1.01)."""
HOLD_S = 0.01
"""How long (simulated s) the state stays outside the envelope before the run has diverged:
outside at two instants this far apart with no stretch of ``HOLD_S`` inside between them (an
oscillation that swings in and out each period counts). A non-finite state, or the integrator's
step at its floor, is a divergence at once."""


@dataclass(frozen=True, slots=True)
class Divergence:
    """Where a run left the physical envelope (:meth:`Simulator.advance` raises it).

    Attributes
    ----------
    t : float
        Simulated time at which it was found (the end of the period integrated), s.
    dg : int
        The DG farthest outside (1-based).
    quantity : {"v_od", "omega", "step", "state"}
        ``v_od`` or ``omega`` beyond the envelope (:data:`ENVELOPE_V_PU`,
        :data:`ENVELOPE_OMEGA_PU`), the integrator's ``step`` at its floor, a non-finite
        ``state``.
    value : float or None
        The quantity's value (V, rad/s, or the last step length in s); None if not finite.
    """

    t: float
    dg: int
    quantity: str
    value: float | None

    @property
    def text(self) -> str:
        """``"DG3 v_od 10.4 kV"``: :func:`describe` of it."""
        return describe(self.dg, self.quantity, self.value)

    @property
    def line(self) -> str:
        """The one line a command says: ``"diverged at t = 2.22 s: DG3 v_od 10.4 kV"``.

        >>> Divergence(0.035, 4, "omega", 639.7).line
        'diverged at t = 0.035 s: DG4 omega 639.7 rad/s'
        """
        t = f"{self.t:.3f}".rstrip("0").rstrip(".")
        return f"diverged at t = {t} s: {self.text}"


def describe(dg: int, quantity: str, value: float | None) -> str:
    """A divergence's DG, quantity and value for people, in the quantity's unit.

    >>> describe(3, "v_od", 10412.0), describe(1, "omega", -12.5), describe(2, "step", 1e-9)
    ('DG3 v_od 10.4 kV', 'DG1 omega -12.5 rad/s', 'DG2 step 1e-09 s (the integrator at its floor)')
    >>> describe(4, "state", None)
    'DG4 state not finite'
    """
    if value is None or not math.isfinite(value):
        return f"DG{dg} {quantity} not finite"
    if quantity == "v_od":
        text = f"{value / 1e3:.3g} kV" if abs(value) >= 1e3 else f"{value:.4g} V"
    elif quantity == "omega":
        text = f"{value:.4g} rad/s"
    elif quantity == "step":
        text = f"{value:.3g} s (the integrator at its floor)"
    else:
        text = f"{value:.4g}"
    return f"DG{dg} {quantity} {text}"
