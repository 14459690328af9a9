"""The MuJoCo plant: simulated arms with joint servos, F/T sensors, cameras, scenes and the closed loop.

Importing this package before ``mujoco`` lets it choose a headless OpenGL backend for the
cameras (see :mod:`qprate.sim._gl`). The run log (:mod:`.log`) needs no MuJoCo and is
imported with the package; every other name is imported on first use (PEP 562), so
reading and plotting a saved log does not load ``mujoco``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .._lazy import lazy_attributes
from ._gl import configure_before_import

configure_before_import()

from .log import RunLog, load, save  # noqa: E402

if TYPE_CHECKING:
    from .camera import Camera, CameraIntrinsics
    from .loop import StepLoop
    from .plant import DEFAULT_GAINS, PIDGains, Plant, PlantArm
    from .runner import ClosedLoopRunner, RunState, converged
    from .scenario import Scenario, build, load_scenario
    from .scene import SceneItem, compose
    from .sensors import ForceTorqueSensor, ToolLoad

#: Names that need MuJoCo, resolved on first access (:func:`__getattr__`), by the module that defines them.
_LAZY = {
    "Camera": ".camera",
    "CameraIntrinsics": ".camera",
    "StepLoop": ".loop",
    "DEFAULT_GAINS": ".plant",
    "PIDGains": ".plant",
    "Plant": ".plant",
    "PlantArm": ".plant",
    "ClosedLoopRunner": ".runner",
    "RunState": ".runner",
    "converged": ".runner",
    "Scenario": ".scenario",
    "build": ".scenario",
    "load_scenario": ".scenario",
    "SceneItem": ".scene",
    "compose": ".scene",
    "ForceTorqueSensor": ".sensors",
    "ToolLoad": ".sensors",
}

__all__ = [
    "DEFAULT_GAINS",
    "Camera",
    "CameraIntrinsics",
    "ClosedLoopRunner",
    "ForceTorqueSensor",
    "PIDGains",
    "Plant",
    "PlantArm",
    "RunLog",
    "RunState",
    "Scenario",
    "SceneItem",
    "StepLoop",
    "ToolLoad",
    "build",
    "compose",
    "converged",
    "load",
    "load_scenario",
    "save",
]


__getattr__, __dir__ = lazy_attributes(__name__, globals(), _LAZY, __all__)
