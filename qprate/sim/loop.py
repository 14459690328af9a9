"""A minimal closed loop, one control step at a time: plant -> kinematics -> junction -> resolver -> servos.

:class:`StepLoop` is the stepping core of a closed-loop run without logging or stop
conditions, for scripts and tests that inspect or perturb the plant between steps (move
a scene object, apply an external wrench, switch sources). Per :meth:`StepLoop.step`, at
plant time ``t`` [s]:

1. read the arm's encoders ``q`` [rad] (:meth:`~qprate.sim.plant.Plant.read_joints`) and,
   if there is a sensor, its F/T reading ``F_S`` (S axes, about the S origin, the
   environment's wrench on the tool [N, N m]); hand the reading to every
   :class:`~qprate.sources.force.ForceSource` of the junction (``set_wrench(F_S, t)``);
2. update the arm's kinematics at ``q`` and step the summing junction at ``t``;
3. resolve the summed MRF twist with the :class:`~qprate.RateController` (kinematics at
   the measured ``q``) and integrate the commanded joint angles;
4. hand them to the arm's servos and advance the plant one control period.

Servo joints of the plant that are not the arm's (e.g. a scene object on an actuated
slide) keep their reference unless :meth:`StepLoop.set_reference` changes it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control import RateController, StepResult
from ..errors import PlantError
from ..sources.force import ForceSource
from ..sources.junction import JunctionRecord, SummingJunction
from .plant import Plant
from .sensors import ForceTorqueSensor


@dataclass(frozen=True)
class LoopStep:
    """What one :meth:`StepLoop.step` measured and commanded.

    Attributes:
        time: plant time of the measurement [s].
        q: ``(nv,)`` encoder readings the step was computed at [rad].
        wrench: ``(6,)`` F/T reading ``F_S`` [N, N m] (S axes, about the S origin), or None
            without a sensor.
        record: the junction's record (each source's contribution, the sum, statuses).
        result: the controller's step (commanded angles and rates, resolver report).
    """

    time: float
    q: np.ndarray
    wrench: np.ndarray | None
    record: JunctionRecord
    result: StepResult


class StepLoop:
    """Steps a :class:`~qprate.RateController` against a :class:`~qprate.sim.plant.Plant`.

    Args:
        plant: the plant; :meth:`start` resets it.
        controller: its ``dt`` must equal the plant's control period [s].
        junction: the summing junction whose total is resolved (its coordinates are passed
            on to the controller).
        sensor: the arm's F/T sensor, whose readings feed the junction's force sources;
            None for none (then the junction must hold no enabled force source).

    Raises:
        PlantError: period mismatch, or arm joints the plant does not servo.
    """

    def __init__(
        self,
        plant: Plant,
        controller: RateController,
        junction: SummingJunction,
        *,
        sensor: ForceTorqueSensor | None = None,
    ) -> None:
        if abs(controller.dt - plant.control_period) > 1e-9 * plant.control_period:
            raise PlantError(
                f"controller dt = {controller.dt:g} s differs from the plant's control period "
                f"{plant.control_period:g} s"
            )
        self.plant = plant
        self.controller = controller
        self.arm = controller.arm
        self.junction = junction
        self.sensor = sensor
        self.index = plant.joint_index(self.arm)
        self.forces = tuple(s for s in junction if isinstance(s, ForceSource))

    def start(self, q0: np.ndarray) -> None:
        """Reset the plant and the controller to ``q0`` [rad] (arm joint order), at rest.

        One plant step holding ``q0`` follows the reset, so that the F/T sensor data are
        those of a physics step (MuJoCo fills sensor data only when stepping).
        """
        self.plant.reset(q0, self.arm)
        self.controller.reset(q0)
        self.plant.command(q0, self.arm)
        self.plant.step()

    def set_reference(self, joint: str, value: float) -> None:
        """Set the servo reference of a plant joint that is not the arm's (e.g. a scene slide) [rad or m].

        Raises:
            PlantError: ``joint`` is not a servo joint of the plant, or is one of the arm's.
        """
        names = self.plant.joint_names
        if joint not in names:
            raise PlantError(f"{joint!r} is not a servo joint of the plant; servo joints: {', '.join(names)}")
        i = names.index(joint)
        if i in self.index:
            raise PlantError(f"{joint!r} is a joint of the arm; the controller commands it")
        ref = self.plant.reference
        ref[i] = float(value)
        self.plant.command(ref)

    def step(self) -> LoopStep:
        """One control period (see the module doc); returns what was measured and commanded."""
        plant, arm, ctrl = self.plant, self.arm, self.controller
        t = plant.time
        q = plant.read_joints(arm)
        arm.update(q)
        wrench = None
        if self.sensor is not None:
            wrench = self.sensor.read()
            for fs in self.forces:
                fs.set_wrench(wrench, t)
        rec = self.junction.step(arm, t)
        res = ctrl.step(rec.total, rec.coords, q_measured=q)  # type: ignore[arg-type]
        plant.command(res.q_cmd, arm)
        plant.step()
        return LoopStep(t, q, wrench, rec, res)
