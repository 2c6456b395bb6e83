"""Receiving: one :class:`Decoder` per process decodes and checks every incoming message.

The decoder checks what JSON Schema cannot (the run, existing DGs, a tick near the receiver's,
``t`` agreeing with the tick, the key's DG and owner agreeing with the payload, a live link
command's value) besides what it can (the types and the physical ranges declared with them in
:mod:`bus.messages`), counts rejects under the key's owner, logs the first of each, and returns
None instead of raising: no process trusts what a message says about itself, and none stops
because of one message.

Examples
--------
>>> from bus.messages import State, encode
>>> m = State(run="r1", tick=3, t=0.003, sender="plant/main", dg=2,
...           v_od=380.5, v_oq=0.0, omega=314.159, p=1e3, q=-2.5, i_od=1.0, i_oq=0.1)
>>> data = encode(m)
>>> dec = Decoder("r1", n_dg=5, ts=1e-3, now=0)
>>> dec.decode(data, State, key="gs/r1/plant/dg2/state") == m
True
>>> dec.decode(data.replace(b'"dg":2', b'"dg":9'), State, key="gs/r1/plant/dg2/state") is None
True
>>> dec.decode(data.replace(b'"plant/main"', b'"agent/dg2"'), State, key="gs/r1/plant/dg2/state")
>>> dec.rejected, dict(dec.reasons)
({'plant/main': 2}, {'no such DG': 1, 'wrong sender': 1})
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Any, TypeVar

import msgspec

from bus import keys
from bus import messages as bm
from bus.exceptions import BusError
from bus.messages import DELAY_MAX, Message, check_type, type_for_key, type_for_kind

__all__ = ["AHEAD", "BEHIND", "MAX_NAMES", "MAX_PAYLOAD", "Decoder"]

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)

class Decoder:
    """Decode and check incoming messages for one process; never raises on bad input.

    A message is accepted only if it is its key's type, is of this run, has its values in
    their physical ranges (:data:`V_MAX` ...), a size of at most :data:`MAX_PAYLOAD` bytes, a
    ``t`` equal to ``tick * ts`` (when ``ts`` is given), a tick within :attr:`ahead` /
    :attr:`behind` ticks of :attr:`now` (data and events; commands and Stats carry their
    sender's view of the clock) and, when the key is given, the key's run, DG and owner
    (:func:`bus.keys.owner`) in its ``run``, ``dg`` and ``sender``. Everything else is counted
    under the key's owner (never under what the message claims: a forger picks that), and the
    first reject of each owner is logged, truncated.

    Parameters
    ----------
    run : str
        The run this process belongs to; messages of another run are rejected.
    n_dg : int or None
        Number of DGs; when given, a ``dg`` outside 1..n_dg (or a link end outside 0..n_dg) is
        rejected.
    ts : float or None
        The run's control period [s]; when given, a ``t`` that is not ``tick * ts`` is rejected.
    now : int or None
        The receiver's current tick to start from (0 for a process there from the start, None
        when it does not know yet: then the first accepted message sets it).
    ahead, behind : int
        How far a data message's tick may be ahead of / behind :attr:`now` (defaults
        :data:`AHEAD`, :data:`BEHIND`).
    last : int or None
        The run's last tick, when known: any message with a later tick is rejected (what a
        reader of a whole recording can check without a current tick).

    Attributes
    ----------
    now : int or None
        The receiver's current tick. Every accepted state, consensus, set point or clock
        message moves it up to its tick (so a process that falls behind keeps up with what it
        takes in); a process that owns the clock sets it each tick.
    received : int
        Messages accepted.
    rejected : dict[str, int]
        Rejected messages per owner of the key they came on (``"agent/dg2"``), or per key kind
        for keys without one (``"event"``, ``"control/link"``), ``"unknown key"`` for keys
        that are not ours, ``"?"`` when no key was given; at most :data:`MAX_NAMES` names,
        the rest under ``"other"``.
    reasons : collections.Counter
        Rejected messages per reason (``"malformed JSON"``, ``"wrong type"``, ``"wrong run"``,
        ``"out of range"``, ``"wrong sender"``, ...).

    Examples
    --------
    >>> from bus.messages import Consensus, Setpoint, State, encode
    >>> dec = Decoder("r1", n_dg=3, ts=1e-3, now=100)
    >>> ok = encode(Setpoint(run="r1", tick=100, t=0.1, sender="agent/dg1", dg=1,
    ...                      omega_n=314.0, v_n=380.0))
    >>> dec.decode(ok, Setpoint, key="gs/r1/agent/dg1/setpoint").dg
    1
    >>> dec.decode(ok, Setpoint, key="gs/r1/agent/dg2/setpoint") is None  # key disagrees
    True
    >>> dec.decode(ok.replace(b'"v_n":380.0', b'"v_n":1e300'), Setpoint,
    ...            key="gs/r1/agent/dg1/setpoint") is None
    True
    >>> dec.decode(ok, Consensus) is None, dec.decode(b"{", State) is None
    (True, True)
    >>> dict(dec.reasons)
    {'wrong DG': 1, 'out of range': 1, 'wrong type': 1, 'malformed JSON': 1}
    >>> dec.rejected
    {'agent/dg2': 1, 'agent/dg1': 1, '?': 2}
    """

    def __init__(
        self,
        run: str,
        *,
        n_dg: int | None = None,
        ts: float | None = None,
        now: int | None = None,
        ahead: int = 0,
        behind: int = 0,
        last: int | None = None,
    ) -> None:
        self.run = keys.check_run(run)
        self.n_dg = n_dg
        self.ts = ts
        self.now = now
        self.last = last
        self.ahead = ahead or AHEAD
        self.behind = behind or BEHIND
        self.received = 0
        self.rejected: dict[str, int] = {}
        self.reasons: Counter[str] = Counter()
        self._decoders: dict[type[Message], msgspec.json.Decoder[Any]] = {}
        self._fast: dict[str, _Fast] = {}  # data key -> what its messages must say

    def decode(
        self,
        data: bytes | bytearray | memoryview,
        tp: type[M],
        *,
        key: str | None = None,
        owner: keys.Member | None = None,
    ) -> M | None:
        """Decode ``data`` as a ``tp``; return it, or None if it is bad (counted and logged).

        Parameters
        ----------
        data : bytes-like
            The payload (e.g. ``sample.payload.to_bytes()``).
        tp : type
            The expected message type.
        key : str, optional
            The key it arrived on; when given, its run, DG and owner must agree with the
            payload.
        owner : Member, optional
            Who must have sent it, where that is not the key's owner (a queryable's answer).
        """
        if len(data) > MAX_PAYLOAD:
            self._reject(data, key, owner, "too large", f"{len(data)} bytes")
            return None
        try:
            msg = self._decoder(tp).decode(data)
        except msgspec.DecodeError as exc:
            self._reject(data, key, owner, _classify(exc), str(exc))
            return None
        if key is not None and owner is None and self._passes(msg, tp, key):
            return msg  # the per-tick path: a state, consensus or set point on its own key
        return self.check(msg, key=key, owner=owner, data=data)

    def decode_key(self, data: bytes | bytearray | memoryview, key: str) -> Message | None:
        """Decode a payload as the type :func:`type_for_key` gives for ``key`` (None if none)."""
        tp = type_for_key(str(key))
        if tp is None:
            self._reject(data, key, None, "unknown key", "")
            return None
        return self.decode(data, tp, key=str(key))

    def check(
        self,
        msg: M,
        *,
        key: str | None = None,
        owner: keys.Member | None = None,
        data: bytes | bytearray | memoryview = b"",
    ) -> M | None:
        """Check a message decoded elsewhere (as :meth:`decode` does); it, or None if rejected.

        ``data`` is the payload, for the log line of a reject.
        """
        problem = self._check(msg, key, owner)
        if problem is not None:
            self._reject(data, key, owner, problem, "")
            return None
        if type(msg) in _PER_TICK and (self.now is None or msg.tick > self.now):
            self.now = msg.tick
        self.received += 1
        return msg

    def reject(self, data: bytes | bytearray | memoryview, key: str | None, reason: str) -> None:
        """Count and log a payload that was found bad elsewhere (as :meth:`decode` would)."""
        self._reject(data, key, None, reason, "")

    # -- checks ------------------------------------------------------------------------------
    def _passes(self, msg: Message, tp: type[Message], key: str) -> bool:
        """The per-tick path: whether ``msg``, a data message on its exact ``key``, passes.

        Everything about the key (its run, type, DG and owner, and that its DG exists) is
        found once per key (:meth:`_fast_entry`); what is left per message is the payload's
        run, sender, DG, time and tick window: the checks of :meth:`_check` for these types,
        in fewer steps. False sends the message down the full path, which then finds and
        counts the reason (so the reasons are the same on both paths).
        """
        fast = self._fast.get(key)
        if fast is None or fast[3] != self.n_dg:
            fast = self._fast_entry(key)
        if fast[0] is not tp or msg.run != self.run or msg.sender != fast[2]:
            return False
        if msg.dg != fast[1]:  # type: ignore[attr-defined]  # (fast[0]: a _FAST_TYPES type)
            return False
        if tp is bm.Output and msg.partial:  # type: ignore[attr-defined]
            return False
        tick, ts = msg.tick, self.ts
        if ts is not None and abs(msg.t - tick * ts) > 1e-9 * max(1.0, msg.t):
            return False
        if self.last is not None and tick > self.last:
            return False
        now = self.now
        if now is not None:
            if not now - self.behind <= tick <= now + self.ahead:
                return False
            if tick > now:
                self.now = tick
        else:
            self.now = tick
        self.received += 1
        return True

    def _fast_entry(self, key: str) -> _Fast:
        """``(type, dg, sender, n_dg)`` of a data key of this run (type None: not one)."""
        info = _key_info(key)
        entry: _Fast = (None, None, "", self.n_dg)
        if info is not None and info[1] in _FAST_TYPES and info[0] == self.run:
            _run, tp, dg, who, _kind = info
            n = self.n_dg
            if dg is not None and who is not None and (
                n is None or (1 <= dg <= n and (who.dg is None or who.dg <= n))
            ):
                entry = (tp, dg, str(who), n)
        if len(self._fast) < _KEY_CACHE_MAX:
            self._fast[key] = entry
        return entry

    def _decoder(self, tp: type[Message]) -> msgspec.json.Decoder[Any]:
        dec = self._decoders.get(tp)
        if dec is None:
            check_type(tp)
            dec = self._decoders[tp] = msgspec.json.Decoder(tp)
        return dec

    def _check(self, msg: Message, key: str | None, owner: keys.Member | None) -> str | None:
        # No float needs a finiteness check: the JSON decoder rejects NaN and Infinity
        # literals, numbers out of the float range and null, so every decoded float is
        # finite; the ranges of the field types bound the rest.
        if msg.run != self.run:
            return "wrong run"
        ts = self.ts
        if ts is not None and abs(msg.t - msg.tick * ts) > 1e-9 * max(1.0, msg.t):
            return "time does not match tick"
        if self.last is not None and msg.tick > self.last:
            return "tick out of window"
        now = self.now
        if now is not None and type(msg) not in _OWN_CLOCK and not (
            now - self.behind <= msg.tick <= now + self.ahead
        ):
            return "tick out of window"
        problem = self._check_dgs(msg)
        if problem is None and key is not None:
            problem = _check_key(msg, str(key), owner)
            if problem is None and self.n_dg is not None:
                info = _key_info(str(key))
                who = info[3] if info is not None else None
                if who is not None and who.dg is not None and who.dg > self.n_dg:
                    problem = "no such DG"  # the Stats or events of an agent of DG 9
        if problem is None and isinstance(msg, bm.LinkCommand):
            problem = _check_command(msg)
        if problem is None and isinstance(msg, bm.Output) and msg.partial:
            problem = "invalid field"  # a consensus value is all three numbers or none
        return problem

    def _check_dgs(self, msg: Message) -> str | None:
        if self.n_dg is None:
            return None
        dg = getattr(msg, "dg", None)
        if dg is not None and not 1 <= dg <= self.n_dg:
            return "no such DG"
        if isinstance(msg, bm.LinkCommand | bm.LinkAck):
            for end in (msg.src, msg.dst):
                if end != keys.ANY and not 0 <= end <= self.n_dg:
                    return "no such DG"
        return None

    def _reject(
        self,
        data: bytes | bytearray | memoryview,
        key: str | None,
        owner: keys.Member | None,
        reason: str,
        detail: str,
    ) -> None:
        who = _filed_under(key, owner)
        if who not in self.rejected and len(self.rejected) >= MAX_NAMES:
            who = "other"
        first = who not in self.rejected
        self.rejected[who] = self.rejected.get(who, 0) + 1
        self.reasons[reason] += 1
        if first:
            log.warning(
                "rejected a message on %s (%s): %s%s; payload %s (further rejects on %s's keys "
                "are only counted)",
                _short(key) if key is not None else "no key",
                who,
                reason,
                f" ({_short(detail)})" if detail else "",
                _short(bytes(data)),
                who,
            )


AHEAD = 100
"""Ticks a data message may be ahead of the receiver's current tick (:attr:`Decoder.now`).

