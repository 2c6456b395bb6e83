"""The ``gridswarm`` command line.

Every sub-command lives in its own module exposing ``register(subparsers)``, which adds its
parser and sets ``func`` to a callable taking the parsed namespace and returning an exit code.
Only the module of the command being run is imported (the agents, the plant and the recorder are
started as ``python -m gridswarm.cli <role>``, and pay for nothing else); ``gridswarm --help``
imports them all to list them.

Errors that are the user's (bad input, a missing file, an unreachable router) are the packages'
user-error roots (:data:`USER_ERRORS`) and end as one line on stderr with exit code 2; so does
an error the operating system raised (a full or read-only disk), as a line naming the path and
the cause. Anything else is a bug and shows its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from typing import NoReturn

# One BLAS thread: the model's matrices are small, and threaded OpenBLAS on 2 cores made the
# plant 10-25 times slower (measured); set before anything imports numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__ = ["USER_ERROR_ROOTS", "build_parser", "main", "user_errors"]

USER_ERROR_ROOTS = {
    "bus.exceptions": "BusError",
    "plant.exceptions": "PlantError",
    "agents.exceptions": "AgentError",
    "selector.exceptions": "SelectorError",
    "gridswarm.exceptions": "GridswarmError",
}
"""The user-error root class of each package (module -> class name)."""
_FILE_ERRORS = (FileNotFoundError, FileExistsError, PermissionError, IsADirectoryError,
                NotADirectoryError)  # fmt: skip

# sub-command name -> module that registers it
_COMMANDS = {
    "select": "gridswarm.analysis.select_cmd",
    "simulate": "gridswarm.run.simulate",
    "modes": "gridswarm.analysis.modes_cmd",
    "run": "gridswarm.run.launcher",
    "plant": "plant.server",
    "agent": "agents.process",
    "recorder": "gridswarm.recording.recorder",
    "link": "gridswarm.run.link_cmd",
    "replay": "gridswarm.recording.replay",
    "report": "gridswarm.recording.report_cmd",
    "recover": "gridswarm.recording.recover",
    "ls": "gridswarm.recording.listing",
    "info": "gridswarm.recording.listing",
    "sweep": "gridswarm.sweep.dask_runner",
    "system": "gridswarm.experiment.system_cmd",
    "router": "gridswarm.run.router_cmd",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2 (argparse's own code too)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser, with sub-command ``command`` registered (every one if None or not
    a command)."""
    parser = _Parser(prog="gridswarm", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    wanted = [_COMMANDS[command]] if command in _COMMANDS else _COMMANDS.values()
    for module_name in dict.fromkeys(wanted):
        importlib.import_module(module_name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``gridswarm`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if os.environ.get("GRIDSWARM_DIE_WITH"):  # a child of a run (gridswarm.run.children.PARENT_ENV)
        from gridswarm.run.children import die_with_launcher

        die_with_launcher()
    args = build_parser(_command_of(argv)).parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # here, so that a reader gone away is the BrokenPipeError below
        return code
    except user_errors() as exc:
        sys.stderr.write(f"gridswarm {args.command}: error: {_one_line(exc)}\n")
        return 2
    except BrokenPipeError:  # the reader of our output went away (``| head``): not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as exc:  # a full or read-only disk, a device that refuses: one line, exit 2
        if exc.errno is None:  # raised by our own code, not by the operating system: a bug
            raise
        from gridswarm.files import os_error_line

        sys.stderr.write(f"gridswarm {args.command}: error: {os_error_line(exc)}\n")
        return 2
    except KeyboardInterrupt as stop:
        from bus.signals import Terminated, exit_code

        why = f"stopped by {stop.args[0]}" if isinstance(stop, Terminated) else "interrupted"
        sys.stderr.write(f"gridswarm {args.command}: {why}\n")
        return exit_code(stop)


def user_errors() -> tuple[type[BaseException], ...]:
    """What the command line reports as the user's error (one line, exit code 2).

    The roots of :data:`USER_ERROR_ROOTS` whose package has been imported (no other can have
    been raised, and importing the rest would cost every process their start-up), and the
    errors of a missing or unusable file.

    >>> from bus.exceptions import BusError
    >>> BusError in user_errors() and FileNotFoundError in user_errors()
    True
    """
    roots = tuple(getattr(sys.modules[name], cls) for name, cls in USER_ERROR_ROOTS.items()
                  if name in sys.modules)  # fmt: skip
    return roots + _FILE_ERRORS


def _command_of(argv: list[str]) -> str | None:
    """The sub-command named in ``argv`` (the first word that is not a top-level option).

    >>> _command_of(["-v", "run", "x.toml"]), _command_of(["--help"])
    ('run', None)
    """
    return next((a for a in argv if not a.startswith("-")), None)


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, FileNotFoundError) and exc.filename:
        text = f"no such file: {exc.filename}"
    elif isinstance(exc, OSError) and exc.errno is not None and exc.strerror:
        from gridswarm.files import os_error_line

        text = os_error_line(exc)
    return " ".join(text.split())


if __name__ == "__main__":
    raise SystemExit(main())
