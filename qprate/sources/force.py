"""The force controller (paper section 2.5; docs/equations.md, Eq. 5): damping-only impedance and FMA.

Sign convention of the sensor (the plant's, :mod:`qprate.sim.sensors`): a reading
``F_S = (f_S, m_S)`` [N, N m] is **the wrench the environment exerts on the tool**, in S
axes, about the S origin. At rest and out of contact it equals the tool's weight.

Per step, with the arm's kinematics at the measured joints:

1. Gravity compensation of the tool outboard of the sensor (mass ``m`` [kg], centre of
   mass ``c`` in S [m], gravity ``g`` in World [m/s^2])::

       f_g = m S_R_World g,   m_g = c x f_g            (pin.SE3(I, c).act(pin.Force(f_g, 0)))
       F_c,S = F_S - (f_g, m_g)                          contact wrench on the tool, in S

2. Eq. 5, rigid transform to the MRF (``pin.SE3.act`` on a ``pin.Force``), with ``r`` the
   vector from the MRF origin to the S origin in MRF axes::

       f_c,M = M_R_S f_c,S,   m_c,M = M_R_S m_c,S + r x f_c,M

   :meth:`ForceSource.contact_wrench` returns this wrench of the environment on the tool.

3. The paper commands "forces to the environment with the manipulator", so the wrench in
   the error is the one **the tool exerts on the environment**, ``F_MRF = -F_c,M``, and
   the commanded wrench ``F_DES`` (MRF axes, about the MRF origin) is in the same sense::

       E = F_DES - F_MRF,      Xdot_F = K_F * E        (in MRF coordinates)

   with force gains [m/(N s)] and moment gains [1/(N m s)].

Why this sign: with ``F_DES = 0`` (force-moment accommodation, FMA), ``Xdot_F = K_F F_c,M``:
if the environment pushes the tool along +x of the MRF, the MRF moves along +x, i.e. the
arm yields to the push, and in contact with a stiff surface the motion reduces the
penetration and so the force (a stable, damping-only impedance). In free space with
``F_DES = (0, 0, -5 N, 0, 0, 0)`` the MRF moves along -z until the tool presses on the
environment with 5 N along -z (the environment then pushes back with +5 N, ``E = 0``).

Bad samples: a reading with NaN or inf is flagged (:attr:`ForceSource.bad_samples` counts
them) and dropped; until the next good reading the source contributes **zero** (status
``"bad_sample"``), it never acts on the last good one. A reading older than ``timeout``
makes it contribute zero (status ``"stale"``); before the first reading the status is
``"no_input"``.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pinocchio as pin

from .._checks import as_vector, float_array, positive_scalar
from .._fastmath import cross3
from ..arm import Arm
from ..errors import FrameError, InputShapeError, InvalidParameterError
from .base import (
    STATUS_BAD_SAMPLE,
    STATUS_NO_INPUT,
    STATUS_OK,
    STATUS_STALE,
    Clock,
    RateSource,
)

#: Standard gravity in World [m/s^2].
GRAVITY = np.array([0.0, 0.0, -9.81])
GRAVITY.flags.writeable = False
_IDENTITY = pin.SE3.Identity()


class ForceSource(RateSource):
    """``Xdot_F = K_F * (F_DES - F_MRF)`` from a wrist-mounted six-axis F/T sensor.

    Args:
        gains: ``K_F``, scalar or (6,) >= 0: force gains [m/(N s)], moment gains
            [1/(N m s)]. Zeros select axes (hybrid position/force control).
        name: the source's name.
        sensor: the sensor frame S: ``Wrist_T_S`` as a ``pinocchio.SE3``, the name of a frame
            of the arm rigid with the wrist (e.g. ``"ft_sensor"``), or None for the Wrist.
        tool_mass: mass of the tool outboard of the sensor [kg], >= 0.
        tool_com: (3,) its centre of mass in S [m].
        gravity: (3,) gravity in World [m/s^2].
        desired: (6,) initial ``F_DES`` in MRF axes about the MRF origin [N, N m]
            (default zero: FMA).
        timeout: watchdog age limit of a reading [s], > 0, or None for none.
        enabled: initial switch state.
        clock: monotonic clock [s].

    Raises:
        InputShapeError / NonFiniteInputError / InvalidParameterError: a malformed parameter
            (including a sensor pose that is not a proper rigid transform).
        FrameError: (at the first step) a sensor frame name that is not rigid with the wrist.
    """

    gain_field = "K_F"

    def __init__(
        self,
        gains: float | np.ndarray = 0.0,
        *,
        name: str = "force",
        sensor: pin.SE3 | str | None = None,
        tool_mass: float = 0.0,
        tool_com: np.ndarray = (0.0, 0.0, 0.0),  # type: ignore[assignment]
        gravity: np.ndarray = GRAVITY,
        desired: np.ndarray | None = None,
        timeout: float | None = 0.1,
        enabled: bool = True,
        clock: Clock = time.monotonic,
    ) -> None:
        sensor_spec = _sensor_spec(sensor)
        mass = positive_scalar(tool_mass, "tool_mass", allow_zero=True)
        com = as_vector(tool_com, 3, "tool_com")
        grav = as_vector(gravity, 3, "gravity")
        des = np.zeros(6) if desired is None else as_vector(desired, 6, "desired wrench F_DES")
        tmo = None if timeout is None else positive_scalar(timeout, "timeout")
        super().__init__(name, gains, coords="mrf", enabled=enabled, clock=clock)
        self._sensor = sensor_spec
        self.tool_mass = mass
        self.tool_com = com
        self.gravity = grav
        self._desired = des
        self.timeout = tmo
        self.bad_samples = 0
        self._reading = np.zeros(6)
        self._readings = 0  # counts accepted readings (the key of the contact-wrench cache)
        self._contact_key: tuple | None = None
        self._contact = np.zeros(6)
        self._t_reading = -np.inf
        self._has_reading = False
        self._bad = False
        self._sensor_cache: tuple[pin.Model, pin.SE3] | None = None

    # ------------------------------------------------------------------ configuration
    @classmethod
    def from_tool_load(cls, load: object, gains: float | np.ndarray = 0.0, **kwargs: object) -> ForceSource:
        """Build with the tool's mass properties taken from an object with ``mass`` and ``com``.

        E.g. :attr:`qprate.sim.sensors.ForceTorqueSensor.tool` (a ``ToolLoad``).
        """
        try:
            mass, com = load.mass, load.com  # type: ignore[attr-defined]
        except AttributeError as exc:
            raise InvalidParameterError(f"{load!r} has no mass and com attributes") from exc
        return cls(gains, tool_mass=mass, tool_com=com, **kwargs)  # type: ignore[arg-type]

    def set_tool(self, mass: float, com: np.ndarray) -> None:
        """Replace the tool's mass [kg] and centre of mass in S [m] (validated first)."""
        m = positive_scalar(mass, "tool_mass", allow_zero=True)
        c = as_vector(com, 3, "tool_com")
        self.tool_mass, self.tool_com = m, c

    @property
    def desired(self) -> np.ndarray:
        """``F_DES`` (6,) in MRF axes about the MRF origin [N, N m] (a copy)."""
        return self._desired.copy()

    def set_desired(self, wrench_mrf: np.ndarray) -> None:
        """Command the wrench the tool is to exert on the environment (MRF axes, MRF origin) [N, N m]."""
        self._desired = as_vector(wrench_mrf, 6, "desired wrench F_DES")

    # ------------------------------------------------------------------ measurement
    def set_wrench(self, wrench_S: np.ndarray, t: float | None = None) -> bool:
        """Deliver a sensor reading.

        Args:
            wrench_S: (6,) ``(f, m)`` [N, N m], the wrench of the environment on the tool in
                S axes about the S origin (uncompensated).
            t: its time on the source's clock [s] (default ``clock()``).

        Returns:
            True if accepted; False if it held NaN or inf (flagged and dropped).

        Raises:
            InputShapeError: not 6 numbers (state unchanged).
        """
        try:
            arr = float_array(wrench_S)
        except (TypeError, ValueError) as exc:
            raise InputShapeError(f"wrench_S of source {self.name!r} must be 6 numbers") from exc
        if arr.shape != (6,):
            raise InputShapeError(f"wrench_S of source {self.name!r} must have shape (6,); got {arr.shape}")
        t = self.now(t)
        if not math.isfinite(arr.sum()) and not np.isfinite(arr).all():
            self.bad_samples += 1
            self._bad = True
            return False
        self._reading[:] = arr
        self._readings += 1
        self._t_reading = t
        self._has_reading = True
        self._bad = False
        return True

    @property
    def reading(self) -> np.ndarray | None:
        """The last good raw reading (6,) in S [N, N m] (a copy), or None."""
        return self._reading.copy() if self._has_reading else None

    def wrist_T_sensor(self, arm: Arm) -> pin.SE3:
        """``Wrist_T_S`` for ``arm`` (a copy)."""
        return self._wrist_T_sensor(arm).copy()

    def _wrist_T_sensor(self, arm: Arm) -> pin.SE3:
        """``Wrist_T_S``, shared (not to be modified); a frame name is resolved once per arm model."""
        spec = self._sensor
        if isinstance(spec, pin.SE3):
            return spec
        if spec is None:
            return _IDENTITY
        cached = self._sensor_cache
        if cached is not None and cached[0] is arm.model:
            return cached[1]
        if not arm.is_rigid_with_wrist(spec):
            raise FrameError(f"sensor frame {spec!r} is not rigid with the wrist of {arm.name!r}")
        wrist = arm.model.frames[arm.frame_id(arm.wrist_frame)].placement
        pose = wrist.actInv(arm.model.frames[arm.frame_id(spec)].placement)
        self._sensor_cache = (arm.model, pose)
        return pose

    def mrf_T_sensor(self, arm: Arm) -> pin.SE3:
        """``MRF_T_S = inv(Wrist_T_MRF) Wrist_T_S``."""
        return arm.wrist_T_mrf.actInv(self._wrist_T_sensor(arm))

    def gravity_wrench(self, arm: Arm) -> np.ndarray:
        """(6,) the tool's weight as a wrench on the tool in S axes about the S origin [N, N m].

        ``f_g = m S_R_World g``, ``m_g = c x f_g``, computed as
        ``pin.SE3(I, c).act(pin.Force(f_g, 0))`` at the arm's last update.
        """
        world_R_s = arm.world_T_wrist.rotation @ self._wrist_T_sensor(arm).rotation
        out = np.empty(6)
        f_g = out[:3]
        np.matmul(world_R_s.T, self.gravity, out=f_g)
        f_g *= self.tool_mass
        cross3(self.tool_com, f_g, out[3:])
        return out

    def compensated(self, arm: Arm, wrench_S: np.ndarray | None = None) -> np.ndarray:
        """(6,) contact wrench on the tool in S: a reading minus the tool's weight [N, N m].

        Args:
            arm: the arm at the reading's configuration.
            wrench_S: a reading (default: the last good one; zeros if none).
        """
        w = self._reading if wrench_S is None else as_vector(wrench_S, 6, "wrench_S")
        return np.subtract(w, self.gravity_wrench(arm))

    def contact_wrench(self, arm: Arm, wrench_S: np.ndarray | None = None) -> np.ndarray:
        """Eq. 5: (6,) the environment's wrench on the tool, in MRF axes about the MRF origin [N, N m].

        ``MRF_T_S.act(pin.Force(F_S - F_g))``: ``f_M = M_R_S f_S``,
        ``m_M = M_R_S m_S + r x f_M``, ``r`` from the MRF origin to the S origin in MRF axes.

        For the last reading (``wrench_S`` None) the wrench is kept until the reading, the
        arm's configuration or MRF, or the tool changes (a control step asks for it twice: for
        the log and for FMA); the answer is a new array either way.
        """
        key = None
        if wrench_S is None:
            key = (arm, self._readings, arm.definition_version, arm.q.tobytes(),
                   self.tool_mass, self.tool_com.tobytes(), self.gravity.tobytes())
            if key == self._contact_key:
                return self._contact.copy()
        comp = self.compensated(arm, wrench_S)
        out = self.mrf_T_sensor(arm).act(pin.Force(comp)).vector
        if key is not None:
            self._contact[:] = out
            self._contact_key = key
        return out

    def applied_wrench(self, arm: Arm, wrench_S: np.ndarray | None = None) -> np.ndarray:
        """``F_MRF``: (6,) the tool's wrench on the environment, ``-contact_wrench`` [N, N m]."""
        return -self.contact_wrench(arm, wrench_S)

    def error(self, arm: Arm) -> np.ndarray:
        """(6,) ``E = F_DES - F_MRF`` from the last good reading, MRF axes [N, N m]."""
        return self._desired + self.contact_wrench(arm)

    # ------------------------------------------------------------------ evaluation
    def _command(self, arm: Arm, t: float, out: np.ndarray) -> str:
        if self._bad:
            return STATUS_BAD_SAMPLE
        if not self._has_reading:
            return STATUS_NO_INPUT
        if self.timeout is not None and t - self._t_reading > self.timeout:
            return STATUS_STALE
        np.add(self._desired, self.contact_wrench(arm), out=out)
        return STATUS_OK


def _sensor_spec(sensor: pin.SE3 | str | None) -> pin.SE3 | str | None:
    if sensor is None or isinstance(sensor, str):
        return sensor
    if isinstance(sensor, pin.SE3):
        rot = sensor.rotation
        if not np.all(np.isfinite(sensor.homogeneous)):
            raise InputShapeError("sensor pose Wrist_T_S must be finite")
        if np.linalg.norm(rot.T @ rot - np.eye(3)) > 1e-9 or np.linalg.det(rot) < 0:
            raise InputShapeError("sensor pose Wrist_T_S must have a proper rotation (R^T R = I, det R = +1)")
        return sensor.copy()
    raise InputShapeError(f"sensor must be a pinocchio.SE3 (Wrist_T_S), a frame name or None; got {sensor!r}")
