"""``gridswarm link RUN``: cut, restore or impair a link of a run that is going on.

Examples::

    gridswarm link ring5_pin3-20250101-120000-s0 --cut 2-3
    gridswarm link ring5_pin3-20250101-120000-s0 --loss 2-3=0.3 --delay plant-1=0.002
    gridswarm link ring5_pin3-20250101-120000-s0 --restore 2-3

Each option publishes one :class:`bus.messages.LinkCommand` on ``gs/<run>/control/link``; the
receiving agent applies it to the messages it takes in from then on and records an Event. The
router's address is read from ``recordings/<run>/router.json`` (written by ``gridswarm run``),
or given with ``--connect`` (another machine) or ``--dir`` (a run started with ``--out``).
A link is ``FROM-TO`` with DG numbers, ``plant-TO`` for the measurement path, or ``*-*`` for
every DG link.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec

from bus import keys
from bus import messages as msg
from bus.exceptions import BusTimeout
from swarm.exceptions import UsageError

__all__ = ["Command", "main", "parse_command", "register", "router_of"]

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
    swarm.exceptions.UsageError: --delay 2-3: give a value, e.g. --delay 2-3=0.3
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
    """The router locator of a run, from ``router.json`` in its folder.

    Raises
    ------
    FileNotFoundError / UsageError
        No such file, or not one ``gridswarm run`` wrote.
    """
    from swarm.paths import RECORDINGS, ROUTER_FILE

    path = Path(folder if folder is not None else RECORDINGS / run) / ROUTER_FILE
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(
            f"{path}: no such file (is run {run!r} going on? use --dir or --connect)"
        ) from None
    except (OSError, ValueError) as exc:
        raise UsageError(f"{path}: not a router file: {exc}") from None
    if not isinstance(info, dict) or info.get("run") != run or "locator" not in info:
        raise UsageError(f"{path}: not the router file of run {run!r}")
    return str(info["locator"])


def main(run: str, commands: list[Command], *, connect: str | None = None,
         folder: str | Path | None = None, timeout: float = 10.0) -> int:
    """Publish ``commands`` to run ``run``; return how many were sent.

    Waits (up to ``timeout`` s) until the run's agents are alive, so the commands reach them.
    """
    from bus.session import open_session, publisher

    keys.check_run(run)
    if not commands:
        raise UsageError("nothing to do: give --cut, --restore, --loss or --delay")
    locator = connect or router_of(run, folder)
    with open_session(locator, mode="client") as session:
        _wait_for_agents(session, run, timeout)
        with publisher(session, keys.link(run)) as pub:
            for cmd in commands:
                lc = msgspec.convert(
                    {"run": run, "tick": 0, "t": 0.0, "sender": msg.sender("link", "cli"),
                     "action": cmd.action, "src": cmd.src, "dst": cmd.dst, "value": cmd.value},
                    msg.LinkCommand,
                )  # fmt: skip
                pub.put(msg.encode(lc))
                log.info("sent %s %s->%s %s", cmd.action, cmd.src, cmd.dst, cmd.value or "")
    return len(commands)


def register(subparsers) -> None:
    """Add ``gridswarm link``."""
    p = subparsers.add_parser("link", help="cut, restore or impair a link of a running swarm")
    p.add_argument("run", help="run id")
    p.add_argument("--cut", action="append", default=[], metavar="FROM-TO")
    p.add_argument("--restore", action="append", default=[], metavar="FROM-TO")
    p.add_argument("--loss", action="append", default=[], metavar="FROM-TO=P")
    p.add_argument("--delay", action="append", default=[], metavar="FROM-TO=S",
                   help="delay in seconds (ticks = delay / ts in lockstep)")
    p.add_argument("--connect", help="router endpoint (default: from the run's router.json)")
    p.add_argument("--dir", help="the run's folder (default recordings/<run>)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    commands = [parse_command(action, text)
                for action in ("restore", "cut", "loss", "delay")
                for text in getattr(args, action)]
    n = main(args.run, commands, connect=args.connect, folder=args.dir)
    sys.stderr.write(f"gridswarm link: {n} command{'s' if n != 1 else ''} sent to {args.run}\n")
    return 0


def _wait_for_agents(session, run: str, timeout: float) -> None:
    """Wait until at least one agent of the run is alive (its link subscriber is declared)."""
    deadline = time.monotonic() + timeout
    while True:
        for reply in session.liveliness().get(keys.alive_all(run, "agent"), timeout=2.0):
            if reply.ok is not None:
                return
        if time.monotonic() > deadline:
            raise BusTimeout(f"no agent of run {run!r} is alive")
