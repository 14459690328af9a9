"""Calibration errors between a cell controller's model and the plant, and the beam cell's load shares.

* :class:`CalibrationError` and :func:`miscalibrated_arm`: base and joint-zero errors of the
  controller's model of the dual_panda cell (lengths [m], angles [rad], World axes).
* :func:`beam_weights`, :func:`vertical_shares`, :func:`weights_for_vertical_share`: the
  load balancer's weights ``W_i`` for a chosen split of a payload's weight between the arms
  (the weighted wrench distribution of ``docs/equations.md``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .._checks import positive_scalar
from ..arm import Arm
from ..errors import CellSizeError
from ..models import model_path
from .load_balance import LoadBalancer, payload_wrench


@dataclass(frozen=True)
class CalibrationError:
    """Differences between the controller's model of the cell and the plant.

    Attributes:
        base_offsets: ``(2, 3)`` per arm, where the controller believes the base is minus
            where it is, in World axes [m] (applied to the Pinocchio model copy).
        joint_offsets: ``(2, 7)`` per arm, joint-zero errors [rad]: the controller's angle
            is the encoder reading plus this.
    """

    base_offsets: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    joint_offsets: np.ndarray = field(default_factory=lambda: np.zeros((2, 7)))


def miscalibrated_arm(prefix: str, base_offset: Sequence[float] = (0.0, 0.0, 0.0), *,
                      name: str | None = None) -> Arm:
    """A dual_panda arm whose base is displaced by ``base_offset`` (World axes) [m].

    The full URDF model is loaded, then the placement of the arm's first joint and of its
    ``{prefix}base`` frame (both children of the fixed World) are translated by the offset,
    so the whole arm model is shifted rigidly, as a base calibration error would.
    """
    model = pin.buildModelFromUrdf(str(model_path("dual_panda", "urdf")))
    d = np.asarray(base_offset, dtype=float)
    jid = model.getJointId(f"{prefix}joint1")
    if model.parents[jid] != 0:
        raise CellSizeError(f"joint {prefix}joint1 must hang from the fixed World")
    model.jointPlacements[jid] = pin.SE3(np.eye(3), d) * model.jointPlacements[jid]
    fid = model.getFrameId(f"{prefix}base")
    frame = model.frames[fid]
    frame.placement = pin.SE3(np.eye(3), d) * frame.placement
    model.frames[fid] = frame
    label = name if name is not None else f"dual_panda:{prefix.rstrip('_')}"
    return Arm(model, f"{prefix}base", f"{prefix}wrist", name=label)


def beam_weights(shares: Sequence[float], length: float = 0.4) -> list[np.ndarray]:
    """``W_i = diag(1, 1, 1, 1/l^2, 1/l^2, 1/l^2) / s_i`` for relative shares ``s_i`` > 0.

    Forces [1/N^2] and moments [1/(N m)^2] are weighted alike over the length scale
    ``l`` [m] (the grasp lever arm), and arm ``i``'s weight falls with its share.
    """
    scale = np.array([1.0, 1.0, 1.0, 1.0 / length**2, 1.0 / length**2, 1.0 / length**2])
    return [np.diag(scale / positive_scalar(s, "share")) for s in shares]


def vertical_shares(balancer: LoadBalancer, f_p: np.ndarray, world_R_payload: np.ndarray) -> np.ndarray:
    """``(n,)`` fraction of the total vertical force each arm supplies (unbounded optimum)."""
    dist = balancer.solve_closed_form(f_p)
    fz = (world_R_payload @ dist.payload_wrenches[:, :3].T)[2]
    return fz / fz.sum()


def weights_for_vertical_share(payload_T_grasps: Sequence[pin.SE3], share: float, mass: float,
                               com: np.ndarray, length: float = 0.4) -> tuple[list[np.ndarray], float]:
    """Weights :func:`beam_weights` ``(s, 1 - s)`` whose optimum gives arm 1 exactly ``share`` of the weight.

    With grasps that can transmit moments, any split of the vertical load between two
    grasps is statically admissible (the difference is carried by grasp moments), but the
    weighted optimum's split is not ``s : 1 - s`` itself, because the moments it needs are
    also weighted. The relative weight ``s`` is found by bisection (the split is monotonic
    in ``s``) for the level payload (``World_R_P = I``).

    Returns:
        The two weights and ``s``.
    """
    f_p = payload_wrench(mass, com)
    lo, hi = 1e-3, 1.0 - 1e-3
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        got = vertical_shares(LoadBalancer(payload_T_grasps, beam_weights((mid, 1.0 - mid), length)), f_p,
                              np.eye(3))[0]
        lo, hi = (mid, hi) if got < share else (lo, mid)
    s = 0.5 * (lo + hi)
    return beam_weights((s, 1.0 - s), length), s
