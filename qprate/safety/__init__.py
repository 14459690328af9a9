"""Safety layer: supervisors of any controller, built from rate filters (see ``docs/architecture.md``).

Each safety function is a rate filter (:class:`~qprate.control.protocols.RateFilter`): it
may change the command before a controller's ``solve`` and the solved rates, inside the
step's joint-rate box, before its ``commit``, through public methods only.

* :class:`SafeController` (:mod:`.supervisor`) wraps any one-arm controller and
  :class:`SafeCellController` (:mod:`.cell_supervisor`) any cell controller (distributed or
  coupled): validation, halt latch, heartbeat watchdog, resume ramp, singularity filter and
  speed cap, with one common factor for all arms in joint mode (:class:`SafeCellStep` reports
  each arm); results :class:`SafeStep`, :class:`SafeCellStep`, :class:`SafetyState` (:mod:`.state`).
* The filters: :class:`Watchdog`, :class:`HaltLatch`, :class:`ResumeRamp` (:mod:`.watchdog`),
  :class:`ZeroCommandHold`, :class:`FiniteGuard` (:mod:`.filters`), :class:`SingularityFilter`
  (:mod:`.singularity_filter`), :class:`SpeedCapFilter` (:mod:`.speed_filter`) and
  :class:`ForceGainCheck` (:mod:`.stability`, a construction-time check).
* :class:`SingularityMonitor` (:mod:`.singularity`): NORMAL / DECELERATE / HALT on
  ``sigma_min`` or the condition number, blocking only motion into the singularity.
* :class:`SpeedCap` (:mod:`.speed`): a Cartesian speed limit on tool points (250 mm/s default).
* :func:`check_force_gain` (:mod:`.stability`): the force loop gain against a contact stiffness.
* :class:`ForceLoopModel` (:mod:`.loop_model`): the discrete-time model of the force, FMA and
  closed-chain loops (period, servo lag and delay, sensor delay), its stable and monotone
  bounds, gains from a margin (:func:`gain_for_stiffness`, :class:`GainSchedule`) and a servo
  step-response fit (``docs/stability.md``).
"""

from .cell_supervisor import SafeCellController
from .filters import FiniteGuard, ZeroCommandHold
from .loop_model import (
    ForceLoopModel,
    GainSchedule,
    ServoStepFit,
    cap_gain,
    fit_servo_step,
    gain_for_stiffness,
    loop_factor,
)
from .singularity import SingularityLevel, SingularityMonitor, SingularityStatus
from .singularity_filter import SingularityFilter, wrist_to_mrf_twist
from .speed import DEFAULT_POINTS, ISO_REDUCED_SPEED, SpeedCap, ToolPoint
from .speed_filter import SpeedCapFilter, SpeedReport
from .stability import ForceGainCheck, ForceLoopCheck, check_force_gain, loop_gain, monotone_bound, stability_bound
from .state import SafeCellStep, SafeStep, SafetyState
from .supervisor import SafeController
from .watchdog import HaltLatch, ResumeRamp, Watchdog

__all__ = [
    "DEFAULT_POINTS",
    "ISO_REDUCED_SPEED",
    "FiniteGuard",
    "ForceGainCheck",
    "ForceLoopCheck",
    "ForceLoopModel",
    "GainSchedule",
    "HaltLatch",
    "ResumeRamp",
    "SafeCellController",
    "SafeCellStep",
    "SafeController",
    "SafeStep",
    "SafetyState",
    "ServoStepFit",
    "SingularityFilter",
    "SingularityLevel",
    "SingularityMonitor",
    "SingularityStatus",
    "SpeedCap",
    "SpeedCapFilter",
    "SpeedReport",
    "ToolPoint",
    "Watchdog",
    "ZeroCommandHold",
    "cap_gain",
    "check_force_gain",
    "fit_servo_step",
    "gain_for_stiffness",
    "loop_factor",
    "loop_gain",
    "monotone_bound",
    "stability_bound",
    "wrist_to_mrf_twist",
]
