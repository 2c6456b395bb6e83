"""Zenoh key expressions of a run: one prefix per run, so runs never cross.

Layout (``<run>`` is a run id, ``<i>`` a 1-based DG number)::

    gs/<run>/plant/dg<i>/state        State      plant  -> agent i, recorder
    gs/<run>/plant/clock              Clock      plant  -> everyone (tick / end)
    gs/<run>/agent/dg<i>/consensus    Consensus  agent i -> its out-neighbours
    gs/<run>/agent/dg<i>/setpoint     Setpoint   agent i -> plant (recorded from its Output)
    gs/<run>/agent/dg<i>/output       Output     agent i -> plant, its out-neighbours, recorder
    gs/<run>/event/<role>/<id>        Event      each member's own -> recorder, launcher
    gs/<run>/control/config           queryable served by the launcher (parameters of the run)
    gs/<run>/control/start|stop       Control    launcher -> everyone
    gs/<run>/control/link             LinkCommand  live fault commands
    gs/<run>/ack/<role>/<id>          LinkAck    a member applied a live command -> link CLI
    gs/<run>/stats/<role>/<id>        Stats      final counters of each process
    gs/<run>/log/<role>/<id>          Log        each process's log records (foxglove.Log)
    gs/<run>/alive/<role>/<id>        liveliness token of each process
    gs/<run>/recorded/<role>/<id>     liveliness token: the recorder has that process's Stats

Roles are short words (``agent``, ``plant``, ``recorder``, ``launcher``, ...); an agent's id is
``dg<i>`` (see :func:`agent_id`). Every part is checked against a safe charset, so no part can
contain a key-expression wildcard or separator.

Examples
--------
>>> state("r1", 3)
'gs/r1/plant/dg3/state'
>>> parse("gs/r1/agent/dg2/consensus")
Key(run='r1', kind='consensus', dg=2)
>>> parse(alive("r1", "agent", agent_id(4)))
Key(run='r1', kind='alive', dg=4)
>>> member(stats("r1", "plant", "main"))
Member(role='plant', id='main')
>>> str(Link.parse("2-3")), str(Link(4, PLANT)), Member.parse("agent/dg3").dg
('2->3', '4->plant', 3)
"""

from __future__ import annotations

import re
from typing import NamedTuple

from bus.exceptions import BusError

__all__ = [
    "ANY",
    "CONTROL_NAMES",
    "KINDS",
    "LAUNCHER",
    "PLANT",
    "PLANT_MEMBER",
    "PREFIX",
    "Key",
    "Link",
    "Member",
    "ack",
    "ack_all",
    "agent_id",
    "alive",
    "alive_all",
    "all",
    "check_part",
    "check_run",
    "clock",
    "config",
    "consensus",
    "consensus_all",
    "control",
    "control_all",
    "event",
    "event_all",
    "link",
    "log",
    "log_all",
    "logs",
    "member",
    "output",
    "output_all",
    "owner",
    "parse",
    "recorded",
    "recorded_all",
    "setpoint",
    "setpoint_all",
    "start",
    "state",
    "state_all",
    "stats",
    "stats_all",
    "stop",
    "topic",
    "topic_key",
]

PREFIX = "gs"
"""First chunk of every key of ours."""

CONTROL_NAMES = ("config", "start", "stop", "link")
"""Names under ``gs/<run>/control/``."""

KINDS = (
    "state",
    "clock",
    "consensus",
    "setpoint",
    "output",
    "event",
    "control/config",
    "control/start",
    "control/stop",
    "control/link",
    "stats",
    "log",
    "alive",
    "ack",
)
"""Every ``kind`` that :func:`parse` returns."""


PLANT = 0
"""The plant's end of a link: ``Link(PLANT, i)`` is DG i's measurement, ``Link(i, PLANT)`` its
set point."""


ANY = -1
"""A link command's end that stands for every DG (``gridswarm link --cut '*-*'``)."""


