"""Online stiffness of a two-arm cell holding one payload: its contact and its closed chain.

Per joint-mode control step, from what the controller knows (``docs/stability.md``, "Online
stiffness estimate"):

* ``F_i``: the payload's wrench on tool ``i`` (the gravity-compensated F/T reading moved to the
  shared MRF, MRF axes about the MRF origin [N, N m]; ``-F_MRF,i`` of
  :class:`~qprate.multiarm.beam_log.BeamLog`);
* ``dx_i = blockdiag(R, R)^T (J_MRF,i qdot_i) dt``: the displacement of arm ``i``'s MRF that its
  **commanded** joint rates ``qdot_i`` [rad/s] produce over the period ``dt`` [s] (Eq. 1, the
  arm's wrist Jacobian at the measured joints shifted to the MRF origin), in its MRF axes
  (``R = World_R_MRF,i``) [m, rad].

Two estimators of :mod:`qprate.sources.stiffness` take them:

* the **contact** stiffness ``k`` (the payload against its environment, the servos in series):
  the environment's wrench on the payload, ``C = F_1 + F_2 + F_carry`` (quasi-static; ``F_carry``
  the wrench the arms apply to carry the payload's modelled weight, :func:`weight_wrench`, so
  that ``C`` is zero in free space and the estimator's contact gate leaves free motion out),
  against the common displacement ``(dx_1 + dx_2) / 2``, ``dC = -k d((dx_1 + dx_2) / 2)``;
* the **closed-chain** stiffness ``k_cc`` (the arms against each other through the payload): the
  internal wrench ``(F_1 - F_2) / 2`` against the relative displacement ``dx_1 - dx_2``.

Both are per MRF axis ([N/m] x3, [N m/rad] x3), start at zero (nothing known) and change only
when an axis moved enough while loaded (the estimators' gates).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .._checks import positive_scalar
from ..errors import CellSizeError, InputShapeError
from ..sources.stiffness import ClosedChainStiffnessEstimator, StiffnessEstimator
from .cell import mrf_jacobian

#: Motion an increment needs per axis [m x3, rad x3] (a few control steps at a slow approach).
MIN_MOTION = np.array([2e-4, 2e-4, 2e-4, 1e-3, 1e-3, 1e-3])
#: Load an axis needs to count as loaded [N x3, N m x3].
MIN_FORCE = np.array([0.5, 0.5, 0.5, 0.05, 0.05, 0.05])

#: The closed chain's effective stiffness over its static value: ``k_cc = CLOSED_CHAIN_FACTOR K_ser``
#: per MRF axis. Identified on the ``force_stability`` map (``docs/stability.md``, "Measured against
#: the plant"): its boundary puts ``k_cc`` at 7.4e3 N/m along the insertion direction (the upper end
#: of the 5.6e3-7.4e3 N/m it allows), against 6.6e2 N/m of the servos' static stiffness in series
#: (:func:`servo_stiffness`) at that pose: 7.4e3 / 6.6e2 = 11.2. The servos' damping and the links'
#: inertia stiffen the chain at the loop's frequencies; measured along that axis only, taken for all.
CLOSED_CHAIN_FACTOR = 11.2


def servo_stiffness(arms: Sequence[Any], kp: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The stiffness the arms' position servos give the shared MRF: in parallel and in series.

    Arm ``i``'s servos of proportional gains ``Kp_i`` [N m/rad] make its MRF a spring of compliance
    ``C_i = J_i Kp_i^-1 J_i^T`` (``J_i`` the ``(6, nv)`` Jacobian of its MRF twist, in MRF axes about
    the MRF origin, at its last update). Pressing the payload on a rigid contact, the arms act in
    parallel: ``K_par = sum_i C_i^-1``, the largest stiffness the contact loop can see (the contact
    in series with it only lowers it). Straining the payload between two arms, they act in series:
    ``K_ser = (C_1 + C_2)^-1``, the static closed-chain stiffness (``docs/stability.md``: the
    closed chain's stiffness at the loop's frequencies is higher than this static value).

    Args:
        arms: the arms, updated, sharing one MRF.
        kp: per arm the ``(nv,)`` proportional servo gains of its joints [N m/rad], > 0.

    Returns:
        ``(K_par, K_ser)``, each ``(6, 6)`` [N/m, N, N m/rad] (``K_ser`` only for two arms, else NaN).

    Raises:
        InputShapeError: a gain vector of the wrong length, or a gain that is not > 0.
    """
    comps = []
    for arm, k in zip(arms, kp, strict=True):
        k = np.asarray(k, dtype=float)
        if k.shape != (arm.nv,) or not np.all(np.isfinite(k)) or np.any(k <= 0):
            raise InputShapeError(f"servo gains of {arm.name!r} must be {arm.nv} numbers > 0 [N m/rad]; got {k}")
        jac = mrf_jacobian(arm)  # the MRF origin's twist (Eq. 1), World axes
        rot = arm.world_R_mrf
        jac = np.vstack([rot.T @ jac[:3], rot.T @ jac[3:]])  # MRF axes
        comps.append(jac @ (jac.T / k[:, None]))
    k_par = sum(np.linalg.inv(c) for c in comps)
    k_ser = np.linalg.inv(comps[0] + comps[1]) if len(comps) == 2 else np.full((6, 6), np.nan)
    return np.asarray(k_par), k_ser


