"""A receiver's intake: the link models applied to what one DG's agent takes in, and the counts.

:mod:`bus.impair` decides the fate of one message on one link; an :class:`Intake` is everything a
receiver does around those decisions, with no bus in it, so that the swarm's agent process
(:mod:`agents.process`) and the one-process engine (:mod:`gridswarm.run.simulate`) take messages in
by the same code and reach the same numbers:

- the scheduled link events (:class:`CutStep`: a scenario's ``link_cut`` / ``link_restore``) and
  the ``[[link]]`` models (cut windows, loss, bursts, delays) of every link into the receiver;
- the values held back by a delay until they are due, and the newest value due from each sender
  (a neighbour's consensus, or the receiver's own measurement on the path ``plant -> i``);
- per link the counters published in the receiver's Stats (``received``, ``dropped``,
  ``delayed``, ``late``);
- the summaries that replace one event per message: every 10 ms of simulated time (a *window*,
  counted in the receiver's ticks) a link that dropped or delayed anything gives one
  :class:`Summary` (``drops`` or ``delays``, with the count), so the event log stays readable
  whatever the loss rate and a plot can draw counts per window.

Time: in lockstep ``now`` is the receiver's tick and a message sampled at tick m with a delay of
d ticks is due at ``m + lag + d`` (``lag`` 1 for a neighbour's consensus, used from the next
tick; 0 for the own measurement); in realtime ``now`` is wall-clock seconds and a message is due
``delay_s`` after it arrived.

Examples
--------
>>> from bus.impair import LinkSpec, build_links
>>> links = build_links([LinkSpec(src=1, dst=2, loss=1.0)], [(1, 2), (3, 2)], n_dg=3, seed=0,
...                     ts=1e-3)
>>> intake = Intake(2, links, ts=1e-3)
>>> intake.consensus(1, 0, "a", now=1)   # the link 1->2 loses everything
>>> intake.consensus(3, 0, "b", now=1)
>>> intake.held
{3: (0, 'b')}
>>> dict(intake.dropped), dict(intake.received)
({'1->2': 1}, {'1->2': 1, '3->2': 1})
>>> intake.roll(10)                       # tick 10 closes the first window of 10 ms
[Summary(kind='drops', link='1->2', value=1.0, text='1->2: 1 dropped in 0-10 ms (loss)')]
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any, Generic, NamedTuple, TypeVar

import msgspec

from bus.impair import Links
from bus.keys import PLANT, Link
from bus.messages import LinkCommand

__all__ = ["WINDOW_S", "CutStep", "Intake", "Summary", "Windows"]

WINDOW_S = 0.01
"""Simulated seconds summarised by one :class:`Summary` per link."""

V = TypeVar("V")
W = TypeVar("W")


class CutStep(msgspec.Struct, frozen=True, kw_only=True):
    """A scheduled change of one link's cut state, from the scenario's link events.

    Attributes
    ----------
    tick : int
        Tick at which the plant applies the event; messages sampled at a later tick see it
        (a value of the tick itself is already out).
    src, dst : int
        The link ``src -> dst`` (DG numbers).
    cut : bool
        True for a cut, False for a restore.
    """

    tick: int
    src: int
    dst: int
    cut: bool


class Summary(NamedTuple):
    """A line for the event log about one link.

    ``kind`` ``drops``, ``delays`` or (the plant's) ``missed`` (``value``: how many in the
    window just closed; ``text`` names the window in milliseconds of simulated time and, for
    drops, the reasons; see :class:`Windows`), or ``cut``
    / ``restore`` where a ``[[link]]`` cut window starts or ends (``value`` None).
    """

    kind: str
    link: str
    value: float | None
    text: str


class Intake(Generic[V]):
    """The messages into DG ``dst``, through their links (see the module docstring).

    Parameters
    ----------
    dst : int
        The receiving DG.
    links : bus.impair.Links
        Link models; those into ``dst`` are used (a link without a model passes everything).
    cuts : sequence of CutStep
        Scheduled cuts and restores (any link; those into ``dst`` are used).
    ts : float
        Control period [s] (the summary window is ``round(WINDOW_S / ts)`` ticks, at least 1).
    lockstep : bool
        Lockstep (``now`` in ticks) or realtime (``now`` in wall seconds).

    Attributes
    ----------
    held : dict
        Sender -> ``(tick sampled, value)``: the newest consensus value due from each neighbour.
    received, dropped, delayed, late : collections.Counter
        Per link name (``"2->3"``, ``"plant->3"``): messages taken in, dropped, passed with a
        delay, and taken in after the tick that needed them (lockstep).
    """

    def __init__(self, dst: int, links: Links, cuts: Sequence[CutStep] = (), *, ts: float,
                 lockstep: bool = True) -> None:  # fmt: skip
        self.dst = dst
        self.links = links.into(dst)
        self.cuts = sorted((c for c in cuts if c.dst == dst), key=lambda c: c.tick)
        self.lockstep = lockstep
        self.counts = Windows(ts)
        self.held: dict[int, tuple[int, V]] = {}
        self.received: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.delayed: Counter[str] = Counter()
        self.late: Counter[str] = Counter()
        self._names: dict[int, str] = {}
        self._pending: list[tuple[float, int, int, V]] = []  # due, sender, tick sampled, value
        # due, tick sampled, value: measurements, of the one type measurement() is given
        self._meas_pending: list[tuple[float, int, Any]] = []
        self._meas: tuple[int, Any] | None = None
        self._impaired = {src for (src, _), m in self.links.items() if m.impaired}
        self._windows: dict[int, list[Summary]] = {}  # tick -> cut windows starting / ending
        for (src, _), model in sorted(self.links.items()):
            name = self.name(src)
            for on, off in model.cut_ticks:
                self._windows.setdefault(on, []).append(
                    Summary("cut", name, None, f"link {name} cut (scheduled window)"))
                self._windows.setdefault(off, []).append(
                    Summary("restore", name, None, f"link {name} restored (scheduled window)"))

    # ---- taking messages in ---------------------------------------------------------------
    def consensus(self, src: int, tick: int, value: V, now: float,
                  arrived: float | None = None) -> None:  # fmt: skip
        """Take in sender ``src``'s consensus value sampled at ``tick``.

        ``now`` is the receiver's clock: its tick in lockstep (a value older than ``now - 1``
        counts as late), wall seconds in realtime, where ``arrived`` is when the message came
        (default ``now``). A value due by ``now`` is held at once, a delayed one when
        :meth:`release` reaches its time.
        """
        link = self._names.get(src) or self.name(src)
        self.received[link] += 1
        if self.lockstep and tick < now - 1:
            self.late[link] += 1  # came after the tick that needed it
        when = now if arrived is None else arrived
        if self.cuts or src in self._impaired:
            due = self._admit(src, tick, when, 1)
            if due is None:
                return
        else:  # passes everything (the usual case)
            due = float(tick + 1) if self.lockstep else when
        if due > now:
            self._pending.append((due, src, tick, value))
            return
        held = self.held.get(src)
        if held is None or tick > held[0]:
            self.held[src] = (tick, value)

    def release(self, now: float) -> None:
        """Move the delayed consensus values due at ``now`` into :attr:`held` (newest wins)."""
        if not self._pending:
            return
        keep = []
        for due, j, sampled, value in self._pending:
            if due > now:
                keep.append((due, j, sampled, value))
            elif j not in self.held or sampled > self.held[j][0]:
                self.held[j] = (sampled, value)
        self._pending = keep

    def measurement(self, tick: int, value: W, now: float,
                    arrived: float | None = None) -> W | None:  # fmt: skip
        """Take in the own measurement of ``tick``; return the newest one due at ``now``.

        The measurements are of one type per intake (the consensus values' type ``V`` is
        another).

        A dropped or delayed measurement leaves the newest one that is due in use (a sampled
        controller holding its input); None while none has been due yet.
        """
        self.received[self._names.get(PLANT) or self.name(PLANT)] += 1
        when = now if arrived is None else arrived
        if self.cuts or PLANT in self._impaired:
            due = self._admit(PLANT, tick, when, 0)
        else:
            due = float(tick) if self.lockstep else when
        if due is not None:
            if due <= now and not self._meas_pending:  # due now, nothing held back
                if self._meas is None or tick > self._meas[0]:
                    self._meas = (tick, value)
                return self._meas[1]
            self._meas_pending.append((due, tick, value))
        keep = []
        for due, sampled, v in self._meas_pending:
            if due > now:
                keep.append((due, sampled, v))
            elif self._meas is None or sampled > self._meas[0]:
                self._meas = (sampled, v)
        self._meas_pending = keep
        return None if self._meas is None else self._meas[1]

    def apply(self, cmd: LinkCommand) -> list[str]:
        """Apply a live link command to the links into ``dst``; return the names it changed."""
        changed = self.links.apply(cmd)
        self._impaired = {src for (src, _), m in self.links.items() if m.impaired}
        return changed

    # ---- summaries ------------------------------------------------------------------------
    def roll(self, tick: int) -> list[Summary]:
        """Close the open window if ``tick`` is past it; return its summaries (link order).

        Call it once per tick before taking that tick's messages in: what the receiver takes in
        at ticks ``[start, start + window)`` is summarised at ``start + window``. The
        ``[[link]]`` cut windows that start or end at ``tick`` (for the values sampled from
        then on) follow.
        """
        out = self.counts.roll(tick)
        if self._windows:
            out.extend(self._windows.get(tick, ()))
        return out

    def flush(self, tick: int) -> list[Summary]:
        """Summarise what the open window holds so far (at the end of a run, or a trip)."""
        return self.counts.flush(tick)

    def name(self, src: int) -> str:
        """The name of link ``src -> dst`` (remembered)."""
        name = self._names.get(src)
        if name is None:
            name = self._names[src] = Link(src, self.dst).name
        return name

    # ---- internals ------------------------------------------------------------------------
    def _admit(self, src: int, tick: int, arrived: float, lag: int) -> float | None:
        """The fate of one message on ``src -> dst``: None if dropped, else when it is due."""
        link = self.name(src)
        if self.cuts and self._cut(src, tick):
            self._drop(link, "cut")
            return None
        model = self.links.get((src, self.dst))
        if model is None or not model.impaired:  # passes everything (the usual case)
            return float(tick + lag) if self.lockstep else arrived
        decision = model.admit(tick)
        if decision.drop:
            self._drop(link, decision.reason)
            return None
        if not (decision.delay_ticks or decision.delay_s):
            return float(tick + lag) if self.lockstep else arrived
        self.delayed[link] += 1
        self.counts.add("delays", link)
        if self.lockstep:
            return float(tick + lag + decision.delay_ticks)
        return arrived + decision.delay_s

    def _drop(self, link: str, reason: str) -> None:
        self.dropped[link] += 1
        self.counts.add("drops", link, reason)

    def _cut(self, src: int, tick: int) -> bool:
        """Whether a scheduled cut holds for link ``src -> dst`` at sample ``tick``.

        A cut applied at tick c drops the values sampled after c (the tick's own value is
        already out).
        """
        state = False
        for step in self.cuts:
            if step.tick >= tick:
                break
            if step.src == src:
                state = step.cut
        return state


class Windows:
    """Counts per (kind, link) over windows of :data:`WINDOW_S` simulated seconds, in ticks.

    ``add`` counts one message; ``roll(tick)`` closes the open window once ``tick`` is past
    it and returns one :class:`Summary` per kind and link that counted anything (kinds in the
    order first seen, links in number order); ``flush(tick)`` closes it early. The receivers'
    drops and delays and the plant's missed set points are summarised so.

    >>> w = Windows(1e-3)
    >>> w.add("missed", "3->plant", "the last one held")
    >>> w.roll(5), w.roll(10)[0].text
    ([], '3->plant: 1 set points missed in 0-10 ms (the last one held)')
    """

    def __init__(self, ts: float) -> None:
        self.ts = ts
        self.window = max(1, round(WINDOW_S / ts))
        self._start = 0  # first tick of the open window
        self._counts: dict[str, Counter[str]] = {}
        self._why: dict[tuple[str, str], set[str]] = {}

    def add(self, kind: str, link: str, reason: str = "") -> None:
        """Count one message of ``kind`` on ``link`` (``reason`` goes into the text)."""
        counts = self._counts.get(kind)
        if counts is None:
            counts = self._counts[kind] = Counter()
        counts[link] += 1
        if reason:
            self._why.setdefault((kind, link), set()).add(reason)

    def roll(self, tick: int) -> list[Summary]:
        """The summaries of the open window if ``tick`` is past it (else nothing)."""
        if tick < self._start + self.window:
            return []
        out = self.flush(tick)
        self._start = tick - tick % self.window
        return out

    def flush(self, tick: int) -> list[Summary]:
        """Summarise the open window up to ``tick`` and start the next one there."""
        if not self._counts:
            self._start = tick
            return []
        lo, hi = self._start * self.ts * 1e3, max(tick, self._start + 1) * self.ts * 1e3
        span = f"{lo:.0f}-{hi:.0f} ms"
        out = []
        links = sorted({k for c in self._counts.values() for k in c}, key=_link_order)
        for link in links:
            for kind, counts in self._counts.items():
                if n := counts.get(link):
                    why = ", ".join(sorted(self._why.get((kind, link), ())))
                    out.append(Summary(kind, link, float(n), f"{link}: {n} {_WORDS.get(kind, kind)}"
                                       f" in {span}" + (f" ({why})" if why else "")))
        self._counts.clear()
        self._why.clear()
        self._start = tick
        return out


_WORDS = {"drops": "dropped", "delays": "delayed", "missed": "set points missed"}


def _link_order(name: str) -> tuple[int, int]:
    link = Link.parse(name)
    return link.src, link.dst
