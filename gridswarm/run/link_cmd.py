"""``gridswarm link RUN``: cut, restore or impair a link of a run that is going on.

Examples::

    gridswarm link ring5_pin3-20250101-120000-s0 --cut 2-3
    gridswarm link recordings/ring5_pin3-20250101-120000-s0 --loss 2-3=0.3 --delay plant-1=0.002
    gridswarm link --dir runs/mine --restore 2-3

The run is named by its id, by its folder, or by ``--dir`` alone: the folder's ``router.json``
(written by ``gridswarm run`` while the run goes on) holds the run id and the router's address;
``--connect`` gives the address instead (another machine; then the run id is needed).

Each option publishes one :class:`bus.messages.LinkCommand` on ``gs/<run>/control/link``, with
an id of its own and the plant's tick when it was sent. Every member it concerns (agent i for a
link into DG i; every agent for ``*-*``) applies it to the messages it takes in from its next
tick on, records an Event per link it changed, and acknowledges it with a
:class:`bus.messages.LinkAck` (``gs/<run>/ack/agent/dg<i>``: which link, at which tick). The
command prints one line per acknowledgement and exits 1, naming them, when a member did not
confirm within :data:`CONFIRM_S` seconds (it does not exist, it has ended, the run is over).
The recorder keeps the command and the acknowledgements, and the report lists each command as
an event (:func:`gridswarm.experiment.events.live_commands`).

A link is ``FROM-TO`` with DG numbers, ``plant-TO`` for the measurement path, or ``*-*`` for
every DG link.
"""

from __future__ import annotations

import contextlib
import json
import logging
import secrets
import sys
import threading
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from bus import keys
from bus import messages as msg
from bus.decoder import Decoder
from bus.exceptions import BusError, BusTimeout
from gridswarm.exceptions import UsageError

__all__ = ["CONFIRM_S", "Command", "Outcome", "main", "parse_command", "register", "resolve",
           "router_of"]  # fmt: skip

CONFIRM_S = 2.0
"""How long a member has to confirm a command (and to be seen alive before it is sent) [s]."""

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Command:
    """One live command: ``action`` on link ``src -> dst`` (0 = plant, -1 = every DG)."""

    action: str
    src: int
    dst: int
    value: float | None = None


def parse_command(action: str, text: str) -> Command:
    """Parse one option's value: ``"2-3"`` (cut, restore) or ``"2-3=0.3"`` (loss, delay).

    Examples
    --------
    >>> parse_command("loss", "2-3=0.3")
    Command(action='loss', src=2, dst=3, value=0.3)
    >>> parse_command("cut", "*-*")
    Command(action='cut', src=-1, dst=-1, value=None)
    >>> parse_command("delay", "2-3")
    Traceback (most recent call last):
    ...
    gridswarm.exceptions.UsageError: --delay 2-3: give a value, e.g. --delay 2-3=0.3
    """
    link, sep, raw = text.partition("=")
    needs_value = action in ("loss", "delay")
    if needs_value != bool(sep):
        hint = f"--{action} {link}=0.3" if needs_value else f"--{action} {link}"
        what = "give a value" if needs_value else "takes no value"
        raise UsageError(f"--{action} {text}: {what}, e.g. {hint}")
    value = None
    if sep:
        try:
            value = float(raw)
        except ValueError:
            raise UsageError(f"--{action} {text}: {raw!r} is not a number") from None
        if action == "loss" and not 0.0 <= value <= 1.0:
            raise UsageError(f"--loss {text}: a probability is in [0, 1]")
        if action == "delay" and not value >= 0.0:
            raise UsageError(f"--delay {text}: a delay is >= 0 s")
    if link.replace(" ", "") in ("*-*", "*->*"):
        return Command(action, keys.ANY, keys.ANY, value)
    from bus.keys import PLANT, Link

    src, dst = Link.parse(link)
    if dst == PLANT:
        raise UsageError(f"link {link!r}: a set-point link; only consensus links and the "
                         "measurement path (plant-i) can be impaired")
    return Command(action, src, dst, value)


def router_of(run: str, folder: str | Path | None = None) -> str:
    """The router locator of run ``run``, from ``router.json`` in its folder.

    Raises
    ------
    FileNotFoundError / UsageError
        No such file, or not the one ``gridswarm run`` wrote for ``run``.
    """
    from gridswarm.run_folders import RECORDINGS

    found, locator = read_router_file(Path(folder) if folder is not None else RECORDINGS / run)
    if found != run:
        raise UsageError(f"{Path(folder or RECORDINGS / run) / 'router.json'}: not the router "
                         f"file of run {run!r} (it is run {found!r}'s)")
    return locator


