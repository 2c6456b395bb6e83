"""The events of a run, read from its recorded messages, and how each is said in one line.

:func:`run_events` lists what happened during a run, in time order, the islanding first: the
scenario's events as the plant applied them, the receivers' cut windows and the live link
commands (:func:`live_commands`, with who confirmed each). :func:`divergence` and
:func:`deadlines` read the plant's ``diverged`` and ``deadlines`` records; :func:`event_text`,
:func:`event_label` and :func:`diverged_line` say an event in a line; :func:`exit_code` is a
command's exit code for the run it reports. The report (:func:`gridswarm.experiment.metrics.
build_report`) analyses each event; everything here is pure, on message records.
"""

from __future__ import annotations

import logging
import re
from collections import defaultdict
from collections.abc import Iterable

from bus import messages as bm
from bus.keys import ANY, PLANT, Member

__all__ = [
    "EVENT_KINDS",
    "deadlines",
    "diverged_line",
    "divergence",
    "event_label",
    "event_text",
    "exit_code",
    "live_commands",
    "run_events",
]

log = logging.getLogger(__name__)

_PLANT = str(Member("plant", "main"))


def event_text(ev: bm.Event) -> str:
    """One line saying what an event was: its kind, link or DG, value and text.

    >>> event_text(bm.Event(run="r", tick=0, t=0.0, sender="plant/main", kind="cut",
    ...                     link="2->3", text="link 2->3 cut"))
    'cut 2->3: link 2->3 cut'
    """
    where = ev.link or (f"DG{ev.dg}" if ev.dg is not None else "")
    parts = [ev.kind]
    if where:
        parts.append(where)
    text = " ".join(parts)
    if ev.value is not None:
        text += f" ({ev.value:g})"
    if ev.text:
        text += f": {ev.text}"
    return text


def event_label(ev: dict) -> str:
    """What a report's event was, in a few words: its kind and its link or DG; a load event
    says which (``load_on`` or ``load_off``) and where, from its text.

    >>> event_label({"kind": "load", "text": "load_off at bus 3 (p=12000)"})
    'load_off bus 3'
    >>> event_label({"kind": "cut", "link": "2->3"}), event_label({"kind": "trip", "dg": 5})
    ('cut 2->3', 'trip DG5')
    """
    if ev["kind"] == "load" and (m := re.match(r"(load_\w+) at bus (\d+)", ev.get("text", ""))):
        return f"{m[1]} bus {m[2]}"
    what = ev.get("link") or (f"DG{ev['dg']}" if ev.get("dg") is not None else "")
    return " ".join(filter(None, (ev["kind"], what)))


def divergence(records: Iterable[bm.Event]) -> dict | None:
    """``{"t", "dg", "quantity", "value"}`` of the plant's Event ``diverged``, or None.

    >>> from plant.events import diverged
    >>> from plant.envelope import Divergence
    >>> ev = diverged(Divergence(2.22, 3, "v_od", 10412.0),
    ...               {"run": "r", "tick": 4440, "t": 2.22, "sender": _PLANT})
    >>> divergence([ev])
    {'t': 2.22, 'dg': 'DG3', 'quantity': 'v_od', 'value': 10412.0}
    >>> divergence([]) is None
    True
    """
    from plant.events import divergence_record

    for ev in records:
        if ev.kind == "diverged" and ev.sender == _PLANT:
            return divergence_record(ev)
    return None


def diverged_line(record: dict) -> str:
    """The one line ``simulate`` and ``run`` print on stderr for a report's ``diverged``.

    >>> diverged_line({"t": 2.22, "dg": "DG3", "quantity": "v_od", "value": 10412.0})
    'diverged at t = 2.22 s: DG3 v_od 10.4 kV'
    >>> diverged_line({"t": 0.035, "dg": "DG4", "quantity": "omega", "value": 639.7})
    'diverged at t = 0.035 s: DG4 omega 639.7 rad/s'
    """
    from plant.envelope import Divergence

    dg = str(record.get("dg") or "DG0")[2:]
    value = record.get("value")
    return Divergence(float(record["t"]), int(dg) if dg.isdigit() else 0,
                      str(record.get("quantity")), value).line


def exit_code(report: dict) -> int:
    """A command's exit code for the run it reports: 3 if it diverged, else 0."""
    from plant.exceptions import DivergedError

    return DivergedError.exit_code if report.get("diverged") else 0


def deadlines(records: Iterable[bm.Event]) -> dict | None:
    """A realtime run's deadlines, from the plant's Event ``deadlines``; None if there is none.

    ``{"missed": int, "total": int, "missed_pct": float, "late_p50_ms": float,
    "late_p99_ms": float}``: the set points that missed their tick of the ones due, and the
    lateness of the plant's tick starts. A record that does not read as that is left out.

    >>> ev = bm.Event(run="r", tick=9, t=0.9, sender="plant/main", kind="deadlines", value=2.0,
    ...               text='{"missed": 1, "total": 50, "missed_pct": 2.0, "late_p50_ms": 0.01, '
    ...                    '"late_p99_ms": 0.2}')
    >>> deadlines([ev])["missed_pct"], deadlines([]) is None
    (2.0, True)
    """
    import json

    for ev in records:
        if ev.kind != "deadlines" or ev.sender != _PLANT:
            continue
        try:
            doc = json.loads(ev.text)
            out: dict[str, float | int] = {"missed": int(doc["missed"]),
                                           "total": int(doc["total"])}
            for name in ("missed_pct", "late_p50_ms", "late_p99_ms"):
                out[name] = float(doc[name])
        except (ValueError, TypeError, KeyError) as exc:
            log.warning("a deadlines record that does not read: %s", exc)
            continue
        return out
    return None


