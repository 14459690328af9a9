"""Fast per-step paths: the compiled rate-QP step, preallocated kinematics, fast controllers."""

from ..resolvers.box_qp import BoxQP
from .compiled import (
    CompiledCellController,
    CompiledRateController,
    CompiledStep,
    KernelUnavailableError,
    kernel_available,
)
from .controller import FastRateController, StackedFastController
from .kinematics import FastKinematics

__all__ = [
    "BoxQP",
    "CompiledCellController",
    "CompiledRateController",
    "CompiledStep",
    "FastKinematics",
    "FastRateController",
    "KernelUnavailableError",
    "StackedFastController",
    "kernel_available",
]
