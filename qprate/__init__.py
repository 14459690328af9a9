"""qprate: shared, sensor-based, rate-based Cartesian control of robot manipulators.

The paper's resolved-rate inverse is the reference mode; the project's own contribution
solves each control step as a convex QP with joint position and velocity bounds.

``import qprate`` loads only the exceptions (:mod:`qprate.errors`); every other public name
(``Arm``, ``RateController``, ``QPResolver``, ...) is imported on first access (PEP 562),
so that the command line and the light subpackages start fast (``docs/architecture.md``,
"Import rules").
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._lazy import lazy_attributes
from .errors import (
    FrameError,
    InfeasibleProblemError,
    InputShapeError,
    InvalidParameterError,
    JointLimitError,
    KinematicsNotUpdatedError,
    ModelLoadError,
    NonFiniteInputError,
    QprateError,
    SolverError,
    SolverUnavailableError,
)

if TYPE_CHECKING:
    from .arm import Arm, TwistTask, load_model
    from .control import RateController, StepResult
    from .limits import JointBounds
    from .models import load_arm, model_path
    from .resolvers import Path, QPResolver, RateSolution, ReferenceResolver

#: The version of this source tree; the installed distribution's metadata says the same
#: (``qprate --version`` reads the metadata, :func:`qprate.cli.version`).
__version__ = "0.1.0"

#: Names resolved on first access (:func:`__getattr__`), by the module that defines them.
_LAZY = {
    "Arm": ".arm",
    "TwistTask": ".arm",
    "load_model": ".arm",
    "RateController": ".control",
    "StepResult": ".control",
    "JointBounds": ".limits",
    "load_arm": ".models",
    "model_path": ".models",
    "Path": ".resolvers",
    "QPResolver": ".resolvers",
    "RateSolution": ".resolvers",
    "ReferenceResolver": ".resolvers",
}

__all__ = [
    "Arm",
    "FrameError",
    "InfeasibleProblemError",
    "InputShapeError",
    "InvalidParameterError",
    "JointBounds",
    "JointLimitError",
    "KinematicsNotUpdatedError",
    "ModelLoadError",
    "NonFiniteInputError",
    "Path",
    "QPResolver",
    "QprateError",
    "RateController",
    "RateSolution",
    "ReferenceResolver",
    "SolverError",
    "SolverUnavailableError",
    "StepResult",
    "TwistTask",
    "load_arm",
    "load_model",
    "model_path",
]


__getattr__, __dir__ = lazy_attributes(__name__, globals(), _LAZY, __all__)
