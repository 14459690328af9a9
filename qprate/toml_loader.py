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
"""

from __future__ import annotations

import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .errors import ScenarioError, TaskScriptError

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
        ScenarioError: (of class ``error``, ``field`` empty) the file cannot be read, or it
            is not valid TOML (the message gives the parser's line and column).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"{what} {str(p)!r} cannot be read: {exc}") from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} {str(p)!r} is not valid TOML: {exc}") from exc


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


__all__ = ["as_task_error", "field_error", "is_cell_task", "is_task_script", "read_toml"]
