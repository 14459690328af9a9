"""The ``qprate`` command line: ``qprate demo``, ``qprate run SCENARIO``.

Errors: bad input (a :class:`~qprate.errors.QprateError`, or an option argparse rejects) is
reported as one line ``qprate <command>: error: <what is wrong and what is allowed>`` on
standard error, with exit status 2 and no traceback. Any other exception is a defect of
qprate: it is reported as one line pointing to ``--debug``, with exit status 1.
``qprate --debug <command> ...`` prints the traceback in both cases.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback
from collections.abc import Sequence
from typing import NoReturn

from .errors import QprateError, UsageError

#: Sub-commands: name -> module providing ``add_arguments(parser)`` and ``main(args) -> int``.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("qprate.demo", "run the richest working demo headless and print its summary"),
    "run": ("qprate.cli_run", "run a scenario file from problems/ against the MuJoCo plant"),
}

#: Exit status of bad input (a :class:`~qprate.errors.QprateError` or a rejected option).
EXIT_USAGE = 2
#: Exit status of an unexpected internal error.
EXIT_INTERNAL = 1
#: Exit status after Ctrl-C.
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    """An argument parser that raises :class:`~qprate.errors.UsageError` instead of exiting."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message, prog=self.prog)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _parser() -> tuple[argparse.ArgumentParser, dict[str, object]]:
    parser = _Parser(prog="qprate", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an error instead of the one-line message")
    sub = parser.add_subparsers(dest="command", required=True)
    modules = {}
    for name, (module, help_text) in COMMANDS.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if not module.startswith(str(exc.name)):
                raise
            continue
        modules[name] = mod
        mod.add_arguments(sub.add_parser(name, help=help_text, description=mod.__doc__))  # type: ignore[attr-defined]
    return parser, modules


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``qprate`` console script; returns the exit status (0 success, 1, 2: module doc)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    leading = argv[: next((i for i, a in enumerate(argv) if not a.startswith("-")), len(argv))]
    debug = "--debug" in leading  # known before parsing, for errors of the parser itself
    command = ""
    prog = "qprate"
    try:
        parser, modules = _parser()
        args = parser.parse_args(argv)
        debug, command = args.debug, args.command
        prog = f"qprate {command}"
        return int(modules[command].main(args))  # type: ignore[attr-defined]
    except QprateError as exc:
        if debug:
            traceback.print_exc()
        where = exc.prog if isinstance(exc, UsageError) and exc.prog else prog
        print(f"{where}: error: {_one_line(str(exc))}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        if debug:
            traceback.print_exc()
        detail = _one_line(f"{type(exc).__name__}: {exc}")
        hint = "" if debug else f"; run again as 'qprate --debug {command or '...'} ...' for the traceback"
        print(f"{prog}: internal error: {detail}{hint}", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
