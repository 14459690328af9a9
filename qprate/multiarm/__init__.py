"""Several arms on one payload: a shared MRF, distributed or stacked control, load balancing.

* :class:`Cell` (:mod:`.cell`): the arms, the shared MRF and CRF, grasp / release,
  divergence and MRF re-estimation.
* :class:`DistributedCellController` (:mod:`.distributed`): the paper's method, one
  resolver per arm fed the same MRF twist.
* :class:`StackedCellController` (:mod:`.stacked`): one QP over all arms with the
  closed-chain consistency as equalities.
* :class:`LoadBalancer` (:mod:`.load_balance`): the weighted wrench distribution giving
  each arm's ``F_DES``.
* :class:`BeamInsertion` (:mod:`.beam_insertion`): the paper's example, a dual-arm beam
  insertion into two receptacle nodes (position, vision on each end, force), run from a
  task script (:func:`load_task`), which may also release the beam, move the arms
  separately (:class:`SeparateMotion`, one MRF per arm) and grasp it again.
"""

from .beam_insertion import ArmGoal, BeamInsertion, BeamTask, InsertionReport, PhaseReport, load_task, run_task
from .beam_scene import BeamScene, GraspError, WeldViolation, tool_ik
from .cell import Cell, Divergence, ReestimateRecord, mrf_jacobian, pose_divergence, se3_mean
from .distributed import DistributedCellController
from .load_balance import LoadBalancer, WrenchDistribution, grasp_map, payload_wrench
from .plant_loop import (
    BeamCellLoop,
    BeamLog,
    CalibrationError,
    ScriptedTwist,
    SeparateMotion,
    SharedMotion,
    miscalibrated_arm,
    weights_for_vertical_share,
)
from .result import CellStepResult
from .stacked import StackedCellController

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
    "StackedCellController",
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
