"""The MuJoCo plant: an arm (or a cell of arms) with independent PID joint servos.

The plant is the simulated hardware. It takes its dynamics and kinematics from the MJCF
model only (never from Pinocchio), and the controller gets nothing from it but joint
encoder readings (:meth:`Plant.read_joints`) and sensor readings (:mod:`qprate.sim.sensors`,
:mod:`qprate.sim.camera`).

Timing: MuJoCo integrates with the model's timestep ``h`` (0.5 ms in the shipped models).
The joint servos run at the physics rate ``1/h``; the control loop at ``control_rate``
(default 500 Hz), whose period must be a whole number ``n`` of physics steps.
:meth:`Plant.step` advances one control period (``n`` physics steps).

Servo law (per joint, from encoder readings only, plain PID, no gravity or other model
feed-forward; computed once per physics sub-step, :mod:`qprate.sim.servo`)::

    e     = q_ref - q_enc                          [rad]
    v_enc = (q_enc - q_enc_prev) / h               [rad/s]  backward difference of encoder readings
    tau   = clip(kp e + ki integral(e) + kd (qdot_ref - v_enc), -effort, effort)    [N m]

The integral is clamped (no integration while the torque is saturated in the direction
of the error: anti-windup). With ``interpolate=True`` (default) the reference ramps
linearly over the control period from the previous command to the new one
(``qdot_ref`` is the ramp's slope), so the servo sees the commanded joint-rate profile;
with ``interpolate=False`` it is held (zero-order hold, ``qdot_ref = 0``).
:meth:`Plant.reset` starts the servos bumplessly: each integrator is preloaded with the
static torque MuJoCo needs to hold the start configuration, so the arm starts at rest
instead of sagging while the integrators wind up (an initial condition, not a
feed-forward: the servo law above is unchanged afterwards).

Joints are identified by name. An arm of the plant is found by its F/T sensor site
``{prefix}ft_sensor``; its joints are the actuated joints on the path from the world to the
body ``{prefix}tool``. :meth:`Plant.read_joints` maps them by name onto the joint order of a
:class:`qprate.Arm`.

The plant of a user's robot file (any URDF through MuJoCo's URDF import, or an MJCF file),
with these servos, sites and sensors added, is built by :mod:`qprate.sim.urdf_plant`
(``docs/plant.md``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from .._checks import finite_values, float_array, positive_scalar

try:
    from .._native import _kernel
except ImportError:  # pragma: no cover - only without a compiled build: the numpy fallbacks below
    _kernel = None
from ..errors import PlantError
from ..models import SHIPPED, model_path
from .scene import SceneItem, compose
from .servo import DEFAULT_GAINS, PIDGains, servo_substep

if TYPE_CHECKING:
    from ..arm import Arm

__all__ = ["DEFAULT_GAINS", "PIDGains", "Plant", "PlantArm"]

_SENSOR_SITE = "ft_sensor"


@dataclass(frozen=True)
class PlantArm:
    """One arm of the plant.

    Attributes:
        prefix: name prefix of the arm's joints, sites and sensors (``""``, ``"left_"``, ...).
        joints: MuJoCo names of the arm's actuated joints, from the base to the tool.
        index: ``(n_arm,)`` positions of these joints in the plant's servo-joint vector.
        tool_body: MuJoCo id of the body ``{prefix}tool``.
    """

    prefix: str
    joints: tuple[str, ...]
    index: np.ndarray
    tool_body: int

    def site(self, name: str) -> str:
        """Full MuJoCo name of the arm's site ``name`` (``"tool_tip"`` -> ``"left_tool_tip"``)."""
        return f"{self.prefix}{name}"


