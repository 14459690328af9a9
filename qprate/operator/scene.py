"""The 3-D view of the operator page: MuJoCo's geoms as viser meshes, moved from the plant's poses.

Every geom of the MuJoCo model (boxes, spheres, capsules, cylinders, ellipsoids, planes and
meshes) becomes one triangle mesh in its geom frame (:func:`geom_mesh`), placed under a
scene frame per body at the geom's pose in the body; each drawn frame the bodies' World
poses (``data.xpos``, ``data.xquat``) move those frames, so the view shows the robots, the
scene and the payload as the plant has them. On top: the MRF, CRF and target frames of each
arm, the F/T wrench as an arrow from the sensor origin (the environment's force on the tool,
World axes, :data:`FORCE_SCALE` metres per newton) and the force reflected to the operator's
grip as an arrow at the MRF (the grip stands for the MRF, ``docs/operator.md``).

Geoms that are invisible (alpha 0) or in MuJoCo's collision-only group 3 are left out. The
scene is lit by viser's default lights without shadows and, unless asked for, without an
image-based environment map: a software-rendered browser spends 10 to 20 s prefiltering an
HDRI environment before it draws its first frame.
Frames are ``World``; lengths [m].
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
import pinocchio as pin
import trimesh

from .rigs import ArmFrames

#: Length of an arrow per newton of force [m/N].
FORCE_SCALE = 0.01
#: Side of the square drawn for an infinite MuJoCo plane [m].
PLANE_SIZE = 4.0
#: Geom group MuJoCo models use for collision-only geoms (not drawn).
COLLISION_GROUP = 3
#: Colours of the arm frames' origins and of the arrows (RGB 0..255).
COLORS = {"mrf": (240, 200, 0), "crf": (120, 120, 255), "target": (40, 220, 120),
          "force": (230, 60, 40), "reflection": (250, 140, 20)}


def geom_mesh(model: mujoco.MjModel, g: int) -> tuple[np.ndarray, np.ndarray] | None:
    """``(vertices (V, 3) [m], faces (F, 3))`` of geom ``g`` in its own frame, or None for a type not drawn."""
    kind = int(model.geom_type[g])
    size = model.geom_size[g]
    gt = mujoco.mjtGeom
    if kind == gt.mjGEOM_BOX:
        mesh = trimesh.creation.box(extents=2.0 * size)
    elif kind == gt.mjGEOM_SPHERE:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=float(size[0]))
    elif kind == gt.mjGEOM_CAPSULE:
        mesh = trimesh.creation.capsule(height=2.0 * float(size[1]), radius=float(size[0]), count=[12, 12])
    elif kind == gt.mjGEOM_CYLINDER:
        mesh = trimesh.creation.cylinder(radius=float(size[0]), height=2.0 * float(size[1]), sections=16)
    elif kind == gt.mjGEOM_ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        mesh.apply_scale(size)
    elif kind == gt.mjGEOM_PLANE:
        half = [s if s > 0 else PLANE_SIZE / 2 for s in size[:2]]
        mesh = trimesh.creation.box(extents=[2 * half[0], 2 * half[1], 1e-3])
        mesh.apply_translation([0.0, 0.0, -5e-4])
    elif kind == gt.mjGEOM_MESH:
        k = int(model.geom_dataid[g])
        v0, nv = int(model.mesh_vertadr[k]), int(model.mesh_vertnum[k])
        f0, nf = int(model.mesh_faceadr[k]), int(model.mesh_facenum[k])
        return model.mesh_vert[v0:v0 + nv].astype(np.float32), model.mesh_face[f0:f0 + nf].astype(np.uint32)
    else:
        return None
    return np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32)


def geom_color(model: mujoco.MjModel, g: int) -> tuple[tuple[int, int, int], float]:
    """RGB (0..255) and opacity of geom ``g`` (its material's colour when it has one)."""
    rgba = model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0 else model.geom_rgba[g]
    rgb = tuple(round(255 * float(np.clip(c, 0.0, 1.0))) for c in rgba[:3])
    return rgb, float(rgba[3])  # type: ignore[return-value]


def drawn_geoms(model: mujoco.MjModel) -> list[int]:
    """The geoms the view draws (visible, not collision-only, of a drawable type)."""
    out = []
    for g in range(model.ngeom):
        if model.geom_rgba[g][3] <= 0.0 or int(model.geom_group[g]) == COLLISION_GROUP:
            continue
        if int(model.geom_type[g]) in (mujoco.mjtGeom.mjGEOM_HFIELD, mujoco.mjtGeom.mjGEOM_SDF):
            continue
        out.append(g)
    return out


def _arrow(start: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """``(1, 2, 3)`` points of an arrow from ``start`` along ``vec`` (a point arrow when ``vec`` is tiny)."""
    end = start + vec if float(np.linalg.norm(vec)) > 1e-6 else start + np.array([0.0, 0.0, 1e-6])
    return np.array([[start, end]], dtype=np.float32)


def _quat(pose: np.ndarray) -> np.ndarray:
    q = pin.Quaternion(pose[:3, :3])
    return np.array([q.w, q.x, q.y, q.z])


class PlantScene:
    """The plant's bodies, frames and arrows in a viser scene (module doc).

    Args:
        scene: a viser scene API (``server.scene``), shared by every browser.
        model: the MuJoCo model whose geoms are drawn.
        arms: number of arms whose frames are drawn.
        environment: a viser HDRI preset name for image-based lighting (e.g. ``"warehouse"``), or
            None (default) for the default lights alone (module doc).
    """

    def __init__(self, scene: Any, model: mujoco.MjModel, arms: int, environment: str | None = None) -> None:
        self.scene = scene
        self.bodies: dict[int, Any] = {}
        self.meshes = 0
        scene.configure_default_lights(enabled=True, cast_shadow=False)  # no shadow maps: light on software GL
        scene.configure_environment_map(hdri=environment)
        scene.add_grid("/ground", width=4.0, height=4.0, cell_size=0.25, plane="xy", position=(0.0, 0.0, 0.0))
        for g in drawn_geoms(model):
            mesh = geom_mesh(model, g)
            if mesh is None:
                continue
            b = int(model.geom_bodyid[g])
            if b not in self.bodies:
                self.bodies[b] = scene.add_frame(f"/plant/body{b}", show_axes=False)
            rgb, alpha = geom_color(model, g)
            scene.add_mesh_simple(f"/plant/body{b}/geom{g}", mesh[0], mesh[1], color=rgb,
                                  opacity=None if alpha >= 1.0 else alpha, position=tuple(model.geom_pos[g]),
                                  wxyz=tuple(model.geom_quat[g]), cast_shadow=False, receive_shadow=False)
            self.meshes += 1
        self.frames: list[dict[str, Any]] = []
        for i in range(arms):
            handles = {
                "mrf": scene.add_frame(f"/arm{i}/mrf", axes_length=0.12, axes_radius=0.006, origin_radius=0.012,
                                       origin_color=COLORS["mrf"]),
                "crf": scene.add_frame(f"/arm{i}/crf", axes_length=0.15, axes_radius=0.005,
                                       origin_color=COLORS["crf"]),
                "target": scene.add_frame(f"/arm{i}/target", axes_length=0.08, axes_radius=0.005,
                                          origin_radius=0.012, origin_color=COLORS["target"]),
                "force": scene.add_arrows(f"/arm{i}/force", _arrow(np.zeros(3), np.zeros(3)), COLORS["force"],
                                          shaft_radius=0.006, head_radius=0.014, head_length=0.03),
                "reflection": scene.add_arrows(f"/arm{i}/reflection", _arrow(np.zeros(3), np.zeros(3)),
                                               COLORS["reflection"], shaft_radius=0.006, head_radius=0.014,
                                               head_length=0.03),
            }
            self.frames.append(handles)

    def update(self, body_pos: np.ndarray, body_quat: np.ndarray, frames: list[ArmFrames]) -> None:
        """Move the bodies, frames and arrows to the plant's state (World)."""
        for b, handle in self.bodies.items():
            handle.position = body_pos[b]
            handle.wxyz = body_quat[b]
        for handles, fr in zip(self.frames, frames, strict=False):
            handles["mrf"].position = fr.world_T_mrf[:3, 3]
            handles["mrf"].wxyz = _quat(fr.world_T_mrf)
            handles["crf"].position = fr.world_T_crf[:3, 3]
            handles["crf"].wxyz = _quat(fr.world_T_crf)
            tgt = handles["target"]
            tgt.visible = fr.world_T_target is not None
            if fr.world_T_target is not None:
                tgt.position = fr.world_T_target[:3, 3]
                tgt.wxyz = _quat(fr.world_T_target)
            origin = fr.sensor_position if fr.sensor_position is not None else fr.world_T_mrf[:3, 3]
            handles["force"].points = _arrow(origin, FORCE_SCALE * fr.force_world)
            handles["reflection"].points = _arrow(fr.world_T_mrf[:3, 3], FORCE_SCALE * fr.reflected_world)
