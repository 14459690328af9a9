"""The beam cell with compliant receptacle nodes: each socket on a vertical spring of stiffness ``k``.

The campaigns' ``contact_stiffness`` axis (``docs/campaigns.md``) needs a contact whose
stiffness along the insertion direction is a known number of newtons per metre. A MuJoCo
contact's own stiffness (``solref``) is normalised by the effective mass of the contact, so
it is no fixed number of N/m on an arm-held beam; instead, as in the force-control study of
``studies/robust`` (point 7), the contact is made stiff and the node it belongs to is put
on a spring:

* both node bodies of ``beam_nodes.xml`` (``node_a``, ``node_b``: floor, walls, chamfers,
  pedestal) get a vertical slide joint ``spring_a`` / ``spring_b`` (World z, range
  :data:`TRAVEL`) of stiffness ``k`` [N/m] and damping ``2 zeta sqrt(k m)`` [N s/m]
  (``m`` the node's mass, ``zeta`` = :data:`DAMPING_RATIO`), gravity compensated, so the
  springs are unloaded at the start;
* every socket face's contact gets ``solref = (`` :data:`SOCKET_TIMECONST` ``, 1)``, the
  stiffest reference the 0.5 ms physics step integrates, so that the spring, softer by
  orders of magnitude, sets the stiffness the arms feel along World z: pressing one beam
  end down with ``F`` [N] moves its node by ``F / k``.

Each beam end rests on its own node, so each arm's force loop along the insertion direction
(World -z) meets one spring of stiffness ``k``: the loop gain of
:func:`~qprate.safety.check_force_gain` is ``K_F k dt`` per arm. The node and element names
are those of :func:`~qprate.multiarm.beam_insertion.build_scene`, so
:class:`~qprate.tasks.cell.BeamInsertion` runs on the scene unchanged (``scene=``).
Units: [m], [N], [s].
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .._checks import positive_scalar
from ..errors import InvalidParameterError

if TYPE_CHECKING:
    from ..multiarm.beam_scene import BeamScene

#: Damping ratio of each node's spring [-].
DAMPING_RATIO = 0.1
#: ``solref`` time constant of the socket faces' contacts in the compliant scene [s].
SOCKET_TIMECONST = 0.001
#: Range of each node's slide joint about its rest height [m].
TRAVEL = 0.05
#: Stiffnesses the scene accepts [N/m] (a node of about 0.65 kg at 1e7 N/m rings at about 620 Hz,
#: near the limit of the 0.5 ms physics step).
STIFFNESS_RANGE = (1.0, 1e7)
#: The node bodies of ``beam_nodes.xml`` that get a spring, and their joints.
NODES = (("node_a", "spring_a"), ("node_b", "spring_b"))


def compliant_scene(stiffness: float, control_rate: float) -> BeamScene:
    """The beam cell of :func:`~qprate.multiarm.beam_insertion.build_scene` with both nodes on springs (module doc).

    Args:
        stiffness: ``k`` of each node's spring [N/m], in :data:`STIFFNESS_RANGE`.
        control_rate: the control rate of the plant [Hz] (the task's).

    Returns:
        A :class:`~qprate.multiarm.beam_scene.BeamScene`.

    Raises:
        InvalidParameterError: ``stiffness`` not a finite number in :data:`STIFFNESS_RANGE`.
        PlantError: the scene does not compose or compile.
    """
    import mujoco

    from ..multiarm.beam_insertion import NODES_ITEM, PRE_INSERT, WORLD_T_NODES
    from ..multiarm.beam_scene import BeamScene
    from ..resources import models_dir
    from ..sim.scene import SceneItem

    k = positive_scalar(stiffness, "contact_stiffness")
    if not STIFFNESS_RANGE[0] <= k <= STIFFNESS_RANGE[1]:
        raise InvalidParameterError(f"contact_stiffness must be in [{STIFFNESS_RANGE[0]:g}, {STIFFNESS_RANGE[1]:g}] "
                                    f"N/m; got {k:g}")
    spec = mujoco.MjSpec.from_file(str(models_dir() / "scenes" / f"{NODES_ITEM}.xml"))
    spec.compiler.texturedir = str(models_dir() / "textures")  # the file is written elsewhere
    masses = node_masses(spec)
    for (body_name, joint_name), mass in zip(NODES, masses, strict=True):
        body = spec.body(body_name)
        body.gravcomp = 1.0
        body.add_joint(name=joint_name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0.0, 0.0, 1.0], stiffness=k,
                       damping=2.0 * DAMPING_RATIO * math.sqrt(k * mass), range=[-TRAVEL, TRAVEL], limited=1)
        for geom in body.geoms:
            if geom.contype or geom.conaffinity:
                geom.solref = [SOCKET_TIMECONST, 1.0]
    with tempfile.TemporaryDirectory(prefix="qprate-nodes-") as folder:
        path = Path(folder) / f"{NODES_ITEM}.xml"
        path.write_text(spec.to_xml(), encoding="utf-8")
        item = SceneItem(str(path), pos=tuple(WORLD_T_NODES.translation), rpy=(0.0, 0.0, 0.0), name=NODES_ITEM)
        return BeamScene(PRE_INSERT, extra=[item], control_rate=control_rate)


def node_masses(spec: Any) -> list[float]:
    """The masses of the node bodies of :data:`NODES` [kg] (``spec``: the ``mujoco.MjSpec`` of ``beam_nodes.xml``)."""
    import mujoco

    model = spec.compile()
    return [float(model.body_subtreemass[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b)]) for b, _ in NODES]


__all__ = ["DAMPING_RATIO", "NODES", "SOCKET_TIMECONST", "STIFFNESS_RANGE", "TRAVEL", "compliant_scene", "node_masses"]
