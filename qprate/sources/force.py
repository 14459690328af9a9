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

import time

import numpy as np
import pinocchio as pin

from .._checks import as_vector, finite_values, float_array, positive_scalar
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

#: Length of :meth:`ForceSource.batch_buffers` and of :meth:`ForceSource.batch_inputs` (``qprate/_native/cell_fma.c``).
BATCH_SIZE, CONSTS_SIZE = 27, 66
# Places in the state array after the reading, contact wrench and F_DES (cell_fma.c: S_* the same).
_READINGS, _T_READING, _HAS_READING, _BAD, _BAD_SAMPLES, _KEY = 18, 19, 20, 21, 22, 23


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
        des = np.zeros(6) if desired is None else np.array(as_vector(desired, 6, "desired wrench F_DES"))
        tmo = None if timeout is None else positive_scalar(timeout, "timeout")
        super().__init__(name, gains, coords="mrf", enabled=enabled, clock=clock)
        self._sensor = sensor_spec
        self._tool_version = 0
        self._tool_mass, self._tool_com, self._gravity = mass, _frozen(com), _frozen(grav)
        # The measurement state, in one array (batch_buffers): the last good reading, its contact
        # wrench, F_DES, the counters and flags of set_wrench, and the key of the kept contact wrench.
        self._batch = np.zeros(BATCH_SIZE)
        self._make_views()
        self._desired[:] = des
        self._batch[_T_READING] = -np.inf
        self._batch[_KEY] = -1.0  # no contact wrench kept
        self._contact_arm: Arm | None = None  # the arm of the kept contact wrench
        self._consts = np.zeros(CONSTS_SIZE)  # batch_inputs' packed constants
        self._consts_version = 0  # counts replaced gains, gravity and tool (a key of the packed constants)
        self._consts_seen = -1  # the count the packed constants were made at
        self._consts_arm: Arm | None = None
        self._consts_def = -1
        self._consts_enabled = False
        self.timeout = tmo
        self._sensor_cache: tuple[pin.Model, pin.SE3] | None = None
        self._maps_key: tuple | None = None
        self._maps: tuple[np.ndarray, np.ndarray, np.ndarray] = (np.zeros((6, 6)), np.zeros((6, 3)), np.zeros((6, 3)))

    def _make_views(self) -> None:
        """The reading, contact wrench and ``F_DES`` as views of the state array."""
        b = self._batch
        self._reading, self._contact, self._desired = b[:6], b[6:12], b[12:18]

    def __getstate__(self) -> dict[str, object]:
        """The state without the views (a copy or a pickle makes its own, of its own state array)."""
        state = self.__dict__.copy()
        del state["_reading"], state["_contact"], state["_desired"]
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._make_views()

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
        self._tool_mass, self._tool_com = m, _frozen(c)
        self._tool_version += 1
        self._consts_version += 1

    @property
    def tool_mass(self) -> float:
        """Mass of the tool outboard of the sensor [kg], >= 0 (assignment is validated)."""
        return self._tool_mass

    @tool_mass.setter
    def tool_mass(self, mass: float) -> None:
        self.set_tool(mass, self._tool_com)

    @property
    def tool_com(self) -> np.ndarray:
        """(3,) read-only centre of mass of the tool in S [m] (assignment is validated)."""
        return self._tool_com

    @tool_com.setter
    def tool_com(self, com: np.ndarray) -> None:
        self.set_tool(self._tool_mass, com)

    @property
    def gravity(self) -> np.ndarray:
        """(3,) read-only gravity in World [m/s^2] (assignment is validated)."""
        return self._gravity

    @gravity.setter
    def gravity(self, value: np.ndarray) -> None:
        self._gravity = _frozen(as_vector(value, 3, "gravity"))
        self._tool_version += 1
        self._consts_version += 1

    def set_gains(self, gains: float | np.ndarray) -> None:
        """Replace the gains ``K_F`` (validated first; unchanged on error). Zeros disable axes."""
        super().set_gains(gains)
        self._consts_version += 1

    @property
    def desired(self) -> np.ndarray:
        """``F_DES`` (6,) in MRF axes about the MRF origin [N, N m] (a copy)."""
        return self._desired.copy()

    def set_desired(self, wrench_mrf: np.ndarray) -> None:
        """Command the wrench the tool is to exert on the environment (MRF axes, MRF origin) [N, N m]."""
        self._desired[:] = as_vector(wrench_mrf, 6, "desired wrench F_DES")  # in place: see batch_buffers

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
        if type(wrench_S) is np.ndarray and wrench_S.dtype == np.float64 and wrench_S.shape == (6,):
            arr = wrench_S  # a native reading: read below, not kept
        else:
            try:
                arr = float_array(wrench_S)
            except (TypeError, ValueError) as exc:
                raise InputShapeError(f"wrench_S of source {self.name!r} must be 6 numbers") from exc
            if arr.shape != (6,):
                raise InputShapeError(f"wrench_S of source {self.name!r} must have shape (6,); got {arr.shape}")
        t = self.now(t)
        b = self._batch
        if not finite_values(arr):
            b[_BAD_SAMPLES] += 1.0
            b[_BAD] = 1.0
            return False
        self._reading[:] = arr
        b[_READINGS] += 1.0
        b[_T_READING] = t
        b[_HAS_READING] = 1.0
        b[_BAD] = 0.0
        return True

    @property
    def bad_samples(self) -> int:
        """How many readings were dropped for NaN or inf (assignable, e.g. to reset it)."""
        return int(self._batch[_BAD_SAMPLES])

    @bad_samples.setter
    def bad_samples(self, value: int) -> None:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise InvalidParameterError(f"bad_samples must be an integer >= 0; got {value!r}")
        self._batch[_BAD_SAMPLES] = float(value)

    @property
    def reading(self) -> np.ndarray | None:
        """The last good raw reading (6,) in S [N, N m] (a copy), or None."""
        return self._reading.copy() if self._batch[_HAS_READING] else None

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

    def _wrench_maps(self, arm: Arm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(X, G, X G)``, kept per MRF definition and tool.

        ``X`` (6, 6): the action of ``MRF_T_S`` on a wrench (``toDualActionMatrix``); ``G`` (6, 3): the
        tool's weight in S from gravity in Wrist axes, ``(m W_R_S^T, m [c]_x W_R_S^T)``.
        """
        key = (arm, arm.definition_version, self._tool_version)
        if key != self._maps_key:
            w_T_s = self._wrist_T_sensor(arm)
            s_R_w = w_T_s.rotation.T
            gmap = np.empty((6, 3))
            gmap[:3] = self._tool_mass * s_R_w
            gmap[3:] = np.cross(self._tool_com, gmap[:3], axisb=0, axisc=0)
            action = self.mrf_T_sensor(arm).toDualActionMatrix()
            self._maps = (action, gmap, np.dot(action, gmap))
            self._maps_key = key
        return self._maps

    def gravity_wrench(self, arm: Arm) -> np.ndarray:
        """(6,) the tool's weight as a wrench on the tool in S axes about the S origin [N, N m].

        ``f_g = m S_R_World g``, ``m_g = c x f_g`` (``pin.SE3(I, c).act(pin.Force(f_g, 0))``) at the
        arm's last update, as ``G (World_R_Wrist^T g)`` with the constant ``G`` of the tool.
        """
        return np.dot(self._wrench_maps(arm)[1], np.dot(self._gravity, arm.world_R_wrist))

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
        ``m_M = M_R_S m_S + r x f_M``, ``r`` from the MRF origin to the S origin in MRF axes (the
        action matrix of ``MRF_T_S``, kept per MRF definition, applied to :meth:`compensated`).

        For the last reading (``wrench_S`` None) the wrench is kept until the reading, the
        arm's configuration (:attr:`~qprate.Arm.update_count`) or MRF, or the tool changes (a
        control step asks for it twice: for the log and for FMA); the answer is a new array either way.
        """
        if wrench_S is None:
            return self._last_contact(arm).copy()
        return np.dot(self._wrench_maps(arm)[0], self.compensated(arm, wrench_S))

    def _last_contact(self, arm: Arm) -> np.ndarray:
        """:meth:`contact_wrench` of the last reading, the cached array itself (not to be modified)."""
        b = self._batch
        if not (arm is self._contact_arm and b[_KEY] == b[_READINGS] and b[_KEY + 1] == arm.update_count
                and b[_KEY + 2] == arm.definition_version and b[_KEY + 3] == self._tool_version):
            # X (F_S - G g_W) = X F_S - (X G) g_W, g_W = World_R_Wrist^T g
            action, _, xg = self._wrench_maps(arm)
            out = np.dot(action, self._reading, out=self._contact)
            out -= np.dot(xg, np.dot(self._gravity, arm.world_R_wrist))
            b[_KEY:_KEY + 4] = (b[_READINGS], arm.update_count, arm.definition_version, self._tool_version)
            self._contact_arm = arm
        return self._contact

    def applied_wrench(self, arm: Arm, wrench_S: np.ndarray | None = None) -> np.ndarray:
        """``F_MRF``: (6,) the tool's wrench on the environment, ``-contact_wrench`` [N, N m]."""
        return -self.contact_wrench(arm, wrench_S)

    def error(self, arm: Arm) -> np.ndarray:
        """(6,) ``E = F_DES - F_MRF`` from the last good reading, MRF axes [N, N m]."""
        return self._desired + self.contact_wrench(arm)

    # ------------------------------------------------------------------ compiled batch steps
    def batch_buffers(self) -> np.ndarray:
        """The source's own ``(BATCH_SIZE,)`` state array, which a compiled batch step reads and writes.

        ``[0:6]`` the last good raw reading (S axes about the S origin, zeros before the first),
        ``[6:12]`` the kept :meth:`contact_wrench` of it (MRF axes about the MRF origin), ``[12:18]``
        ``F_DES`` [N, N m], then what :meth:`set_wrench` counts and flags (accepted readings, the
        last one's time [s], whether there is one, whether the last reading was bad,
        :attr:`bad_samples`) and the key of the kept contact wrench (the accepted readings, the
        arm's update count and MRF definition, the tool's version it was computed at). The
        array lives as long as the source; every method of the source keeps its state there.
        A compiled step (``qprate._native._kernel.cell_fma_step``, called by
        :class:`~qprate.multiarm.cell_step.CellMeasurement`, after :meth:`batch_inputs` of the same
        step) updates it exactly as :meth:`set_wrench`, :meth:`set_desired` and
        :meth:`contact_wrench` would; nothing else may write it.
        """
        return self._batch

    def _refresh_consts(self, arm: Arm) -> None:
        action, _, xg = self._wrench_maps(arm)
        c = self._consts
        c[:36], c[36:54], c[54:57], c[57:63] = action.ravel(), xg.ravel(), self._gravity, self._gains
        c[63] = 1.0 if self._enabled else 0.0
        c[64], c[65] = arm.definition_version, self._tool_version
        self._consts_arm, self._consts_def = arm, arm.definition_version
        self._consts_seen, self._consts_enabled = self._consts_version, self._enabled

    def batch_inputs(self, arm: Arm) -> np.ndarray:
        """What a compiled batch step needs of this source for ``arm``: ``(CONSTS_SIZE,)`` packed values.

        ``[0:36]`` ``X`` and ``[36:54]`` ``X G`` (row-major), the constant maps of
        :meth:`contact_wrench` (``X`` the action of ``MRF_T_S`` on a wrench, ``G`` the tool's weight
        in S from gravity in Wrist axes; kept per MRF definition and tool), ``[54:57]`` gravity in
        World [m/s^2], ``[57:63]`` the gains ``K_F``, ``[63]`` 1 if enabled else 0, ``[64:66]`` the
        arm's MRF definition and the tool's version (with the arm's update count, the key the step
        gives the contact wrench it computes). The source's own array (not to be modified); call
        it in the step, after the arm's update and right before the compiled step.
        """
        c = self._consts
        if arm is not self._consts_arm or arm.definition_version != self._consts_def \
                or self._consts_version != self._consts_seen or self._enabled is not self._consts_enabled:
            self._refresh_consts(arm)
        if arm is not self._contact_arm:  # the step's contact wrench is this arm's
            self._batch[_KEY] = -1.0
            self._contact_arm = arm
        return c

    # ------------------------------------------------------------------ evaluation
    def _command(self, arm: Arm, t: float, out: np.ndarray) -> str:
        b = self._batch
        if b[_BAD]:
            return STATUS_BAD_SAMPLE
        if not b[_HAS_READING]:
            return STATUS_NO_INPUT
        if self.timeout is not None and t - b[_T_READING] > self.timeout:
            return STATUS_STALE
        np.add(self._desired, self._last_contact(arm), out=out)
        return STATUS_OK


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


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
