"""Link impairments: delay, Bernoulli and bursty loss, scheduled and live cuts, per directed link.

A link ``j -> i`` carries DG j's consensus messages to agent i; the link ``plant -> i`` (source 0)
carries DG i's measured state to agent i. Impairments are applied where the receiver takes a
message in: for every message it receives on a link, the receiver asks that link's
:class:`LinkModel` for a :class:`Decision` (drop it, or hold it back ``delay_ticks`` ticks /
``delay_s`` seconds); :class:`bus.link_intake.Intake` is what a receiver does around those decisions
(held values, counters, the event log's summaries).

Reproducible: every random draw is a hash of (seed, link, tick, purpose) (splitmix64), not the
next number of a stream, so a decision depends only on the seed, the link and the message's
tick, never on wall timing, arrival order or how often ``admit`` was called. The same seed and
scenario give the same decisions; another seed gives others.

Scenario syntax (``[[link]]`` entries; the scenario loader decodes them into :class:`LinkSpec`)::

    [[link]]                      # every DG -> DG link of the graph
    from = "*"
    to = "*"
    loss = 0.05                   # Bernoulli loss probability per message

    [[link]]
    from = 2
    to = 3
    delay = { min = 0.002, max = 0.005 }   # seconds, uniform; or a number: fixed
    burst = { p_gb = 0.01, p_bg = 0.2, loss_good = 0.0, loss_bad = 1.0 }  # Gilbert-Elliott
    cut = [[0.3, 0.5], [1.0, 1.2]]         # [t_on, t_off) in simulated seconds

    [[link]]
    from = "plant"                # the measurement path plant -> DG 1
    to = 1
    delay = 0.001

Entries apply in file order: each sets the fields it names on every link it matches (a later
entry overrides an earlier one), cut windows add up. ``from = "*"`` matches every edge of the
graph (not the plant paths); ``from = "plant"`` with ``to = "*"`` matches every plant path.
Delays are simulated seconds; lockstep holds a message ``round(delay / ts)`` ticks (on top of
the one tick every neighbour value is old), realtime holds it ``delay`` wall seconds.

Examples
--------
>>> specs = [LinkSpec(src=2, dst=3, loss=0.5, cut=[(0.01, 0.02)])]
>>> links = build_links(specs, [(1, 2), (2, 3), (3, 1)], n_dg=3, seed=7, ts=1e-3)
>>> links[2, 3].admit(15)
Decision(drop=True, delay_ticks=0, delay_s=0.0, reason='cut')
>>> links[1, 2].admit(15)
Decision(drop=False, delay_ticks=0, delay_s=0.0, reason='')
>>> sum(links[2, 3].admit(k).drop for k in range(1000, 3000)) / 2000   # about 0.5
0.5045
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from typing import Literal

import msgspec

from bus.exceptions import BusError
from bus.keys import ANY, PLANT, Link
from bus.messages import LinkCommand

__all__ = [
    "PASS",
    "Burst",
    "Decision",
    "DelayRange",
    "LinkModel",
    "LinkSpec",
    "Links",
    "build_links",
    "parse_link_specs",
]

log = logging.getLogger(__name__)



class DelayRange(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A random delay, uniform in [min, max] simulated seconds."""

    min: float
    max: float


