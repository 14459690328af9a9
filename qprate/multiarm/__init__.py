"""Several arms on one payload: a shared MRF, distributed or coupled control, load balancing.

* :class:`Cell` (:mod:`.cell`): the arms, the shared MRF and CRF, grasp / release,
  divergence and MRF re-estimation.
* :class:`DistributedCellController` (:mod:`.distributed`): the paper's method, one
  resolver per arm fed the same MRF twist.
* :class:`CoupledCellController` (:mod:`.coupled`): one QP over all arms with the
  closed-chain consistency as equalities.
* :class:`LoadBalancer` (:mod:`.load_balance`): the weighted wrench distribution giving
  each arm's ``F_DES``.
* :class:`BeamInsertion` (:mod:`.beam_insertion`): the paper's example, a dual-arm beam
  insertion into two receptacle nodes (position, vision on each end, force), run from a
  task script (:func:`load_task`), which may also release the beam, move the arms
  separately (:class:`SeparateMotion`, one MRF per arm) and grasp it again.

The names that need MuJoCo (the beam scene, :mod:`.beam_scene`; its closed loop,
:class:`BeamCellLoop` in :mod:`.plant_loop`; the insertion example,
:mod:`.beam_insertion`) are imported on first use, so ``import qprate.multiarm`` loads
neither ``mujoco`` nor ``cv2``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .._lazy import lazy_attributes
from .beam_log import BeamLog
from .calibration import CalibrationError, miscalibrated_arm, weights_for_vertical_share
from .cell import Cell, Divergence, ReestimateRecord, mrf_jacobian, pose_divergence, se3_mean
from .coupled import CoupledCellController
from .distributed import DistributedCellController
from .load_balance import LoadBalancer, WrenchDistribution, grasp_map, payload_wrench
from .motion import ScriptedTwist, SeparateMotion, SharedMotion
from .result import CellStepResult

if TYPE_CHECKING:
    from .beam_insertion import ArmGoal, BeamInsertion, BeamTask, InsertionReport, PhaseReport, load_task, run_task
    from .beam_scene import BeamScene, GraspError, WeldViolation, tool_ik
    from .plant_loop import BeamCellLoop

#: Names that need MuJoCo (the beam scene, its closed loop, the insertion example), resolved
#: on first access (:func:`__getattr__`), by the module that defines them.
_LAZY = {
    **dict.fromkeys(
        ("ArmGoal", "BeamInsertion", "BeamTask", "InsertionReport", "PhaseReport", "load_task", "run_task"),
        ".beam_insertion",
    ),
    **dict.fromkeys(("BeamScene", "GraspError", "WeldViolation", "tool_ik"), ".beam_scene"),
    "BeamCellLoop": ".plant_loop",
}

__all__ = [
    "ArmGoal",
    "BeamCellLoop",
    "BeamInsertion",
    "BeamLog",
    "BeamScene",
    "BeamTask",
    "CalibrationError",
    "Cell",
    "CellStepResult",
    "CoupledCellController",
    "DistributedCellController",
    "Divergence",
    "GraspError",
    "InsertionReport",
    "LoadBalancer",
    "PhaseReport",
    "ReestimateRecord",
    "ScriptedTwist",
    "SeparateMotion",
    "SharedMotion",
    "WeldViolation",
    "WrenchDistribution",
    "grasp_map",
    "load_task",
    "miscalibrated_arm",
    "mrf_jacobian",
    "payload_wrench",
    "pose_divergence",
    "run_task",
    "se3_mean",
    "tool_ik",
    "weights_for_vertical_share",
]


__getattr__, __dir__ = lazy_attributes(__name__, globals(), _LAZY, __all__)
