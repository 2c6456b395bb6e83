"""Scenario events applied to the plant, and the event record each one leaves.

One function, :func:`apply`, is how both engines apply a scheduled event: the plant server
(:mod:`plant.server`) and the one-process ``gridswarm simulate`` call it at the same point of a
tick (after the set points, before the integration) and publish or keep the
:class:`bus.messages.Event` it returns, so the two event logs hold the same records.

Link events (``link_cut``, ``link_restore``) change nothing in the plant (the receiving agents
apply them: :class:`bus.link_intake.CutStep`) but are recorded here like every other event.

Examples
--------
>>> from bus.messages import header
>>> head = header("r", 40, 5e-4, "plant/main")
>>> apply(None, PlantEvent(tick=40, kind="link_cut", src=2, dst=3), head)
... # doctest: +NORMALIZE_WHITESPACE
Event(run='r', tick=40, t=0.02, sender='plant/main', kind='cut', dg=None, link='2->3',
      value=None, text='link 2->3 cut')
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Protocol

import msgspec

from bus.keys import Link
from bus.messages import Event, Header
from plant.exceptions import ModelError

if TYPE_CHECKING:
    from plant.model import Divergence

__all__ = ["PlantEvent", "apply", "diverged", "divergence_record"]


class PlantEvent(msgspec.Struct, frozen=True, kw_only=True):
    """A scenario event, with the tick at which the plant applies it.

    ``kind`` is one of ``load_on``, ``load_off``, ``dg_trip``, ``link_cut``, ``link_restore``.
    """

    tick: int
    kind: str
    bus: int | None = None
    dg: int | None = None
    p: float | None = None
    q: float | None = None
    r: float | None = None
    l: float | None = None  # noqa: E741 - the scenario's inductance
    src: int | None = None
    dst: int | None = None


class _Plant(Protocol):
    def apply_event(self, kind: str, **fields: float | int | None) -> None: ...


def apply(sim: _Plant | None, ev: PlantEvent, head: Header) -> Event:
    """Apply one scheduled event to ``sim``; return the event record to publish.

    Parameters
    ----------
    sim : plant.model.Simulator
        The plant (not touched by link events).
    ev : PlantEvent
        The event.
    head : bus.messages.Header
        ``run``, ``tick``, ``t`` and ``sender`` of the record (:func:`bus.messages.header`).

    Returns
    -------
    bus.messages.Event
        Kind ``cut``, ``restore``, ``trip`` or ``load`` (``value``: the load's P, if given).
    """
    if ev.kind in ("link_cut", "link_restore"):
        if ev.src is None or ev.dst is None:
            raise ModelError(f"{ev.kind} at tick {ev.tick}: a link event needs src and dst")
        name = Link(ev.src, ev.dst).name
        cut = ev.kind == "link_cut"
        return Event(**head, kind="cut" if cut else "restore", link=name,
                     text=f"link {name} {'cut' if cut else 'restored'}")
    assert sim is not None, "only link events need no plant"
    if ev.kind == "dg_trip":
        sim.apply_event("dg_trip", dg=ev.dg)
        return Event(**head, kind="trip", dg=ev.dg, text=f"DG{ev.dg} tripped")
    fields = {k: getattr(ev, k) for k in ("p", "q", "r", "l") if getattr(ev, k) is not None}
    sim.apply_event(ev.kind, bus=ev.bus, **fields)
    what = ", ".join(f"{k}={v:g}" for k, v in fields.items())
    value = fields.get("p")
    return Event(**head, kind="load", value=value if value is None or math.isfinite(value)
                 else None, text=f"{ev.kind} at bus {ev.bus}" + (f" ({what})" if what else ""))


def diverged(div: Divergence, head: Header) -> Event:
    """The record of a divergence (:class:`plant.model.Divergence`): an Event ``diverged``.

    Both engines publish or keep it with the head of the tick the integration ended at; the
    quantity is the first word of its text (an Event has no field of its own for it), and
    :func:`divergence_record` reads it back.

    >>> from plant.model import Divergence
    >>> from bus.messages import header
    >>> head = header("r", 7, 5e-3, "plant/main")
    >>> ev = diverged(Divergence(0.035, 3, "v_od", 10412.0), head)
    >>> ev.text
    'v_od: DG3 v_od 10.4 kV'
    >>> divergence_record(ev)
    {'t': 0.035, 'dg': 'DG3', 'quantity': 'v_od', 'value': 10412.0}
    """
    return Event(**head, kind="diverged", dg=div.dg, value=div.value,
                 text=f"{div.quantity}: {div.text}")


def divergence_record(ev: Event) -> dict:
    """``{"t", "dg", "quantity", "value"}`` of an Event ``diverged`` (see :func:`diverged`):
    what ``report.json`` holds as ``diverged``."""
    quantity = ev.text.split(":", 1)[0] if ":" in ev.text else ""
    return {"t": float(ev.t), "dg": f"DG{ev.dg}" if ev.dg is not None else None,
            "quantity": quantity, "value": ev.value}
