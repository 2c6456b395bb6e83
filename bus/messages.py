"""Message types on the wire: one msgspec Struct per type, JSON encoded, with its JSON Schema.

Every message carries ``run`` (the run id), ``tick`` (the plant's tick index k, from 0), ``t``
(simulated seconds, t = k * Ts) and ``sender`` (``"<role>/<id>"``, see
:func:`sender`), plus a ``type`` tag with the type's name. Floats round-trip exactly (the JSON
encoder writes the shortest repr that reads back to the same double), so a lockstep run over the
bus computes the same numbers as a run in one process.

Sending is ``encode(msg)``; receiving goes through :class:`bus.decoder.Decoder`, which checks
each message against its type, the ranges declared here, and what JSON Schema cannot. Each type
has a JSON Schema (:func:`schema`) generated from the struct, in the form Foxglove reads.

Examples
--------
>>> m = State(run="r1", tick=3, t=0.003, sender=sender("plant", "main"), dg=2,
...           v_od=380.5, v_oq=0.0, omega=314.159, p=1e3, q=-2.5, i_od=1.0, i_oq=0.1)
>>> data = encode(m)
>>> data[:41]
b'{"type":"State","run":"r1","tick":3,"t":0'
>>> msgspec.json.decode(data, type=State) == m
True
>>> schema(State)["title"], schema_name(State)
('State', 'gridswarm.State')
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, TypedDict

import msgspec

from bus import keys
from bus.exceptions import BusError

__all__ = [
    "DELAY_MAX",
    "I_MAX",
    "P_MAX",
    "TYPES",
    "V_MAX",
    "W_MAX",
    "Clock",
    "Consensus",
    "Control",
    "Event",
    "Header",
    "LinkAck",
    "LinkCommand",
    "Log",
    "LogTime",
    "Message",
    "Output",
    "Setpoint",
    "State",
    "Stats",
    "check_type",
    "encode",
    "header",
    "schema",
    "schema_json",
    "schema_name",
    "sender",
    "type_for_key",
    "type_for_kind",
]

DG = Annotated[int, msgspec.Meta(ge=1, description="DG number, 1-based")]
Tick = Annotated[int, msgspec.Meta(ge=0, description="tick index k of the plant clock")]
Seconds = Annotated[float, msgspec.Meta(ge=0.0, description="simulated time [s]")]
CommandId = Annotated[str, msgspec.Meta(max_length=64, description="a live command's id")]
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
DELAY_MAX = 1e6
"""Longest delay a live link command may set (ticks in lockstep, seconds in realtime); a loss
command's value is a probability in [0, 1]. These depend on the action, so the decoder checks
them (:class:`bus.decoder.Decoder`), not the schema."""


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


class State(Message, frozen=True, tag=True, kw_only=True):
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


class Consensus(Message, frozen=True, tag=True, kw_only=True):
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


class Setpoint(Message, frozen=True, tag=True, kw_only=True):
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


class Output(Message, frozen=True, tag=True, kw_only=True, omit_defaults=True):
    """Agent ``dg``'s output of one tick: its set points and its consensus value, one message
    (key :func:`bus.keys.output`; the plant reads the set points, the out-neighbours the
    consensus value, the recorder writes the two as a :class:`Setpoint` and a
    :class:`Consensus` on their own channels: :meth:`setpoint`, :meth:`consensus`).

    One message instead of two per agent and tick: one send and one wake-up fewer for the
    sender, the recorder and the bus (``bench/bus.py``). The consensus value is absent while
    the agent has no measurement yet (its set points are then those in force); it is all
    three of ``e_v``, ``e_w``, ``mp_p`` or none of them (the decoder rejects a part).

    Attributes
    ----------
    dg : int
        DG number of the sender.
    omega_n, v_n : float
        Set points, as in :class:`Setpoint`.
    e_v, e_w, mp_p : float or None
        Consensus value, as in :class:`Consensus`; None (absent) when there is none.

    Examples
    --------
    >>> o = Output(run="r", tick=2, t=0.002, sender="agent/dg1", dg=1, omega_n=314.0,
    ...            v_n=380.0, e_v=0.1, e_w=0.0, mp_p=0.3)
    >>> o.setpoint().v_n, o.consensus().mp_p, o.partial
    (380.0, 0.3, False)
    >>> Output(run="r", tick=2, t=0.002, sender="agent/dg1", dg=1, omega_n=314.0,
    ...        v_n=380.0).consensus() is None
    True
    """

    dg: DG
    omega_n: RadPerS
    v_n: Volts
    e_v: Volts | None = None
    e_w: RadPerS | None = None
    mp_p: RadPerS | None = None

    @property
    def partial(self) -> bool:
        """Whether the consensus value is only partly there (a malformed message)."""
        n = (self.e_v is None) + (self.e_w is None) + (self.mp_p is None)
        return 0 < n < 3

    def setpoint(self) -> Setpoint:
        """The set points, as the :class:`Setpoint` of the same tick and sender."""
        return Setpoint(run=self.run, tick=self.tick, t=self.t, sender=self.sender, dg=self.dg,
                        omega_n=self.omega_n, v_n=self.v_n)  # fmt: skip

    def consensus(self) -> Consensus | None:
        """The consensus value as the :class:`Consensus` of the same tick and sender (None:
        none sent, or only part of one)."""
        if self.e_v is None or self.e_w is None or self.mp_p is None:
            return None
        return Consensus(run=self.run, tick=self.tick, t=self.t, sender=self.sender,
                         dg=self.dg, e_v=self.e_v, e_w=self.e_w, mp_p=self.mp_p)  # fmt: skip


class Clock(Message, frozen=True, tag=True, kw_only=True):
    """The plant's clock (key :func:`bus.keys.clock`).

    Attributes
    ----------
    phase : {"start", "tick", "end"}
        ``"start"`` once before tick 0, ``"tick"`` each lockstep tick, ``"end"`` after the last.
    """

    phase: Literal["start", "tick", "end"] = "tick"


class Event(Message, frozen=True, tag=True, kw_only=True, omit_defaults=True):
    """Something that happened (key :func:`bus.keys.event`); recorded and shown on timelines.

    A field left at its default is not written (an absent ``dg`` reads back as None), so that
    the schema gives every field one JSON type.

    Attributes
    ----------
    kind : str
        Short word, by convention one of ``drops``, ``delays`` (a receiver's count per link and
        10 ms, :class:`bus.link_intake.Summary`), ``delay``, ``cut``, ``restore``, ``loss``,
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