class Link(NamedTuple):
    """A directed link: ``src`` sends to ``dst``; DGs from 1, :data:`PLANT` (0) is the plant.

    Its text form, in events, counters and commands, is ``"2->3"``, ``"plant->3"`` or
    ``"3->plant"``; :meth:`parse` also takes ``"2-3"``.

    >>> Link(2, 3).name, Link(PLANT, 1).name
    ('2->3', 'plant->1')
    >>> Link.parse("plant->1"), Link.parse("5->plant")
    (Link(src=0, dst=1), Link(src=5, dst=0))
    >>> Link.parse("2->x")
    Traceback (most recent call last):
    ...
    bus.exceptions.BusError: link '2->x': expected FROM-TO with DG numbers, e.g. 2-3
    """

    src: int
    dst: int

    @property
    def name(self) -> str:
        """The text form, ``"2->3"``."""
        return f"{_end(self.src)}->{_end(self.dst)}"

    def __str__(self) -> str:
        return self.name

    @classmethod
    def parse(cls, text: str) -> Link:
        """Parse ``"2->3"``, ``"2-3"``, ``"plant->3"`` or ``"3->plant"``; BusError if not a link."""
        parts = str(text).replace("->", "-").split("-")
        try:
            if len(parts) != 2:
                raise ValueError
            src, dst = (_end_of(p) for p in parts)
            if src == dst or (src == PLANT and dst == PLANT):
                raise ValueError
        except ValueError:
            raise BusError(f"link {text!r}: expected FROM-TO with DG numbers, e.g. 2-3") from None
        return cls(src, dst)


class Member(NamedTuple):
    """A process of a run: its ``role`` (``agent``, ``plant``, ``recorder``, ...) and ``id``.

    Its text form ``"<role>/<id>"`` is a message's ``sender`` and a member's credentials name; an
    agent's id is ``dg<i>`` (:func:`agent_id`).

    >>> Member.agent(3), str(Member("plant", "main"))
    (Member(role='agent', id='dg3'), 'plant/main')
    >>> Member.parse("agent/dg12").dg, Member.parse("plant/main").dg
    (12, None)
    """

    role: str
    id: str

    @classmethod
    def agent(cls, dg: int) -> Member:
        """DG ``dg``'s agent."""
        return cls("agent", agent_id(dg))

    @classmethod
    def parse(cls, text: str) -> Member:
        """Parse ``"<role>/<id>"``; BusError if either part is not a safe key chunk."""
        role, sep, ident = str(text).partition("/")
        if not sep:
            raise BusError(f"member {text[:80]!r}: expected ROLE/ID, e.g. agent/dg3")
        return cls(check_part(role, "role"), check_part(ident, "id"))

    @property
    def dg(self) -> int | None:
        """The DG number of an agent (``agent/dg3`` -> 3); None for any other member."""
        return _dg_of(self.id) if self.role == "agent" else None

    def __str__(self) -> str:
        return f"{self.role}/{self.id}"


PLANT_MEMBER = Member("plant", "main")
"""The plant process: the sender of every state and clock message."""

LAUNCHER = Member("launcher", "main")
"""The launcher: the sender of the run's start and stop commands."""


class Key(NamedTuple):
    """A parsed key: the run, its kind (one of :data:`KINDS`) and the DG it is about, if any."""

    run: str
    kind: str
    dg: int | None


def check_run(run: str) -> str:
    """Return ``run`` if it is a valid run id, else raise :class:`~bus.exceptions.BusError`.

    A run id is 1-64 characters of ``A-Z a-z 0-9 _ . -``, starting with a letter or digit.

    >>> check_run("ring5-2024.01")
    'ring5-2024.01'
    >>> check_run("a/b")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    bus.exceptions.BusError: run id 'a/b': use 1-64 characters of A-Z a-z 0-9 _ . - ...
    """
    return check_part(run, "run id")


def check_part(value: str, what: str = "key part") -> str:
    """Return ``value`` if it is safe as one key chunk (same rule as :func:`check_run`)."""
    if not isinstance(value, str) or not _SAFE.fullmatch(value):
        raise BusError(
            f"{what} {value!r}: use 1-64 characters of A-Z a-z 0-9 _ . - (first a letter or digit)"
        )
    return value


def agent_id(dg: int) -> str:
    """The id of DG ``dg``'s agent in liveliness and stats keys: ``dg<i>``.

    >>> agent_id(3)
    'dg3'
    """
    return f"dg{_check_dg(dg)}"


