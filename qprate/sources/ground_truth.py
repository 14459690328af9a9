"""Ground-truth marker poses from a simulated plant, to test the vision control law without images."""

from __future__ import annotations

from typing import Any

import pinocchio as pin

from ..errors import InvalidParameterError
from .poses import checked_pose


class GroundTruthTargetPose:
    """Ground truth ``L_T_T`` from a simulated plant's site poses (for tests; no image involved).

    This reads the simulator's true poses of the lens site and of the marker site, which a
    real camera does not have; use it to check the image path or to test the control law
    without rendering.

    Args:
        plant: an object with ``site_pose(name) -> (4, 4)`` World poses, e.g.
            :class:`qprate.sim.Plant`.
        lens_site: the lens site (OpenCV convention), e.g. ``"camera"``.
        target_site: the marker site (the T frame), e.g. ``"fiducial/marker"``.
    """

    def __init__(self, plant: Any, lens_site: str = "camera", target_site: str = "fiducial/marker") -> None:
        if not callable(getattr(plant, "site_pose", None)):
            raise InvalidParameterError(f"{plant!r} has no method site_pose(name); cannot give ground truth")
        self.plant = plant
        self.lens_site = lens_site
        self.target_site = target_site
        self.world_T_lens()
        self.world_T_target()

    def world_T_lens(self) -> pin.SE3:
        """True ``World_T_L`` [m]."""
        return checked_pose(self.plant.site_pose(self.lens_site), f"site {self.lens_site!r} pose")

    def world_T_target(self) -> pin.SE3:
        """True ``World_T_T`` [m]."""
        return checked_pose(self.plant.site_pose(self.target_site), f"site {self.target_site!r} pose")

    def read(self) -> pin.SE3:
        """True ``L_T_T = inv(World_T_L) World_T_T`` [m] at the plant's current state."""
        return self.world_T_lens().actInv(self.world_T_target())