def closed_chain_model(k_ser: np.ndarray) -> np.ndarray:
    """``(6,)`` the closed-chain stiffness per MRF axis the loop model takes: ``CLOSED_CHAIN_FACTOR diag(K_ser)``.

    Args:
        k_ser: ``(6, 6)`` the servos' static stiffness in series, ``K_ser`` of :func:`servo_stiffness`
            [N/m, N, N m/rad].

    Returns:
        ``k_cc`` [N/m x3, N m/rad x3] (``docs/stability.md``, "The free phases' gains").

    Raises:
        InputShapeError: ``k_ser`` not ``(6, 6)`` finite numbers.
    """
    k = np.asarray(k_ser, dtype=float)
    if k.shape != (6, 6) or not np.all(np.isfinite(k)):
        raise InputShapeError(f"k_ser must be (6, 6) finite numbers (two arms' series stiffness); got shape {k.shape}")
    return CLOSED_CHAIN_FACTOR * np.diag(k).copy()

def contact_chain_stiffness(arms: Sequence[Any], kp: Sequence[np.ndarray], kd: Sequence[np.ndarray],
                            dt: float) -> np.ndarray:
    """``(6,)`` per MRF axis the stiffness the differential loop meets with the payload in contact.

    With the payload held in its contact (a beam in its sockets), one arm's differential correction
    pushes against a rigid environment: the contact and the other arms. Only that arm's own servos
    give, and within one control period they give less than their proportional gains say: the
    plant's servo law (``docs/plant.md``) feeds the slope of the interpolated reference to its
    derivative term, so a reference step ``dq`` spread over the period ``dt`` meets the torque
    ``(kp + kd / dt) dq`` at once. Per arm the stiffness at the MRF is ``K_i`` of
    :func:`servo_stiffness` with the gains ``kp_i + kd_i / dt``; the loop model takes the largest
    over the arms, per axis: ``k_d,j = max_i (K_i)_jj`` (``docs/stability.md``, "In contact").

    Args:
        arms: the arms, updated, sharing one MRF.
        kp: per arm the ``(nv,)`` proportional servo gains [N m/rad], > 0.
        kd: per arm the ``(nv,)`` derivative servo gains [N m s/rad], >= 0.
        dt: control period [s], > 0.

    Returns:
        ``k_d`` [N/m x3, N m/rad x3].

    Raises:
        InputShapeError: a gain vector of the wrong length, or a gain out of range.
        InvalidParameterError: ``dt`` not > 0.
    """
    period = positive_scalar(dt, "dt")
    out = np.zeros(6)
    for arm, p, d in zip(arms, kp, kd, strict=True):
        d = np.asarray(d, dtype=float)
        if d.shape != (arm.nv,) or not np.all(np.isfinite(d)) or np.any(d < 0):
            raise InputShapeError(f"derivative servo gains of {arm.name!r} must be {arm.nv} numbers >= 0 "
                                  f"[N m s/rad]; got {d}")
        k_i, _ = servo_stiffness([arm], [np.asarray(p, dtype=float) + d / period])
        np.maximum(out, np.diag(k_i), out=out)
    return out


