"""Robustness measurements shared by the tests, the soak run and the report (``studies/robust``).

Every function is deterministic for a given seed (clocks are injected; the heartbeat
test with the real ``time.monotonic`` lives in the tests) and returns plain numbers in
dataclasses, so that the tests assert on them and the report prints them.

Models: ``"puma560"`` (6 dof), ``"panda"`` (7 dof), ``"dual_distributed"`` and
``"dual_coupled"`` (the two Pandas of ``dual_panda``, in separate mode and then grasped, under
:class:`~qprate.multiarm.DistributedCellController` or
:class:`~qprate.multiarm.CoupledCellController`).

Modules, one measurement each: :mod:`.common` (period, start angles, tolerances, clock,
malformed inputs, the dual cell), :mod:`.fuzzing` (point 1), :mod:`.solver` (points 2 and 3),
:mod:`.singular` (point 4), :mod:`.stops` (point 5), :mod:`.speeds` (point 6),
:mod:`.forces` (point 7), :mod:`.soaking` (point 9); :mod:`.inputs` holds the fuzz's valid but
unusual inputs (other representations, extreme magnitudes, out-of-range settings).

Imported as ``studies.robust.harness`` with the repository root on ``sys.path`` (the
tests' ``conftest.py`` and the scripts of ``studies/robust`` put it there).
"""

from . import inputs
from .common import DT, LIMIT_TOL, Q0, SPEED_TOL, _Clock, _corrupt, _same, dual_cell, grasp_midway
from .forces import ForceRun, force_contact
from .fuzzing import FuzzStats, fuzz
from .singular import (
    ApproachResult,
    CellApproachResult,
    SweepResult,
    cell_singularity_approach,
    singular_case,
    singularity_approach,
    singularity_sweep,
    widened_puma,
)
from .soaking import SoakProgress, SoakRig, StepTimes, rss_mb, rss_parts_mb, soak
from .solver import FlakyBackend, RecoveryRun, TroubleRun, recovery, solver_trouble
from .speeds import CellSpeedStats, DirectionStats, SpeedStats, direction, speed, speed_cell
from .stops import WatchdogRun, watchdog

__all__ = [
    "DT",
    "LIMIT_TOL",
    "Q0",
    "SPEED_TOL",
    "ApproachResult",
    "CellApproachResult",
    "CellSpeedStats",
    "DirectionStats",
    "FlakyBackend",
    "ForceRun",
    "FuzzStats",
    "RecoveryRun",
    "SoakProgress",
    "SoakRig",
    "SpeedStats",
    "StepTimes",
    "SweepResult",
    "TroubleRun",
    "WatchdogRun",
    "_Clock",
    "_corrupt",
    "_same",
    "cell_singularity_approach",
    "direction",
    "dual_cell",
    "force_contact",
    "fuzz",
    "grasp_midway",
    "inputs",
    "recovery",
    "rss_mb",
    "rss_parts_mb",
    "singular_case",
    "singularity_approach",
    "singularity_sweep",
    "soak",
    "solver_trouble",
    "speed",
    "speed_cell",
    "watchdog",
    "widened_puma",
]
