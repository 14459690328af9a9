"""FMA gains and differential factors of the beam cell's phases from the loop model and a margin.

The one place where a phase's FMA setting is chosen (``docs/stability.md``, "The free phases'
gains"), at the phase start and again whenever the cell's stiffness at the MRF changes under it
(a grasp, a release, a move of the MRF). The stiffness is the arms' position servos' at the
current joints (:func:`~qprate.multiarm.cell_stiffness.servo_stiffness`, the proportional
gains of the plant's servos through the arms' Jacobians); the loop model is
:class:`~qprate.safety.loop_model.ForceLoopModel` at the control period with its defaults;
every bound is the monotone one.

* **Joint mode, common loop.** Pressing the payload on a contact, the servos act in parallel:
  the contact loop sees at most ``K_par`` per MRF axis. The common part of the arms'
  corrections is their mean, so its gain on the summed error is ``K_F / n`` and
  ``K_F,j = n margin L_mono / (K_par,jj dt)`` (:func:`margin_gains`).
* **Joint mode, differential loop.** The arms strain the beam between them through their
  servos in series, ``K_ser``; the loop sees ``k_cc = CLOSED_CHAIN_FACTOR diag(K_ser)``
  (:func:`~qprate.multiarm.cell_stiffness.closed_chain_model`), and
  ``beta_j = min(1, margin L_mono / (n / (n - 1) K_F,j k_cc,j dt))``
  (:func:`model_differential`).
* **Joint mode, in contact** (a force phase with ``differential = "contact"``). With the beam
  held in its sockets, one arm's differential correction meets a rigid environment, the contact
  and the other arm; its own servos give, within one period, as ``kp + kd / dt``
  (:func:`~qprate.multiarm.cell_stiffness.contact_chain_stiffness`), so
  ``beta_j = min(1, margin L_stable / (n / (n - 1) K_F,j k_d,j dt))`` at the **stable** bound
  (:func:`contact_differential`; the loop may overshoot, the internal force it moves is not the
  contact's, but it must not ring).
* **Separate mode.** No closed chain: each arm's FMA is a contact loop of its own
  (``K_c = K_F``), against at most its own servos' stiffness ``K_i`` at its MRF (its grasp
  frame), so ``K_F,i,j = margin L_mono / (K_i,jj dt)`` (:func:`separate_margin_gains`).

Frames: every gain and factor per axis of the MRF (joint mode: the shared one; separate: each
arm's own). Units: ``K_F`` [m/(N s) x3, 1/(N m s) x3], ``beta`` [-].
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from ..multiarm.cell_stiffness import closed_chain_model, contact_chain_stiffness, servo_stiffness
from ..safety.loop_model import ForceLoopModel, differential_for_stiffness, gain_for_stiffness
from .cell_report import FmaSetting
from .cell_script import PhaseSpec

if TYPE_CHECKING:
    from .cell import BeamInsertion


@lru_cache(maxsize=8)
def loop_model(dt: float) -> ForceLoopModel:
    """The force loops' :class:`ForceLoopModel` at the control period ``dt`` [s] (its bounds computed once)."""
    return ForceLoopModel(dt)


def servo_gains(run: BeamInsertion) -> list[np.ndarray]:
    """Per arm the ``(nv,)`` proportional gains of its joints' servos on the plant [N m/rad]."""
    return [run.plant.gains.kp[run.plant.joint_index(a)] for a in run.arms]


def margin_gains(run: BeamInsertion, margin: float) -> np.ndarray:
    """Per-arm FMA gains ``K_F`` (6,) that put the joint-mode contact loop at ``margin`` of its monotone bound.

    ``K_F = n margin L_mono / (diag(K_par) dt)`` (module doc) at the current joints and MRF.

    Args:
        run: the cell task, in joint mode.
        margin: fraction of the bound, in ``(0, 1]``.
    """
    k_par, _ = servo_stiffness(run.arms, servo_gains(run))
    k_c = gain_for_stiffness(np.diag(k_par), loop_model(run.dt), margin, loop="contact")
    return len(run.arms) * np.asarray(k_c)