def state(run: str, dg: int) -> str:
    """Key of DG ``dg``'s measured state, published by the plant every tick."""
    return f"{_run(run)}/plant/dg{_check_dg(dg)}/state"


def state_all(run: str) -> str:
    """Key expression matching every DG's state."""
    return f"{_run(run)}/plant/*/state"


def clock(run: str) -> str:
    """Key of the plant's clock messages (one per tick in lockstep, and the end of the run)."""
    return f"{_run(run)}/plant/clock"


def consensus(run: str, dg: int) -> str:
    """Key of agent ``dg``'s consensus message (what its out-neighbours read)."""
    return f"{_run(run)}/agent/dg{_check_dg(dg)}/consensus"


def consensus_all(run: str) -> str:
    """Key expression matching every agent's consensus message."""
    return f"{_run(run)}/agent/*/consensus"


def setpoint(run: str, dg: int) -> str:
    """Key of agent ``dg``'s setpoint for the plant (omega_n, V_n)."""
    return f"{_run(run)}/agent/dg{_check_dg(dg)}/setpoint"


def output(run: str, dg: int) -> str:
    """Key of agent ``dg``'s :class:`~bus.messages.Output` (set points and consensus value).

    >>> output("r1", 2)
    'gs/r1/agent/dg2/output'
    """
    return f"{_run(run)}/agent/dg{_check_dg(dg)}/output"


def output_all(run: str) -> str:
    """Key expression matching every agent's Output."""
    return f"{_run(run)}/agent/*/output"


def setpoint_all(run: str) -> str:
    """Key expression matching every agent's setpoint."""
    return f"{_run(run)}/agent/*/setpoint"


def event(run: str, role: str, id: str) -> str:
    """Key of the events (drops, delays, cuts, trips, missed deadlines ...) of ``role``/``id``.

    Each member writes its own key, so on a secured run the router's access list pins every
    event to its sender, and on any run the decoder checks the ``sender`` against the key.

    >>> event("r1", "agent", "dg3")
    'gs/r1/event/agent/dg3'
    """
    return _member_key(run, "event", role, id)


def event_all(run: str) -> str:
    """Key expression matching every member's events."""
    return f"{_run(run)}/event/**"


def control(run: str, name: str) -> str:
    """Key ``gs/<run>/control/<name>``, ``name`` one of :data:`CONTROL_NAMES`."""
    if name not in CONTROL_NAMES:
        raise BusError(f"control name {name!r}: expected one of {', '.join(CONTROL_NAMES)}")
    return f"{_run(run)}/control/{name}"


def config(run: str) -> str:
    """Key of the launcher's queryable that serves the run's parameters."""
    return control(run, "config")


def start(run: str) -> str:
    """Key of the start command."""
    return control(run, "start")


def stop(run: str) -> str:
    """Key of the stop command."""
    return control(run, "stop")


def link(run: str) -> str:
    """Key of live link commands (cut / restore / loss / delay)."""
    return control(run, "link")


def ack(run: str, role: str, id: str) -> str:
    """Key of ``role``/``id``'s acknowledgements of the live link commands it applied.

    Each member writes its own key (the router's access list pins it to its sender).

    >>> ack("r1", "agent", "dg3")
    'gs/r1/ack/agent/dg3'
    """
    return _member_key(run, "ack", role, id)


def ack_all(run: str) -> str:
    """Key expression matching every member's acknowledgements."""
    return f"{_run(run)}/ack/*/*"


def control_all(run: str) -> str:
    """Key expression matching every control key."""
    return f"{_run(run)}/control/**"


def stats(run: str, role: str, id: str) -> str:
    """Key of the final counters that process ``role``/``id`` publishes at its end."""
    return _member_key(run, "stats", role, id)


def stats_all(run: str) -> str:
    """Key expression matching every process's final counters."""
    return f"{_run(run)}/stats/**"


def log(run: str, role: str, id: str) -> str:
    """Key of the log records that process ``role``/``id`` publishes.

    >>> log("r1", "agent", "dg3")
    'gs/r1/log/agent/dg3'
    """
    return _member_key(run, "log", role, id)