class Plant:
    """A MuJoCo model stepped at the physics rate with one PID servo per actuated joint.

    Args:
        model: a compiled MuJoCo model (see :meth:`from_shipped` for the shipped ones).
        control_rate: control-loop rate [Hz], > 0; its period must be a whole number of
            model timesteps.
        gains: servo gains: None for the defaults (:data:`DEFAULT_GAINS` of ``model_name``,
            else :meth:`PIDGains.from_effort`), a :class:`PIDGains` for all servo joints,
            or a mapping ``joint name -> (kp, ki, kd)`` overriding some defaults.
        model_name: shipped model name, used to pick default gains.
        encoder_resolution: encoder quantum [rad]; readings are rounded to multiples of it;
            0 (default) for exact readings.
        interpolate: ramp the servo reference over each control period (see module doc).

    Raises:
        PlantError: a model without joint actuators, a control period that is not a
            whole number of timesteps, unknown joint names in ``gains``, negative or
            non-finite gains or resolution.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        control_rate: float = 500.0,
        gains: PIDGains | Mapping[str, Sequence[float]] | None = None,
        model_name: str | None = None,
        encoder_resolution: float = 0.0,
        interpolate: bool = True,
    ) -> None:
        if not isinstance(model, mujoco.MjModel):
            raise PlantError(f"model must be a mujoco.MjModel; got {type(model).__name__}")
        rate = _plant_scalar(control_rate, "control_rate")
        self.model = model
        self.data = mujoco.MjData(model)
        self.model_name = model_name
        self.timestep = float(model.opt.timestep)
        ratio = 1.0 / (rate * self.timestep)
        self.substeps = round(ratio)
        if self.substeps < 1 or abs(ratio - self.substeps) > 1e-6:
            raise PlantError(
                f"control_rate {rate:g} Hz gives a period of {1.0 / rate:g} s, which is not a whole number of "
                f"model timesteps ({self.timestep:g} s); choose a rate 1/(n*{self.timestep:g}) for an integer n >= 1"
            )
        self.control_rate = rate
        self.control_period = self.substeps * self.timestep
        self._resolution = np.zeros(())  # the encoder quantum [rad], read in place by the compiled reads
        self.encoder_resolution = encoder_resolution  # type: ignore[assignment]
        self.interpolate = bool(interpolate)

        # Servo joints: joints driven by a joint-transmission actuator, in actuator order.
        act_ids, joint_ids = [], []
        for a in range(model.nu):
            jid = int(model.actuator_trnid[a, 0])
            if int(model.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT) or jid < 0:
                continue
            if int(model.jnt_type[jid]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                continue
            if jid in joint_ids:
                raise PlantError(f"joint {model.joint(jid).name!r} is driven by more than one actuator")
            act_ids.append(a)
            joint_ids.append(jid)
        if not joint_ids:
            raise PlantError("the model has no actuator driving a hinge or slide joint; nothing to servo")
        self.joint_names: tuple[str, ...] = tuple(model.joint(j).name for j in joint_ids)
        self.n = len(joint_ids)
        self._jid = np.array(joint_ids)
        self._act = np.array(act_ids)
        self._qadr = model.jnt_qposadr[self._jid].copy()
        self._qadr64 = self._qadr.astype(np.int64)  # for the compiled encoder read
        self._dadr = model.jnt_dofadr[self._jid].copy()
        gear = model.actuator_gear[self._act, 0].copy()
        if np.any(gear == 0.0):
            raise PlantError("every servo actuator needs a non-zero gear")
        ctrl_hi = np.where(model.actuator_ctrllimited[self._act], model.actuator_ctrlrange[self._act, 1], np.inf)
        force_hi = np.where(model.actuator_forcelimited[self._act], model.actuator_forcerange[self._act, 1], np.inf)
        self.effort: np.ndarray = np.minimum(np.abs(gear) * ctrl_hi, force_hi)
        self._gear = gear
        limited = model.jnt_limited[self._jid].astype(bool)
        self.q_min: np.ndarray = np.where(limited, model.jnt_range[self._jid, 0], -np.inf)
        self.q_max: np.ndarray = np.where(limited, model.jnt_range[self._jid, 1], np.inf)
        for arr in (self.effort, self.q_min, self.q_max):
            arr.flags.writeable = False
        self.gains = self._resolve_gains(gains)

        self.arms: dict[str, PlantArm] = self._find_arms()
        self._arm_index: dict[tuple[str, ...], np.ndarray] = {}
        self._arm_seen: dict[int, tuple[Arm, np.ndarray]] = {}
        self._all_index = np.arange(self.n)
        self._all_index.flags.writeable = False

        # Servo state (plant order), preallocated.
        self._ref_start = np.zeros(self.n)
        self._ref_slope = np.zeros(self.n)
        self._ref_end = np.zeros(self.n)
        # The servo law's state and constants (:mod:`qprate.sim.servo`), preallocated.
        self._gain_rows = np.array([self.gains.kp, self.gains.ki, self.gains.kd])
        self._gain_rows.flags.writeable = False
        self._integral = np.zeros(self.n)
        self._sub_times = tuple((np.arange(1, self.substeps + 1) * self.timestep).tolist())  # j h [s], j = 1..
        self._q_prev = np.zeros(self.n)
        self._tau = np.zeros(self.n)
        self._inv_gear = 1.0 / self._gear
        self._act64 = self._act.astype(np.int64)
        self.reset()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_shipped(
        cls,
        name: str,
        scene: Sequence[SceneItem] = (),
        **kwargs: object,
    ) -> Plant:
        """The plant of shipped model ``name`` (``models/{name}.xml``), composed with ``scene``.

        Raises:
            PlantError: unknown model name (the shipped ones are listed).
        """
        if name not in SHIPPED:
            raise PlantError(f"unknown model {name!r}; shipped models: {', '.join(SHIPPED)}")
        return cls(compose(model_path(name, "mjcf"), scene), model_name=name, **kwargs)  # type: ignore[arg-type]

    @classmethod
    def from_file(cls, path: str | Path, scene: Sequence[SceneItem] = (), **kwargs: object) -> Plant:
        """The plant of an MJCF file, composed with ``scene`` (default gains from the effort rule)."""
        return cls(compose(path, scene), **kwargs)  # type: ignore[arg-type]

    def _resolve_gains(self, gains: PIDGains | Mapping[str, Sequence[float]] | None) -> PIDGains:
        if isinstance(gains, PIDGains):
            kp, ki, kd = (np.array(g, dtype=float) for g in (gains.kp, gains.ki, gains.kd))
            for label, g in (("kp", kp), ("ki", ki), ("kd", kd)):
                if g.shape != (self.n,):
                    raise PlantError(f"gains.{label} must have shape ({self.n},) (one per servo joint); got {g.shape}")
        else:
            base = PIDGains.from_effort(np.array(self.effort))
            kp, ki, kd = base.kp.copy(), base.ki.copy(), base.kd.copy()
            table = DEFAULT_GAINS.get(self.model_name or "", {})
            for i, jname in enumerate(self.joint_names):
                suffix = next((s for s in table if jname.endswith(s)), None)
                if suffix is not None:
                    kp[i], ki[i], kd[i] = table[suffix]
            if gains is not None:
                if not isinstance(gains, Mapping):
                    raise PlantError("gains must be None, a PIDGains or a mapping joint name -> (kp, ki, kd)")
                for jname, triple in gains.items():
                    if jname not in self.joint_names:
                        raise PlantError(
                            f"gains name unknown joint {jname!r}; servo joints: {', '.join(self.joint_names)}"
                        )
                    vals = np.asarray(triple, dtype=float)
                    if vals.shape != (3,):
                        raise PlantError(f"gains[{jname!r}] must be (kp, ki, kd); got shape {vals.shape}")
                    i = self.joint_names.index(jname)
                    kp[i], ki[i], kd[i] = vals
        for label, g in (("kp", kp), ("ki", ki), ("kd", kd)):
            if not np.all(np.isfinite(g)) or np.any(g < 0.0):
                raise PlantError(
                    f"servo gains {label} must be finite and >= 0; got {g.tolist()} (joints without an effort "
                    "limit (ctrlrange/forcerange) of an unknown model need explicit gains)"
                )
        for g in (kp, ki, kd):
            g.flags.writeable = False
        return PIDGains(kp, ki, kd)

    def _find_arms(self) -> dict[str, PlantArm]:
        m = self.model
        arms: dict[str, PlantArm] = {}
        for s in range(m.nsite):
            name = m.site(s).name
            if not name.endswith(_SENSOR_SITE):
                continue
            prefix = name[: -len(_SENSOR_SITE)]
            tool = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{prefix}tool")
            if tool < 0:
                continue
            chain, b = [], tool
            while b > 0:
                chain.append(b)
                b = int(m.body_parentid[b])
            chain_set = set(chain)
            index = [i for i, j in enumerate(self._jid) if int(m.jnt_bodyid[j]) in chain_set]
            index.sort(key=lambda i: (-chain.index(int(m.jnt_bodyid[self._jid[i]])), int(self._jid[i])))
            arms[prefix] = PlantArm(prefix, tuple(self.joint_names[i] for i in index), np.array(index, dtype=int), tool)
        return arms

    # ------------------------------------------------------------------ arm mapping
    def arm(self, prefix: str = "") -> PlantArm:
        """The plant's arm with name prefix ``prefix``; raises :class:`PlantError` when unknown."""
        if prefix not in self.arms:
            raise PlantError(f"the plant has no arm with prefix {prefix!r}; arms: {list(self.arms)}")
        return self.arms[prefix]

    def joint_index(self, arm: Arm | str | None = None) -> np.ndarray:
        """Positions in the servo-joint vector of ``arm``'s joints, in its joint order.

        Args:
            arm: a :class:`qprate.Arm` (joints matched by name), an arm prefix of the
                plant, or None for every servo joint in plant order.

        Raises:
            PlantError: a joint of the Arm has no servo in the plant.
        """
        if arm is None:
            return self._all_index
        if isinstance(arm, str):
            return self.arm(arm).index
        seen = self._arm_seen.get(id(arm))
        if seen is not None and seen[0] is arm:  # the same Arm object as before (its joints do not change)
            return seen[1]
        key = tuple(arm.joint_names)
        if key not in self._arm_index:
            missing = [j for j in arm.joint_names if j not in self.joint_names]
            if missing:
                raise PlantError(
                    f"arm {arm.name!r} has joints {missing} that the plant does not servo; "
                    f"servo joints: {', '.join(self.joint_names)}"
                )
            self._arm_index[key] = np.array([self.joint_names.index(j) for j in arm.joint_names], dtype=int)
        self._arm_seen[id(arm)] = (arm, self._arm_index[key])
        return self._arm_index[key]

    def _vector(self, value: object, idx: np.ndarray, name: str) -> np.ndarray:
        try:
            arr = float_array(value)
        except (TypeError, ValueError) as exc:
            raise PlantError(f"{name} must be numeric of shape ({idx.size},)") from exc
        if arr.shape != (idx.size,):
            raise PlantError(f"{name} must have shape ({idx.size},); got {arr.shape}")
        if not finite_values(arr):
            raise PlantError(f"{name} must be finite")
        return arr

    # ------------------------------------------------------------------ state
    @property
    def encoder_resolution(self) -> float:
        """Encoder quantum [rad]: readings are rounded to multiples of it (0: exact readings).

        Raises:
            PlantError: on setting a negative or non-finite value (nothing changed).
        """
        return float(self._resolution)

    @encoder_resolution.setter
    def encoder_resolution(self, value: float) -> None:
        self._resolution[()] = _plant_scalar(value, "encoder_resolution", allow_zero=True)

    @property
    def time(self) -> float:
        """Simulated time since the last reset [s]."""
        return float(self.data.time)

    def home(self) -> np.ndarray:
        """Default configuration: the model's ``qpos0`` clipped into the joint ranges (plant order) [rad]."""
        return np.clip(self.model.qpos0[self._qadr], self.q_min, self.q_max)

    def reset(self, q: np.ndarray | None = None, arm: Arm | str | None = None) -> None:
        """Reset the simulation, put the servo joints at rest and start the servos bumplessly.

        Args:
            q: start angles [rad] of ``arm``'s joints (in its joint order), or of every servo
                joint when ``arm`` is None; None for :meth:`home`.
            arm: as for :meth:`joint_index`.

        Raises:
            PlantError: wrong shape, non-finite values, or angles outside the joint ranges.
        """
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = self.home()
        self.set_configuration(self.home() if q is None and arm is None else q, arm)

    def set_configuration(self, q: np.ndarray | None, arm: Arm | str | None = None) -> None:
        """Place ``arm``'s joints at ``q`` [rad] at rest, hold every servo there, preload integrators.

        Other servo joints keep their current angles. Raises :class:`PlantError` as :meth:`reset`.
        """
        idx = self.joint_index(arm)
        if q is not None:
            qv = self._vector(q, idx, "q")
            lo, hi = self.q_min[idx], self.q_max[idx]
            if np.any(qv < lo - 1e-9) or np.any(qv > hi + 1e-9):
                i = int(np.flatnonzero((qv < lo - 1e-9) | (qv > hi + 1e-9))[0])
                raise PlantError(
                    f"q of joint {self.joint_names[idx[i]]!r} = {qv[i]:.6g} is outside its range "
                    f"[{lo[i]:.6g}, {hi[i]:.6g}] [rad]"
                )
            self.data.qpos[self._qadr[idx]] = qv
        self.data.qvel[:] = 0.0
        self.data.qacc_warmstart[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        q_now = self.data.qpos[self._qadr]
        self._ref_start[:] = q_now
        self._ref_end[:] = q_now
        self._ref_slope[:] = 0.0
        self._q_prev[:] = self._encoders()
        # Bumpless start: ki * integral = static holding torque (gravity, at rest) from MuJoCo.
        hold = self.data.qfrc_bias[self._dadr] - self.data.qfrc_passive[self._dadr]
        ki = self.gains.ki
        self._integral[:] = np.divide(hold, ki, out=np.zeros(self.n), where=ki > 0)
        self._tau[:] = 0.0

    def _encoders(self, out: np.ndarray | None = None) -> np.ndarray:
        """Encoder readings of every servo joint, plant order [rad] (a new array, or ``out``)."""
        q = self.data.qpos.take(self._qadr, out=out)
        if self.encoder_resolution > 0.0:
            q /= self.encoder_resolution
            np.round(q, out=q)
            q *= self.encoder_resolution
        return q

    def read_joints(self, arm: Arm | str | None = None) -> np.ndarray:
        """Joint encoder readings [rad], the only arm state the controller gets.

        Args:
            arm: a :class:`qprate.Arm` (readings in its joint order), an arm prefix, or None
                for every servo joint in plant order.

        Returns:
            A new ``(n_arm,)`` array [rad].
        """
        if arm is None:
            return self._encoders()  # a new array in plant order
        return self._encoders()[self.joint_index(arm)]

    def read_joints_into(self, out: np.ndarray, offset: np.ndarray | None = None) -> np.ndarray:
        """Every servo joint's encoder reading plus ``offset``, plant order, written into ``out`` [rad].

        :meth:`read_joints` (``arm`` None) without allocating: the compiled read of MuJoCo's
        ``qpos`` in place, quantised as :meth:`read_joints` (``encoder_resolution``), then
        ``+ offset`` (e.g. a controller's joint-zero errors) when given.

        Args:
            out: ``(n,)`` float64 C-contiguous writable array.
            offset: ``(n,)`` float64 array [rad], or None.

        Returns:
            ``out``.

        Raises:
            PlantError: ``out`` or ``offset`` of the wrong shape or type (nothing written).
        """
        try:
            if _kernel is None:  # pragma: no cover
                np.add(self._encoders(), 0.0 if offset is None else offset, out=out)
                return out
            _kernel.cell_encoders(self.data.qpos, self._qadr64, self._resolution, offset, out)
        except (TypeError, ValueError) as exc:
            raise PlantError(f"read_joints_into needs out and offset as ({self.n},) float64 arrays: {exc}") from exc
        return out

    def command_joined(self, parts: tuple[np.ndarray, ...], offset: np.ndarray | None = None) -> None:
        """:meth:`command` of every servo joint with ``concatenate(parts) - offset`` [rad], without allocating.

        Args:
            parts: a tuple of float64 vectors whose concatenation is ``(n,)`` in plant order
                (e.g. a cell controller's per-arm commanded angles, arms in plant order).
            offset: ``(n,)`` float64 array subtracted [rad], or None.

        Raises:
            PlantError: wrong shapes or types, or non-finite values (nothing changed).
        """
        if _kernel is None:  # pragma: no cover
            self.command(np.concatenate(parts) - (0.0 if offset is None else offset))
            return
        try:
            ok = _kernel.cell_command(offset, self._ref_end, parts)
        except (TypeError, ValueError) as exc:
            raise PlantError(f"q_cmd must be numeric of shape ({self.n},) in parts: {exc}") from exc
        if not ok:
            raise PlantError("q_cmd must be finite")

    def joint_io(self, out: np.ndarray, offset: np.ndarray | None = None) -> tuple[Callable[[], None],
                                                                             Callable[[tuple[np.ndarray, ...]], bool]]:
        """The per-step encoder read and command of every servo joint as two calls without a Python frame.

        For a control loop that reads and commands every servo joint each step with the same
        buffers: ``read()`` is :meth:`read_joints_into` ``(out, offset)``; ``command(parts)`` is
        :meth:`command_joined` ``(parts, offset)`` for trusted inputs, answering False (nothing
        written) for a non-finite value and raising TypeError / ValueError for wrong shapes or
        types (call :meth:`command_joined` then for the named error). Both read the plant's state
        in place (the encoder resolution too) and stay valid for the plant's life.

        Args:
            out: ``(n,)`` float64 C-contiguous writable array, the readings (plant order) [rad].
            offset: ``(n,)`` float64 array [rad] added to the readings and subtracted from the
                commands, or None; kept.

        Raises:
            PlantError: ``out`` or ``offset`` of the wrong shape or type (checked by one read).
        """
        self.read_joints_into(out, offset)
        if _kernel is None:  # pragma: no cover
            def command(parts: tuple[np.ndarray, ...]) -> bool:
                self.command_joined(parts, offset)
                return True
            return partial(self.read_joints_into, out, offset), command
        return (partial(_kernel.cell_encoders, self.data.qpos, self._qadr64, self._resolution, offset, out),
                partial(_kernel.cell_command, offset, self._ref_end))

    def command(self, q_cmd: np.ndarray, arm: Arm | str | None = None) -> None:
        """Set the servo reference of ``arm``'s joints for the next control period.

        Args:
            q_cmd: ``(n_arm,)`` commanded joint angles [rad] to be reached at the end of the
                next :meth:`step`, in ``arm``'s joint order (see :meth:`joint_index`).
            arm: as for :meth:`joint_index`.

        Raises:
            PlantError: wrong shape or non-finite values.
        """
        idx = self.joint_index(arm)
        q = self._vector(q_cmd, idx, "q_cmd")
        self._ref_end[idx] = q

    @property
    def torques(self) -> np.ndarray:
        """Servo torques of the last physics step [N m], plant order (a copy)."""
        return self._tau.copy()

    @property
    def reference(self) -> np.ndarray:
        """Current servo reference angles [rad], plant order (a copy)."""
        return self._ref_end.copy()

    def step(self) -> None:
        """Advance one control period: ``substeps`` physics steps with the servos at the physics rate.

        After the step, MuJoCo's derived quantities (site poses, sensor readings) refer to
        the new state, so encoder readings, site poses and F/T readings are consistent.
        """
        m, d = self.model, self.data
        start, slope = self._ref_start, self._ref_slope
        if self.interpolate:
            np.subtract(self._ref_end, start, out=slope)
            slope *= 1.0 / self.control_period
        else:
            start[:] = self._ref_end
            slope[:] = 0.0
        # The servo law once per sub-step, its torques straight into MuJoCo's ctrl: the compiled
        # law (qprate/_native/plant_io.c) or, without a compiled build, its numpy twin.
        servo, step = (servo_substep if _kernel is None else _kernel.plant_servo), mujoco.mj_step
        state = (d.qpos, self._qadr64, self._resolution, start, slope, self._q_prev, self._integral,
                 self._gain_rows, self.effort, self.timestep, self._tau, self._inv_gear, self._act64, d.ctrl)
        for tj in self._sub_times:
            servo(state, tj)
            step(m, d)
        start[:] = self._ref_end
        mujoco.mj_forward(m, d)

    # ------------------------------------------------------------------ plant-side geometry
    def site_pose(self, name: str) -> np.ndarray:
        """``World_T_site`` of MuJoCo site ``name`` as a ``(4, 4)`` homogeneous matrix [m]."""
        sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, name)
        if sid < 0:
            raise PlantError(f"the model has no site {name!r}")
        out = np.eye(4)
        out[:3, :3] = self.data.site_xmat[sid].reshape(3, 3)
        out[:3, 3] = self.data.site_xpos[sid]
        return out

    def has_site(self, name: str) -> bool:
        """Whether the model has a site called ``name``."""
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, name) >= 0

    def site_id(self, name: str) -> int:
        """MuJoCo id of site ``name``; raises :class:`PlantError` when unknown."""
        sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, name)
        if sid < 0:
            raise PlantError(f"the model has no site {name!r}")
        return int(sid)

    def __repr__(self) -> str:
        return (
            f"Plant(model={self.model_name!r}, joints={self.n}, arms={list(self.arms)}, "
            f"control_rate={self.control_rate:g} Hz, substeps={self.substeps})"
        )


def _plant_scalar(value: object, name: str, *, allow_zero: bool = False) -> float:
    try:
        return positive_scalar(value, name, allow_zero=allow_zero)
    except Exception as exc:  # re-raise the library's validation error as the plant's own
        raise PlantError(str(exc)) from exc
