"""Force reflection to a hand controller (paper section 2.5, Eq. 6).

The operator should feel what the tool feels: the reflected wrench is the **wrench the
environment exerts on the tool** (:meth:`qprate.sources.force.ForceSource.contact_wrench`,
MRF axes about the MRF origin), scaled per axis by ``K_FR`` (6,) >= 0 [dimensionless, or
N/N and N m/(N m) when the device scales the task], and made to act on the operator's hand
at the hand controller's grip. The grip stands for the MRF: the components of the wrench
are taken either in the grip's own axes (``device_coords="grip"``, natural when the
joystick commands MRF-axis rates) or in the axes of the device base
(``device_coords="base"``, natural when it commands rates in a fixed frame such as the
CRF, after rotating the wrench into that frame with
:func:`qprate.sources.base.change_coords`).

With ``F_G`` that wrench at the grip origin in grip axes, the hand controller's Jacobian
is that of its wrist relative to its base (``J_HC``, wrist axes), so the wrench is moved to
the wrist origin with the rigid transform ``Wrist_T_Grip.act(pin.Force(F_G))`` (as Eq. 5)
and::

    tau = J_HC^T F_W                                         (Eq. 6)   [N m]

are the joint torques with which the device's motors make the grip exert ``F_G`` on the
hand (Craig's static duality ``tau = J^T F``). "The torques push the hand away from the
contact" then has this precise meaning: with the device at rest and gravity-compensated,
the grip's initial spatial acceleration ``a = J M^-1 tau`` (``M`` the device's joint-space
inertia) satisfies ``F_G . a = tau^T M^-1 tau > 0`` whenever ``tau != 0``; for a pure force
``F_G = (f, 0)`` the grip's linear acceleration has a positive component along ``f``, the
direction in which the environment pushes the tool, i.e. out of the contact.

Torques are saturated by scaling the whole vector (direction kept) so that no joint exceeds
its effort limit (the model's by default).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin

from .._checks import as_vector, nonnegative_vector
from ..arm import Arm
from ..errors import FrameError, InvalidParameterError
from ..resources import models_dir

DeviceCoords = Literal["grip", "base"]

#: A well-conditioned configuration of ``qprate/data/models/hand_controller.urdf`` [rad].
HAND_CONTROLLER_HOME = np.array([0.0, 0.2, 0.3, 0.0, 0.3, 0.0])
HAND_CONTROLLER_HOME.flags.writeable = False


def hand_controller_path() -> Path:
    """Path of the shipped hand-controller model ``hand_controller.urdf`` (in :func:`qprate.resources.models_dir`)."""
    return models_dir() / "hand_controller.urdf"


def load_hand_controller(grip_frame: str = "hc_grip") -> Arm:
    """An :class:`~qprate.Arm` of the shipped hand controller, base ``hc_base`` to wrist ``hc_link6``.

    Its MRF is set to ``grip_frame`` (the handle), so ``arm.wrist_T_mrf`` is ``Wrist_T_Grip``.
    """
    arm = Arm.from_file(hand_controller_path(), "hc_base", "hc_link6", name="hand_controller")
    arm.set_mrf(grip_frame)
    return arm


class ForceReflection:
    """Eq. 6 joint torques of a force-reflecting hand controller.

    Args:
        hand_controller: an :class:`~qprate.Arm` of the device from its base to its wrist
            (default: :func:`load_hand_controller`).
        gains: ``K_FR``, scalar or (6,) >= 0 per axis ``(fx, fy, fz, mx, my, mz)``.
        grip_frame: frame of the handle, rigid with the device's wrist; it becomes the
            device arm's MRF.
        device_coords: ``"grip"`` or ``"base"``: the axes the reflected wrench's components
            are taken in at the grip.
        max_torque: (nv,) > 0 per-joint torque bound [N m], ``"model"`` for the model's
            effort limits, or None for no saturation.

    Raises:
        InvalidParameterError / InputShapeError / NonFiniteInputError: malformed parameter.
        FrameError: a grip frame that is unknown or not rigid with the wrist.
    """

    def __init__(
        self,
        hand_controller: Arm | None = None,
        gains: float | np.ndarray = 1.0,
        *,
        grip_frame: str = "hc_grip",
        device_coords: DeviceCoords = "grip",
        max_torque: np.ndarray | Literal["model"] | None = "model",
    ) -> None:
        k_fr = nonnegative_vector(gains, 6, "K_FR (force-reflection gains)")
        if device_coords not in ("grip", "base"):
            raise FrameError(f"device_coords {device_coords!r} unknown; allowed: 'grip', 'base'")
        hc = load_hand_controller(grip_frame) if hand_controller is None else hand_controller
        if hand_controller is not None:
            hc.set_mrf(grip_frame)
        if isinstance(max_torque, str):
            if max_torque != "model":
                raise InvalidParameterError(f"max_torque must be an (nv,) array, 'model' or None; got {max_torque!r}")
            limit: np.ndarray | None = np.asarray(hc.model.effortLimit, dtype=float).copy()
        elif max_torque is None:
            limit = None
        else:
            limit = as_vector(max_torque, hc.nv, "max_torque")
        if limit is not None and np.any(~(limit > 0.0)):
            raise InvalidParameterError(f"max_torque must be > 0 for every joint; got {limit.tolist()}")
        self.hand_controller = hc
        self.gains = k_fr
        self.device_coords: DeviceCoords = device_coords
        self.max_torque = limit
        self.saturation = 1.0
        self._wrist_T_grip = hc.wrist_T_mrf

    @property
    def nv(self) -> int:
        """Number of device joints."""
        return self.hand_controller.nv

    def grip_wrench(self, wrench: np.ndarray) -> np.ndarray:
        """(6,) ``F_G = K_FR * F`` in grip axes about the grip origin [N, N m].

        Uses the device's last :meth:`~qprate.Arm.update` when ``device_coords="base"``.

        Args:
            wrench: (6,) the environment's wrench on the tool, components in the axes named
                by ``device_coords`` [N, N m].
        """
        w = self.gains * as_vector(wrench, 6, "reflected wrench")
        if self.device_coords == "base":
            hc = self.hand_controller
            rot = pin.SE3(hc.rotation_to("mrf") @ hc.rotation_to("base").T, np.zeros(3))
            w = rot.act(pin.Force(w)).vector
        return w

    def wrist_wrench(self, wrench: np.ndarray) -> np.ndarray:
        """(6,) the grip wrench moved to the device wrist (wrist axes, wrist origin): ``Wrist_T_Grip.act``."""
        return self._wrist_T_grip.act(pin.Force(self.grip_wrench(wrench))).vector

    def torques(self, q: np.ndarray, wrench: np.ndarray, *, saturate: bool = True) -> np.ndarray:
        """Eq. 6 joint torques ``tau = J_HC^T Wrist_T_Grip.act(K_FR * F)`` [N m].

        Args:
            q: (nv,) device joint angles [rad]; the device arm is updated at ``q``.
            wrench: (6,) the environment's wrench on the tool (see :meth:`grip_wrench`).
            saturate: scale ``tau`` uniformly into ``max_torque`` (the factor is kept in
                :attr:`saturation`, 1 when not saturated).

        Returns:
            A new (nv,) array of joint torques.
        """
        hc = self.hand_controller
        q = hc.check_configuration(q, "hand-controller q")
        w = as_vector(wrench, 6, "reflected wrench")
        hc.update(q)
        tau = hc.jacobian("wrist").T @ self.wrist_wrench(w)
        self.saturation = 1.0
        if saturate and self.max_torque is not None:
            ratio = float(np.max(np.abs(tau) / self.max_torque))
            if ratio > 1.0:
                self.saturation = 1.0 / ratio
                tau *= self.saturation
        return tau
