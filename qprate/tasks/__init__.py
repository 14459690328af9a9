"""Task scripts: phases of source switches, gains, frames, targets and end conditions (paper 2.6).

One task-script system for single-arm tasks and the dual-arm beam cell:

* :mod:`qprate.toml_loader` -- the one TOML loader (:func:`read_toml`), used by every parser
  here and by :func:`qprate.sim.scenario.load_scenario`;
* :mod:`qprate.tasks.phases` -- the phase machine (:class:`PhaseMachine`, :class:`Hold`);
* :mod:`qprate.tasks.script` / :mod:`qprate.tasks.single` -- single-arm task scripts: parse
  (:func:`load_task_script`), build and run (:func:`build_task`, :func:`run_task`);
* :mod:`qprate.tasks.cell_script`, :mod:`qprate.tasks.cell_phases`, :mod:`qprate.tasks.cell`,
  :mod:`qprate.tasks.cell_report` -- the beam cell task type: parse (:func:`load_beam_task`),
  its phase kinds, the run (:class:`BeamInsertion`, :func:`run_beam_task`) and its report.

The formats are in ``problems/README.md`` ("Task scripts", "Beam insertion task"); the place
of the task system in the control loop in ``docs/architecture.md``. The names below are
loaded on first use, so that importing :mod:`qprate.toml_loader` (a leaf module) does not
import the simulator.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Public name -> module of :mod:`qprate.tasks` defining it.
_NAMES: dict[str, str] = {
    "is_cell_task": "qprate.toml_loader",
    "is_task_script": "qprate.toml_loader",
    "read_toml": "qprate.toml_loader",
    "Hold": "phases",
    "PhaseMachine": "phases",
    "PhaseSequence": "phases",
    "EndCondition": "script",
    "GainSchedule": "script",
    "JoystickTrace": "script",
    "Phase": "script",
    "SourceConfig": "script",
    "TaskScript": "script",
    "load_task_script": "script",
    "parse_task_script": "script",
    "PhaseOutcome": "single",
    "TaskSetup": "single",
    "build_task": "single",
    "run_task": "single",
    "ArmGoal": "cell_script",
    "BeamTask": "cell_script",
    "JoystickScript": "cell_script",
    "PhaseSpec": "cell_script",
    "load_beam_task": "cell_script",
    "parse_beam_task": "cell_script",
    "CELL_PHASE_KINDS": "cell_phases",
    "InsertionLog": "cell_report",
    "InsertionReport": "cell_report",
    "JointLimitExcursion": "cell_report",
    "PhaseReport": "cell_report",
    "BeamInsertion": "cell",
    "run_beam_task": "cell",
}


def __getattr__(name: str) -> Any:
    """The public names of the task system (:data:`_NAMES`), imported from their module on first use."""
    if name in _NAMES:
        module = _NAMES[name]
        value = getattr(importlib.import_module(module if "." in module else f"{__name__}.{module}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_NAMES])


__all__ = [
    "CELL_PHASE_KINDS",
    "ArmGoal",
    "BeamInsertion",
    "BeamTask",
    "EndCondition",
    "GainSchedule",
    "Hold",
    "InsertionLog",
    "InsertionReport",
    "JointLimitExcursion",
    "JoystickScript",
    "JoystickTrace",
    "Phase",
    "PhaseMachine",
    "PhaseOutcome",
    "PhaseReport",
    "PhaseSequence",
    "PhaseSpec",
    "SourceConfig",
    "TaskScript",
    "TaskSetup",
    "build_task",
    "is_cell_task",
    "is_task_script",
    "load_beam_task",
    "load_task_script",
    "parse_beam_task",
    "parse_task_script",
    "read_toml",
    "run_beam_task",
    "run_task",
]
