"""Singularity supervision: a three-level status and a filter that only blocks motion into the singularity.

Measure. With ``J`` the ``(6, nv)`` task Jacobian (the Wrist twist relative to Base; its
singular values are the same in every coordinate frame, since a change of axes rotates
both halves by one rotation), the *health* ``h(q)`` is either

* ``measure="sigma_min"``: ``h = sigma_min(J)`` (mixed units of m and rad), or
* ``measure="condition"``: ``h = 1 / kappa(J) = sigma_min / sigma_max`` (dimensionless);
  thresholds are then given as condition numbers ``kappa`` (larger is worse).

Levels (thresholds configurable, ``h_dec > h_halt > 0``):

* ``NORMAL``: ``h >= h_dec``;
* ``DECELERATE``: ``h_halt <= h < h_dec``;
* ``HALT``: ``h < h_halt``.

Filter rule (precise). Let ``J = U S V^T`` and ``(u, v, sigma)`` its weakest singular triple;
the commanded wrist twist ``X`` has the component ``c = u . X`` along ``u``, which the
resolver turns into joint motion along ``v`` (``v c / sigma``, or damped with the same
sign). Its first-order effect on the health is ``dh/dt ~ (grad h . v) c / sigma``, with the
directional derivative ``grad h . v`` taken by a central difference of ``h`` along ``v``
(two Jacobian evaluations on a scratch ``pinocchio.Data``). The component is *reducing*
when ``(grad h . v) c < 0``. Then, and only then, it is scaled:

    X' = X - (1 - k) c u,     k = 1 in NORMAL,
                              k = max(min_scale, (h - h_halt) / (h_dec - h_halt)) in DECELERATE,
                              k = 0 in HALT.

Every other component of ``X``, and the weakest component when it increases ``h`` (a
command that leads away from the singularity), passes unchanged. ``min_scale > 0`` keeps
a crawl through the decelerate band so that the arm does reach the halt threshold (the
status sequence when approaching is NORMAL, DECELERATE, HALT) instead of approaching it
asymptotically. In HALT the supervisor also checks the resolved joint rates: if their
first-order effect on ``h`` (central difference along ``qdot``) is still negative beyond
``halt_tol`` (through coupled components), the step's rate is set to zero.
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dpotrf as _dpotrf

from .._checks import positive_scalar
from ..arm import Arm
from ..errors import InvalidParameterError
from ..qp.compiled import kernel_available, kernel_module

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_K = kernel_module() if kernel_available() else None


class SingularityLevel(enum.IntEnum):
    """Distance to a singularity, ordered from safe to blocked."""

    NORMAL = 0
    DECELERATE = 1
    HALT = 2


class SingularityStatus:
    """The singularity supervision of one step (immutable).

    Attributes:
        level: NORMAL, DECELERATE or HALT.
        sigma_min: smallest singular value of the task Jacobian [mixed m, rad].
        condition: ``sigma_max / sigma_min`` (inf at a singularity).
        health: ``h`` (``sigma_min`` or ``1 / condition``).
        scale: ``k`` applied to the reducing weakest component (1 when none was reduced).
        reducing: whether the command's weakest component reduced ``h``.
        removed: ``(1 - k) |c|``, the size of the twist component removed [m/s, rad/s mixed].

    A NORMAL status the monitor proved without an SVD (:meth:`SingularityMonitor.proves_normal`)
    holds a copy of the ``(6, nv)`` Jacobian and computes ``sigma_min``, ``condition`` and
    ``health`` from it on first access (:meth:`deferred`); the values are those of an eager status.
    """

    __slots__ = ("_jac", "_measure", "_sv", "level", "reducing", "removed", "scale")

    def __init__(self, level: SingularityLevel, sigma_min: float, condition: float, health: float,
                 scale: float, reducing: bool, removed: float) -> None:
        _set = object.__setattr__
        _set(self, "level", level)
        _set(self, "_sv", (float(sigma_min), float(condition), float(health)))
        _set(self, "_jac", None)
        _set(self, "_measure", "")
        _set(self, "scale", scale)
        _set(self, "reducing", reducing)
        _set(self, "removed", removed)

    @classmethod
    def deferred(cls, jac: np.ndarray, measure: str) -> SingularityStatus:
        """A NORMAL status whose measures are computed from ``jac`` (``(6, nv)``, kept) on first access."""
        st = _SET_NEW(_DeferredStatus)
        _SET(st, "_sv", None)
        _SET(st, "_jac", jac)
        _SET(st, "_measure", measure)
        return st

    def _values(self) -> tuple[float, float, float]:
        if self._sv is None:
            jac = self._jac
            sv = np.linalg.svd(jac, compute_uv=False)
            smin = float(sv[-1]) if jac.shape[0] <= jac.shape[1] else 0.0
            cond = float(sv[0] / smin) if smin > 0 else float("inf")
            if self._measure == "sigma_min":
                health = float(sv[-1]) if sv.size >= 6 else 0.0
            else:
                health = (float(sv[-1]) if sv.size >= 6 else 0.0) / float(sv[0]) if sv[0] > 0 else 0.0
            object.__setattr__(self, "_sv", (smin, cond, health))
        return self._sv

    @property
    def sigma_min(self) -> float:
        """Smallest singular value of the task Jacobian [mixed m, rad]."""
        return self._values()[0]

    @property
    def condition(self) -> float:
        """``sigma_max / sigma_min`` (inf at a singularity)."""
        return self._values()[1]

    @property
    def health(self) -> float:
        """``h`` (``sigma_min`` or ``1 / condition``)."""
        return self._values()[2]

    def _key(self) -> tuple:
        return (self.level, *self._values(), self.scale, self.reducing, self.removed)

    def __setattr__(self, name: str, value: object) -> None:
        raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SingularityStatus):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        lv, smin, cond, health, scale, red, rem = self._key()
        return (f"SingularityStatus(level={lv!r}, sigma_min={smin!r}, condition={cond!r}, health={health!r}, "
                f"scale={scale!r}, reducing={red!r}, removed={rem!r})")


class _DeferredStatus(SingularityStatus):
    """A NORMAL :class:`SingularityStatus` proven without an SVD (:meth:`SingularityStatus.deferred`)."""

    __slots__ = ()
    level = SingularityLevel.NORMAL  # type: ignore[assignment]
    scale = 1.0  # type: ignore[assignment]
    reducing = False  # type: ignore[assignment]
    removed = 0.0  # type: ignore[assignment]


_SET = object.__setattr__
_SET_NEW = object.__new__


class SingularityMonitor:
    """Three-level singularity status and the filter of the module docstring.

    Args:
        decelerate: start of the decelerate band: ``sigma_min`` below it (measure
            ``"sigma_min"``), or condition number above it (measure ``"condition"``); > 0.
        halt: start of the halt band (``sigma_min`` below / condition above); > 0 and
            closer to the singularity than ``decelerate``.
        measure: ``"sigma_min"`` or ``"condition"``.
        min_scale: crawl factor in the decelerate band, in (0, 1].
        fd_step: step of the central differences along joint directions [rad], > 0.
        halt_tol: tolerated first-order decrease of ``h`` in HALT [health units / s], >= 0.

    Raises:
        InvalidParameterError: thresholds out of order, unknown measure, factors out of range.
    """

    def __init__(self, decelerate: float = 0.06, halt: float = 0.02, *, measure: str = "sigma_min",
                 min_scale: float = 0.1, fd_step: float = 1e-6, halt_tol: float = 1e-6) -> None:
        if measure not in ("sigma_min", "condition"):
            raise InvalidParameterError(f"measure {measure!r} unknown; allowed: 'sigma_min', 'condition'")
        dec = positive_scalar(decelerate, "decelerate")
        hal = positive_scalar(halt, "halt")
        if measure == "sigma_min" and not hal < dec:
            raise InvalidParameterError(f"halt ({hal}) must be below decelerate ({dec}) for measure 'sigma_min'")
        if measure == "condition":
            if not dec < hal:
                raise InvalidParameterError(f"halt ({hal}) must be above decelerate ({dec}) for measure 'condition'")
            if dec < 1.0:
                raise InvalidParameterError(f"condition thresholds must be >= 1; got decelerate={dec}")
        self.measure = measure
        self.decelerate = dec
        self.halt = hal
        self.min_scale = positive_scalar(min_scale, "min_scale")
        if self.min_scale > 1.0:
            raise InvalidParameterError(f"min_scale must be in (0, 1]; got {self.min_scale}")
        self.fd_step = positive_scalar(fd_step, "fd_step")
        self.halt_tol = positive_scalar(halt_tol, "halt_tol", allow_zero=True)
        self._h_dec = dec if measure == "sigma_min" else 1.0 / dec
        self._h_halt = hal if measure == "sigma_min" else 1.0 / hal
        self._scratch: dict[int, pin.Data] = {}
        self._qbuf = np.empty(0)

    # ------------------------------------------------------------------ measure
    def health_of(self, sv: np.ndarray) -> float:
        """``h`` from the singular values ``sv`` (descending) of a ``(6, nv)`` Jacobian."""
        smin = float(sv[-1]) if sv.size >= 6 else 0.0
        if self.measure == "sigma_min":
            return smin
        return smin / float(sv[0]) if sv[0] > 0 else 0.0

    def level_of(self, health: float) -> SingularityLevel:
        """The level of a health value."""
        if health < self._h_halt:
            return SingularityLevel.HALT
        if health < self._h_dec:
            return SingularityLevel.DECELERATE
        return SingularityLevel.NORMAL

    def health_at(self, arm: Arm, q: np.ndarray) -> float:
        """``h`` at configuration ``q`` (``(nv,)`` [rad]) without touching the arm's own data."""
        data = self._scratch.get(id(arm.model))
        if data is None:
            data = self._scratch[id(arm.model)] = arm.model.createData()
        jac = pin.computeFrameJacobian(arm.model, data, q, arm.wrist_id, _LWA)
        return self.health_of(np.linalg.svd(jac, compute_uv=False))

    def rate_of_health(self, arm: Arm, q: np.ndarray, direction: np.ndarray) -> float:
        """First-order ``dh/dt`` for joint rates ``direction`` at ``q`` (central difference) [1/s health]."""
        norm = float(np.linalg.norm(direction))
        if norm == 0.0:
            return 0.0
        step = self.fd_step / norm
        hp = self.health_at(arm, pin.integrate(arm.model, q, direction * step))
        hm = self.health_at(arm, pin.integrate(arm.model, q, -direction * step))
        return (hp - hm) / (2.0 * step)

    def proof_threshold(self) -> tuple[float, bool]:
        """``(t^2, relative)`` of :meth:`proves_normal` (relative for ``"condition"``: t^2 times trace(J J^T))."""
        return (self._h_dec * (1.0 + 1e-6)) ** 2, self.measure == "condition"

    def proves_normal(self, jac: np.ndarray) -> bool:
        """Whether ``jac`` is proven NORMAL without an SVD: a Cholesky factorisation of ``J J^T - t^2 I``.

        With ``t`` the decelerate threshold raised by a relative margin of 1e-6 (measure
        ``"sigma_min"``), the factorisation exists exactly when ``sigma_min(J) > t``; with measure
        ``"condition"``, ``t^2 = trace(J J^T) / kappa_dec^2 >= sigma_max^2 / kappa_dec^2``, so its
        existence proves ``sigma_min / sigma_max > 1 / kappa_dec``. A failed factorisation proves
        nothing (the caller takes the SVD). The margin covers the rounding of both.

        Args:
            jac: ``(6, nv)`` task Jacobian, any axes (the singular values do not depend on them).
        """
        if jac.shape[0] > jac.shape[1]:
            return False
        t2, relative = self.proof_threshold()
        if _K is not None:  # the kernel's Cholesky proof, the one of its own singular threshold
            proven = _K.sigma_above(jac, t2, relative)
            if proven >= 0:
                return proven == 1
        gram = np.dot(jac, jac.T)
        if self.measure != "sigma_min":
            t2 *= float(np.trace(gram))
        gram.flat[:: gram.shape[0] + 1] -= t2
        return _dpotrf(gram, lower=1, clean=0, overwrite_a=1)[1] == 0

    # ------------------------------------------------------------------ filter
    def filter(self, arm: Arm, jac: np.ndarray, target: np.ndarray,
               out: np.ndarray | None = None) -> tuple[np.ndarray, SingularityStatus]:
        """Apply the rule of the module docstring to one step's task.

        Args:
            arm: the arm, updated at the configuration ``jac`` was taken at.
            jac: ``(6, nv)`` task Jacobian.
            target: ``(6,)`` commanded wrist twist in the Jacobian's coordinates [m/s, rad/s].
            out: optional ``(6,)`` buffer for the filtered twist.

        Returns:
            The filtered ``(6,)`` twist and the step's :class:`SingularityStatus`.
        """
        if self.proves_normal(jac):  # no SVD outside the decelerate band (the status computes it on request)
            res = np.array(target, dtype=float) if out is None else out
            if out is not None:
                res[:] = target
            return res, SingularityStatus.deferred(np.array(jac, dtype=float), self.measure)
        u, sv, vt = np.linalg.svd(jac, full_matrices=False)
        health = self.health_of(sv)
        smin = float(sv[-1]) if jac.shape[0] <= jac.shape[1] else 0.0
        cond = float(sv[0] / smin) if smin > 0 else float("inf")
        level = self.level_of(health)
        res = np.array(target, dtype=float) if out is None else out
        if out is not None:
            res[:] = target
        if level is SingularityLevel.NORMAL:
            return res, SingularityStatus(level, smin, cond, health, 1.0, False, 0.0)
        uw, vw = u[:, -1], vt[-1]
        c = float(uw @ target)
        if c == 0.0:
            return res, SingularityStatus(level, smin, cond, health, 1.0, False, 0.0)
        slope = self.rate_of_health(arm, arm.q, vw)
        reducing = slope * c < 0.0
        if not reducing:
            return res, SingularityStatus(level, smin, cond, health, 1.0, False, 0.0)
        if level is SingularityLevel.HALT:
            k = 0.0
        else:
            k = max(self.min_scale, (health - self._h_halt) / (self._h_dec - self._h_halt))
        res -= (1.0 - k) * c * uw
        return res, SingularityStatus(level, smin, cond, health, k, True, (1.0 - k) * abs(c))
