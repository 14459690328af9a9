"""The ``qprate`` command line: ``qprate demo``, ``qprate run SCENARIO``."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

#: Sub-commands: name -> module providing ``add_arguments(parser)`` and ``main(args) -> int``.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("qprate.demo", "run the richest working demo headless and print its summary"),
    "run": ("qprate.cli_run", "run a scenario file from problems/ against the MuJoCo plant"),
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``qprate`` console script."""
    parser = argparse.ArgumentParser(prog="qprate", description=__doc__)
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
        mod.add_arguments(sub.add_parser(name, help=help_text, description=mod.__doc__))
    args = parser.parse_args(argv)
    return int(modules[args.command].main(args))


if __name__ == "__main__":
    sys.exit(main())
