"""The files qprate reads at run time, shipped as package data under ``qprate/data/``.

Layout of the data folder (the generators that write the files stay in the repository;
see ``models/README.md`` and ``problems/README.md``):

* ``models/``: the robot models (``*.urdf`` for Pinocchio, ``*.xml`` MJCF for MuJoCo, written
  by ``models/generate.py``; the hand controller ``hand_controller.urdf``), the scene files
  ``models/scenes/*.xml`` and their textures ``models/textures/*.png``;
* ``tasks/``: the task scripts (``*.toml``), the beam insertion's reference images and the
  scene files the scripts name relative to themselves;
* ``scenarios/``: the scenario files (``*.toml``) that ``qprate run`` reads;
* ``qpsets/``: the QP problem sets (``*.npz``, format in :mod:`qprate.solvers.problemset`).

Every function returns a real :class:`pathlib.Path`: MuJoCo and Pinocchio open files by
name, so the package must be installed as files (pip installs wheels unzipped); a package
imported from a zip archive is refused with :class:`~qprate.errors.ModelLoadError`.
The environment variable ``QPRATE_MODELS`` replaces the models folder (models, scenes and
textures) by a folder of the same layout.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path

from .errors import ModelLoadError, ProblemSetFormatError, ScenarioError, TaskScriptError

#: Environment variable naming a replacement for the shipped models folder.
MODELS_ENV = "QPRATE_MODELS"


def data_dir() -> Path:
    """The package's data folder ``qprate/data`` on the file system.

    Raises:
        ModelLoadError: the package is not installed as files (e.g. imported from a zip
            archive), or the data folder is missing from the installation.
    """
    root = files("qprate") / "data"
    if not isinstance(root, Path):
        raise ModelLoadError(
            f"qprate's data folder is at {str(root)!r}, which is not a file-system folder (a zip archive?); "
            "MuJoCo and Pinocchio need real files: install qprate with pip (wheels install unzipped)"
        )
    if not root.is_dir():
        raise ModelLoadError(
            f"qprate's data folder {str(root)!r} is missing; reinstall qprate (the wheel ships qprate/data/)"
        )
    return root


def models_dir() -> Path:
    """The models folder: ``$QPRATE_MODELS`` if set, else the shipped ``qprate/data/models``.

    Raises:
        ModelLoadError: the folder does not exist or is not a folder (naming ``QPRATE_MODELS``
            and its value when the variable is set), or :func:`data_dir` fails.
    """
    env = os.environ.get(MODELS_ENV)
    if env:
        path = Path(env)
        if not path.is_dir():
            state = "is a file, not a folder" if path.exists() else "does not exist"
            raise ModelLoadError(
                f"environment variable {MODELS_ENV} names folder {env!r}, which {state}; set it to a folder "
                "holding the model files (the layout of qprate/data/models) or unset it to use the shipped models"
            )
        return path
    return _sub("models")


def tasks_dir() -> Path:
    """The folder of the shipped task scripts and their assets (``qprate/data/tasks``)."""
    return _sub("tasks")


def scenarios_dir() -> Path:
    """The folder of the shipped scenario files (``qprate/data/scenarios``)."""
    return _sub("scenarios")


def qpsets_dir() -> Path:
    """The folder of the shipped QP problem sets (``qprate/data/qpsets``)."""
    return _sub("qpsets")


def shipped_scenarios() -> dict[str, Path]:
    """The shipped scenario files by name (file stem), in sorted name order."""
    return _by_stem(scenarios_dir(), ".toml")


def shipped_tasks() -> dict[str, Path]:
    """The shipped task scripts by name (file stem), in sorted name order."""
    return _by_stem(tasks_dir(), ".toml")


def shipped_qpsets() -> dict[str, Path]:
    """The shipped QP problem sets by name (file stem), in sorted name order."""
    return _by_stem(qpsets_dir(), ".npz")


def scenario_file(name_or_path: str | Path) -> Path:
    """A scenario file: a shipped scenario's name (``"reach_panda"``) or the path of a file.

    A :class:`~pathlib.Path`, or a string with a path separator or a ``.toml`` suffix, is
    taken as a path; any other string as the name of a shipped scenario.

    Raises:
        ScenarioError: the path is not a file, or the name is not a shipped scenario (the
            shipped names are listed).
    """
    return _named_file(name_or_path, shipped_scenarios(), "scenario", ScenarioError)


def task_file(name_or_path: str | Path) -> Path:
    """A task script: a shipped script's name (``"beam_insertion"``) or the path of a file.

    Names and paths are told apart as in :func:`scenario_file`.

    Raises:
        TaskScriptError: the path is not a file, or the name is not a shipped task script
            (the shipped names are listed).
    """
    return _named_file(name_or_path, shipped_tasks(), "task script", TaskScriptError)


def qpset_file(name: str) -> Path:
    """The shipped QP problem set ``name`` (file stem, e.g. ``"teleop_panda"``; ``.npz`` optional).

    Raises:
        ProblemSetFormatError: no shipped set has that name (the shipped names are listed).
    """
    shipped = shipped_qpsets()
    stem = name.removesuffix(".npz") if isinstance(name, str) else name
    if not isinstance(stem, str) or stem not in shipped:
        raise ProblemSetFormatError(
            f"no shipped QP problem set named {name!r}; shipped: {', '.join(shipped) or 'none'}", str(name)
        )
    return shipped[stem]


# ---------------------------------------------------------------------------- helpers
def _sub(name: str) -> Path:
    """The data sub-folder ``name``, checked to exist."""
    path = data_dir() / name
    if not path.is_dir():
        raise ModelLoadError(f"qprate's data folder has no {name!r} folder ({str(path)!r}); reinstall qprate")
    return path


def _by_stem(folder: Path, suffix: str) -> dict[str, Path]:
    """The files of ``folder`` ending in ``suffix``, by stem, sorted by name."""
    return {p.stem: p for p in sorted(folder.glob(f"*{suffix}")) if p.is_file()}


def _named_file(
    name_or_path: str | Path, shipped: dict[str, Path], kind: str, error: type[ScenarioError]
) -> Path:
    """Resolve a shipped ``kind`` name or a file path (see :func:`scenario_file`)."""
    if not isinstance(name_or_path, (str, Path)):
        raise error(f"{kind} must be a name or a path; got {type(name_or_path).__name__}")
    text = str(name_or_path)
    is_path = isinstance(name_or_path, Path) or text.endswith(".toml") or "/" in text or os.sep in text
    if not is_path:
        if text in shipped:
            return shipped[text]
        raise error(f"no shipped {kind} named {text!r}; shipped: {', '.join(shipped) or 'none'}; "
                    "or give the path of a .toml file")
    path = Path(name_or_path)
    if not path.is_file():
        state = "is not a file" if path.exists() else "does not exist"
        hint = f" (the shipped {kind} is named {path.stem!r}, without the extension)" \
            if not path.exists() and path.parent == Path(".") and path.stem in shipped else ""
        raise error(f"{kind} file {text!r} {state}{hint}; shipped {kind}s: {', '.join(shipped) or 'none'}")
    return path