def separate_margin_gains(run: BeamInsertion, margin: float) -> np.ndarray:
    """``(n, 6)`` per arm the FMA gains that put its own contact loop at ``margin`` of the monotone bound.

    Separate mode (module doc): ``K_F,i = margin L_mono / (diag(K_i) dt)``, ``K_i`` arm ``i``'s
    servo stiffness alone at its MRF.
    """
    model = loop_model(run.dt)
    return np.array([gain_for_stiffness(np.diag(servo_stiffness([a], [k])[0]), model, margin, loop="contact")
                     for a, k in zip(run.arms, servo_gains(run), strict=True)])


def model_differential(run: BeamInsertion, gains: np.ndarray, margin: float) -> np.ndarray:
    """``(6,)`` ``beta`` per MRF axis that puts the closed-chain loop of gains ``gains`` at ``margin`` (module doc)."""
    _, k_ser = servo_stiffness(run.arms, servo_gains(run))
    return differential_for_stiffness(gains, closed_chain_model(k_ser), loop_model(run.dt), margin,
                                      arms=len(run.arms))


def servo_derivative_gains(run: BeamInsertion) -> list[np.ndarray]:
    """Per arm the ``(nv,)`` derivative gains of its joints' servos on the plant [N m s/rad]."""
    return [run.plant.gains.kd[run.plant.joint_index(a)] for a in run.arms]


def contact_differential(run: BeamInsertion, gains: np.ndarray, margin: float) -> np.ndarray:
    """``(6,)`` ``beta`` per MRF axis putting the in-contact differential loop of ``gains`` at ``margin`` (module doc).

    Args:
        run: the cell task, in joint mode, with the MRF where the phase runs it.
        gains: ``(6,)`` the arms' FMA gains ``K_F`` [m/(N s) x3, 1/(N m s) x3].
        margin: fraction of the loop's stable bound, in ``(0, 1]``.
    """
    k_d = contact_chain_stiffness(run.arms, servo_gains(run), servo_derivative_gains(run), run.dt)
    return differential_for_stiffness(gains, k_d, loop_model(run.dt), margin, bound="stable", arms=len(run.arms))


def phase_setting(run: BeamInsertion, spec: PhaseSpec) -> FmaSetting:
    """The FMA setting of phase ``spec`` in the cell's current mode, from the log's next step on.

    Gains: the phase's ``fma_gains`` if it names them, else the task's ``[fma] gains``, else the
    model's at ``[fma] margin`` (joint: :func:`margin_gains` for both arms; separate:
    :func:`separate_margin_gains`). The factor (joint mode): the task's ``[fma] differential``
    numbers, or the model's for those gains at its differential margin.
    """
    task = run.task
    joint = run.loop.mode == "joint"
    n = len(run.arms)
    if spec.fma_gains is not None or task.fma_margin is None:
        source = "script"
        gains = np.tile(np.array(task.fma_gains if spec.fma_gains is None else spec.fma_gains), (n, 1))
    elif joint:
        source = "model"
        gains = np.tile(margin_gains(run, task.fma_margin), (n, 1))
    else:
        source = "model"
        gains = separate_margin_gains(run, task.fma_margin)
    if not joint:
        return FmaSetting(run.log.count, "separate", gains, np.full(6, np.nan), f"{source}/-")
    beta, how = differential(run, gains[0])
    return FmaSetting(run.log.count, "joint", gains, beta, f"{source}/{how}")


def differential(run: BeamInsertion, gains: np.ndarray) -> tuple[np.ndarray, str]:
    """The task's ``beta`` for joint-mode gains ``gains`` (6,): ``(beta, "script" or "model")``."""
    task = run.task
    if task.fma_differential is not None:
        return np.array(task.fma_differential, dtype=float), "script"
    margin = task.differential_margin
    assert margin is not None  # BeamTask checks it
    return model_differential(run, gains, margin), "model"


__all__ = [
    "contact_differential",
    "differential",
    "loop_model",
    "margin_gains",
    "model_differential",
    "phase_setting",
    "separate_margin_gains",
    "servo_derivative_gains",
    "servo_gains",
]
