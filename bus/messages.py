"""Message types on the wire: one msgspec Struct per type, JSON encoded, with its JSON Schema.

Every message carries ``run`` (the run id), ``tick`` (the plant's tick index k, from 0), ``t``
(simulated seconds, t = k * Ts) and ``sender`` (``"<role>/<id>"``, see
:func:`sender`), plus a ``type`` tag with the type's name. Floats round-trip exactly (the JSON
encoder writes the shortest repr that reads back to the same double), so a lockstep run over the
bus computes the same numbers as a run in one process.

Sending is ``encode(msg)``; receiving goes through one :class:`Decoder` per process, which checks
what JSON Schema cannot (the run, existing DGs, a tick near the receiver's, ``t`` agreeing with
the tick, the key's DG and owner agreeing with the payload) besides what it can (types, finite
floats in their physical ranges), counts rejects under the key's owner, logs the first of each,
and returns None instead of raising.

Examples
--------
>>> m = State(run="r1", tick=3, t=0.003, sender=sender("plant", "main"), dg=2,
...           v_od=380.5, v_oq=0.0, omega=314.159, p=1e3, q=-2.5, i_od=1.0, i_oq=0.1)
>>> data = encode(m)
>>> data[:41]
b'{"type":"State","run":"r1","tick":3,"t":0'
>>> dec = Decoder("r1", n_dg=5, ts=1e-3, now=0)
>>> dec.decode(data, State, key="gs/r1/plant/dg2/state") == m
True
>>> dec.decode(data.replace(b'"dg":2', b'"dg":9'), State, key="gs/r1/plant/dg2/state") is None
True
>>> dec.decode(data.replace(b'"plant/main"', b'"agent/dg2"'), State, key="gs/r1/plant/dg2/state")
>>> dec.rejected, dict(dec.reasons)
({'plant/main': 2}, {'no such DG': 1, 'wrong sender': 1})
>>> schema(State)["title"], schema_name(State)
('State', 'gridswarm.State')
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Annotated, Any, Literal, TypeVar

import msgspec

from bus import keys
from bus.exceptions import BusError

__all__ = [
    "TYPES",
    "Clock",
    "Consensus",
    "Control",
    "Decoder",
    "Event",
    "LinkCommand",
    "Log",
    "LogTime",
    "Message",
    "Setpoint",
    "State",
    "Stats",
    "encode",
    "schema",
    "schema_json",
    "schema_name",
    "sender",
    "type_for_key",
]

log = logging.getLogger(__name__)

M = TypeVar("M", bound="Message")

DG = Annotated[int, msgspec.Meta(ge=1, description="DG number, 1-based")]
Tick = Annotated[int, msgspec.Meta(ge=0, description="tick index k of the plant clock")]
Seconds = Annotated[float, msgspec.Meta(ge=0.0, description="simulated time [s]")]
LinkEnd = Annotated[
    int, msgspec.Meta(ge=keys.ANY, description="DG number; 0 is the plant, -1 every DG")
]

# Physical ranges, declared once here: a value outside its range is no measurement or set
# point of a low-voltage microgrid (380 V, 50 Hz, DGs of tens of kW) but an attack or a
# runaway, and the decoder rejects it before any control law or integrator sees it. They are
# wide (26x the nominal voltage, 30x the nominal frequency), so a genuine transient never
# reaches them, and they go into the JSON Schema as minimum / maximum.
V_MAX = 1e4
"""Largest magnitude of a voltage or voltage consensus variable [V]."""
W_MAX = 1e4
"""Largest magnitude of an angular frequency or frequency consensus variable [rad/s]."""
P_MAX = 1e8
"""Largest magnitude of an active [W] or reactive [var] power."""
I_MAX = 1e5
"""Largest magnitude of a current [A]."""
Volts = Annotated[float, msgspec.Meta(ge=-V_MAX, le=V_MAX, description="[V]")]
RadPerS = Annotated[float, msgspec.Meta(ge=-W_MAX, le=W_MAX, description="[rad/s]")]
Power = Annotated[float, msgspec.Meta(ge=-P_MAX, le=P_MAX, description="[W] or [var]")]
Amps = Annotated[float, msgspec.Meta(ge=-I_MAX, le=I_MAX, description="[A]")]


class Message(
    msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, tag_field="type"
):
    """Fields every message carries.

    Attributes
    ----------
    run : str
        Run id (see :func:`bus.keys.check_run`).
    tick : int
        Tick index k >= 0 of the plant clock at which the message was made.
    t : float
        Simulated time in seconds.
    sender : str
        ``"<role>/<id>"`` of the process that sent it, e.g. ``"agent/dg3"``.
    """

    run: str
    tick: Tick
    t: Seconds
    sender: str


class State(Message, tag=True, kw_only=True):
    """Measured state of DG ``dg`` at ``t``, published by the plant (key :func:`bus.keys.state`).

    Output voltage and current in the DG's own dq frame, angular frequency, filtered active and
    reactive power (paper Section II, eqs. 1-2).

    Attributes
    ----------
    dg : int
        DG number, 1-based.
    v_od, v_oq : float
        Output voltage, d and q components [V].
    omega : float
        Angular frequency [rad/s].
    p, q : float
        Active [W] and reactive [var] power, after the low-pass filter.
    i_od, i_oq : float
        Output current, d and q components [A].
    tripped : bool
        True when the DG's relay has tripped (it no longer takes part). Default False.
    """

    dg: DG
    v_od: Volts
    v_oq: Volts
    omega: RadPerS
    p: Power
    q: Power
    i_od: Amps
    i_oq: Amps
    tripped: bool = False


class Consensus(Message, tag=True, kw_only=True):
    """What agent ``dg`` shares with its out-neighbours each tick (key :func:`bus.keys.consensus`).

    Attributes
    ----------
    dg : int
        DG number of the sender.
    e_v : float
        Voltage consensus variable (paper eq. 5) [V].
    e_w : float
        Frequency consensus variable (paper eq. 4) [rad/s].
    mp_p : float
        Droop-scaled active power m_P * P, for power sharing [rad/s].
    """

    dg: DG
    e_v: Volts
    e_w: RadPerS
    mp_p: RadPerS


class Setpoint(Message, tag=True, kw_only=True):
    """Agent ``dg``'s secondary set points for its primary droop control (paper eqs. 3, 6-7).

    Attributes
    ----------
    dg : int
        DG number.
    omega_n : float
        Frequency set point omega_n [rad/s].
    v_n : float
        Voltage set point V_n [V].
    """

    dg: DG
    omega_n: RadPerS
    v_n: Volts


class Clock(Message, tag=True, kw_only=True):
    """The plant's clock (key :func:`bus.keys.clock`).

    Attributes
    ----------
    phase : {"start", "tick", "end"}
        ``"start"`` once before tick 0, ``"tick"`` each lockstep tick, ``"end"`` after the last.
    """

    phase: Literal["start", "tick", "end"] = "tick"


class Event(Message, tag=True, kw_only=True, omit_defaults=True):
    """Something that happened (key :func:`bus.keys.event`); recorded and shown on timelines.

    A field left at its default is not written (an absent ``dg`` reads back as None), so that
    the schema gives every field one JSON type.

    Attributes
    ----------
    kind : str
        Short word, by convention one of ``drops``, ``delays`` (a receiver's count per link and
        10 ms, :class:`bus.intake.Summary`), ``delay``, ``cut``, ``restore``, ``loss``,
        ``late``, ``missed_deadline``, ``trip``, ``stopped``, ``load``, ``reject``, ``lost``,
        ``start``, ``end``.
    dg : int or None
        The DG concerned, if any.
    link : str or None
        The link concerned, as :func:`bus.impair.link_name` writes it: ``"2->3"``, ``"plant->3"``.
    value : float or None
        A number that goes with it (delay in ticks or s, a loss probability, a load ...).
    text : str
        Free text for people.
    """

    kind: str
    dg: DG | None = None
    link: str | None = None
    value: float | None = None
    text: str = ""


class LinkCommand(Message, tag=True, kw_only=True, omit_defaults=True):
    """A live fault command on link ``src -> dst`` (key :func:`bus.keys.link`).

    Attributes
    ----------
    action : {"cut", "restore", "loss", "delay"}
        ``cut`` drops everything until ``restore``; ``restore`` undoes cut, loss and delay
        commands (back to the scenario's model); ``loss`` sets a Bernoulli loss probability
        ``value``; ``delay`` sets a fixed delay ``value`` (ticks in lockstep, s in realtime).
    src, dst : int
        DG numbers; :data:`bus.keys.PLANT` (0) is the plant (the measurement path plant -> DG
        dst); :data:`bus.keys.ANY` (-1) is every DG.
    value : float or None
        Needed by ``loss`` and ``delay``; not written when None.
    """

    action: Literal["cut", "restore", "loss", "delay"]
    src: LinkEnd
    dst: LinkEnd
    value: float | None = None


class Control(Message, tag=True, kw_only=True):
    """Start or stop the run (keys :func:`bus.keys.start`, :func:`bus.keys.stop`).

    Attributes
    ----------
    action : {"start", "stop"}
        What to do.
    text : str
        Why (e.g. ``"SIGINT"``), for people.
    """

    action: Literal["start", "stop"]
    text: str = ""


class Stats(Message, tag=True, kw_only=True):
    """Final counters a process publishes at its end (key :func:`bus.keys.stats`).

    Counter keys are message kinds (``"state"``, ``"consensus"``, ``"setpoint"`` ...) or links
    (``"2->3"``, ``"plant->3"``, see :func:`bus.impair.link_name`), whichever the counter is
    about; the report adds them up.

    Attributes
    ----------
    role, id : str
        As in the process's liveliness key.
    sent : dict[str, int]
        Messages published, per kind.
    received : dict[str, int]
        Messages taken in (accepted by the decoder), per kind or link.
    rejected : dict[str, int]
        Messages the decoder rejected, per owner of the key they came on (see Decoder).
    dropped : dict[str, int]
        Messages dropped by an impairment (loss, burst, cut), per link.
    delayed : dict[str, int]
        Messages held back by an impairment delay, per link.
    late : dict[str, int]
        Messages that arrived after they were needed, per link or kind.
    missed : int
        Wall-clock deadlines missed (a setpoint held, a tick not met).
    """

    role: str
    id: str
    sent: dict[str, int] = {}
    received: dict[str, int] = {}
    rejected: dict[str, int] = {}
    dropped: dict[str, int] = {}
    delayed: dict[str, int] = {}
    late: dict[str, int] = {}
    missed: int = 0


class LogTime(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A wall-clock time as Foxglove's ``time``: seconds and nanoseconds since the Unix epoch."""

    sec: Annotated[int, msgspec.Meta(ge=0)]
    nsec: Annotated[int, msgspec.Meta(ge=0, le=999_999_999)]


class Log(Message, tag=True, kw_only=True):
    """One log record of a process (key :func:`bus.keys.log`), in Foxglove's ``foxglove.Log``
    form, so that a Log panel shows it beside the plots (schema name ``foxglove.Log``).

    ``tick`` and ``t`` are the sender's simulated time when it logged if it gives its clock
    (:func:`bus.buslog.log_to_bus`), else 0; the ``.rrd`` places a record in simulated time by
    when the recorder received it.

    Attributes
    ----------
    timestamp : LogTime
        Wall-clock time of the record.
    level : int
        1 debug, 2 info, 3 warning, 4 error, 5 fatal (``foxglove.LogLevel``).
    message : str
        The formatted message.
    name : str
        The logger's name (``agents.process`` ...).
    file : str
        Source file of the call.
    line : int
        Line number in it.
    """

    timestamp: LogTime
    level: Annotated[int, msgspec.Meta(ge=1, le=5)]
    message: str
    name: str
    file: str = ""
    line: Annotated[int, msgspec.Meta(ge=0)] = 0


TYPES: dict[str, type[Message]] = {
    t.__name__: t
    for t in (State, Consensus, Setpoint, Clock, Event, LinkCommand, Control, Stats, Log)
}
"""Every message type by name (the ``type`` tag on the wire)."""


def sender(role: str, id: str) -> str:
    """The ``sender`` field of a process: ``"<role>/<id>"`` (checked like key parts).

    >>> sender("agent", "dg3")
    'agent/dg3'
    """
    return f"{keys.check_part(role, 'role')}/{keys.check_part(id, 'id')}"


def encode(msg: Message) -> bytes:
    """Encode a message as JSON bytes.

    A non-finite float is written as ``null`` (JSON has no NaN), which every decoder rejects.
    """
    return _ENCODER.encode(msg)


def type_for_key(key: str) -> type[Message] | None:
    """The message type published on ``key``, or None (liveliness, config, not our key).

    >>> type_for_key("gs/r/agent/dg1/setpoint").__name__
    'Setpoint'
    >>> type_for_key("gs/r/control/config") is None
    True
    """
    try:
        kind = keys.parse(key).kind
    except BusError:
        return None
    return _KIND_TYPES.get(kind)


def schema_name(tp: type[Message]) -> str:
    """Name of a type's schema, e.g. ``"gridswarm.State"`` (for MCAP schema records).

    :class:`Log` is ``"foxglove.Log"``: the name a Foxglove Log panel looks for.

    >>> schema_name(Log)
    'foxglove.Log'
    """
    _check_type(tp)
    if tp is Log:
        return "foxglove.Log"
    return f"gridswarm.{tp.__name__}"


def schema(tp: type[Message]) -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of a message type, self-contained (no ``$ref``).

    Generated from the struct, in the form Foxglove's JSON Schema reader takes: every property
    has one ``"type"`` (string enums are ``{"type": "string", "enum": [...]}``), an optional
    field is a plain typed property left out of ``required`` (the struct omits it when unset),
    and a counter map is an object with its value type declared.

    >>> sorted(schema(Setpoint)["required"])
    ['dg', 'omega_n', 'run', 'sender', 't', 'tick', 'type', 'v_n']
    >>> schema(Clock)["properties"]["phase"]["type"], schema(Event)["properties"]["dg"]["type"]
    ('string', 'integer')
    """
    _check_type(tp)
    generated = msgspec.json.schema(tp)
    defs = generated["$defs"]
    body = dict(defs[tp.__name__])
    omits = tp.__struct_config__.omit_defaults
    body["properties"] = {
        name: _single_type(tp, name, _inline(prop, defs), omits)
        for name, prop in body["properties"].items()
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": schema_name(tp),
        **body,
    }


def schema_json(tp: type[Message]) -> bytes:
    """:func:`schema` as JSON bytes, ready for an MCAP schema record (encoding ``jsonschema``)."""
    return msgspec.json.encode(schema(tp))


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
            return self._reject(data, key, owner, "too large", f"{len(data)} bytes")
        try:
            msg = self._decoder(tp).decode(data)
        except msgspec.DecodeError as exc:
            return self._reject(data, key, owner, _classify(exc), str(exc))
        return self.check(msg, key=key, owner=owner, data=data)

    def decode_key(self, data: bytes | bytearray | memoryview, key: str) -> Message | None:
        """Decode a payload as the type :func:`type_for_key` gives for ``key`` (None if none)."""
        tp = type_for_key(str(key))
        if tp is None:
            return self._reject(data, key, None, "unknown key", "")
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
            return self._reject(data, key, owner, problem, "")
        if type(msg) in _PER_TICK and (self.now is None or msg.tick > self.now):
            self.now = msg.tick
        self.received += 1
        return msg

    def reject(self, data: bytes | bytearray | memoryview, key: str | None, reason: str) -> None:
        """Count and log a payload that was found bad elsewhere (as :meth:`decode` would)."""
        self._reject(data, key, None, reason, "")

    # -- checks ------------------------------------------------------------------------------
    def _decoder(self, tp: type[Message]) -> msgspec.json.Decoder[Any]:
        dec = self._decoders.get(tp)
        if dec is None:
            _check_type(tp)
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
        if problem is None and isinstance(msg, LinkCommand):
            problem = _check_command(msg)
        return problem

    def _check_dgs(self, msg: Message) -> str | None:
        if self.n_dg is None:
            return None
        dg = getattr(msg, "dg", None)
        if dg is not None and not 1 <= dg <= self.n_dg:
            return "no such DG"
        if isinstance(msg, LinkCommand):
            for end in (msg.src, msg.dst):
                if end != keys.ANY and not 0 <= end <= self.n_dg:
                    return "no such DG"
        return None

    def _reject(
        self,
        data: Any,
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
        return None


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


_ENCODER = msgspec.json.Encoder()
_KIND_TYPES: dict[str, type[Message]] = {
    "state": State,
    "consensus": Consensus,
    "setpoint": Setpoint,
    "clock": Clock,
    "event": Event,
    "control/link": LinkCommand,
    "control/start": Control,
    "control/stop": Control,
    "stats": Stats,
    "log": Log,
}


def _check_type(tp: Any) -> None:
    if not (isinstance(tp, type) and issubclass(tp, Message) and tp is not Message):
        raise BusError(f"message type {tp!r}: not one of {', '.join(TYPES)}")


def _inline(prop: dict[str, Any], defs: dict[str, Any]) -> dict[str, Any]:
    """A property with a nested struct's ``$ref`` replaced by the struct's own schema."""
    ref = prop.get("$ref")
    if ref is None:
        return prop
    return {**dict(defs[ref.rsplit("/", 1)[-1]]), **{k: v for k, v in prop.items() if k != "$ref"}}


def _single_type(tp: type[Message], name: str, prop: dict[str, Any], omits: bool) -> dict[str, Any]:
    """One property of :func:`schema` with exactly one JSON ``type`` (BusError if it cannot)."""
    prop = dict(prop)
    alternatives = prop.pop("anyOf", None)
    if alternatives is not None:
        kept = [a for a in alternatives if a != {"type": "null"}]
        if len(kept) != 1 or prop.get("default", ...) is not None or not omits:
            raise BusError(f"{tp.__name__}.{name}: a union the schema cannot give one type")
        del prop["default"]  # None is never written: the field is absent instead
        prop = {**kept[0], **prop}
    enum = prop.get("enum")
    if enum is not None and "type" not in prop and all(isinstance(v, str) for v in enum):
        prop["type"] = "string"
    if prop.get("type") == "object" and "properties" not in prop:
        prop["properties"] = {}  # a map: its keys are data, its values' type is declared
    if not isinstance(prop.get("type"), str):
        raise BusError(f"{tp.__name__}.{name}: no single JSON type in {prop}")
    return prop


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
    if isinstance(msg, Control) and kind != f"control/{msg.action}":
        return "key mismatch"  # a stop on the start key, or the other way round
    if dg is not None and getattr(msg, "dg", dg) != dg:
        return "wrong DG"
    who = owner or key_owner
    if who is not None and msg.sender != str(who):
        return "wrong sender"
    if isinstance(msg, Stats) and key_owner != (msg.role, msg.id):
        return "wrong sender"
    return None


def _check_command(cmd: LinkCommand) -> str | None:
    """A live link command's value: a probability for ``loss``, a delay for ``delay``."""
    value = cmd.value
    if cmd.action == "loss" and (value is None or not 0.0 <= value <= 1.0):
        return "out of range"
    if cmd.action == "delay" and (value is None or not 0.0 <= value <= _MAX_DELAY):
        return "out of range"
    return None


def _key_info(key: str) -> tuple[str, type[Message] | None, int | None, Any, str] | None:
    """``(run, type, dg, owner, kind)`` of a key (None if not one of ours), remembered per key.

    A process sees a few dozen keys, so parsing each once takes the key check off the per
    message path; the memory is bounded (:data:`_KEY_CACHE_MAX`) against a flood of odd keys.
    """
    info = _KEY_CACHE.get(key, _MISSING)
    if info is not _MISSING:
        return info  # type: ignore[return-value]
    try:
        parsed = keys.parse(key)
    except BusError:
        info = None
    else:
        info = (parsed.run, _KIND_TYPES.get(parsed.kind), parsed.dg, keys.owner(key),
                parsed.kind)
    if len(_KEY_CACHE) < _KEY_CACHE_MAX:
        _KEY_CACHE[key] = info
    return info  # type: ignore[return-value]


_PER_TICK = (State, Consensus, Setpoint, Clock)
"""Types whose tick moves :attr:`Decoder.now` (every tick's data, from the plant's clock)."""
_OWN_CLOCK = (LinkCommand, Control, Stats)
"""Types whose tick is the sender's own view (an operator's command says tick 0): no window."""
_MAX_DELAY = 1e6
"""Longest delay a live link command may set (ticks in lockstep, seconds in realtime)."""
_MISSING = object()
_KEY_CACHE_MAX = 4096
_KEY_CACHE: dict[str, Any] = {}
