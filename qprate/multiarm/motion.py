"""Commands of a cell's closed loop: the MRF twist(s) of a step as a function of time and the cell.

A command is a callable ``command(t, cell)`` returning the MRF twist(s) of a step in CRF
axes [m/s, rad/s]: ``(6,)``, the shared MRF's twist, in joint mode, or ``(n, 6)``, one per
arm, in separate mode (:data:`SharedCommand`; see ``docs/architecture.md``).

* :class:`SharedMotion`: a minimum-jerk path of the shared MRF plus pose feedback on the
  cell's MRF estimate; :func:`hold` keeps a pose.
* :class:`SeparateMotion`: the same law per arm on its own MRF (separate mode), with an
  optional joystick per arm.
* :class:`ScriptedTwist`: an open-loop sinusoidal shared twist.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import pinocchio as pin

from .._checks import as_array, positive_scalar
from ..errors import CellModeError, CellSizeError, InputShapeError, InvalidParameterError
from ..sources.joystick import JoystickSource
from .cell import Cell

try:  # the compiled per-step helpers (qprate/_native/motion.c); the NumPy code below without them
    from .._native import _kernel as _K
except ImportError:  # pragma: no cover - only without a compiled build
    _K = None

#: ``command(t, cell)``: the MRF twist(s) of a step, CRF axes [m/s, rad/s]: ``(6,)`` shared
#: in joint mode, ``(n, 6)`` one per arm in separate mode.
SharedCommand = Callable[[float, Cell], np.ndarray]


def minimum_jerk(tau: float) -> tuple[float, float]:
    """Minimum-jerk profile ``s(tau)`` and ``ds/dtau`` on ``tau`` in [0, 1] (clipped)."""
    x = min(max(tau, 0.0), 1.0)
    return 10 * x**3 - 15 * x**4 + 6 * x**5, 30 * x**2 - 60 * x**3 + 30 * x**4


class SharedMotion:
    """The shared MRF twist: a minimum-jerk path from a start pose to a goal, plus pose feedback.

    ``Xdot_MRF = Xdot_path(t) + K_P * e``, with ``e = (p_des - p, R log3(R^T R_des))`` the
    pose error of the cell's MRF estimate (:meth:`Cell.world_T_mrf`, the mean over the arms)
    to the path pose, in CRF = World axes (the ``"log"`` mode of
    :class:`~qprate.sources.PositionSource`).

    Args:
        start: ``World_T_MRF`` at ``t0`` [SE3, m].
        goal: ``World_T_MRF`` at ``t0 + duration`` [SE3, m].
        t0: start time of the motion [s].
        duration: [s], > 0.
        gains: ``K_P`` (6,) [1/s].

    The path interpolates position linearly and orientation along the World-axes
    rotation ``R_goal R_start^T`` (geodesic), both with the minimum-jerk profile.
    """

    def __init__(self, start: pin.SE3, goal: pin.SE3, t0: float, duration: float,
                 gains: float | np.ndarray = 2.0) -> None:
        self.start, self.goal = start.copy(), goal.copy()
        self.t0 = float(t0)
        self.duration = positive_scalar(duration, "duration")
        self.gains = np.broadcast_to(np.asarray(gains, dtype=float), (6,)).copy()
        self._dp = goal.translation - start.translation
        self._w = pin.log3(goal.rotation @ start.rotation.T)
        self.error = np.zeros(6)
        self._out = np.zeros(6)
        self._rot0, self._pos0 = np.array(start.rotation), np.array(start.translation)
        self._profile: tuple[float, float] | None = None  # (s, ds) of the path pose below
        self._des_rot, self._des_pos, self._ff = np.eye(3), np.zeros(3), np.zeros(6)
        self._cur_rot, self._cur_pos = np.eye(3), np.zeros(3)  # the cell's MRF estimate of a call

    def _path(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(World_R_DES, p_DES, twist)`` of :meth:`pose` at ``t`` as arrays (kept while the profile is constant)."""
        s, ds = minimum_jerk((t - self.t0) / self.duration)
        if (s, ds) != self._profile:
            self._des_rot = pin.exp3(s * self._w) @ self._rot0
            self._des_pos = self._pos0 + s * self._dp
            rate = ds / self.duration
            ff = self._ff
            np.multiply(rate, self._dp, out=ff[:3])
            np.multiply(rate, self._w, out=ff[3:])
            self._profile = (s, ds)
        return self._des_rot, self._des_pos, self._ff

    def pose(self, t: float) -> tuple[pin.SE3, np.ndarray]:
        """Path pose ``World_T_DES(t)`` and its twist (World axes, of the MRF origin) [m, m/s, rad/s]."""
        rot, pos, ff = self._path(t)
        return pin.SE3(rot.copy(), pos.copy()), ff.copy()

    def twist(self, t: float, current: pin.SE3) -> np.ndarray:
        """The twist at ``t`` for an MRF at ``current`` (``World_T_MRF``) [m/s, rad/s].

        Also sets :attr:`error`, ``(6,)``: the pose error to the path pose (World axes) [m, rad].
        The returned array is reused by the next call.
        """
        return self.twist_at(t, current.rotation, current.translation)

    def twist_at(self, t: float, rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
        """:meth:`twist` for an MRF at ``World_R_MRF`` ``(3, 3)`` and ``p_MRF`` ``(3,)`` [m] (World).

        Compiled (``path_twist``, the same floats) for native float64 arrays; NumPy otherwise.
        """
        if _K is not None and type(rotation) is np.ndarray and type(position) is np.ndarray \
                and type(self) is SharedMotion:  # a subclass may override _path: NumPy below
            try:
                _K.path_twist(t, self.t0, self.duration, self._rot0, self._pos0, self._w, self._dp, self.gains,
                              rotation, position, self._out, self.error)
                return self._out
            except TypeError:  # another dtype or shape: NumPy below converts it or raises
                pass
        des_rot, des_pos, ff = self._path(t)
        e = self.error
        np.subtract(des_pos, position, out=e[:3])
        np.dot(rotation, pin.log3(np.dot(rotation.T, des_rot)), out=e[3:])
        np.multiply(self.gains, e, out=self._out)
        self._out += ff
        return self._out

    def __call__(self, t: float, cell: Cell) -> np.ndarray:
        """The shared twist at ``t`` for the cell's current MRF estimate [m/s, rad/s] (reused by the next call)."""
        rot, pos = self._cur_rot, self._cur_pos
        cell.world_T_mrf_into(rot, pos)
        return self.twist_at(t, rot, pos)


def hold(pose: pin.SE3, gains: float | np.ndarray = 2.0) -> SharedMotion:
    """A :class:`SharedMotion` that keeps the MRF at ``pose``."""
    return SharedMotion(pose, pose, 0.0, 1.0, gains)


class SeparateMotion:
    """Separate-mode command: one pose controller (and optional joystick) per arm, on its own MRF.

    Arm ``i``'s twist is ``Xdot_i = Xdot_path,i(t) + K_P e_i (+ K_HC u_i)``: the law of
    :class:`SharedMotion` from ``starts[i]`` to ``goals[i]`` applied to the arm's own MRF
    ``World_T_MRF,i`` (its grasp frame after a release), plus, when ``joysticks[i]`` is
    given, that joystick's contribution rotated into CRF axes. Nothing couples the arms.

    Args:
        starts: per arm, ``World_T_MRF,i`` at ``t0`` [SE3, m].
        goals: per arm, the goal ``World_T_MRF,i`` at ``t0 + duration`` [SE3, m].
        t0: start time [s].
        duration: path duration [s], > 0 (the same for every arm).
        gains: ``K_P`` (6,) [1/s], or one (6,) per arm as ``(n, 6)``.
        joysticks: per arm, a :class:`~qprate.sources.JoystickSource` or None (default none).

    Raises:
        CellSizeError: per-arm sequences of different lengths.
        InputShapeError / InvalidParameterError: bad gains or duration.
    """

    def __init__(self, starts: Sequence[pin.SE3], goals: Sequence[pin.SE3], t0: float, duration: float,
                 gains: float | np.ndarray = 2.0,
                 joysticks: Sequence[JoystickSource | None] | None = None) -> None:
        starts, goals = list(starts), list(goals)
        n = len(starts)
        joys = [None] * n if joysticks is None else list(joysticks)
        if len(goals) != n or len(joys) != n or n == 0:
            raise CellSizeError(f"starts, goals and joysticks need one entry per arm; got {n}, {len(goals)}, "
                                f"{len(joys)}")
        g = np.asarray(gains, dtype=float)
        g = as_array(np.broadcast_to(g, (n, 6)) if g.ndim < 2 else g, (n, 6), "gains")
        if np.any(g < 0.0):
            raise InvalidParameterError("gains K_P must be >= 0")
        for k, js in enumerate(joys):
            if js is not None and not isinstance(js, JoystickSource):
                raise InputShapeError(f"joysticks[{k}] must be a JoystickSource or None")
        self.n = n
        self.motions = [SharedMotion(a, b, t0, duration, gi) for a, b, gi in zip(starts, goals, g, strict=True)]
        self.joysticks = joys
        #: ``(n, 6)`` per arm, the pose error of its MRF to its path pose (World axes) [m, rad].
        self.errors = np.zeros((n, 6))
        #: ``(n, 6)`` per arm, the joystick contribution of the last call (CRF axes) [m/s, rad/s].
        self.joystick_rates = np.zeros((n, 6))
        self._out = np.zeros((n, 6))

    @property
    def goals(self) -> list[pin.SE3]:
        """Per arm, the goal ``World_T_MRF,i`` [SE3, m] (copies)."""
        return [m.goal.copy() for m in self.motions]

    def goal_errors(self, cell: Cell) -> np.ndarray:
        """``(n, 2)`` per arm, distance [m] and rotation angle [rad] of its MRF to its goal (last update)."""
        out = np.empty((self.n, 2))
        for i, (arm, m) in enumerate(zip(cell.arms, self.motions, strict=True)):
            cur = arm.world_T_mrf
            out[i, 0] = float(np.linalg.norm(m.goal.translation - cur.translation))
            out[i, 1] = float(np.linalg.norm(pin.log3(cur.rotation.T @ m.goal.rotation)))
        return out

    def __call__(self, t: float, cell: Cell) -> np.ndarray:
        """``(n, 6)`` the arms' twists at ``t`` [m/s, rad/s], CRF axes (reused by the next call).

        Raises:
            CellModeError: the cell is in joint mode (its arms share one MRF).
        """
        if cell.mode != "separate":
            raise CellModeError("SeparateMotion needs separate mode (one MRF per arm); release first")
        for i, (arm, m, js) in enumerate(zip(cell.arms, self.motions, self.joysticks, strict=True)):
            self._out[i] = m.twist(t, arm.world_T_mrf)
            self.errors[i] = m.error
            if js is not None:
                js.contribution_into(arm, t, "crf", self.joystick_rates[i])  # zero when the stick gives nothing
                self._out[i] += self.joystick_rates[i]
        return self._out


class ScriptedTwist:
    """An open-loop shared MRF twist: per axis ``A_j (2 pi / P_j) sin(2 pi t / P_j)`` (World axes).

    Integrated alone, axis ``j`` moves by ``A_j (1 - cos(2 pi t / P_j))`` (linear axes [m],
    angular axes [rad], rotations about World axes through the MRF origin), i.e. it starts
    at rest from the grasp pose and returns to it every period.

    Args:
        amplitudes: ``(6,)`` ``A`` [m, rad].
        periods: ``(6,)`` ``P`` [s], > 0.
        t0: time the motion starts [s] (zero twist before).
    """

    def __init__(self, amplitudes: np.ndarray, periods: np.ndarray, t0: float = 0.0) -> None:
        self.amplitudes = np.asarray(amplitudes, dtype=float).reshape(6)
        self.periods = np.asarray(periods, dtype=float).reshape(6)
        if np.any(~(self.periods > 0.0)):
            raise CellSizeError("periods must be > 0")
        self.t0 = float(t0)
        self._w = 2.0 * np.pi / self.periods
        self._out = np.zeros(6)

    def __call__(self, t: float, cell: Cell) -> np.ndarray:
        """The twist at ``t`` [m/s, rad/s] (the cell is not used: open loop)."""
        tau = max(t - self.t0, 0.0)
        np.multiply(self._w, tau, out=self._out)
        np.sin(self._out, out=self._out)
        self._out *= self.amplitudes * self._w
        return self._out
