"""qprate: shared, sensor-based, rate-based Cartesian control of robot manipulators.

The paper's resolved-rate inverse is the reference mode; the project's own contribution
solves each control step as a convex QP with joint position and velocity bounds.
"""

from .arm import Arm, TwistTask, load_model
from .control import RateController, StepResult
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
from .limits import JointBounds
from .models import load_arm, model_path
from .resolvers import Path, QPResolver, RateSolution, ReferenceResolver

__version__ = "0.1.0"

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
