"""Steps 2-4 of the beam cell's control step in one compiled call (:class:`CellMeasurement`).

Per control step of :meth:`qprate.multiarm.plant_loop.BeamCellLoop.step`, after both arms'
kinematics are updated at the measured joints and the shared command is known, one call of
``cell_fma_step`` (``qprate/_native/cell_fma.c``) does, for both arms, what the loop's module doc
describes as its steps 2 to 4 (frames and units as there, ``docs/architecture.md``, "Several arms"):

* both F/T readings ``F_S,i = bias - MuJoCo's wrench`` (S axes about the S origin; a noisy
  sensor is read in Python first, for its random stream), into ``log.wrench_S[k]``;
* both force sources' part of :meth:`~qprate.sources.ForceSource.set_wrench` (a reading with
  NaN or inf is dropped), :meth:`~qprate.sources.ForceSource.contact_wrench` (Eq. 5, with the
  source's constant maps ``X`` and ``X G`` and the arm's ``World_R_Wrist`` of this update;
  ``log.f_mrf[k]`` is its negative, ``F_MRF,i``) and
  :meth:`~qprate.sources.ForceSource.set_desired`, in the sources' own
  :meth:`~qprate.sources.ForceSource.batch_buffers`;
* the load balancing (joint mode): ``F_p = load_scale * weight + task wrench`` in MRF axes with
  the first arm's ``World_R_MRF``, ``F_DES,i = share_map_i F_p`` (``log.f_des[k]``; zero in
  separate mode);
* the FMA corrections ``K_F * (F_DES,i - F_MRF,i)`` as
  :meth:`~qprate.sources.RateSource.contribution_into` gives them (zero for a disabled source, a
  bad sample or a non-finite rate), the :class:`~qprate.multiarm.fma_split.FmaSplit` when one
  is set (joint mode, per-arm FMA), the rotation from each arm's MRF axes into its CRF axes, and
  the sum with the shared twist (per arm, or the mean of the corrections);
* the log row's measurement fields (:data:`~qprate.multiarm.beam_log.COLUMNS`).

Every small product is summed in numpy's order for these arrays, so the compiled step gives the
numbers of the Python one (``tests/test_cell_native.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .._arm_kinematics import IDENTITY3
from .._native._kernel import cell_fma_step
from ..arm import Arm
from ..sources.force import ForceSource
from .beam_log import BeamLog
from .beam_scene import BEAM_MASS
from .fma_split import FmaSplit
from .load_balance import weight_wrench

if TYPE_CHECKING:
    from .beam_scene import BeamScene

#: ``cell_fma_step``'s answer for a shared twist that is not finite (nothing written).
BAD_TWIST = -1
#: Bit of the answer: ``F_DES`` not finite (readings and contact wrenches written, nothing else).
BAD_DESIRED = 4
_NOISY = -2


class CellMeasurement:
    """The compiled steps 2-4 of a two-arm beam loop (module doc), with the plant's arrays kept once.

    Args:
        scene: the plant scene (its MuJoCo data's ``sensordata``, ``site_xmat``, ``xmat``, ``xpos``
            and ``eq_active`` are read in place, and its sensors' ``bias`` and ``noise_std`` through views of
            their :attr:`~qprate.sim.sensors.ForceTorqueSensor.parameters`).
        arms: the two arms, updated before every :meth:`run` (their ``World_R_Wrist`` views are kept).
        forces: their force sources.
        log: the loop's log (row ``k`` of its measurement fields is written).
        share_map: ``(2, 6, 6)`` C-contiguous map ``F_p -> F_DES,i``, kept (the loop refreshes it in place).

    Attributes:
        command: ``(2, 6)`` the step's twists, CRF axes [m/s, rad/s] (rewritten by every :meth:`run`).
    """

    def __init__(self, scene: BeamScene, arms: Sequence[Arm], forces: Sequence[ForceSource], log: BeamLog,
                 share_map: np.ndarray) -> None:
        d, (s1, s2) = scene.plant.data, scene.sensors
        ints = np.array([*s1.addresses, *s2.addresses, s1.site_id, s2.site_id, scene.beam_body, *scene.welds],
                        dtype=np.int64)
        self._scene = (d.sensordata, d.site_xmat, d.xmat, d.xpos, ints, np.array([s1.tool.mass, s2.tool.mass]),
                       d.eq_active, IDENTITY3)
        self._sensors = (s1, s2)
        # views of the sensors' bias and noise_std, kept (ForceTorqueSensor.parameters, rewritten by their setters)
        self._bias = (s1.parameters[:6], s2.parameters[:6])
        self._noise = (s1.parameters[6:], s2.parameters[6:])
        self._arms = (arms[0], arms[1])
        self._forces = (forces[0], forces[1])
        self._buffers = tuple(fs.batch_buffers() for fs in self._forces)
        self._wrist_R = tuple(a.world_R_wrist for a in self._arms)  # live views, refreshed by every update
        self._log = log
        self._share_map = share_map
        self.command = np.zeros((2, 6))

    def run(self, k: int, t: float, x: np.ndarray, joint: bool, per_arm: bool, fma: bool, split: FmaSplit | None,
            mrf_com: np.ndarray, load_scale: float, task_wrench: Any) -> tuple[np.ndarray, int]:
        """Steps 2-4 at plant time ``t`` [s] into row ``k`` of the log (module doc).

        Args:
            k: the log row.
            t: plant time of the measurement [s].
            x: the shared twist, ``(6,)`` float64 in joint mode, ``(2, 6)`` in separate mode (CRF
                axes) [m/s, rad/s].
            joint: joint mode (one shared MRF; load balancing) or separate mode.
            per_arm: hand the controller one twist per arm (else the mean of the corrections).
            fma: the loop's FMA switch.
            split: the FMA split (used in joint mode with per-arm FMA), or None.
            mrf_com: ``(3,)`` the beam's centre of mass in the MRF [m].
            load_scale: the fraction of the beam's weight carried [-].
            task_wrench: ``(6,)`` extra wrench on the beam, MRF axes about the MRF origin [N, N m].

        Returns:
            The command for the controller (:attr:`command`, or its first row for the mean) and
            the compiled step's answer: :data:`BAD_TWIST`, or bit ``i`` whether arm ``i``'s reading
            was finite plus :data:`BAD_DESIRED`. The force sources' state is then that of
            ``set_wrench``, ``set_desired`` and ``contact_wrench`` called in the step.

        Raises:
            TypeError: ``x`` is no float64 array of the mode's shape (nothing written).
        """
        (a0, a1), (f0, f1), (w0, w1) = self._arms, self._forces, self._wrist_R
        (s0, s1), (n0, n1) = self._bias, self._noise
        b0, b1 = f0.batch_inputs(a0), f1.batch_inputs(a1)
        cmd = self.command
        code = cell_fma_step(self._scene, self._log.blocks, self._buffers, k, t, x, b0, b1, s0, s1,
                             n0, n1, w0, w1, a0.world_R_mrf, a1.world_R_mrf,
                             a0.rotation_to("crf"), a1.rotation_to("crf"), self._share_map, mrf_com, BEAM_MASS,
                             load_scale, task_wrench, split, joint, per_arm, fma, 0, a0.update_count,
                             a1.update_count, cmd)
        if code == _NOISY:  # noisy sensors: their random stream, read here, then the step with these readings
            given = 0
            for i, s in enumerate(self._sensors):
                if s.noisy:
                    s.read(out=self._log.wrench_S[k, i])
                    given |= 16 << i
            code = cell_fma_step(self._scene, self._log.blocks, self._buffers, k, t, x, b0, b1, s0, s1,
                                 n0, n1, w0, w1, a0.world_R_mrf, a1.world_R_mrf,
                                 a0.rotation_to("crf"), a1.rotation_to("crf"), self._share_map, mrf_com, BEAM_MASS,
                                 load_scale, task_wrench, split, joint, per_arm, fma, given, a0.update_count,
                                 a1.update_count, cmd)
        return (cmd if per_arm or not joint else cmd[0]), code

    def set_desired(self, mrf_com: np.ndarray, load_scale: float, task_wrench: Any) -> None:
        """``F_DES,i`` of the load balancing set on the force sources as the Python step did (raises for a bad one).

        Raises:
            NonFiniteInputError: a non-finite ``F_DES`` (e.g. from the task wrench).
        """
        f_p = weight_wrench(BEAM_MASS, mrf_com, self._arms[0].world_R_mrf, out=np.zeros(6))
        f_p *= load_scale
        f_p += task_wrench
        with np.errstate(invalid="ignore"):
            fdes = np.matmul(self._share_map, f_p)
        for fs, f in zip(self._forces, fdes, strict=True):
            fs.set_desired(f)