def log_all(run: str, role: str | None = None) -> str:
    """Key expression matching every process's log records (of one role if given).

    >>> log_all("r1", "recorder")
    'gs/r1/log/recorder/*'
    """
    if role is None:
        return f"{_run(run)}/log/**"
    return f"{_run(run)}/log/{check_part(role, 'role')}/*"


def logs(run: str, n_dg: int) -> list[str]:
    """The log keys whose records reach a recording of a run with ``n_dg`` agents.

    The launcher's, the plant's and every agent's; the recorder's own records stay out of its
    recording (:mod:`bus.buslog`).

    >>> logs("r1", 2)[1:]
    ['gs/r1/log/plant/main', 'gs/r1/log/agent/dg1', 'gs/r1/log/agent/dg2']
    """
    members = [LAUNCHER, PLANT_MEMBER, *(Member.agent(i) for i in range(1, n_dg + 1))]
    return [log(run, m.role, m.id) for m in members]


def alive(run: str, role: str, id: str) -> str:
    """Liveliness token key of process ``role``/``id`` (agents: ``id = agent_id(dg)``)."""
    return _member_key(run, "alive", role, id)


def alive_all(run: str, role: str | None = None) -> str:
    """Key expression matching the liveliness tokens of a run (of one role if given)."""
    if role is None:
        return f"{_run(run)}/alive/**"
    return f"{_run(run)}/alive/{check_part(role, 'role')}/*"


def recorded(run: str, role: str, id: str) -> str:
    """Liveliness token the recorder declares once it has written the final Stats of
    ``role``/``id`` (the process waits for it before it closes its session).

    >>> recorded("r1", "plant", "main")
    'gs/r1/recorded/plant/main'
    """
    return _member_key(run, "recorded", role, id)


def recorded_all(run: str) -> str:
    """Key expression matching every :func:`recorded` token of a run."""
    return f"{_run(run)}/recorded/**"


def _member_key(run: str, kind: str, role: str, id: str) -> str:
    """``gs/<run>/<kind>/<role>/<id>``: a key that belongs to one member of the run."""
    return f"{_run(run)}/{kind}/{check_part(role, 'role')}/{check_part(id, 'id')}"


def all(run: str) -> str:
    """Key expression matching everything of a run: ``gs/<run>/**`` (the recorder's)."""
    return f"{_run(run)}/**"


def parse(key: str) -> Key:
    """Parse one of our keys into ``Key(run, kind, dg)``; raise BusError if it is not ours.

    ``dg`` is the DG number for state, consensus and setpoint keys, and for the ``alive`` and
    ``stats`` keys of an agent (``.../agent/dg<i>``); otherwise None.

    >>> parse("gs/r/plant/clock")
    Key(run='r', kind='clock', dg=None)
    >>> parse("gs/r/control/link")
    Key(run='r', kind='control/link', dg=None)
    >>> parse("gs/r/elsewhere")
    Traceback (most recent call last):
    ...
    bus.exceptions.BusError: key 'gs/r/elsewhere': not a gridswarm key
    """
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != PREFIX or not _SAFE.fullmatch(parts[1]):
        raise BusError(f"key {key!r}: not a gridswarm key")
    run, rest = parts[1], parts[2:]
    found = _parse_rest(rest)
    if found is None:
        raise BusError(f"key {key!r}: not a gridswarm key")
    return Key(run, *found)


def topic(key: str) -> str:
    """The recording topic of a key: the key without its ``gs/<run>/`` prefix.

    Recordings name channels this way so that two runs have the same topics (a viewer layout
    saved for one shows the next); the run id is in the recording's metadata. A key that is not
    ours is kept whole.

    >>> topic("gs/r1/plant/dg1/state"), topic("elsewhere/x")
    ('plant/dg1/state', 'elsewhere/x')
    """
    parts = str(key).split("/", 2)
    if len(parts) == 3 and parts[0] == PREFIX and _SAFE.fullmatch(parts[1]):
        return parts[2]
    return str(key)


