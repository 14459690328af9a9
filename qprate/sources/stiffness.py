"""Online estimate of a contact (or closed-chain) stiffness from F/T readings and motion.

Per direction ``j`` (an MRF axis by default), the model is a linear spring between the
wrench ``F`` of the environment on the tool (:meth:`~qprate.sources.ForceSource.contact_wrench`,
MRF axes about the MRF origin [N, N m]) and the MRF's displacement ``x`` [m, rad]::

    dF_j = -k_j dx_j + noise            k_j [N/m] or [N m/rad], >= 0

The estimator is recursive least squares with exponential forgetting ``lambda`` on these
increments (``docs/stability.md``, "Online stiffness estimate"), kept in information form
per direction: with weights ``lambda^(age of the increment)``,

    S_xx = sum w dx^2,   S_xy = sum w dx (-dF),   k = max(0, S_xy / S_xx)

which is RLS with an infinite prior (the first increment sets the estimate; exact data give
``k`` to rounding). Increments are gated: an increment is taken from an *anchor* (a reading
in contact, ``|F_j| >= min_force``) to the first later reading, still in contact, at which the
motion accumulated since the anchor reaches ``min_motion`` (then the reading becomes the new
anchor). A reading out of contact drops the anchor; an anchor older than ``max_interval``
readings without enough motion is replaced by the current reading (so slow drifts of the
force do not enter). Without excitation or out of contact nothing changes: neither the
estimate nor its variance nor the count. Each update allocates nothing (plain numpy on
preallocated arrays), for use at the control rate.

Which motion: the displacement of the MRF computed from the **commanded** joint angles gives
the stiffness the force loop sees (the servos' compliance in series with the contact), the
one to cap the loop's gain with (:class:`~qprate.safety.loop_model.GainSchedule`); from the
measured joint angles it gives the environment's alone.

Closed chain (two arms holding one payload): :class:`ClosedChainStiffnessEstimator` feeds the
same estimator the internal wrench ``(F_1 - F_2) / 2`` and the relative displacement
``dx_1 - dx_2`` of the two grasp frames (each arm's MRF, from its commanded joint angles),
for which ``d(F_1 - F_2) / 2 = -k_cc d(x_1 - x_2)`` with the closed-chain stiffness ``k_cc``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._checks import as_array, as_vector, finite_values, float_array, nonnegative_vector, positive_scalar
from ..errors import InputShapeError, InvalidParameterError, NonFiniteInputError


class StiffnessEstimator:
    """Recursive least squares with forgetting on gated increments ``dF = -k dx`` (module doc).

    Args:
        directions: ``(m, 6)`` rows ``u_j`` (twist / wrench space, linear part first) along
            which to estimate: ``F_j = u_j . F``, ``dx_j = u_j . dx``; typically unit vectors
            in the linear or the angular half. None: the six MRF axes (``m = 6``).
        forgetting: ``lambda`` in ``(0, 1]`` (weight of an increment after each newer one; the
            memory is about ``1 / (1 - lambda)`` increments).
        min_motion: scalar or ``(m,)`` > 0 [m or rad]: the motion an increment needs.
        min_force: scalar or ``(m,)`` >= 0 [N or N m]: ``|F_j|`` in contact (0: always).
        max_interval: largest age of an anchor [readings], integer >= 1.
        prior: scalar or ``(m,)`` >= 0, the estimate before the first increment [N/m, N m/rad].

    Raises:
        InvalidParameterError / InputShapeError / NonFiniteInputError: malformed arguments.
    """

    def __init__(self, directions: np.ndarray | None = None, *, forgetting: float = 0.99,
                 min_motion: float | np.ndarray = 1e-5, min_force: float | np.ndarray = 0.5,
                 max_interval: int = 25, prior: float | np.ndarray = 0.0) -> None:
        if directions is None:
            rows = None
            m = 6
        else:
            raw = _two_d(directions)
            if raw.ndim != 2 or raw.shape[1] != 6 or raw.shape[0] < 1:
                raise InputShapeError(f"directions must have shape (m, 6) with m >= 1; got {raw.shape}")
            rows = as_array(raw, raw.shape, "directions")
            if np.any(np.linalg.norm(rows, axis=1) == 0.0):
                raise InvalidParameterError("directions must have no zero row")
            m = rows.shape[0]
        lam = positive_scalar(forgetting, "forgetting")
        if lam > 1.0:
            raise InvalidParameterError(f"forgetting must be in (0, 1]; got {lam}")
        motion = nonnegative_vector(min_motion, m, "min_motion")
        if np.any(motion == 0.0):
            raise InvalidParameterError(f"min_motion must be > 0 on every direction; got {motion.tolist()}")
        force = nonnegative_vector(min_force, m, "min_force")
        if isinstance(max_interval, bool) or not isinstance(max_interval, (int, np.integer)) or max_interval < 1:
            raise InvalidParameterError(f"max_interval must be an integer >= 1 [readings]; got {max_interval!r}")
        self._rows = None if rows is None else np.ascontiguousarray(rows)
        self.forgetting = lam
        self.min_motion, self.min_force = _frozen(motion), _frozen(force)
        self.max_interval = int(max_interval)
        self.prior = _frozen(nonnegative_vector(prior, m, "prior"))
        z = np.zeros
        self._f, self._dx, self._tmp, self._uf = z(m), z(m), z(m), z(m)
        self._anchor_f, self._acc, self._age = z(m), z(m), z(m)
        # the weighted sums, one row each: s1 = sum w, S_xx, S_xy, S_yy, S2_xx = sum w^2 dx^2
        self._sums, self._inc, self._decay = z((5, m)), z((5, m)), z((5, m))
        self._keep = 1.0 - np.array([[lam], [lam], [lam], [lam], [lam * lam]])  # 1 - decay per sum, (5, 1)
        self._pair = z((4, m))  # rows (phi, phi, y, y): rows 0-2 times rows 1-3 = (phi^2, phi y, y^2)
        self._k, self._var, self._count = z(m), z(m), np.zeros(m, dtype=np.int64)
        self._anchored, self._contact, self._upd, self._flag = (np.zeros(m, dtype=bool) for _ in range(4))
        self._var_stale = False
        self._make_views()
        self.reset()

    def _make_views(self) -> None:
        """The views into the state, made once (making a view costs as much as a small ufunc call)."""
        pair, inc, sums = self._pair, self._inc, self._sums
        self._rows_of = (pair[0], pair[1], pair[2], pair[3], pair[0:3], pair[1:4], inc[0], inc[1], inc[4],
                         inc[1:4], inc[1:], sums[1], sums[2])
        self._views = tuple(_frozen_view(a) for a in (self._k, self._var, self._count))

    def __getstate__(self) -> dict[str, Any]:
        """The state without the views (a copy or a pickle makes its own, of its own arrays)."""
        state = self.__dict__.copy()
        del state["_rows_of"], state["_views"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._make_views()

    # ------------------------------------------------------------------ state
    @property
    def size(self) -> int:
        """``m``, the number of directions."""
        return self._k.size

    @property
    def stiffness(self) -> np.ndarray:
        """``(m,)`` the estimate ``k`` [N/m, N m/rad], >= 0 (``prior`` before the first increment).

        A read-only view of the estimator's array: it changes with each update (copy to keep).
        """
        return self._views[0]

    @property
    def variance(self) -> np.ndarray:
        """``(m,)`` the estimate's variance [(N/m)^2, (N m/rad)^2]; inf before two increments (read-only view).

        ``sigma^2 S2_xx / S_xx^2`` with ``sigma^2`` the weighted residual ``S_yy - S_xy^2 / S_xx``
        over its ``s1 - S2_xx / S_xx`` degrees of freedom: exact in expectation for independent
        increments (for motion of one sign successive increments share a reading, and the
        value is conservative). Computed when read, allocation-free.
        """
        if self._var_stale:
            s1, sxx, sxy, syy, s2xx = self._sums
            ok, a, b = self._flag, self._tmp, self._uf
            np.greater(self._count, 1, out=ok)
            np.multiply(sxy, sxy, out=a)
            np.divide(a, sxx, out=a, where=ok)
            np.subtract(syy, a, out=a)  # weighted residual sum of squares
            np.maximum(a, 0.0, out=a)
            np.divide(s2xx, sxx, out=b, where=ok)
            np.subtract(s1, b, out=b)  # degrees of freedom, > 0 from two increments on
            np.divide(a, b, out=a, where=ok)  # sigma^2 of an increment
            np.multiply(a, s2xx, out=a)
            self._var.fill(np.inf)
            np.divide(a, sxx, out=a, where=ok)
            np.divide(a, sxx, out=self._var, where=ok)
            self._var_stale = False
        return self._views[1]

    @property
    def count(self) -> np.ndarray:
        """``(m,)`` increments taken per direction since the last reset (read-only view)."""
        return self._views[2]

    def upper(self, sigmas: float = 2.0, out: np.ndarray | None = None) -> np.ndarray:
        """``k + sigmas sqrt(variance)`` where the variance is finite, ``k`` elsewhere (``(m,)``, into ``out``).

        Raises:
            InvalidParameterError / NonFiniteInputError: ``sigmas`` not a finite number >= 0;
                InputShapeError: ``out`` not a float64 array of shape ``(m,)``.
        """
        s = positive_scalar(sigmas, "sigmas", allow_zero=True)
        if out is None:
            out = np.empty(self.size)
        elif type(out) is not np.ndarray or out.dtype != np.float64 or out.shape != self._k.shape:
            raise InputShapeError(f"out must be a float64 array of shape ({self.size},)")
        var = self.variance
        np.isfinite(var, out=self._flag)
        np.copyto(out, self._k)
        np.sqrt(var, out=self._tmp, where=self._flag)
        np.multiply(self._tmp, s, out=self._tmp, where=self._flag)
        np.add(out, self._tmp, out=out, where=self._flag)
        return out

    def reset(self) -> None:
        """Forget every increment and anchor: the estimate is ``prior`` again, the count 0."""
        self._sums.fill(0.0)
        self._acc.fill(0.0)
        self._age.fill(0.0)
        self._count.fill(0)
        self._anchored.fill(False)
        np.copyto(self._k, self.prior)
        self._var.fill(np.inf)
        self._var_stale = False

    # ------------------------------------------------------------------ update
    def update(self, wrench: np.ndarray, motion: np.ndarray) -> int:
        """Take one reading.

        Args:
            wrench: ``(6,)`` the environment's wrench on the tool [N, N m] (MRF axes, MRF origin).
            motion: ``(6,)`` the MRF's displacement since the previous reading [m, rad], same axes.

        Returns:
            The number of directions whose estimate was updated.

        Raises:
            InputShapeError / NonFiniteInputError: not 6 finite numbers (state unchanged).
        """
        w = _reading(wrench, "wrench")
        dx = _reading(motion, "motion")
        f, acc, upd, contact, flag, tmp = self._f, self._acc, self._upd, self._contact, self._flag, self._tmp
        if self._rows is None:
            np.copyto(f, w)
            np.copyto(self._dx, dx)
        else:
            np.dot(self._rows, w, out=f)
            np.dot(self._rows, dx, out=self._dx)
        np.absolute(f, out=tmp)
        np.greater_equal(tmp, self.min_force, out=contact)
        acc += self._dx
        self._age += 1.0
        np.absolute(acc, out=tmp)
        np.greater_equal(tmp, self.min_motion, out=upd)
        upd &= contact
        upd &= self._anchored
        n = int(np.count_nonzero(upd))
        if n:
            self._accumulate()
        # a new anchor where in contact and: just updated, not anchored, or the anchor is too old
        np.greater_equal(self._age, self.max_interval, out=flag)
        flag |= upd
        np.logical_not(self._anchored, out=upd)  # upd is free from here on
        flag |= upd
        flag &= contact
        np.copyto(self._anchor_f, f, where=flag)
        np.copyto(acc, 0.0, where=flag)
        np.copyto(self._age, 0.0, where=flag)
        np.copyto(self._anchored, contact)  # anchored from here iff in contact
        return n

    def _accumulate(self) -> None:
        """Add the increments of the directions in ``_upd`` to the weighted sums; their new estimate."""
        phi, phi2, y, y2, left, right, inc0, inc1, inc4, products, increments, sxx, sxy = self._rows_of
        decay, uf, upd = self._decay, self._uf, self._upd
        np.negative(self._acc, out=phi)  # phi = -dx: dF = k phi
        np.copyto(phi2, phi)
        np.subtract(self._f, self._anchor_f, out=y)  # y = dF
        np.copyto(y2, y)
        np.copyto(uf, upd)  # 1 where updated, else 0
        np.multiply(left, right, out=products)  # phi^2, phi y, y^2
        np.copyto(inc4, inc1)
        np.multiply(increments, uf, out=increments)
        np.copyto(inc0, uf)
        np.multiply(self._keep, uf, out=decay)
        np.subtract(1.0, decay, out=decay)  # lambda (or lambda^2) where updated, else 1
        self._sums *= decay
        self._sums += self._inc
        self._count += upd
        np.divide(sxy, sxx, out=self._k, where=upd)
        np.maximum(self._k, 0.0, out=self._k)
        self._var_stale = True


class ClosedChainStiffnessEstimator:
    """The closed-chain stiffness ``k_cc`` of two arms holding one payload (module doc).

    Feeds a :class:`StiffnessEstimator` the internal wrench ``(F_1 - F_2) / 2`` and the
    relative displacement ``dx_1 - dx_2``, for which ``dF = -k_cc dx``.

    Args:
        directions, forgetting, min_motion, max_interval, prior: as :class:`StiffnessEstimator`.
        min_force: as :class:`StiffnessEstimator`, on the internal wrench; default 0 (the
            closed chain is always engaged).

    Attributes:
        estimator: the :class:`StiffnessEstimator` (its ``stiffness``, ``variance``, ``count``,
            ``upper`` and ``reset``).
    """

    def __init__(self, directions: np.ndarray | None = None, *, forgetting: float = 0.99,
                 min_motion: float | np.ndarray = 1e-6, min_force: float | np.ndarray = 0.0,
                 max_interval: int = 25, prior: float | np.ndarray = 0.0) -> None:
        self.estimator = StiffnessEstimator(directions, forgetting=forgetting, min_motion=min_motion,
                                            min_force=min_force, max_interval=max_interval, prior=prior)
        self._w, self._dx = np.zeros(6), np.zeros(6)

    @property
    def stiffness(self) -> np.ndarray:
        """``(m,)`` the estimate ``k_cc`` [N/m, N m/rad] (read-only view, see :class:`StiffnessEstimator`)."""
        return self.estimator.stiffness

    @property
    def variance(self) -> np.ndarray:
        """``(m,)`` its variance (see :attr:`StiffnessEstimator.variance`)."""
        return self.estimator.variance

    @property
    def count(self) -> np.ndarray:
        """``(m,)`` increments taken per direction since the last reset."""
        return self.estimator.count

    def upper(self, sigmas: float = 2.0, out: np.ndarray | None = None) -> np.ndarray:
        """As :meth:`StiffnessEstimator.upper`."""
        return self.estimator.upper(sigmas, out)

    def update(self, wrench_1: np.ndarray, wrench_2: np.ndarray, motion_1: np.ndarray, motion_2: np.ndarray) -> int:
        """Take one reading of both arms.

        Args:
            wrench_1: ``(6,)`` the payload's wrench on tool 1, in the shared MRF's axes about its
                origin [N, N m].
            wrench_2: ``(6,)`` the same for tool 2.
            motion_1: ``(6,)`` the displacement of arm 1's MRF (from its commanded joint angles)
                since the previous reading [m, rad], same axes.
            motion_2: ``(6,)`` the same for arm 2.

        Returns:
            The number of directions updated.

        Raises:
            InputShapeError / NonFiniteInputError: an input not 6 finite numbers (state unchanged).
        """
        w1, w2 = _reading(wrench_1, "wrench_1"), _reading(wrench_2, "wrench_2")
        m1, m2 = _reading(motion_1, "motion_1"), _reading(motion_2, "motion_2")
        np.subtract(w1, w2, out=self._w)
        self._w *= 0.5
        np.subtract(m1, m2, out=self._dx)
        return self.estimator.update(self._w, self._dx)

    def reset(self) -> None:
        """As :meth:`StiffnessEstimator.reset`."""
        self.estimator.reset()


# ---------------------------------------------------------------------- helpers
def _reading(value: Any, name: str) -> np.ndarray:
    """A ``(6,)`` finite float64 array: the argument itself when it already is one (no copy)."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (6,):
        if finite_values(value):
            return value
        raise NonFiniteInputError(f"{name} must be finite; got {value.tolist()}")
    return as_vector(value, 6, name)


def _two_d(value: Any) -> np.ndarray:
    try:
        return float_array(value)
    except (TypeError, ValueError) as exc:
        raise InputShapeError(f"directions must be numbers of shape (m, 6); got {type(value).__name__}") from exc


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.flags.writeable = False
    return arr


def _frozen_view(arr: np.ndarray) -> np.ndarray:
    view = arr.view()
    view.flags.writeable = False
    return view