class CellStiffness:
    """The contact and closed-chain stiffness of a two-arm cell, estimated online (module doc).

    Args:
        dt: control period [s], > 0.
        forgetting: the estimators' forgetting factor in ``(0, 1]``.

    Attributes:
        contact: the contact estimator (:class:`~qprate.sources.StiffnessEstimator`).
        closed_chain: the closed-chain estimator (:class:`~qprate.sources.ClosedChainStiffnessEstimator`).
    """

    def __init__(self, dt: float, *, forgetting: float = 0.98) -> None:
        self.dt = positive_scalar(dt, "dt")
        self.contact = StiffnessEstimator(forgetting=forgetting, min_motion=MIN_MOTION, min_force=MIN_FORCE)
        self.closed_chain = ClosedChainStiffnessEstimator(forgetting=forgetting, min_motion=MIN_MOTION,
                                                          min_force=MIN_FORCE)
        self._dx = np.zeros((2, 6))
        self._tw = np.zeros(6)
        self._sum = np.zeros(6)
        self._mean = np.zeros(6)

    def update(self, arms: Sequence[Any], wrenches: np.ndarray, qdot: Sequence[np.ndarray],
               carry: np.ndarray | None = None) -> None:
        """Take one joint-mode step.

        Args:
            arms: the two arms, updated at this step's measured joints, sharing one MRF.
            wrenches: ``(2, 6)`` the payload's wrench on each tool, MRF axes about the MRF origin [N, N m].
            qdot: per arm the ``(nv,)`` joint rates commanded at this step [rad/s].
            carry: ``(6,)`` the wrench the arms apply to carry the payload's weight, same axes
                [N, N m] (None: zero, a weightless payload).

        Raises:
            CellSizeError: not two arms.
            InputShapeError: ``wrenches`` not ``(2, 6)``.
        """
        if len(arms) != 2 or len(qdot) != 2:
            raise CellSizeError(f"the cell stiffness needs two arms; got {len(arms)}")
        if np.shape(wrenches) != (2, 6):
            raise InputShapeError(f"wrenches must have shape (2, 6); got {np.shape(wrenches)}")
        dx, tw = self._dx, self._tw
        for i, (arm, qd) in enumerate(zip(arms, qdot, strict=True)):
            tw[:] = arm.mrf_twist_values(qd)  # World axes, at the MRF origin
            np.dot(tw.reshape(2, 3), arm.world_R_mrf, out=dx[i].reshape(2, 3))  # MRF axes
        dx *= self.dt
        np.add(wrenches[0], wrenches[1], out=self._sum)
        if carry is not None:
            self._sum += carry
        np.add(dx[0], dx[1], out=self._mean)
        self._mean *= 0.5
        self.contact.update(self._sum, self._mean)
        self.closed_chain.update(wrenches[0], wrenches[1], dx[0], dx[1])

    @property
    def contact_stiffness(self) -> np.ndarray:
        """``(6,)`` the contact stiffness per MRF axis [N/m x3, N m/rad x3] (read-only)."""
        return self.contact.stiffness

    @property
    def closed_chain_stiffness(self) -> np.ndarray:
        """``(6,)`` the closed-chain stiffness per MRF axis [N/m x3, N m/rad x3] (read-only)."""
        return self.closed_chain.stiffness

    def reset(self) -> None:
        """Forget both estimates (e.g. after a release, or when the MRF moves)."""
        self.contact.reset()
        self.closed_chain.reset()