def read_router_file(folder: Path) -> tuple[str, str]:
    """``(run id, router locator)`` from ``folder/router.json``.

    Raises
    ------
    FileNotFoundError / UsageError
        No such file (the run is not going on), or not a router file.
    """
    from gridswarm.run_folders import ROUTER_FILE

    path = folder / ROUTER_FILE
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(
            f"{path}: no such file (is the run in {folder} going on? it is removed at the "
            "end; use --connect for a run elsewhere)") from None  # fmt: skip
    except (OSError, ValueError) as exc:
        raise UsageError(f"{path}: not a router file: {exc}") from None
    run = info.get("run") if isinstance(info, dict) else None
    if not isinstance(run, str) or not isinstance(info.get("locator"), str):
        raise UsageError(f"{path}: not a router file written by gridswarm run")
    try:
        keys.check_run(run)
    except BusError as exc:
        raise UsageError(f"{path}: {exc}") from None
    return run, info["locator"]


def resolve(target: str | None, folder: str | Path | None = None,
            connect: str | None = None) -> tuple[str, str]:  # fmt: skip
    """``(run id, router locator)`` of the run aimed at by a run id or folder, ``--dir``,
    ``--connect``.

    ``target`` is a run id or a run's folder (a path that is a folder, or names one);
    ``folder`` (``--dir``) is the folder, alone or with the run id it must hold.

    >>> resolve("r1", connect="tcp/127.0.0.1:7447")
    ('r1', 'tcp/127.0.0.1:7447')
    >>> resolve(None)
    Traceback (most recent call last):
    ...
    gridswarm.exceptions.UsageError: which run? give its id, its folder or --dir FOLDER
    """
    from gridswarm.run_folders import RECORDINGS

    run = None
    if target is not None:
        if Path(target).is_dir() or "/" in target:
            if folder is not None:
                raise UsageError(f"{target} and --dir {folder}: give the run's folder once")
            if not Path(target).is_dir():
                raise UsageError(f"{target}: no such run folder")
            folder = target
        else:
            try:
                run = keys.check_run(target)
            except BusError as exc:
                raise UsageError(f"{exc} (or give the run's folder)") from None
    if run is None and folder is None:
        raise UsageError("which run? give its id, its folder or --dir FOLDER")
    if connect is not None and run is not None:
        return run, connect
    where = Path(folder) if folder is not None else RECORDINGS / str(run)
    found, locator = read_router_file(where)
    if run is not None and found != run:
        raise UsageError(f"{where / 'router.json'}: not the router file of run {run!r} "
                         f"(it is run {found!r}'s)")
    return found, connect or locator


@dataclass
class Outcome:
    """What came of one command: who confirmed it (their acknowledgements) and who did not."""

    command: Command
    id: str
    concerns: list[keys.Member]
    acks: dict[str, msg.LinkAck] = field(default_factory=dict)
    why: dict[str, str] = field(default_factory=dict)  # member -> why it did not confirm

    @property
    def missing(self) -> list[keys.Member]:
        """The members it concerns that did not confirm it."""
        return [m for m in self.concerns if str(m) not in self.acks]


def main(target: str | None, commands: list[Command], *, connect: str | None = None,
         folder: str | Path | None = None, confirm_s: float = CONFIRM_S,
         out: TextIO | None = None) -> int:
    """Send ``commands`` to a run; print who confirmed each; return the exit code.

    0 when every member each command concerns confirmed it within ``confirm_s`` seconds, 1
    otherwise (the missing ones are named on stderr).
    """
    from bus.session import open_session

    if not commands:
        raise UsageError("nothing to do: give --cut, --restore, --loss or --delay")
    run, locator = resolve(target, folder, connect)
    out = out if out is not None else sys.stdout
    with open_session(locator, mode="client") as session:
        outcomes = _send(session, run, commands, confirm_s)
    failed = 0
    for oc in outcomes:
        failed += _say(run, oc, out, confirm_s)
    return 1 if failed else 0