EVENT_KINDS = ("load", "trip", "cut", "restore", "loss", "delay")
"""Event kinds that are events of the run (the rest are summaries, timing and bookkeeping)."""


def run_events(records: Iterable[bm.Event], commands: Iterable[bm.LinkCommand] = (),
               acks: Iterable[bm.LinkAck] = ()) -> list[dict]:  # fmt: skip
    """The events of a run, in time order, the islanding at t = 0 first.

    The scenario's events as the plant applied them (``load``, ``trip``, ``cut``,
    ``restore``), a receiver's ``[[link]]`` cut windows and live link commands (``cut``,
    ``restore``, ``loss``, ``delay``), each once; per-link summaries of drops and delays and
    the agents' own notes are not events. Each is ``{"t", "tick", "kind", ...}`` with the
    record's ``dg``, ``link``, ``value`` and ``text`` where it has them.

    A live command (``gridswarm link``) is one event, sent or applied (:func:`live_commands`):
    at the first tick a member applied it, else at the tick it was sent; the agents' own
    Events of the links it changed are not counted again.

    >>> ev = bm.Event(run="r", tick=4, t=0.4, sender="plant/main", kind="trip", dg=5,
    ...               text="DG5 tripped")
    >>> [(e["kind"], e["tick"]) for e in run_events([ev, ev])]
    [('islanding', 0), ('trip', 4)]
    """
    acks = list(acks)
    out = [{"t": 0.0, "tick": 0, "kind": "islanding",
            "text": "islanded; secondary control starts"}]  # fmt: skip
    applied = {(a.sender, a.tick, a.action) for a in acks}  # told by the command's event
    seen = set()
    for ev in sorted(records, key=lambda e: e.t):
        if ev.kind not in EVENT_KINDS or (ev.kind == "trip" and ev.sender != _PLANT):
            continue
        if ev.kind in ("loss", "delay") and "live" not in ev.text:
            continue  # a recording of before the summaries: one event per delayed message
        if "live" in ev.text and (ev.sender, ev.tick, ev.kind) in applied:
            continue
        key = (ev.tick, ev.kind, ev.dg, ev.link)
        if key in seen:
            continue
        seen.add(key)
        entry = {"t": float(ev.t), "tick": int(ev.tick), "kind": ev.kind}
        for name in ("dg", "link", "value"):
            if getattr(ev, name) is not None:
                entry[name] = getattr(ev, name)
        entry["text"] = ev.text
        out.append(entry)
    out.extend(live_commands(commands, acks))
    return sorted(out, key=lambda e: e["t"])  # stable: the islanding stays first


def live_commands(commands: Iterable[bm.LinkCommand], acks: Iterable[bm.LinkAck]
                  ) -> list[dict]:  # fmt: skip
    """One event per live link command of a run, confirmed or not, in the order sent.

    Each is ``{"t", "tick", "kind", "link", "value", "text"}`` like every event (``tick``:
    the first tick a member applied it at, else the tick it was sent at), and ``command``
    (its id), ``sender``, ``sent_tick``, ``confirmed`` (``{member: tick}``: who applied it,
    at which tick; empty if nobody did) and ``links`` (the links it changed). A command
    recorded without an id (an older ``gridswarm link``) is left to the agents' Events.

    >>> cmd = bm.LinkCommand(run="r", tick=7, t=0.7, sender="link/cli", action="cut", src=2,
    ...                      dst=3, id="c1")
    >>> ack = bm.LinkAck(run="r", tick=9, t=0.9, sender="agent/dg3", command="c1",
    ...                  action="cut", src=2, dst=3, links=["2->3"])
    >>> [(e["tick"], e["confirmed"]) for e in live_commands([cmd], [ack])]
    [(9, {'agent/dg3': 9})]
    >>> live_commands([cmd], [])[0]["text"]
    'live cut 2->3 from link/cli at tick 7: confirmed by no member'
    """
    by_id: dict[str, list[bm.LinkAck]] = defaultdict(list)
    for ack in acks:
        by_id[ack.command].append(ack)
    out, seen = [], set()
    for cmd in commands:
        if not cmd.id or cmd.id in seen:
            continue
        seen.add(cmd.id)
        out.append(_command_event(cmd, by_id.get(cmd.id, [])))
    for ident, group in by_id.items():  # applied, but the command itself is not recorded
        if ident and ident not in seen:
            first = min(group, key=lambda a: a.tick)
            cmd = bm.LinkCommand(run=first.run, tick=first.tick, t=first.t, sender="?",
                                 action=first.action, src=first.src, dst=first.dst, id=ident)
            out.append(_command_event(cmd, group))
    return out


def _command_event(cmd: bm.LinkCommand, acks: list[bm.LinkAck]) -> dict:
    acks = sorted(acks, key=lambda a: (a.tick, a.sender))
    confirmed = {a.sender: int(a.tick) for a in acks}
    link = f"{_end(cmd.src)}->{_end(cmd.dst)}"
    entry: dict = {"t": float(acks[0].t if acks else cmd.t),
                   "tick": int(acks[0].tick if acks else cmd.tick), "kind": cmd.action,
                   "link": link}  # fmt: skip
    if cmd.value is not None:
        entry["value"] = cmd.value
    who = ", ".join(f"{m} at tick {k}" for m, k in confirmed.items()) or "no member"
    entry["text"] = (f"live {cmd.action} {link} from {cmd.sender} at tick {cmd.tick}: "
                     f"confirmed by {who}")
    entry.update(command=cmd.id, sender=cmd.sender, sent_tick=int(cmd.tick),
                 confirmed=confirmed, links=sorted({name for a in acks for name in a.links}))
    return entry


def _end(node: int) -> str:
    """A command's link end as text: ``*`` for every DG, ``plant`` or the DG number."""
    return "*" if node == ANY else "plant" if node == PLANT else str(node)
