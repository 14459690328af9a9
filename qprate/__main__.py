"""``python -m qprate``: the ``qprate`` command line (:mod:`qprate.cli`)."""

from .cli import main

raise SystemExit(main())
