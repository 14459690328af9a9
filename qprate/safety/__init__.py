"""Safety layer: supervisor (heartbeat, halt latch, status), singularity filter, speed cap, force-loop check.

* :class:`SafeController` (:mod:`.supervisor`) wraps a :class:`~qprate.RateController`;
  :class:`SafeCellController` wraps a multi-arm cell controller (distributed or stacked):
  heartbeat, halt, the singularity filter and the speed cap on every arm, with one common
  factor for all arms in joint mode (:class:`SafeCellStep` reports each arm).
* :class:`SingularityMonitor` (:mod:`.singularity`): NORMAL / DECELERATE / HALT on
  ``sigma_min`` or the condition number, blocking only motion into the singularity.
* :class:`SpeedCap` (:mod:`.speed`): a Cartesian speed limit on tool points (250 mm/s default).
* :func:`check_force_gain` (:mod:`.stability`): the force loop gain against a contact stiffness.
"""

from .singularity import SingularityLevel, SingularityMonitor, SingularityStatus
from .speed import DEFAULT_POINTS, ISO_REDUCED_SPEED, SpeedCap, ToolPoint
from .stability import ForceLoopCheck, check_force_gain, loop_gain, monotone_bound, stability_bound
from .supervisor import SafeCellController, SafeCellStep, SafeController, SafeStep, SafetyResolver, SafetyState

__all__ = [
    "DEFAULT_POINTS",
    "ISO_REDUCED_SPEED",
    "ForceLoopCheck",
    "SafeCellController",
    "SafeCellStep",
    "SafeController",
    "SafeStep",
    "SafetyResolver",
    "SafetyState",
    "SingularityLevel",
    "SingularityMonitor",
    "SingularityStatus",
    "SpeedCap",
    "ToolPoint",
    "check_force_gain",
    "loop_gain",
    "monotone_bound",
    "stability_bound",
]