Every tick's messages follow from the plant's state of that tick, so nothing genuine is more
than a tick or two ahead of the newest state a process has taken in; the margin is for
messages that overtake one another between processes."""
BEHIND = 10_000
"""Ticks a data message may be behind :attr:`Decoder.now` (older ones are no use to anyone)."""
MAX_PAYLOAD = 1 << 16
"""Largest payload the decoder reads [bytes]; the largest genuine message, the Stats of a
large run's plant, is a few kB."""
MAX_NAMES = 64
"""Most names :attr:`Decoder.rejected` holds; rejects on any further owner go under ``"other"``
(a flood of made-up stats keys cannot grow it)."""


def _classify(exc: msgspec.DecodeError) -> str:
    if not isinstance(exc, msgspec.ValidationError):
        return "malformed JSON"
    text = str(exc)
    if "`$.type`" in text:
        return "wrong type"
    if text.startswith("Expected `") and ("` >= " in text or "` <= " in text):
        return "out of range"
    return "invalid field"


def _filed_under(key: str | None, owner: keys.Member | None) -> str:
    """The name a reject is counted under: the key's owner, else its kind (see Decoder)."""
    if owner is not None:
        return str(owner)
    if key is None:
        return "?"
    info = _key_info(str(key))
    if info is None:
        return "unknown key"
    return str(info[3]) if info[3] is not None else info[4]


