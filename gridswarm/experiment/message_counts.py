"""The report's ``messages``: per-link message counters, from the Stats every process publishes.

Each process publishes one :class:`bus.messages.Stats` at its end (what it sent per kind, and
per link what it received, dropped, delayed, took in late, and rejected). :func:`message_table`
adds them up per link; the launcher calls it on the Stats it collected, ``gridswarm report`` on
the Stats in a recording (:func:`gridswarm.recording.readback.recorded_stats`), so both write the
same table.
"""

from __future__ import annotations

from collections import Counter, defaultdict

from bus import keys
from bus import messages as bm
from bus.exceptions import BusError

__all__ = ["message_table"]


def message_table(stats: list[bm.Stats], launcher_sent: int = 0, n_dg: int | None = None
                  ) -> dict:  # fmt: skip
    """The report's ``messages``: per-link counters from the processes' Stats.

    Links: ``"j->i"`` (consensus j -> i), ``"plant->i"`` (DG i's state), ``"i->plant"`` (DG i's
    set point). Per link: ``sent`` (by the sender; the plant's states are split evenly over
    ``n_dg`` DGs, which is exact: it publishes every DG's state every tick, tripped or not),
    ``received`` (taken in by the receiver),
    ``delivered`` (received and not dropped), ``dropped``, ``delayed``, ``late``. Also
    ``sent`` per message kind, ``sent_total`` (every message published, the launcher's control
    messages included: it equals the number of messages in the MCAP), ``rejected`` per key owner
    (and per link, in each link's row, where the sender is a DG or the plant) and ``missed``
    deadlines per process.

    Examples
    --------
    >>> a = bm.Stats(run="r", tick=9, t=0.009, sender="agent/dg2", role="agent", id="dg2",
    ...              sent={"consensus": 10, "setpoint": 10, "stats": 1},
    ...              received={"1->2": 10, "plant->2": 10}, dropped={"1->2": 3})
    >>> table = message_table([a], launcher_sent=2)
    >>> table["links"]["1->2"]["delivered"], table["sent_total"]
    (7, 23)
    """
    links: dict[str, Counter[str]] = defaultdict(Counter)
    kinds: Counter[str] = Counter()
    rejected: Counter[str] = Counter()
    missed: dict[str, int] = {}
    out_edges = _out_edges(stats)
    for st in stats:
        who = keys.Member(st.role, st.id)
        kinds.update(st.sent)
        rejected.update(st.rejected)
        missed[str(who)] = st.missed
        here = _end(who)
        for sender, n in st.rejected.items():
            src = _end_of(sender)
            if src is not None and here is not None:
                links[keys.Link(src, here).name]["rejected"] += n
        for name in ("received", "dropped", "delayed", "late"):
            for link, n in getattr(st, name).items():
                if "->" in link:
                    links[link][name] += n
        dg = who.dg
        if dg is not None:
            for dst in out_edges.get(dg, ()):
                links[keys.Link(dg, dst).name]["sent"] += st.sent.get("consensus", 0)
            links[keys.Link(dg, keys.PLANT).name]["sent"] += st.sent.get("setpoint", 0)
    plant = next((s for s in stats if s.role == "plant"), None)
    if plant is not None and n_dg:
        for dg in range(1, n_dg + 1):
            links[keys.Link(keys.PLANT, dg).name]["sent"] += plant.sent.get("state", 0) // n_dg
    table = {}
    for link, c in sorted(links.items()):
        row = {k: int(c.get(k, 0))
               for k in ("sent", "received", "dropped", "delayed", "late", "rejected")}
        row["delivered"] = row["received"] - row["dropped"]
        table[link] = row
    return {
        "links": table,
        "sent": dict(sorted(kinds.items())),
        "sent_total": int(sum(kinds.values()) + launcher_sent),
        "rejected": dict(sorted(rejected.items())),
        "missed": dict(sorted(missed.items())),
    }


def _end(who: keys.Member) -> int | None:
    """A member's end of a link: its DG number, :data:`bus.keys.PLANT`, or None."""
    if who.role == "plant":
        return keys.PLANT
    return who.dg


def _end_of(sender: str) -> int | None:
    try:
        return _end(keys.Member.parse(sender))
    except BusError:
        return None


def _out_edges(stats: list[bm.Stats]) -> dict[int, list[int]]:
    """Who receives each DG's consensus, from the receivers' counters."""
    out: dict[int, set[int]] = defaultdict(set)
    for st in stats:
        dst = keys.Member(st.role, st.id).dg
        if dst is None:
            continue
        for link in st.received:
            try:
                src, _ = keys.Link.parse(link)
            except BusError:
                continue
            if src != keys.PLANT:
                out[src].add(dst)
    return {k: sorted(v) for k, v in out.items()}
