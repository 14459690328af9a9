"""The ``qprate`` command line: ``qprate demo``, ``qprate run SCENARIO``, ``qprate campaign``, ``qprate operator``.

Errors: bad input (a :class:`~qprate.errors.QprateError`, or an option argparse rejects) is
reported as one line ``qprate <command>: error: <what is wrong and what is allowed>`` on
standard error, with exit status 2 and no traceback; an error in a file names the file (and
the field). Any other exception is a defect of qprate: it is reported as one line pointing to
``--debug``, with exit status 1. ``qprate --debug <command> ...`` prints the traceback in
both cases. ``qprate --version`` prints the installed version; ``qprate <command> --help``
lists the command's options with their defaults and allowed values.

Output: a command writes only the files it names into its output folder (``--out``); it
checks before any work that the folder can be written and that none of those files exists
already, and refuses (exit status 2) to replace one without ``--force``.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import importlib.util
import sys
import tempfile
import traceback
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path
from typing import Any, NoReturn

from .errors import OutputPathError, QprateError, ScenarioError, UsageError

#: Sub-commands: name -> (module providing ``add_arguments(parser)`` and ``main(args) -> int``, help).
#: A command whose module is not installed is left out; an import error inside a module is not hidden.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("qprate.demo", "run the richest working demo headless and print its summary"),
    "run": ("qprate.cli_run", "run a scenario (a shipped name or a TOML file) against the MuJoCo plant"),
    "campaign": ("qprate.campaigns.cli", "run a Monte Carlo campaign of closed-loop runs (Dask)"),
    "operator": ("qprate.operator.cli", "serve the browser operator station for shared control (viser)"),
}

#: Exit status of bad input (a :class:`~qprate.errors.QprateError` or a rejected option).
EXIT_USAGE = 2
#: Exit status of an unexpected internal error.
EXIT_INTERNAL = 1
#: Exit status after Ctrl-C.
EXIT_INTERRUPTED = 130
#: Name of the distribution whose metadata gives the version.
DISTRIBUTION = "qprate"


def version() -> str:
    """The installed version of qprate (distribution metadata), else the package's ``__version__``."""
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        from . import __version__

        return __version__


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help of a command: the module docstring as written, each option with its default.

    The default is appended as ``(default: X)`` unless the help text already states it, or
    the option is a flag (default off) or has no default; allowed values of an option with
    ``choices`` are shown by argparse as ``{a,b}``.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or not action.option_strings:
            return text
        if action.default in (None, False, argparse.SUPPRESS) or action.nargs == 0:
            return text
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """An argument parser that raises :class:`~qprate.errors.UsageError` instead of exiting."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message, prog=self.prog)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _is_missing(module: str, exc: ModuleNotFoundError) -> bool:
    """Whether ``exc`` says that ``module`` itself (or a package holding it) does not exist."""
    name = exc.name or ""
    return bool(name) and (module == name or module.startswith(name + "."))


def _available(module: str) -> bool:
    """Whether ``module`` exists, without importing it (its parent packages are imported).

    Raises:
        ModuleNotFoundError: an import inside a parent package failed (not hidden).
    """
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError as exc:
        if _is_missing(module, exc):
            return False
        raise


def _requested(argv: Sequence[str]) -> str | None:
    """The command named in ``argv``: its first word that is not an option (top-level options take no value)."""
    return next((a for a in argv if not a.startswith("-")), None)


def _parser(command: str | None) -> tuple[argparse.ArgumentParser, dict[str, Any]]:
    """The parser; only ``command``'s module is imported (the others are only listed, if installed)."""
    parser = _Parser(prog="qprate", description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"qprate {version()}",
                        help="print the installed version and exit")
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an error instead of the one-line message")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                title="commands (qprate COMMAND --help for each one's options)")
    modules: dict[str, Any] = {}
    for name, (module, help_text) in COMMANDS.items():
        if name != command:
            if _available(module):
                sub.add_parser(name, help=help_text)
            continue
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if not _is_missing(module, exc):
                raise
            continue
        modules[name] = mod
        mod.add_arguments(sub.add_parser(name, help=help_text, description=mod.__doc__, formatter_class=HelpFormatter))
    return parser, modules


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``qprate`` console script; returns the exit status (0 success, 1, 2: module doc)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    leading = argv[: next((i for i, a in enumerate(argv) if not a.startswith("-")), len(argv))]
    debug = "--debug" in leading  # known before parsing, for errors of the parser itself
    command = ""
    prog = "qprate"
    try:
        parser, modules = _parser(_requested(argv))
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # --help and --version print and exit; errors raise UsageError
            return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_USAGE
        debug, command = args.debug, args.command
        prog = f"qprate {command}"
        return int(modules[command].main(args))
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


# ---------------------------------------------------------------------------- helpers of the commands
@contextmanager
def naming_file(path: str | Path) -> Iterator[None]:
    """Prefix the message of a :class:`~qprate.errors.ScenarioError` raised inside with ``path``.

    The field readers name the field (``scenario field 'robot.model' ...``) but not the file;
    on the command line the message names both. The exception keeps its class and ``field``.
    """
    try:
        yield
    except ScenarioError as exc:
        text = str(exc)
        if str(path) in text:
            raise
        named = copy.copy(exc)
        named.args = (f"{path}: {text}", *exc.args[1:])
        raise named from exc


def add_output_arguments(parser: argparse.ArgumentParser, default: Path | None, help_text: str) -> None:
    """Add ``--out`` (the output folder) and ``--force`` (replace files of an earlier run) to ``parser``."""
    parser.add_argument("--out", type=Path, default=default, help=help_text)
    parser.add_argument("--force", action="store_true",
                        help="replace files an earlier run left in the output folder (without it, a command that "
                             "would overwrite a file is refused before it starts)")


def claim_output(folder: str | Path, names: Iterable[str], *, force: bool, option: str = "--out") -> list[Path]:
    """Check, before any work, that the files ``names`` can be written into ``folder``; return their paths.

    Nothing is left behind: a missing folder is created to test that it can be written and
    removed again (the command creates it when it writes its first file).

    Args:
        folder: the output folder (created when missing).
        names: plain file names (no separator) the command will write.
        force: whether existing files of those names may be replaced.
        option: how the folder is named in a message (``"--out"``).

    Raises:
        OutputPathError: ``folder`` is a file, not writable or cannot be created; a name would
            lie outside it or is an existing folder; or (without ``force``) a file of that
            name exists already, naming the first one and ``--force``.
    """
    from .sim.log import check_output_folder, output_file

    base = check_output_folder(folder, option)
    paths = [output_file(base, name) for name in names]
    if not force:
        for path in paths:
            if path.exists() or path.is_symlink():
                raise OutputPathError(
                    f"{option} {str(base)!r} already holds {path.name!r}, which this command would overwrite; "
                    "give --force to replace it, or choose another output folder", str(path))
    _probe(base, option)
    return paths


def _probe(folder: Path, option: str) -> None:
    """Create (and remove) a temporary file in ``folder``, creating missing folders for it and removing them."""
    missing = []
    p = folder.absolute()
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    created: list[Path] = []
    try:
        for d in reversed(missing):
            d.mkdir()
            created.append(d)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise OutputPathError(f"{option} {str(folder)!r} cannot be written: {reason} "
                              f"({exc.filename or folder}); name a folder you can write to", str(folder)) from exc
    finally:
        for d in reversed(created):
            try:
                d.rmdir()
            except OSError:  # something else wrote into it meanwhile: leave it
                break


if __name__ == "__main__":
    sys.exit(main())