def register(subparsers) -> None:
    """Add ``gridswarm link``."""
    p = subparsers.add_parser("link", help="cut, restore or impair a link of a running swarm")
    p.add_argument("run", nargs="?", metavar="RUN",
                   help="run id or run folder (default: the run of --dir)")
    p.add_argument("--cut", action="append", default=[], metavar="FROM-TO")
    p.add_argument("--restore", action="append", default=[], metavar="FROM-TO")
    p.add_argument("--loss", action="append", default=[], metavar="FROM-TO=P")
    p.add_argument("--delay", action="append", default=[], metavar="FROM-TO=S",
                   help="delay in seconds (ticks = delay / ts in lockstep)")
    p.add_argument("--connect", help="router endpoint (default: from the run's router.json)")
    p.add_argument("--dir", help="the run's folder (default recordings/<run>); alone, it names "
                                 "the run")  # fmt: skip
    p.set_defaults(func=_run)


def _run(args) -> int:
    commands = [parse_command(action, text)
                for action in ("restore", "cut", "loss", "delay")
                for text in getattr(args, action)]
    return main(args.run, commands, connect=args.connect, folder=args.dir)


# --------------------------------------------------------------------------------- internals


class _Acks:
    """The acknowledgements that arrive on ``gs/<run>/ack/**``, by command id and member."""

    def __init__(self, run: str, n_dg: int | None, ts: float | None) -> None:
        self.decoder = Decoder(run, n_dg=n_dg, ts=ts)
        self.got: dict[str, dict[str, msg.LinkAck]] = {}
        self.cond = threading.Condition()

    def on_sample(self, sample) -> None:
        ack = self.decoder.decode(sample.payload.to_bytes(), msg.LinkAck,
                                  key=str(sample.key_expr))  # fmt: skip
        if ack is not None:
            with self.cond:
                self.got.setdefault(ack.command, {}).setdefault(ack.sender, ack)
                self.cond.notify_all()

    def wait(self, outcomes: list[Outcome], timeout: float) -> None:
        """Until every outcome has all its acknowledgements, or ``timeout`` s have passed."""
        def done() -> bool:
            for oc in outcomes:
                oc.acks = dict(self.got.get(oc.id, {}))
            return not any(oc.missing for oc in outcomes)

        with self.cond:
            self.cond.wait_for(done, timeout)


def _send(session, run: str, commands: list[Command], confirm_s: float) -> list[Outcome]:
    """Publish the commands and gather their acknowledgements.

    The members a command concerns get ``confirm_s`` s to be seen alive (their link
    subscriber is declared before their token, so a command sent then reaches them), and
    ``confirm_s`` s from the sending to confirm it.
    """
    from bus.liveliness import AliveWatcher
    from bus.session import fetch_json, guarded, publisher

    doc = fetch_json(session, keys.config(run), confirm_s, required=False) or {}
    agents, n_dg, ts = _run_info(doc)
    known = agents is not None
    if agents is None:  # no launcher to ask: the agents the router knows are alive
        agents = _alive_agents(session, run, confirm_s)
    outcomes = [Outcome(cmd, f"{secrets.token_hex(4)}-{n}", _concerns(cmd, agents))
                for n, cmd in enumerate(commands)]  # fmt: skip
    if known:  # a command to an agent the run does not have is not sent (none would take it)
        for oc in outcomes:
            oc.why = {str(m): f"no such agent in run {run}; not sent" for m in oc.concerns
                      if m.dg not in agents}  # fmt: skip
    tokens = {keys.alive(run, m.role, m.id) for oc in outcomes for m in oc.concerns}
    with AliveWatcher(session, keys.alive_all(run)) as alive:
        try:
            alive.wait(tokens, confirm_s)
        except BusTimeout as exc:  # sent all the same: the answers say who has it
            log.info("%s", exc)
        tick, t = _plant_tick(session, run, ts)
        acks = _Acks(run, n_dg, ts)
        with (session.declare_subscriber(keys.ack_all(run), guarded(acks.on_sample, log)),
              publisher(session, keys.link(run)) as pub):  # fmt: skip
            for oc in outcomes:
                if not oc.why:
                    pub.put(msg.encode(_message(run, tick, t, oc)))
                    log.info("sent %s (id %s) at tick %d", _what(oc.command), oc.id, tick)
            acks.wait([oc for oc in outcomes if not oc.why], confirm_s)
        for oc in outcomes:
            for m in oc.missing:
                alive_now = keys.alive(run, m.role, m.id) in alive.present
                oc.why.setdefault(str(m), "alive, no answer in time" if alive_now
                                  else "not alive")  # fmt: skip
    return outcomes