def _short(text: Any, limit: int = 120) -> str:
    """``text`` for a log line: its repr, cut to about ``limit`` characters."""
    r = repr(text) if not isinstance(text, str) else text
    return r if len(r) <= limit else f"{r[:limit]}... ({len(r)} characters)"


def _check_key(msg: Message, key: str, owner: keys.Member | None) -> str | None:
    info = _key_info(key)
    if info is None:
        return "key mismatch"
    run, tp, dg, key_owner, kind = info
    if run != msg.run or tp is not type(msg):
        return "key mismatch"
    if isinstance(msg, bm.Control) and kind != f"control/{msg.action}":
        return "key mismatch"  # a stop on the start key, or the other way round
    if dg is not None and getattr(msg, "dg", dg) != dg:
        return "wrong DG"
    who = owner or key_owner
    if who is not None and msg.sender != str(who):
        return "wrong sender"
    if isinstance(msg, bm.Stats) and key_owner != (msg.role, msg.id):
        return "wrong sender"
    return None


def _check_command(cmd: bm.LinkCommand) -> str | None:
    """A live link command's value: a probability for ``loss``, a delay for ``delay``."""
    value = cmd.value
    if cmd.action == "loss" and (value is None or not 0.0 <= value <= 1.0):
        return "out of range"
    if cmd.action == "delay" and (value is None or not 0.0 <= value <= DELAY_MAX):
        return "out of range"
    return None