class LinkCommand(Message, frozen=True, tag=True, kw_only=True, omit_defaults=True):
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
    id : str
        The command's id, chosen by its sender (``gridswarm link``) and echoed by every
        :class:`LinkAck`; not written when empty.
    """

    action: Literal["cut", "restore", "loss", "delay"]
    src: LinkEnd
    dst: LinkEnd
    value: float | None = None
    id: CommandId = ""


class LinkAck(Message, frozen=True, tag=True, kw_only=True, omit_defaults=True):
    """A member applied a live link command (key :func:`bus.keys.ack`, its own).

    ``tick`` and ``t`` are the member's tick at which the command took effect: the first
    tick whose messages pass the changed link model. Agent i acknowledges every command on a
    link into DG i (``dst`` i or every DG), also one that matched none of its links.

    Attributes
    ----------
    command : str
        The :attr:`LinkCommand.id` acknowledged.
    action : {"cut", "restore", "loss", "delay"}
        The command's action.
    src, dst : int
        The command's link ends, as in :class:`LinkCommand`.
    links : list of str
        The links it changed here (``"2->3"`` ...); empty when none of them matched.
    """

    command: CommandId
    action: Literal["cut", "restore", "loss", "delay"]
    src: LinkEnd
    dst: LinkEnd
    links: list[str] = []


class Control(Message, frozen=True, tag=True, kw_only=True):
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


class Stats(Message, frozen=True, tag=True, kw_only=True):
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


class Log(Message, frozen=True, tag=True, kw_only=True):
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
    for t in (State, Consensus, Setpoint, Output, Clock, Event, LinkCommand, LinkAck, Control,
              Stats, Log)
}
"""Every message type by name (the ``type`` tag on the wire)."""


def sender(role: str, id: str) -> str:
    """The ``sender`` field of a process: ``"<role>/<id>"`` (checked like key parts).

    >>> sender("agent", "dg3")
    'agent/dg3'
    """
    return f"{keys.check_part(role, 'role')}/{keys.check_part(id, 'id')}"


class Header(TypedDict):
    """The fields every message starts with, as :func:`header` builds them."""

    run: str
    tick: int
    t: float
    sender: str


def header(run: str, tick: int, ts: float, sender: str) -> Header:
    """The header of a message of tick ``tick``: ``run``, ``tick``, ``t = tick * ts``, ``sender``.

    The one place a message's header is made (every process and both engines), so ``t`` is the
    same double everywhere: ``Event(**header(run, k, ts, me), kind=...)``.

    >>> header("r1", 3, 1e-3, sender("plant", "main"))
    {'run': 'r1', 'tick': 3, 't': 0.003, 'sender': 'plant/main'}
    """
    return {"run": run, "tick": tick, "t": tick * ts, "sender": sender}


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
    return type_for_kind(kind)


def type_for_kind(kind: str) -> type[Message] | None:
    """The message type of a key kind (:data:`bus.keys.KINDS`), or None.

    >>> type_for_kind("consensus").__name__, type_for_kind("alive")
    ('Consensus', None)
    """
    return _KIND_TYPES.get(kind)


def schema_name(tp: type[Message]) -> str:
    """Name of a type's schema, e.g. ``"gridswarm.State"`` (for MCAP schema records).

    :class:`Log` is ``"foxglove.Log"``: the name a Foxglove Log panel looks for.

    >>> schema_name(Log)
    'foxglove.Log'
    """
    check_type(tp)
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
    check_type(tp)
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


_ENCODER = msgspec.json.Encoder()
_KIND_TYPES: dict[str, type[Message]] = {
    "state": State,
    "consensus": Consensus,
    "setpoint": Setpoint,
    "output": Output,
    "clock": Clock,
    "event": Event,
    "control/link": LinkCommand,
    "ack": LinkAck,
    "control/start": Control,
    "control/stop": Control,
    "stats": Stats,
    "log": Log,
}


def check_type(tp: object) -> None:
    """Raise BusError unless ``tp`` is one of the message types (:data:`TYPES`)."""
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