def topic_key(run: str, topic: str) -> str:
    """The key of run ``run`` that a recording topic stands for (inverse of :func:`topic`).

    A topic that already is a whole key of ours (a recording made before topics lost the run
    id) is kept.

    >>> topic_key("r2", "agent/dg2/consensus"), topic_key("r2", "gs/r1/event")
    ('gs/r2/agent/dg2/consensus', 'gs/r1/event')
    """
    if str(topic).startswith(f"{PREFIX}/"):
        return str(topic)
    return f"{_run(run)}/{topic}"


def member(key: str) -> Member:
    """The member (role and id) of a ``stats``, ``log``, ``alive``, ``ack`` or ``event`` key.

    >>> member("gs/r/alive/agent/dg2"), member("gs/r/event/plant/main")
    (Member(role='agent', id='dg2'), Member(role='plant', id='main'))
    """
    kind = parse(key).kind
    parts = key.split("/")
    if kind not in _MEMBER_KINDS:
        raise BusError(f"key {key!r}: a {kind} key has no role/id")
    return Member(parts[3], parts[4])


def owner(key: str) -> Member | None:
    """The one member whose messages ``key`` carries, or None where any member may write.

    States and the clock are the plant's, an agent's consensus and set points its own, a
    ``stats``, ``log``, ``alive``, ``ack`` or ``event`` key names its member, start, stop and
    config are the launcher's; ``control/link`` (an operator's) has no single owner. A
    message whose ``sender`` is not its key's owner is a forgery; a key that is not ours
    raises BusError.

    >>> owner("gs/r/agent/dg2/setpoint"), owner("gs/r/plant/dg1/state")
    (Member(role='agent', id='dg2'), Member(role='plant', id='main'))
    >>> owner("gs/r/control/stop"), owner("gs/r/event/agent/dg1")
    (Member(role='launcher', id='main'), Member(role='agent', id='dg1'))
    >>> owner("gs/r/control/link") is None  # an operator's
    True
    """
    parsed = parse(key)
    kind = parsed.kind
    if kind in ("state", "clock"):
        return PLANT_MEMBER
    if kind in ("consensus", "setpoint", "output"):
        return Member.agent(parsed.dg)  # type: ignore[arg-type]
    if kind in _MEMBER_KINDS:
        return member(key)
    if kind in ("control/start", "control/stop", "control/config"):
        return LAUNCHER
    return None


_SAFE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}")
_DG = re.compile(r"dg([1-9][0-9]{0,5})")
_SIMPLE = {("plant", "clock"): "clock"}
_MEMBER_KINDS = ("stats", "log", "alive", "event", "ack")
_PER_DG = {"plant": ("state",), "agent": ("consensus", "setpoint", "output")}


def _run(run: str) -> str:
    return f"{PREFIX}/{check_run(run)}"


def _end(node: int) -> str:
    return "plant" if node == PLANT else str(_check_dg(node))


def _end_of(part: str) -> int:
    part = part.strip()
    if part == "plant":
        return PLANT
    if not part.isdigit() or not 1 <= int(part) <= 999_999:
        raise ValueError(part)
    return int(part)


def _check_dg(dg: int) -> int:
    if isinstance(dg, bool) or not isinstance(dg, int) or not 1 <= dg <= 999_999:
        raise BusError(f"DG number {dg!r}: expected an integer from 1")
    return dg


def _dg_of(part: str) -> int | None:
    m = _DG.fullmatch(part)
    return int(m.group(1)) if m else None


def _parse_rest(rest: list[str]) -> tuple[str, int | None] | None:
    simple = _SIMPLE.get((rest[0], rest[1])) if len(rest) == 2 else None
    if simple is not None:
        return simple, None
    if len(rest) == 2 and rest[0] == "control" and rest[1] in CONTROL_NAMES:
        return f"control/{rest[1]}", None
    if len(rest) == 3 and rest[0] in _PER_DG and rest[2] in _PER_DG[rest[0]]:
        dg = _dg_of(rest[1])
        return (rest[2], dg) if dg is not None else None
    if len(rest) == 3 and rest[0] in _MEMBER_KINDS:
        if not (_SAFE.fullmatch(rest[1]) and _SAFE.fullmatch(rest[2])):
            return None
        if rest[0] == "event":
            return "event", None  # an Event's own dg is the DG it is about, not its sender
        return rest[0], _dg_of(rest[2]) if rest[1] == "agent" else None
    return None
