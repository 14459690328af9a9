"""Interface of a configuration objective H(q) for Eq. 7 and the QP's secondary terms.

See ``docs/equations.md``, "Eq. 7: redundancy", and ``docs/qp.md``, "The problem".
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from .._checks import MAX_WEIGHT, ranged_scalar

if TYPE_CHECKING:
    from ..arm import Arm


class ConfigurationObjective(abc.ABC):
    """A smooth function ``H(q)`` to be increased in the null space of the task.

    Eq. 7 uses ``z = c grad H(q)``; each objective carries its gain ``c`` (``gain``,
    >= 0). Objectives are written so that larger is better (a distance, a margin).
    Both methods read the configuration of the arm's last :meth:`~qprate.Arm.update`.
    Gradients are ``(nv,)`` covectors on the joint rates: entry ``i`` is
    ``d/dh H(arm.integrate(q, e_i, h))`` at ``h = 0`` (the plain partial derivative for
    revolute and prismatic joints; along the angle for a continuous joint), so that
    ``grad H . qdot`` is the rate of change of ``H``.

    Args:
        gain: the gain ``c`` of Eq. 7 (units of H's inverse times rad/s), in ``[0, 1e6]``
            (:data:`qprate._checks.MAX_WEIGHT`; the range keeps the QP finite, ``docs/qp.md``).
            Checked again whenever it is set.

    Raises:
        InvalidParameterError / NonFiniteInputError / SettingRangeError: a gain that is not
            a finite number in ``[0, 1e6]``.
    """

    name: str = "objective"

    def __init__(self, gain: float = 1.0) -> None:
        self.gain = gain

    @property
    def gain(self) -> float:
        """The Eq. 7 gain ``c`` in ``[0, 1e6]`` (validated on assignment)."""
        return self._gain

    @gain.setter
    def gain(self, value: float) -> None:
        self._gain = ranged_scalar(value, f"{type(self).__name__}.gain", 0.0, MAX_WEIGHT)

    @abc.abstractmethod
    def value(self, arm: Arm) -> float:
        """``H(q)`` at the arm's updated configuration."""

    @abc.abstractmethod
    def gradient(self, arm: Arm) -> np.ndarray:
        """``(nv,)`` analytic gradient ``dH/dq`` along the joint rates (see the class docstring)."""


def checked_objectives(objectives: object, name: str = "objectives") -> tuple[ConfigurationObjective, ...]:
    """``objectives`` as a tuple of :class:`ConfigurationObjective` (the one validator of a resolver's objectives).

    Raises:
        InvalidParameterError: not an iterable of objectives (None included; give ``()`` for none).
    """
    from ..errors import InvalidParameterError

    if isinstance(objectives, (str, bytes, ConfigurationObjective)) or not hasattr(objectives, "__iter__"):
        raise InvalidParameterError(f"{name} must be a sequence of ConfigurationObjective (() for none); "
                                    f"got {type(objectives).__name__}")
    out = tuple(objectives)  # type: ignore[call-overload]
    for k, obj in enumerate(out):
        if not isinstance(obj, ConfigurationObjective):
            raise InvalidParameterError(f"{name}[{k}] must be a ConfigurationObjective (Manipulability, "
                                        f"JointLimitDistance, ...); got {type(obj).__name__}")
    return out


def combined_gradient(objectives: Sequence[ConfigurationObjective], arm: Arm) -> np.ndarray:
    """``z = sum_k c_k grad H_k(q)`` (zeros when there are no objectives)."""
    z = np.zeros(arm.nv)
    for obj in objectives:
        if obj.gain:
            z += obj.gain * obj.gradient(arm)
    return z