class Burst(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Gilbert-Elliott bursty loss: a two-state Markov chain stepped once per tick.

    Attributes
    ----------
    p_gb : float
        Probability per tick of going from the good to the bad state.
    p_bg : float
        Probability per tick of going from bad back to good (mean burst length 1 / p_bg ticks).
    loss_good : float
        Loss probability in the good state (default 0).
    loss_bad : float
        Loss probability in the bad state (default 1).
    """

    p_gb: float
    p_bg: float
    loss_good: float = 0.0
    loss_bad: float = 1.0


class LinkSpec(
    msgspec.Struct,
    frozen=True,
    forbid_unknown_fields=True,
    rename={"src": "from", "dst": "to"},
):
    """One ``[[link]]`` entry of a scenario (``from``/``to`` on the wire, ``src``/``dst`` here).

    Fields left out do not change the links the entry matches.

    Attributes
    ----------
    src : int, "*" or "plant"
        Sending DG (1-based), every DG, or the plant (measurement path).
    dst : int or "*"
        Receiving DG, or every DG.
    delay : float or DelayRange
        Fixed delay [s], or a uniform random one.
    loss : float
        Bernoulli loss probability per message, in [0, 1].
    burst : Burst
        Gilbert-Elliott loss, on top of ``loss``.
    cut : list of [t_on, t_off]
        Windows [t_on, t_off) of simulated seconds in which the link carries nothing.
    """

    src: int | Literal["*", "plant"] = "*"
    dst: int | Literal["*"] = "*"
    delay: float | DelayRange | msgspec.UnsetType = msgspec.UNSET
    loss: float | msgspec.UnsetType = msgspec.UNSET
    burst: Burst | msgspec.UnsetType = msgspec.UNSET
    cut: list[tuple[float, float]] = []


class Decision(msgspec.Struct, frozen=True):
    """What to do with one message: drop it, or take it after a delay.

    Attributes
    ----------
    drop : bool
        True: discard the message (and publish an event).
    delay_ticks : int
        Lockstep: ticks to hold the message back (0: take it now).
    delay_s : float
        Realtime: seconds to hold it back.
    reason : str
        Why it was dropped: ``"cut"``, ``"loss"``, ``"burst"``, ``"live cut"``, ``"live loss"``;
        ``""`` when it was not.
    """

    drop: bool
    delay_ticks: int = 0
    delay_s: float = 0.0
    reason: str = ""


PASS = Decision(drop=False)


class LinkModel:
    """The impairments of one directed link ``src -> dst``.

    Parameters
    ----------
    src, dst : int
        DG numbers (``src = 0``: the plant).
    seed : int
        Run seed.
    ts : float
        Control period [s]; converts delays and cut windows to ticks.
    delay : float or DelayRange
        Delay [s] (default 0).
    loss : float
        Bernoulli loss probability (default 0).
    burst : Burst or None
        Gilbert-Elliott loss (default none).
    cuts : sequence of (t_on, t_off)
        Cut windows [s]; a message of tick k is cut when t_on <= k * ts < t_off (compared in
        ticks: ``ceil(t_on / ts) <= k < ceil(t_off / ts)``, so rounding never shifts an edge).

    Attributes
    ----------
    passed, dropped, delayed : int
        Messages admitted so far, by outcome (``delayed`` counts those passed with a delay).
    """

    def __init__(
        self,
        src: int,
        dst: int,
        *,
        seed: int,
        ts: float,
        delay: float | DelayRange = 0.0,
        loss: float = 0.0,
        burst: Burst | None = None,
        cuts: Sequence[tuple[float, float]] = (),
    ) -> None:
        self.src, self.dst, self.ts = src, dst, ts
        self.name = Link(src, dst).name
        self.delay, self.loss, self.burst = delay, loss, burst
        self.cuts = tuple(cuts)
        self._cut_ticks = tuple((_to_tick(a, ts), _to_tick(b, ts)) for a, b in self.cuts)
        self._key = _mix(_mix(seed & _M64) ^ (src << 32 | dst))
        self._ge_tick = -1  # Gilbert-Elliott chain position and state (True: bad)
        self._ge_bad = False
        self.live_cut = False
        self.live_loss: float | None = None
        self.live_delay: float | None = None
        self.passed = self.dropped = self.delayed = 0

    def __repr__(self) -> str:
        return (
            f"LinkModel({self.name}, delay={self.delay!r}, loss={self.loss}, burst={self.burst!r},"
            f" cuts={list(self.cuts)})"
        )

    @property
    def cut_ticks(self) -> tuple[tuple[int, int], ...]:
        """The cut windows in ticks: a message of tick k is cut when ``on <= k < off``."""
        return self._cut_ticks

    @property
    def impaired(self) -> bool:
        """True when the link can drop or delay anything (else :meth:`admit` always passes)."""
        return bool(
            self.cuts
            or self.loss
            or self.burst
            or self.delay
            or self.live_cut
            or self.live_loss
            or self.live_delay
        )

    def admit(self, tick: int) -> Decision:
        """Decide the fate of the message of tick ``tick`` on this link (and count it)."""
        decision = self.decide(tick)
        if decision.drop:
            self.dropped += 1
        else:
            self.passed += 1
            if decision.delay_ticks or decision.delay_s:
                self.delayed += 1
        return decision

    def decide(self, tick: int) -> Decision:
        """Like :meth:`admit` but without counting: the same tick always gets the same answer.

        (Except across a live command, which changes the link from when it arrives.)
        """
        if not self.impaired:
            return PASS
        reason = self._drop_reason(tick)
        if reason:
            return Decision(drop=True, reason=reason)
        delay = self.live_delay if self.live_delay is not None else self.delay
        if isinstance(delay, DelayRange):
            delay = delay.min + (delay.max - delay.min) * self._uniform(tick, 3)
        if not delay:
            return PASS
        return Decision(drop=False, delay_ticks=round(delay / self.ts), delay_s=float(delay))

    def apply(self, cmd: LinkCommand) -> bool:
        """Apply a live command if it concerns this link; return whether it did.

        ``cut`` drops everything until ``restore``; ``loss`` replaces the Bernoulli loss
        probability; ``delay`` replaces the delay (seconds); ``restore`` undoes all three.
        """
        if cmd.src not in (ANY, self.src) or cmd.dst not in (ANY, self.dst):
            return False
        if cmd.src == ANY and self.src == PLANT:
            return False  # every DG means DG links, as in scenarios
        if cmd.action == "cut":
            self.live_cut = True
        elif cmd.action == "restore":
            self.live_cut, self.live_loss, self.live_delay = False, None, None
        elif cmd.action == "loss":
            self.live_loss = _check_prob(cmd.value, "value")
        elif cmd.action == "delay":
            self.live_delay = _check_delay(cmd.value, "value")
        log.info(
            "link %s: live %s %s", self.name, cmd.action, "" if cmd.value is None else cmd.value
        )
        return True

    def _drop_reason(self, tick: int) -> str:
        if self.live_cut:
            return "live cut"
        for on, off in self._cut_ticks:
            if on <= tick < off:
                return "cut"
        if self.burst is not None and self._ge_lost(tick):
            return "burst"
        if self.live_loss is not None:
            return "live loss" if self._uniform(tick, 0) < self.live_loss else ""
        return "loss" if self.loss and self._uniform(tick, 0) < self.loss else ""

    def _ge_lost(self, tick: int) -> bool:
        burst = self.burst
        assert burst is not None
        if tick < self._ge_tick:  # went back in time: replay the chain from the start
            self._ge_tick, self._ge_bad = -1, False
        while self._ge_tick < tick:
            self._ge_tick += 1
            u = self._uniform(self._ge_tick, 1)
            self._ge_bad = u >= burst.p_bg if self._ge_bad else u < burst.p_gb
        p = burst.loss_bad if self._ge_bad else burst.loss_good
        return self._uniform(tick, 2) < p

    def _uniform(self, tick: int, purpose: int) -> float:
        return _mix(self._key ^ _mix((tick << 3 | purpose) & _M64)) / 18446744073709551616.0


class Links(dict[tuple[int, int], LinkModel]):
    """Every link's model of a run, keyed by ``(src, dst)``; see :func:`build_links`.

    A receiver takes messages in with ``links[src, dst].admit(tick)`` (or :meth:`admit`, which
    passes links it does not know). ``links.into(i)`` gives DG i's incoming links.
    """

    def admit(self, src: int, dst: int, tick: int) -> Decision:
        """:meth:`LinkModel.admit` of link ``src -> dst``; PASS for an unknown link."""
        model = self.get((src, dst))
        return PASS if model is None else model.admit(tick)

    def apply(self, cmd: LinkCommand) -> list[str]:
        """Apply a live command to every link it concerns; return their names."""
        return [m.name for m in self.values() if m.apply(cmd)]

    def into(self, dst: int) -> Links:
        """The links into DG ``dst`` (including the plant path)."""
        return Links({k: m for k, m in self.items() if k[1] == dst})

    def counts(self) -> dict[str, dict[str, int]]:
        """``{"dropped": {link: n}, "delayed": {...}, "passed": {...}}`` for links with any."""
        out: dict[str, dict[str, int]] = {"dropped": {}, "delayed": {}, "passed": {}}
        for m in self.values():
            for what in out:
                n = getattr(m, what)
                if n:
                    out[what][m.name] = n
        return out


def build_links(
    specs: Iterable[LinkSpec],
    edges: Iterable[tuple[int, int]],
    *,
    n_dg: int,
    seed: int,
    ts: float,
    plant_paths: bool = True,
) -> Links:
    """Build every link's model from a scenario's ``[[link]]`` entries.

    Parameters
    ----------
    specs : iterable of LinkSpec
        The entries, in file order.
    edges : iterable of (j, i)
        The communication graph's directed edges (j sends to i), DGs 1..n_dg.
    n_dg : int
        Number of DGs.
    seed : int
        Run seed.
    ts : float
        Control period [s].
    plant_paths : bool
        Also build the measurement paths ``plant -> i`` for i = 1..n_dg (default True).

    Raises
    ------
    BusError
        Naming the entry (``link[2]``, counted from 0) and the field that is wrong.
    """
    if not (isinstance(ts, float | int) and ts > 0 and math.isfinite(ts)):
        raise BusError(f"ts {ts!r}: expected a positive number of seconds")
    edge_set = sorted({(int(j), int(i)) for j, i in edges})
    plant = [(PLANT, i) for i in range(1, n_dg + 1)] if plant_paths else []
    for j, i in edge_set:
        if not (1 <= j <= n_dg and 1 <= i <= n_dg) or i == j:
            raise BusError(f"graph edge {j}->{i}: DGs are 1..{n_dg}")
    params: dict[tuple[int, int], dict] = {k: {"cuts": []} for k in [*edge_set, *plant]}
    for index, spec in enumerate(specs):
        where = f"link[{index}]"
        for key in _matches(spec, edge_set, plant, n_dg, where):
            _merge(params[key], spec, where)
    return Links({k: LinkModel(*k, seed=seed, ts=ts, **p) for k, p in params.items()})


_M64 = (1 << 64) - 1


def _mix(x: int) -> int:
    """splitmix64 finaliser: a well-mixed 64-bit hash of a 64-bit integer."""
    x = (x + 0x9E3779B97F4A7C15) & _M64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _M64
    return x ^ (x >> 31)


def _to_tick(t: float, ts: float) -> int:
    return math.ceil(t / ts - 1e-9)


def _check_prob(value: object, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 1:
        raise BusError(f"{field} {value!r}: expected a probability in [0, 1]")
    return float(value)


def _check_delay(value: object, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
        math.isfinite(value) and value >= 0
    ):
        raise BusError(f"{field} {value!r}: expected a delay >= 0 in seconds")
    return float(value)


def _matches(spec: LinkSpec, edges: list, plant: list, n_dg: int, where: str) -> list:
    for end, name in ((spec.src, "from"), (spec.dst, "to")):
        if isinstance(end, int) and not 1 <= end <= n_dg:
            raise BusError(f"{where}.{name} = {end}: DGs are 1..{n_dg}")
    pool = plant if spec.src == "plant" else edges
    found = [(j, i) for j, i in pool if spec.src in ("*", "plant", j) and spec.dst in ("*", i)]
    if not found:
        src = "plant" if spec.src == "plant" else spec.src
        if spec.src == "plant" and not plant:
            raise BusError(f'{where}: from = "plant" but plant paths are off')
        raise BusError(f"{where}: from = {src!r}, to = {spec.dst!r} is no link of the graph")
    return found


def _merge(target: dict, spec: LinkSpec, where: str) -> None:
    if spec.delay is not msgspec.UNSET:
        if isinstance(spec.delay, DelayRange):
            _check_delay(spec.delay.min, f"{where}.delay.min")
            _check_delay(spec.delay.max, f"{where}.delay.max")
            if spec.delay.max < spec.delay.min:
                raise BusError(f"{where}.delay: max {spec.delay.max} < min {spec.delay.min}")
        else:
            _check_delay(spec.delay, f"{where}.delay")
        target["delay"] = spec.delay
    if spec.loss is not msgspec.UNSET:
        target["loss"] = _check_prob(spec.loss, f"{where}.loss")
    if spec.burst is not msgspec.UNSET:
        for f in ("p_gb", "p_bg", "loss_good", "loss_bad"):
            _check_prob(getattr(spec.burst, f), f"{where}.burst.{f}")
        target["burst"] = spec.burst
    for n, (on, off) in enumerate(spec.cut):
        _check_delay(on, f"{where}.cut[{n}] t_on")
        if not (math.isfinite(off) and off > on):
            raise BusError(f"{where}.cut[{n}]: expected t_on < t_off, got [{on}, {off}]")
        target["cuts"].append((float(on), float(off)))


def parse_link_specs(entries: object, where: str = "link") -> list[LinkSpec]:
    """Decode a scenario's ``[[link]]`` list (parsed TOML) into LinkSpecs; BusError on error.

    >>> parse_link_specs([{"from": 2, "to": 3, "loss": 0.3}])
    [LinkSpec(src=2, dst=3, delay=UNSET, loss=0.3, burst=UNSET, cut=[])]
    >>> parse_link_specs([{"from": 2, "to": 3, "los": 0.3}])
    Traceback (most recent call last):
    ...
    bus.exceptions.BusError: link[0]: Object contains unknown field `los`
    """
    if not isinstance(entries, list):
        raise BusError(f"{where}: expected a list of [[{where}]] tables")
    out = []
    for index, entry in enumerate(entries):
        try:
            out.append(msgspec.convert(entry, LinkSpec))
        except msgspec.ValidationError as exc:
            raise BusError(f"{where}[{index}]: {exc}") from None
    return out