def _message(run: str, tick: int, t: float, oc: Outcome) -> msg.LinkCommand:
    cmd = oc.command
    return msg.LinkCommand(run=run, tick=tick, t=t, sender=msg.sender("link", "cli"),
                           action=cmd.action, src=cmd.src, dst=cmd.dst,  # type: ignore[arg-type]
                           value=cmd.value, id=oc.id)  # fmt: skip


def _run_info(doc: dict) -> tuple[list[int] | None, int | None, float | None]:
    """``(agents' DG numbers, n_dg, ts)`` from the launcher's config (Nones without one)."""
    agents = doc.get("agents")
    if not isinstance(agents, dict):
        return None, None, None
    dgs = sorted(int(k) for k in agents if str(k).isdigit())
    first = next(iter(agents.values()), None)
    n_dg = first.get("n_dg") if isinstance(first, dict) else None
    gains = first.get("gains") if isinstance(first, dict) else None
    ts = gains.get("ts") if isinstance(gains, dict) else None
    return (dgs, n_dg if isinstance(n_dg, int) else None,
            float(ts) if isinstance(ts, int | float) else None)  # fmt: skip


def _alive_agents(session, run: str, timeout: float) -> list[int]:
    """The DG numbers of the agents whose tokens the router holds (a client's query is
    answered from the router's table, whole)."""
    found = set()
    for reply in session.liveliness().get(keys.alive_all(run, "agent"), timeout=timeout):
        if reply.ok is not None:
            with contextlib.suppress(BusError):
                dg = keys.member(str(reply.ok.key_expr)).dg
                if dg is not None:
                    found.add(dg)
    return sorted(found)


def _concerns(cmd: Command, agents: Iterable[int]) -> list[keys.Member]:
    """The members that apply ``cmd``: the agent of its ``dst``, or every agent.

    >>> _concerns(Command("cut", 2, 3), [1, 2, 3]), len(_concerns(Command("cut", -1, -1), [1, 2]))
    ([Member(role='agent', id='dg3')], 2)
    """
    if cmd.dst == keys.ANY:
        return [keys.Member.agent(dg) for dg in sorted(agents)]
    return [keys.Member.agent(cmd.dst)]


def _plant_tick(session, run: str, ts: float | None) -> tuple[int, float]:
    """The plant's current tick and time (from its state queryable), for the command's
    record; ``(0, 0.0)`` if the plant does not answer."""
    dec = Decoder(run, ts=ts)
    for reply in session.get(keys.state_all(run), timeout=1.0):
        if reply.ok is None:
            continue
        state = dec.decode(reply.ok.payload.to_bytes(), msg.State, key=str(reply.ok.key_expr))
        if state is not None:
            return state.tick, state.t
    return 0, 0.0


def _what(cmd: Command) -> str:
    """``"cut 2->3"``, ``"loss *->* 0.3"``."""
    ends = ["*" if e == keys.ANY else "plant" if e == keys.PLANT else str(e)
            for e in (cmd.src, cmd.dst)]  # fmt: skip
    value = f" {cmd.value:g}" if cmd.value is not None else ""
    return f"{cmd.action} {ends[0]}->{ends[1]}{value}"


def _say(run: str, oc: Outcome, out: TextIO, confirm_s: float) -> int:
    """Print who applied ``oc``'s command (stdout) and who did not (stderr); 1 if any did not."""
    what = _what(oc.command)
    if not oc.concerns:
        sys.stderr.write(f"gridswarm link: {what}: run {run} has no agent to apply it\n")
        return 1
    for sender, ack in sorted(oc.acks.items(), key=lambda a: (a[1].tick, a[0])):
        links = ", ".join(ack.links) or "no link of it matches"
        out.write(f"{what}: applied by {sender} at tick {ack.tick} (t = {ack.t:.4f} s): "
                  f"{links}\n")
    if not oc.missing and not any(a.links for a in oc.acks.values()):
        sys.stderr.write(f"gridswarm link: {what}: no such link in run {run}\n")
        return 1
    if not oc.missing:
        return 0
    names = ", ".join(f"{m} ({oc.why.get(str(m), 'no answer')})" for m in oc.missing)
    sys.stderr.write(f"gridswarm link: {what}: not confirmed within {confirm_s:g} s by "
                     f"{names}\n")
    return 1
