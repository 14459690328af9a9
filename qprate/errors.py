"""Exceptions raised by qprate.

Every error the library raises on bad input is a subclass of :class:`QprateError`,
raised before any state changes, with a message that says what was wrong and
what is allowed. Most also derive from a built-in exception (``ValueError``,
``KeyError``, ...) so that generic handlers keep working.
"""

from __future__ import annotations


class QprateError(Exception):
    """Base class of every exception raised by qprate."""


class InputShapeError(QprateError, ValueError):
    """An array argument has the wrong shape or cannot be read as numbers."""


class NonFiniteInputError(QprateError, ValueError):
    """An input contains NaN or infinity."""


class InvalidParameterError(QprateError, ValueError):
    """A scalar or vector parameter is outside its allowed range (dt <= 0, negative gain, ...)."""


class JointLimitError(QprateError, ValueError):
    """Joint limits are inconsistent, or a start configuration lies outside them."""


class FrameError(QprateError, KeyError):
    """A frame name is unknown, or a frame cannot play the role asked of it."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class ModelLoadError(QprateError, OSError):
    """A model file does not exist, cannot be parsed, or holds an unsupported model."""


class KinematicsNotUpdatedError(QprateError, RuntimeError):
    """Kinematic quantities were queried before :meth:`qprate.Arm.update` was called."""


class SolverError(QprateError, RuntimeError):
    """A QP backend failed in a way the caller asked to be raised."""


class SolverUnavailableError(SolverError, ImportError):
    """A QP backend was requested that is not installed or unknown."""


class InfeasibleProblemError(SolverError):
    """A QP has an empty feasible set."""


class PlantError(QprateError, ValueError):
    """A simulated plant, sensor or camera was given an invalid argument or model."""


class ScenarioError(QprateError, ValueError):
    """A scenario file is missing a field, has a field of the wrong type or value, or names an unknown model.

    Attributes:
        field: dotted name of the offending field (e.g. ``"robot.model"``), empty when the
            file as a whole is unreadable.
    """

    def __init__(self, message: str, field: str = "") -> None:
        super().__init__(message)
        self.field = field


class RenderingUnavailableError(QprateError, RuntimeError):
    """No working offscreen OpenGL backend (EGL or OSMesa) could be set up for the cameras."""


class ViewerUnavailableError(QprateError, RuntimeError):
    """The interactive viewer was requested where no display exists."""


class LogFormatError(QprateError, ValueError):
    """A run-log file is missing keys, has arrays of inconsistent shapes, or is not a qprate log."""


class UnknownSourceError(QprateError, KeyError):
    """A summing junction was asked for an input source by a name it does not hold."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class TraceFormatError(QprateError, ValueError):
    """A recorded input trace file is missing, unreadable, or holds arrays of the wrong shape or order."""


class DeviceUnavailableError(QprateError, RuntimeError):
    """An input device (gamepad, SpaceMouse) cannot be used.

    Attributes:
        device: the device kind (``"gamepad"``, ``"spacemouse"``).
        reason: ``"missing_package"`` (the Python package that drives it is not installed;
            :attr:`hint` says how to install it) or ``"no_device"`` (the package is there
            but no such device is connected or it could not be opened).
        hint: what to do about it (e.g. ``pip install "qprate[gamepad]"``).
    """

    def __init__(self, message: str, *, device: str, reason: str, hint: str = "") -> None:
        super().__init__(message)
        self.device = device
        self.reason = reason
        self.hint = hint


class TaskScriptError(ScenarioError):
    """A task script (a scenario with ``[[phase]]`` tables) has an invalid or unusable field.

    Raised at load time for an unknown source, a gain of the wrong length, a malformed
    gain schedule or trace, or an end condition that can never be evaluated (a force
    condition without an F/T sensor or force source, a pose condition without a target).

    Attributes:
        field: dotted name of the offending field (e.g. ``"phase[1].end[0].axis"``).
    """


class CellError(QprateError, ValueError):
    """A multi-arm cell is malformed or was asked for something its state does not allow."""


class CellSizeError(CellError):
    """A cell was given fewer than two arms, or a per-arm sequence of the wrong length."""


class DuplicateArmError(CellError):
    """Two arms of a cell are the same object or start from the same base frame."""


class CellModeError(CellError, RuntimeError):
    """An operation needs the other cell mode (``"joint"`` after a grasp, ``"separate"`` after a release)."""


class NotPositiveDefiniteError(InvalidParameterError):
    """A weight matrix that must be symmetric positive definite is not."""


class InfeasibleWrenchError(InfeasibleProblemError, ValueError):
    """The per-arm wrench bounds admit no distribution that supplies the payload wrench."""


class ProblemSetFormatError(QprateError, ValueError):
    """A QP problem-set file is missing, unreadable, or not in the qprate problem-set format.

    Attributes:
        path: the offending file, empty when not known.
    """

    def __init__(self, message: str, path: str = "") -> None:
        super().__init__(message)
        self.path = path


class TargetNotFoundError(QprateError, ValueError):
    """An image that must show the target (a reference image) shows no usable marker."""


class UnstableGainError(InvalidParameterError):
    """A force gain is too high for the contact stiffness and control period to give a stable loop.

    Attributes:
        loop_gain: the discrete loop gain ``K_F k_contact dt`` that was checked (dimensionless).
        bound: the largest loop gain allowed.
    """

    def __init__(self, message: str, *, loop_gain: float = float("nan"), bound: float = float("nan")) -> None:
        super().__init__(message)
        self.loop_gain = loop_gain
        self.bound = bound


class StabilityWarning(UserWarning):
    """A configuration is stable in the first-order model but has little margin (not an error)."""


class PhaseError(QprateError, RuntimeError):
    """A controller phase was called out of order (``commit`` with no ``solve`` since the last commit)."""


class UsageError(QprateError, ValueError):
    """A command-line option is unknown, missing, malformed or outside its documented range.

    Attributes:
        option: the offending option (e.g. ``"--rate"``), empty when not one option.
        prog: the command it was given to (e.g. ``"qprate demo"``), empty when not known.
    """

    def __init__(self, message: str, option: str = "", prog: str = "") -> None:
        super().__init__(message)
        self.option = option
        self.prog = prog


class OutputPathError(QprateError, OSError):
    """An output folder is a file, is not writable or cannot be created, or an output file would leave it.

    Attributes:
        path: the offending path.
    """

    def __init__(self, message: str, path: str = "") -> None:
        super().__init__(message)
        self.path = path


class SettingRangeError(InvalidParameterError):
    """A setting is a finite number outside its documented range (``rho`` above 1e6, a threshold above 10, ...).

    The ranges keep every assembled QP far from overflow; they are listed where each setting
    is documented (:class:`qprate.resolvers.QPResolver`, ``docs/qp.md``).
    """
