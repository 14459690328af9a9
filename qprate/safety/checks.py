"""Validation the two supervisors share: their settings, the controller they wrap, the step's time.

Every check raises a named :class:`~qprate.errors.QprateError` subclass whose message says
what was wrong and what is allowed, before anything is built or changed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._checks import positive_scalar
from ..control.protocols import CellController, Controller
from ..errors import InvalidParameterError
from ..qp.compiled import kernel_available, kernel_module
from ..sources.base import check_time
from .singularity import SingularityMonitor
from .speed import SpeedCap

_K = kernel_module() if kernel_available() else None

#: Stands for "the default monitor / cap" in the supervisors' keyword arguments.
DEFAULT: Any = "default"

_CONTROLLER_PHASES = "arm, dt, q_cmd, qdot, reset, update, solve, commit and step"
_CELL_PHASES = "cell, dt, method, q_cmd, qdot, reset, update, solve, commit and step"


def safety_settings(singularity: object, speed_cap: object, heartbeat_timeout: float | None,
                    resume_time: float, clock: object) -> tuple[SingularityMonitor | None, SpeedCap | None,
                                                                 float | None, float]:
    """Validate the settings both supervisors share; defaults for :data:`DEFAULT`.

    Returns:
        ``(singularity monitor or None, speed cap or None, heartbeat timeout [s] or None, resume time [s])``.

    Raises:
        InvalidParameterError: a setting of the wrong type or range, naming it.
    """
    if isinstance(singularity, str) and singularity == DEFAULT:
        singularity = SingularityMonitor()
    if isinstance(speed_cap, str) and speed_cap == DEFAULT:
        speed_cap = SpeedCap()
    if singularity is not None and not isinstance(singularity, SingularityMonitor):
        raise InvalidParameterError(f"singularity must be a SingularityMonitor, 'default' or None; got {singularity!r}")
    if speed_cap is not None and not isinstance(speed_cap, SpeedCap):
        raise InvalidParameterError(f"speed_cap must be a SpeedCap, 'default' or None; got {speed_cap!r}")
    timeout = None if heartbeat_timeout is None else positive_scalar(heartbeat_timeout, "heartbeat_timeout")
    resume = positive_scalar(resume_time, "resume_time", allow_zero=True)
    if not callable(clock):
        raise InvalidParameterError(f"clock must be a callable returning seconds; got {clock!r}")
    return singularity, speed_cap, timeout, resume


def check_controller(controller: object) -> None:
    """Require a one-arm controller (:class:`~qprate.control.protocols.Controller`).

    Raises:
        InvalidParameterError: an object without the controller's attributes and phases.
    """
    if not isinstance(controller, Controller):
        raise InvalidParameterError(
            f"controller must be a one-arm controller, a qprate.RateController or any object with {_CONTROLLER_PHASES} "
            f"(qprate.control.protocols.Controller); got {type(controller).__name__}")


def check_cell_controller(controller: object) -> None:
    """Require a cell controller (:class:`~qprate.control.protocols.CellController`).

    Raises:
        InvalidParameterError: an object without the cell controller's attributes and phases.
    """
    if not isinstance(controller, CellController):
        raise InvalidParameterError(
            f"controller must be a cell controller (distributed or coupled, or any object with {_CELL_PHASES}: "
            f"qprate.control.protocols.CellController); got {type(controller).__name__}")


def step_time(t: object, clock: Any, t_last: float) -> float:
    """The step's time [s]: ``t`` or ``clock()``, finite and not earlier than ``t_last``.

    Raises:
        InvalidParameterError: not a time, or earlier than the previous step's.
        NonFiniteInputError: NaN or inf.
    """
    out = check_time(clock() if t is None else t)
    if out < t_last:
        raise InvalidParameterError(f"t = {out} s is earlier than the previous step's {t_last} s; "
                                    "the clock must be monotonic")
    return out


def cell_configurations(cell: Any, q: Any) -> list[np.ndarray]:
    """Validated copies of one ``(nq_i,)`` configuration per arm of ``cell`` [rad].

    Native finite float64 arrays of arms without continuous joints pass the compiled check
    and are copied; anything else goes through :meth:`~qprate.multiarm.Cell.check_configurations`.

    Raises:
        CellSizeError / InputShapeError / NonFiniteInputError: a malformed argument (named).
    """
    if _K is not None and isinstance(q, (list, tuple)) and len(q) == cell.n:
        out = []
        for a, qi in zip(cell.arms, q, strict=True):
            if a.nq != a.nv or not _K.finite_vector(qi, a.nq):
                break
            out.append(qi.copy())
        else:
            return out
    return cell.check_configurations(q, "q_measured")