def _key_info(key: str) -> _KeyInfo | None:
    """``(run, type, dg, owner, kind)`` of a key (None if not one of ours), remembered per key.

    A process sees a few dozen keys, so parsing each once takes the key check off the per
    message path; the memory is bounded (:data:`_KEY_CACHE_MAX`) against a flood of odd keys.
    """
    if key in _KEY_CACHE:
        return _KEY_CACHE[key]
    info: _KeyInfo | None
    try:
        parsed = keys.parse(key)
    except BusError:
        info = None
    else:
        info = (parsed.run, type_for_kind(parsed.kind), parsed.dg, keys.owner(key),
                parsed.kind)
    if len(_KEY_CACHE) < _KEY_CACHE_MAX:
        _KEY_CACHE[key] = info
    return info


_PER_TICK = (bm.State, bm.Consensus, bm.Setpoint, bm.Output, bm.Clock)
"""Types whose tick moves :attr:`Decoder.now` (every tick's data, from the plant's clock)."""
_OWN_CLOCK = (bm.LinkCommand, bm.LinkAck, bm.Control, bm.Stats)
"""Types whose tick is the sender's own view (an operator's command, an agent's acknowledgement
of it): no window."""
_KEY_CACHE_MAX = 4096
_KeyInfo = tuple[str, "type[Message] | None", "int | None", "keys.Member | None", str]
_KEY_CACHE: dict[str, _KeyInfo | None] = {}
_FAST_TYPES = (bm.State, bm.Consensus, bm.Setpoint, bm.Output)
"""The per-tick data types, checked on :meth:`Decoder._passes`'s path (each has a ``dg``)."""
_Fast = tuple["type[Message] | None", "int | None", str, "int | None"]
