"""The one TOML loader of the project: task scripts, cell task scripts and scenario files.

Every file the task-script system reads (single-arm task scripts, :mod:`qprate.tasks.script`;
cell task scripts such as the dual-arm beam insertion, :mod:`qprate.tasks.cell_script`) and
every scenario file (:func:`qprate.sim.scenario.load_scenario`) is read by :func:`read_toml`.
A file that cannot be read or is not valid TOML raises the caller's error class
(:class:`~qprate.errors.ScenarioError` or its subclass
:class:`~qprate.errors.TaskScriptError`) naming the file, and for a syntax error the line and
column the TOML parser reports; the field readers of the parsers name the offending field
(dotted, e.g. ``"phase[2].gains"``) and what is allowed there. The file format is described
in ``problems/README.md``; the task-script system in ``docs/architecture.md``.

This module is a leaf: it imports only the standard library and :mod:`qprate.errors`, so
that :mod:`qprate.sim` can use it without importing the rest of :mod:`qprate.tasks`
(``qprate/tasks/__init__.py`` loads its other modules on first use).

It also holds the documented ranges of the values a file (or the command line) may give
(``problems/README.md``, "Ranges"): runs that would never finish or not fit in memory are
refused at load time, naming the field.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .errors import ScenarioError, TaskScriptError

#: Longest simulated time of one run, one phase, and all phases of a task together [s].
DURATION_MAX = 600.0
#: Control rates a file or option may give [Hz] (a period ``dt`` in ``[1e-4, 1]`` s).
RATE_RANGE = (1.0, 10_000.0)
#: Most control steps of one run (``duration * rate``), so that its log fits in memory.
STEPS_MAX = 1_000_000
#: Sample spacing of a scripted joystick trace [s].
SAMPLE_DT_RANGE = (1e-4, 1.0)
#: Seeds of the random start perturbation: ``0 <= seed < 2**32``.
SEED_RANGE = (0, 2**32 - 1)
#: Any other integer field: ``-2**31 <= n < 2**31``.
INT_RANGE = (-(2**31), 2**31 - 1)
#: Integers a file may hold at all (TOML integers are 64-bit): larger ones are refused when it is read.
INT64_RANGE = (-(2**63), 2**63 - 1)
#: Longest name that becomes part of an output path (scenario, task and phase names).
NAME_MAX = 64
_NAME_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-.")
NAME_RULE = (f"1 to {NAME_MAX} letters, digits, '_', '-' or '.', not starting with '.' "
             "(it becomes part of an output file name)")

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def read_toml(path: str | Path, error: type[ScenarioError] = ScenarioError, what: str = "file") -> dict[str, Any]:
    """Read and parse a TOML file.

    Args:
        path: the file.
        error: the exception class raised on failure (:class:`~qprate.errors.ScenarioError`
            or a subclass such as :class:`~qprate.errors.TaskScriptError`).
        what: how the file is named in the message (``"file"``, ``"scenario file"``,
            ``"task script"``).

    Returns:
        The parsed document (nested dicts and lists).

    Raises:
        ScenarioError: (of class ``error``) the file cannot be read, is not UTF-8 text, or
            is not valid TOML (the message gives the parser's line and column; ``field``
            empty), or it holds an integer outside 64 bits (``field`` names it).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"{what} {str(p)!r} cannot be read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise error(f"{what} {str(p)!r} is not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset "
                    f"{exc.start}); TOML files must be UTF-8") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} {str(p)!r} is not valid TOML: {exc}") from exc
    for name, value in _integers(data, ""):
        if not INT64_RANGE[0] <= value <= INT64_RANGE[1]:
            cls = TaskScriptError if is_task_script(data) else error  # a task script is named as one
            prefix = "task script field" if issubclass(cls, TaskScriptError) else "scenario field"
            raise cls(f"{prefix} {name!r} in {str(p)!r} is an integer of {len(str(abs(value)))} digits; "
                        "integers must lie in [-2**63, 2**63 - 1] (TOML's 64 bits)", name)
    return data


def _integers(value: Any, name: str) -> Iterator[tuple[str, int]]:
    """Every integer of a parsed document with its dotted field name (``a.b[2]``)."""
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _integers(item, f"{name}.{key}" if name else str(key))
    elif isinstance(value, list):
        for k, item in enumerate(value):
            yield from _integers(item, f"{name}[{k}]")
    elif isinstance(value, int) and not isinstance(value, bool):
        yield name, value


def valid_name(value: str) -> bool:
    """Whether ``value`` may be a name that becomes part of an output path (:data:`NAME_RULE`)."""
    return 1 <= len(value) <= NAME_MAX and value[0] != "." and all(c in _NAME_CHARS for c in value)


def check_name(value: str, name: str, error: type[ScenarioError] = ScenarioError, what: str = "scenario field") -> str:
    """Return ``value`` if it is a valid output name (:data:`NAME_RULE`), else raise ``error`` naming field ``name``."""
    if not valid_name(value):
        raise error(f"{what} {name!r} must be {NAME_RULE}; got {value!r}", name)
    return value


def is_task_script(data: Mapping[str, Any]) -> bool:
    """Whether a parsed TOML document is a task script of either type (it has ``[[phase]]`` tables)."""
    return "phase" in data


def is_cell_task(data: Mapping[str, Any]) -> bool:
    """Whether a parsed task script is a cell task (a ``[start]`` pose of the payload, no ``[robot]``)."""
    return is_task_script(data) and "robot" not in data and "start" in data


@contextmanager
def as_task_error() -> Iterator[None]:
    """Re-raise a :class:`ScenarioError` of the shared field readers as a :class:`TaskScriptError`.

    The field readers of :mod:`qprate.sim.scenario` name a field as ``scenario field 'x'``;
    inside a task script the same field is reported as ``task script field 'x'``, with the
    same ``field`` attribute.
    """
    try:
        yield
    except TaskScriptError:
        raise
    except ScenarioError as exc:
        raise TaskScriptError(str(exc).replace("scenario field", "task script field"), exc.field) from exc


def field_error(name: str, message: str) -> TaskScriptError:
    """A :class:`TaskScriptError` for field ``name`` (dotted): ``task script field 'name' <message>``."""
    return TaskScriptError(f"task script field {name!r} {message}", name)


__all__ = [
    "DURATION_MAX",
    "INT64_RANGE",
    "INT_RANGE",
    "NAME_MAX",
    "NAME_RULE",
    "RATE_RANGE",
    "SAMPLE_DT_RANGE",
    "SEED_RANGE",
    "STEPS_MAX",
    "as_task_error",
    "check_name",
    "field_error",
    "is_cell_task",
    "is_task_script",
    "read_toml",
    "valid_name",
]
