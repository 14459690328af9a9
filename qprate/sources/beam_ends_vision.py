"""Both ends of a long payload servoed at once (docs/equations.md, "Vision", "Both ends of a beam").

:class:`~qprate.sources.relative_vision.RelativeVisionSource` servoes one point of a payload (a
beam end) to its stored pose relative to a target marker. A long payload held by two arms and
inserted at both ends (a beam into two sockets) needs both ends placed: servoing them one after
the other leaves each a little off, because an orientation correction at one end swings the
other end about it. This source takes both ends' measurements at once, each from its own
camera's image of its own target marker and the payload's marker near that end (exactly what a
:class:`RelativeVisionSource` measures; the source keeps one per end, :attr:`BeamEndsVisionSource.ends`),
and gives ONE twist of the MRF, a point of the payload between the ends, that moves both ends
towards their stored poses together.

Frames:

* ``C``, the MRF (rigid with the payload);
* per end ``i`` (A = 0, B = 1): ``T_i`` its target marker, ``M_i`` the payload's marker near it
  (``cv2.aruco`` convention, :mod:`qprate.sources.marker`), ``E_i`` the end's frame, rigid with
  the payload: ``M_i_T_E_i`` (the constructor's ``marker_T_ends``) and ``C_T_E_i``
  (``mrf_T_ends``), both the payload's geometry.

Per end, the relative error of :class:`RelativeVisionSource` with ``E_i`` as its MRF:
``e_i = (e_p, e_o)`` in ``T_i`` axes [m, rad], towards ``E_i``'s pose in the stored image.
Both ends' errors are rotated into the common axes, those of C, through the measured poses
(``E_i_R_T_i = inv(T_i_R_E_i)``, measured) and the geometry (``C_R_E_i``)::

    eps_i = C_R_E_i E_i_R_T_i e_i                      (both halves)   [m, rad], C axes

With the ends' positions ``p_i = C_p_E_i``, ``r = p_B - p_A`` (from end A to end B) and their
midpoint ``m = (p_A + p_B) / 2``, all in C axes [m], the raw command ``u = (u_v, u_w)`` is::

    u_v = (eps_A,p + eps_B,p) / 2                                               [m]
    u_w = r x (eps_B,p - eps_A,p) / |r|^2  +  r_hat r_hat^T (eps_A,o + eps_B,o) / 2  [rad]

the mean position error, the rotation that turns the segment A-B towards the difference of the
ends' position errors (the least-squares rigid rotation across ``r``; over a 0.7 m lever it is
better measured than either marker's orientation), and the roll about ``r_hat = r / |r|``,
which positions cannot see, from the ends' orientation errors. With per-axis gains ``K``
[1/s] (C axes)::

    w = K_w * u_w,   v = K_v * u_v - w x m                                        [rad/s, m/s]

is the twist of the MRF origin in MRF (C) axes, relative to the targets (fixed relative to the
CRF, so relative to the CRF): the ends' midpoint moves at ``K_v * u_v``, and with equal gains
``k`` end ``i`` moves at ``k (eps_i,p -/+ d_par / 2)``, ``d_par`` the part of
``eps_B,p - eps_A,p`` along ``r`` (a rigid payload cannot stretch: that part is split). A
translation error of the payload gives ``v = K_v * eps_p``, ``w = 0``; a yaw ``theta`` of a
beam about its centre (axis normal to ``r`` through ``m``) gives ``w = -K_w sin(theta)`` about
that axis and ``v = 0`` (``tests/test_beam_ends_vision.py``). Optional norm bounds
(``max_linear`` [m/s], ``max_angular`` [rad/s]) then scale each half, as the other vision
sources (:func:`~qprate.sources.marker_servo.bound_twist`).

Statuses: those of the ends' sources (``"no_reference"``, ``"no_target"``, ``"no_input"``,
``"stale"``, ...; :mod:`qprate.sources.marker_servo`): while either end has no valid
measurement the source contributes exactly zero, with the status of that end (the first of
:data:`STATUS_ORDER` when both lack one); :attr:`BeamEndsVisionSource.end_statuses` gives both.
A malformed image, pose or end index raises a named error and changes nothing.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .._checks import as_array, positive_scalar
from .._fastmath import cross3, rotate_halves
from ..arm import Arm
from ..errors import InvalidParameterError
from .base import (
    STATUS_DISABLED,
    STATUS_NO_INPUT,
    STATUS_NO_TARGET,
    STATUS_NON_FINITE,
    STATUS_OK,
    STATUS_STALE,
    Clock,
    RateSource,
)
from .marker import Intrinsics, MarkerDetector, MarkerPose
from .marker_servo import STATUS_NO_REFERENCE, bound_twist
from .poses import checked_pose
from .relative_vision import RelativeVisionSource

__all__ = ["END_LABELS", "STATUS_ORDER", "BeamEndsVisionSource", "RigidEndsError"]

#: Labels of the ends, in index order.
END_LABELS = ("a", "b")
#: The order in which the ends' statuses are reported when both ends lack a valid measurement.
STATUS_ORDER = (STATUS_DISABLED, STATUS_NO_REFERENCE, STATUS_NO_TARGET, STATUS_NO_INPUT, STATUS_STALE,
                STATUS_NON_FINITE)
#: Shortest distance between the two ends [m]: ``r`` must give the rotation a lever.
MIN_SPAN = 1e-3


@dataclass(frozen=True)
class RigidEndsError:
    """The ends' errors split into what a rigid motion of the payload corrects and what it cannot (C axes).

    Attributes:
        ends: ``(2, 3)`` per end the position error the commanded motion removes,
            ``u_v + u_w x (p_i - m)`` [m] (with equal gains each decays at the gain's rate);
            it differs from ``eps_i,p`` by the end's half of the stretch along ``r_hat``.
        rotation: ``(3,)`` ``u_w``, the rotation still to be made [rad].
        stretch: ``r_hat . (eps_B,p - eps_A,p)`` [m]: how much the measured distance between the
            ends differs from the stored one (measurement error; no rigid motion changes it).
    """

    ends: np.ndarray
    rotation: np.ndarray
    stretch: float


def _pair(value: object, label: str) -> tuple[object, object]:
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise InvalidParameterError(f"{label} must be a pair (end A, end B); got {value!r:.80}")
    return value[0], value[1]


class BeamEndsVisionSource(RateSource):
    """One MRF twist that servoes both ends of a payload to their stored poses at two targets (module doc).

    Args:
        gains: ``K``, scalar or (6,) per MRF axis ``(vx, vy, vz, wx, wy, wz)`` [1/s], >= 0.
        targets: ``(T_A, T_B)`` detectors of the ends' target markers.
        markers: ``(M_A, M_B)`` detectors of the payload's markers near the ends (each of its
            target's dictionary, another id than its target).
        marker_T_ends: ``(M_A_T_E_A, M_B_T_E_B)``, each end's frame in its marker's frame [SE3, m].
        mrf_T_ends: ``(C_T_E_A, C_T_E_B)``, the ends' frames in the MRF's frame [SE3, m];
            at least :data:`MIN_SPAN` apart.
        intrinsics: ``(K_A, K_B)``, default intrinsics of each end's camera (None: to be given per call).
        max_linear: bound on the norm of the MRF's commanded linear velocity [m/s] (None: none).
        max_angular: bound on the norm of its commanded angular velocity [rad/s] (None: none).
        timeout: age limit of each end's measurement [s], > 0, or None for none.
        name: the source's name (its ends' sources are ``name + ".end_a"`` / ``".end_b"``).
        enabled: initial switch state.
        clock: monotonic clock [s] (the ends' too).

    Raises:
        InputShapeError / NonFiniteInputError / InvalidParameterError: a malformed parameter, a
            pair that is not two items, detectors as :class:`RelativeVisionSource` refuses them,
            a pose that is no proper rigid transform, or ends closer than :data:`MIN_SPAN`.
    """

    gain_field = "K_V"

    def __init__(
        self,
        gains: float | np.ndarray = 1.0,
        *,
        targets: Sequence[MarkerDetector],
        markers: Sequence[MarkerDetector],
        marker_T_ends: Sequence[pin.SE3 | np.ndarray],
        mrf_T_ends: Sequence[pin.SE3 | np.ndarray],
        intrinsics: Sequence[Intrinsics | np.ndarray | None] = (None, None),
        max_linear: float | None = None,
        max_angular: float | None = None,
        timeout: float | None = 0.2,
        name: str = "beam_ends_vision",
        enabled: bool = True,
        clock: Clock = time.monotonic,
    ) -> None:
        tgt, mk = _pair(targets, "targets"), _pair(markers, "markers")
        m_t_e = [checked_pose(p, f"marker_T_ends[{i}]") for i, p in enumerate(_pair(marker_T_ends, "marker_T_ends"))]
        k = _pair(intrinsics, "intrinsics")
        c_t_e = [checked_pose(p, f"mrf_T_ends[{i}]") for i, p in enumerate(_pair(mrf_T_ends, "mrf_T_ends"))]
        span = c_t_e[1].translation - c_t_e[0].translation
        if np.linalg.norm(span) < MIN_SPAN:
            raise InvalidParameterError(f"mrf_T_ends put the ends {np.linalg.norm(span):.3g} m apart; they must be at "
                                        f"least {MIN_SPAN:g} m apart (the rotation across them needs a lever)")
        lin = None if max_linear is None else positive_scalar(max_linear, "max_linear")
        ang = None if max_angular is None else positive_scalar(max_angular, "max_angular")
        super().__init__(name, gains, coords="mrf", enabled=enabled, clock=clock)
        self._cross_tmp = np.zeros(3)  # scratch of the per-step cross products
        # Each end: a RelativeVisionSource of unit gains and no bounds, whose contribution is
        # the end's error in its own (measured) axes, E_i_R_T_i e_i, with its statuses.
        self._ends = tuple(
            RelativeVisionSource(1.0, target=tgt[i], marker=mk[i], marker_T_mrf=m_t_e[i],  # type: ignore[arg-type]
                                 intrinsics=k[i], timeout=timeout,  # type: ignore[arg-type]
                                 name=f"{name}.end_{END_LABELS[i]}", clock=clock)
            for i in range(2))
        self.max_linear = lin
        self.max_angular = ang
        self.timeout = timeout
        self._mrf_R_ends = tuple(p.rotation.copy() for p in c_t_e)
        self._mrf_T_ends = tuple(c_t_e)
        self._span = span
        self._span_sq = float(span @ span)
        self._axis = span / np.sqrt(self._span_sq)
        self._midpoint = 0.5 * (c_t_e[0].translation + c_t_e[1].translation)
        self._eps = np.zeros((2, 6))
        self._end_rates = (np.zeros(6), np.zeros(6))  # the ends' contributions of the step, their own axes
        self._span_values = tuple(span.tolist())
        self._axis_values = tuple(self._axis.tolist())
        self._statuses = (STATUS_NO_REFERENCE, STATUS_NO_REFERENCE)

    # ------------------------------------------------------------------ geometry
    @property
    def ends(self) -> tuple[RelativeVisionSource, RelativeVisionSource]:
        """The ends' sources ``(A, B)`` (their measurements, detections, lost images); unit gains, no bounds.

        Their contributions are this source's per-end errors: change gains and bounds here, not there.
        """
        return self._ends  # type: ignore[return-value]

    @property
    def mrf_T_ends(self) -> tuple[pin.SE3, pin.SE3]:
        """``(C_T_E_A, C_T_E_B)`` [SE3, m] (copies)."""
        return self._mrf_T_ends[0].copy(), self._mrf_T_ends[1].copy()

    @property
    def span(self) -> np.ndarray:
        """``r = C_p_E_B - C_p_E_A`` [m], C axes (a copy)."""
        return self._span.copy()

    @property
    def midpoint(self) -> np.ndarray:
        """``m = (C_p_E_A + C_p_E_B) / 2`` [m], C axes (a copy)."""
        return self._midpoint.copy()

    def _end(self, end: object) -> RelativeVisionSource:
        if type(end) is not int or end not in (0, 1):
            raise InvalidParameterError(f"end must be 0 (end A) or 1 (end B); got {end!r}")
        return self._ends[end]

    # ------------------------------------------------------------------ references and measurements
    def set_reference(self, end: int, image: np.ndarray, intrinsics: Intrinsics | np.ndarray | None = None
                      ) -> pin.SE3:
        """Store end ``end``'s desired relative pose from its stored image (:meth:`RelativeVisionSource.set_reference`).

        Raises:
            InvalidParameterError: ``end`` is not 0 or 1, or missing intrinsics.
            TargetNotFoundError: the image lacks either of the end's markers (unchanged).
            InputShapeError / NonFiniteInputError: a malformed image (unchanged).
        """
        return self._end(end).set_reference(image, intrinsics)

    def set_reference_pose(self, end: int, target_T_marker: pin.SE3 | np.ndarray) -> None:
        """Store end ``end``'s desired ``T_T_M*`` [SE3, m] (e.g. a ground-truth pose)."""
        self._end(end).set_reference_pose(target_T_marker)

    def set_image(self, end: int, image: np.ndarray, t: float | None = None,
                  intrinsics: Intrinsics | np.ndarray | None = None) -> bool:
        """Deliver end ``end``'s camera image (:meth:`RelativeVisionSource.set_image`); True if both markers were found.

        Raises:
            InvalidParameterError: ``end`` is not 0 or 1, a malformed time, or missing intrinsics.
            InputShapeError / NonFiniteInputError: a malformed image (state unchanged).
        """
        return self._end(end).set_image(image, t, intrinsics)

    def set_pose(self, end: int, target_T_marker: pin.SE3 | np.ndarray | None, t: float | None = None) -> bool:
        """Deliver end ``end``'s measured ``T_T_M`` [SE3, m] directly, or None for "target lost"."""
        return self._end(end).set_pose(target_T_marker, t)

    def last_detections(self, end: int) -> tuple[MarkerPose | None, MarkerPose | None]:
        """``(target, marker)`` detections of the last image of end ``end``."""
        return self._end(end).last_detections

    @property
    def end_statuses(self) -> tuple[str, str]:
        """The ends' statuses at the last evaluation ``(A, B)``."""
        return self._statuses

    # ------------------------------------------------------------------ the law
    def errors(self) -> np.ndarray:
        """``(2, 6)`` the ends' errors ``eps_i = (eps_p [m], eps_o [rad])`` in C axes, from the last measurements.

        Raises:
            InvalidParameterError: an end has no reference or no measurement.
        """
        out = np.empty((2, 6))
        for i, end in enumerate(self._ends):
            e = end.error()
            rot = self._mrf_R_ends[i] @ end.target_T_mrf().rotation.T  # C_R_E_i E_i_R_T_i
            out[i, :3], out[i, 3:] = rot @ e[:3], rot @ e[3:]
        return out

    def rigid_errors(self, errors: np.ndarray | None = None) -> RigidEndsError:
        """The ends' errors a rigid motion of the payload corrects, and the stretch it cannot (:class:`RigidEndsError`).

        Args:
            errors: ``(2, 6)`` the ends' errors in C axes (default: :meth:`errors`).

        Raises:
            InvalidParameterError: no ``errors`` and an end without reference or measurement.
            InputShapeError / NonFiniteInputError: ``errors`` is not ``(2, 6)`` finite numbers.
        """
        eps = self.errors() if errors is None else as_array(errors, (2, 6), "errors")
        u = np.empty(6)
        self._combine(eps, u)
        ends = np.array([u[:3] + np.cross(u[3:], self._mrf_T_ends[i].translation - self._midpoint) for i in range(2)])
        return RigidEndsError(ends, u[3:].copy(), float(self._axis @ (eps[1, :3] - eps[0, :3])))

    def raw_command(self, errors: np.ndarray) -> np.ndarray:
        """``u = (u_v [m], u_w [rad])`` (6,), C axes, of the ends' errors ``(2, 6)`` in C axes (module doc).

        Raises:
            InputShapeError / NonFiniteInputError: ``errors`` is not ``(2, 6)`` finite numbers.
        """
        eps = as_array(errors, (2, 6), "errors")
        out = np.empty(6)
        self._combine(eps, out)
        return out

    def _combine(self, eps: np.ndarray, out: np.ndarray) -> None:
        """``u`` (6,) into ``out`` from the ends' errors ``eps`` (2, 6), C axes (module doc), in floats."""
        (a0, a1, a2, a3, a4, a5), (b0, b1, b2, b3, b4, b5) = eps.tolist()
        (sx, sy, sz), (ax, ay, az) = self._span_values, self._axis_values
        roll = 0.5 * (ax * (a3 + b3) + ay * (a4 + b4) + az * (a5 + b5))
        dx, dy, dz = b0 - a0, b1 - a1, b2 - a2
        inv = self._span_sq
        out[0], out[1], out[2] = 0.5 * (a0 + b0), 0.5 * (a1 + b1), 0.5 * (a2 + b2)
        out[3] = (sy * dz - sz * dy) / inv + roll * ax
        out[4] = (sz * dx - sx * dz) / inv + roll * ay
        out[5] = (sx * dy - sy * dx) / inv + roll * az

    def _command(self, arm: Arm, t: float, out: np.ndarray) -> str:
        (e0, e1), rates = self._ends, self._end_rates
        st0 = e0.contribution_into(arm, t, e0.coords, rates[0])  # E_i_R_T_i e_i, or zero with the status
        st1 = e1.contribution_into(arm, t, e1.coords, rates[1])
        self._statuses = (st0, st1)
        if st0 != STATUS_OK or st1 != STATUS_OK:
            bad = [s for s in self._statuses if s != STATUS_OK]
            return min(bad, key=lambda s: STATUS_ORDER.index(s) if s in STATUS_ORDER else len(STATUS_ORDER))
        eps = self._eps
        for i in (0, 1):  # the end's error in C axes: (C_R_E_i v, C_R_E_i w)
            rotate_halves(rates[i], self._mrf_R_ends[i], eps[i])
        self._combine(eps, out)
        return STATUS_OK

    def _shape(self, rate: np.ndarray, t: float) -> None:
        """``v = K_v u_v - w x m`` (the twist of the MRF origin), then the norm bounds."""
        rate[:3] -= cross3(rate[3:], self._midpoint, self._cross_tmp)
        bound_twist(rate, self.max_linear, self.max_angular)
