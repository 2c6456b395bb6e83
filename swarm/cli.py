"""The ``gridswarm`` command line.

Every sub-command lives in its own module exposing ``register(subparsers)``, which adds its
parser and sets ``func`` to a callable taking the parsed namespace and returning an exit code.
Errors that are the user's (bad input) subclass ``ValueError``/``OSError`` and end as one line on
stderr with exit code 2; nothing else is caught here.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

# One BLAS thread: the model's matrices are small, and threaded OpenBLAS on 2 cores made the
# plant 10-25 times slower (measured); set before anything imports numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__ = ["main"]

# sub-command name -> module that registers it
_COMMANDS = {
    "select": "selector.cli",
    "simulate": "swarm.simulate",
    "run": "swarm.launcher",
    "plant": "plant.server",
    "agent": "agents.process",
    "recorder": "swarm.recorder",
    "link": "swarm.linkcmd",
    "replay": "swarm.replay",
    "report": "swarm.reportcmd",
    "recover": "swarm.recover",
    "ls": "swarm.inspect",
    "info": "swarm.inspect",
    "sweep": "swarm.sweep",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse's own code too)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every sub-command whose module is present."""
    parser = _Parser(prog="gridswarm", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    seen: set[str] = set()
    for module_name in _COMMANDS.values():
        if module_name in seen:
            continue
        seen.add(module_name)
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                continue  # sub-command not built yet
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``gridswarm`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError) as exc:
        sys.stderr.write(f"gridswarm {args.command}: error: {_one_line(exc)}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"gridswarm {args.command}: interrupted\n")
        return 130


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, FileNotFoundError) and exc.filename:
        text = f"no such file: {exc.filename}"
    return " ".join(text.split())


if __name__ == "__main__":
    raise SystemExit(main())
