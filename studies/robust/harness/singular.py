"""Point 4: named singular configurations, a static sweep through them and closed-loop approaches.

Single arms (:func:`singularity_sweep`, :func:`singularity_approach`) and the dual-arm cell
(:func:`cell_singularity_approach`), all through the safety layer's singularity filter.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from qprate import RateController, load_arm
from qprate.arm import Arm
from qprate.multiarm import CoupledCellController, DistributedCellController, mrf_jacobian
from qprate.resolvers import QPResolver
from qprate.safety import (
    SafeCellController,
    SafeController,
    SafetyState,
    SingularityLevel,
    SingularityMonitor,
    SpeedCap,
)

from .common import DT, Q0, dual_cell, grasp_midway


def widened_puma() -> Arm:
    """PUMA 560 with the elbow's lower limit widened to -2.5 rad, so that the stretched elbow is reachable."""
    from qprate.arm import Arm as _Arm
    from qprate.models import model_path

    base = load_arm("puma560")
    lower = base.q_min.copy()
    lower[2] = -2.5
    return _Arm.from_file(model_path("puma560"), "base", "wrist", name="puma560-wide-elbow",
                          position_limits=(lower, base.q_max.copy()))


def _sigma(arm: Arm, q: np.ndarray) -> float:
    import pinocchio as pin

    data = arm.model.createData()
    jac = pin.computeFrameJacobian(arm.model, data, q, arm.wrist_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    return float(np.linalg.svd(jac, compute_uv=False)[-1])


def singular_case(case: str) -> tuple[Arm, np.ndarray, int, float]:
    """``(arm, configuration, swept joint, singular angle)`` of a named singularity.

    Cases: ``puma_wrist`` (theta5 = 0), ``puma_elbow`` (stretched elbow, widened limits),
    ``puma_shoulder`` (wrist centre on the shoulder's singular line, theta2), ``panda_elbow``
    (stretched elbow, theta4), ``panda_shoulder`` (wrist centre on the axis of joint 1,
    reached through theta2; the 7-dof arm keeps full rank there).
    """
    from scipy.optimize import minimize_scalar

    if case == "puma_wrist":
        return load_arm("puma560"), np.array([0.3, -0.6, 0.9, 0.4, 0.0, 0.2]), 4, 0.0
    if case == "puma_elbow":
        arm, q, j, lo, hi = widened_puma(), np.array([0.3, -0.6, 0.0, 0.4, 0.8, 0.2]), 2, -2.5, 0.5
    elif case == "puma_shoulder":
        arm, q, j, lo, hi = load_arm("puma560"), np.array([0.3, -0.6, 0.9, 0.4, 0.8, 0.2]), 1, 0.0, 0.7
    elif case == "panda_elbow":
        arm, q, j, lo, hi = load_arm("panda"), np.array([0.2, 0.3, -0.2, -1.0, 0.3, 1.5, 0.4]), 3, -1.0, -0.2
    elif case == "panda_shoulder":
        arm, q, j, lo, hi = load_arm("panda"), np.array([0.2, -0.2, 0.0, -0.84, 0.3, 1.5, 0.4]), 1, -1.0, 0.2
    else:
        raise ValueError(f"unknown case {case!r}")

    def f(x: float) -> float:
        qq = q.copy()
        qq[j] = x
        return _sigma(arm, qq)

    x = float(minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-10}).x)
    q = q.copy()
    q[j] = x
    return arm, q, j, x


@dataclass(frozen=True)
class SweepResult:
    """A static sweep through a singularity (point 4).

    Attributes:
        case: the case name.
        sigma_at_centre: ``sigma_min`` at the singular angle.
        max_rate_ratio: ``max |qdot_i| / v_max_i`` over the sweep.
        levels_in_order: levels along the half-sweep from far to the centre never decrease.
        levels_seen: the levels met.
        sigma_consistent: each level matches its ``sigma_min`` band.
    """

    case: str
    sigma_at_centre: float
    max_rate_ratio: float
    levels_in_order: bool
    levels_seen: tuple
    sigma_consistent: bool


def singularity_sweep(case: str, width: float = 0.4, points: int = 401) -> SweepResult:
    """Set the swept joint on a grid through the singular angle; resolve a twist along the lost direction.

    Every grid point is one supervised step from rest, with the default singularity monitor
    and a 10 m/s speed cap (which never binds here): the controller restarts at the point
    clipped into the position limits (:meth:`SafeController.reset`) and its kinematics are
    evaluated at the point itself (the step's encoder readings, which may lie outside).
    """
    arm, q0, j, centre = singular_case(case)
    monitor = SingularityMonitor()
    safe = SafeController(RateController(arm, QPResolver(), DT, q0), singularity=monitor,
                          speed_cap=SpeedCap(v_max=10.0), resume_time=0.0)
    arm.update(q0)
    u = np.linalg.svd(arm.jacobian("base"))[0][:, -1]
    xdot = 0.3 * u
    grid = np.linspace(centre + width, centre - width, points)
    levels, ratio, consistent = [], 0.0, True
    for k, x in enumerate(grid):
        q = q0.copy()
        q[j] = x
        safe.reset(np.clip(q, arm.q_min, arm.q_max))
        step = safe.step(xdot, "base", q, t=k * DT)
        st = step.singularity
        assert st is not None
        levels.append(int(st.level))
        consistent &= st.level is monitor.level_of(st.sigma_min)
        ratio = max(ratio, float(np.max(np.abs(step.qdot) / arm.v_max)))
    half = np.array(levels[: points // 2 + 1])
    return SweepResult(case, _sigma(arm, q0), ratio, bool(np.all(np.diff(half) >= 0)),
                       tuple(sorted(set(levels))), consistent)


@dataclass(frozen=True)
class ApproachResult:
    """A closed-loop (kinematic) approach driven along the weakest direction, then away (point 4).

    Attributes:
        case: the case name.
        sequence: the distinct levels in the order they were first met while approaching.
        monotone: the level never decreased while approaching.
        sigma_floor: lowest ``sigma_min`` reached while approaching.
        halt_threshold: the monitor's halt threshold.
        max_rate_ratio: ``max |qdot_i| / v_max_i``.
        sign_changes_per_s: worst joint's sign changes of the rate per second (rates above 1e-6 rad/s).
        away_passed: on the way back every command passed the filter unchanged.
        away_sigma_gain: ``sigma_min`` gained on the way back.
    """

    case: str
    sequence: tuple
    monotone: bool
    sigma_floor: float
    halt_threshold: float
    max_rate_ratio: float
    sign_changes_per_s: float
    away_passed: bool
    away_sigma_gain: float


def singularity_approach(case: str, steps: int = 1000, rate: float = 1.0) -> ApproachResult:
    """Closed-loop (kinematic) approach to a singularity and back.

    Starts at the smallest offset from the singular angle (on a 0.05 rad grid, inside the
    limits) where ``sigma_min >= 1.5 x`` the decelerate threshold. For ``steps`` steps the
    command is the MRF twist ``X = J(q) (-sign(q_j - centre) rate e_j)``, the twist that
    moves only the swept joint ``j`` towards the singular angle at ``rate`` [rad/s] (a
    smooth command that leads into the singularity); then the opposite twist, which leads
    away, for ``steps // 3`` steps.
    """
    arm, qs, j, centre = singular_case(case)
    monitor = SingularityMonitor()
    q0 = qs.copy()
    for off in np.arange(0.05, 2.0, 0.05):
        cands = [c for c in (centre + off, centre - off) if arm.q_min[j] <= c <= arm.q_max[j]]
        good = [c for c in cands if _sigma(arm, np.r_[qs[:j], c, qs[j + 1:]]) >= 1.5 * monitor.decelerate]
        if good:
            q0[j] = good[0]
            break
    side = 1.0 if q0[j] > centre else -1.0
    safe = SafeController(RateController(arm, QPResolver(), DT, q0), singularity=monitor, speed_cap=None)
    levels, sigmas, rates = [], [], []
    away_passed, sigma_back0 = True, float("nan")
    n_away = steps // 3
    direction = np.zeros(arm.nv)
    for k in range(steps + n_away):
        q = safe.q_cmd
        arm.update(q)
        direction[j] = -side * rate if k < steps else side * rate
        x = arm.jacobian("world") @ direction  # wrist twist = MRF twist (identity MRF), World axes
        st = safe.step(x, "world", t=k * DT)
        if k < steps:
            levels.append(int(st.singularity.level) if st.singularity else 0)
            sigmas.append(st.singularity.sigma_min if st.singularity else float("nan"))
        else:
            if k == steps:
                sigma_back0 = st.singularity.sigma_min  # type: ignore[union-attr]
            away_passed &= st.singularity is not None and not st.singularity.reducing
        rates.append(st.qdot)
    lv = np.array(levels)
    seq = tuple(dict.fromkeys(lv.tolist()))
    r = np.array(rates)
    big = np.abs(r) > 1e-6
    flips = (np.sign(r[1:]) != np.sign(r[:-1])) & big[1:] & big[:-1]
    per_s = float(np.max(flips.sum(axis=0))) / (len(r) * DT)
    sigma_end = _sigma(arm, safe.q_cmd)
    return ApproachResult(case, seq, bool(np.all(np.diff(lv) >= 0)), float(np.nanmin(sigmas)), monitor.halt,
                          float(np.max(np.abs(r) / arm.v_max)), per_s, away_passed, sigma_end - sigma_back0)


@dataclass(frozen=True)
class CellApproachResult:
    """A dual-arm cell driven into the left arm's stretched-elbow singularity, then away (point 4, cells).

    Attributes:
        method: ``"distributed"`` or ``"coupled"``.
        mode: ``"separate"`` or ``"joint"``.
        sequences: per arm, the distinct singularity levels in the order first met while approaching.
        sigma_floor: per arm, lowest ``sigma_min`` while approaching.
        halt_threshold: the monitor's halt threshold.
        max_rate_ratio: ``max |qdot_i| / v_max_i`` over both arms.
        away_passed: on the way back no arm's filter reduced the command.
        max_mismatch: joint mode: largest closed-chain residual of the rates after the safety
            layer [m/s, rad/s]; NaN in separate mode.
        states_match: every step's per-arm :class:`SafetyState` matched that arm's level.
    """

    method: str
    mode: str
    sequences: tuple[tuple[int, ...], ...]
    sigma_floor: tuple[float, ...]
    halt_threshold: float
    max_rate_ratio: float
    away_passed: bool
    max_mismatch: float
    states_match: bool


def cell_singularity_approach(method: str, mode: str, steps: int = 800, rate: float = 1.0) -> CellApproachResult:
    """Drive the left Panda of the dual cell into its stretched elbow (joint 4) while the right one is far from any.

    The left arm starts as in :func:`singularity_approach` (``panda_elbow``), the right one at
    the start configuration. The command is the MRF twist ``X = J_MRF,left(q) (-sign rate e_4)``
    that moves only the left elbow towards its singular angle; in separate mode the right arm
    gets a small constant twist (0.02 m/s along World x), in joint mode (grasped, MRF midway)
    both arms get ``X``. Then the opposite twist for ``steps // 3`` steps.
    """
    _single_arm, qs, j, centre = singular_case("panda_elbow")
    monitor = SingularityMonitor()
    cell = dual_cell()
    left = cell.arms[0]
    q_left = qs.copy()
    for off in np.arange(0.05, 2.0, 0.05):
        cands = [c for c in (centre + off, centre - off) if left.q_min[j] <= c <= left.q_max[j]]
        good = [c for c in cands if _sigma(left, np.r_[qs[:j], c, qs[j + 1:]]) >= 1.5 * monitor.decelerate]
        if good:
            q_left[j] = good[0]
            break
    side = 1.0 if q_left[j] > centre else -1.0
    q0 = [q_left, Q0["panda"].copy()]
    ctrl: Any = (DistributedCellController(cell, "qp", DT, q0) if method == "distributed"
                 else CoupledCellController(cell, DT, q0))
    joint = mode == "joint"
    if joint:
        grasp_midway(cell, q0)
    safe = SafeCellController(ctrl, singularity=monitor, speed_cap=None)
    levels: list[list[int]] = [[], []]
    sigmas: list[list[float]] = [[], []]
    ratio, mismatch, away, match = 0.0, 0.0, True, True
    direction = np.zeros(left.nv)
    jac = np.empty((6, left.nv))
    for k in range(steps + steps // 3):
        q = ctrl.q_cmd
        left.update(q[0])
        direction[j] = -side * rate if k < steps else side * rate
        x_left = mrf_jacobian(left, jac) @ direction
        x = x_left if joint else np.array([x_left, [0.02, 0.0, 0.0, 0.0, 0.0, 0.0]])
        st = safe.step(x, "world", t=k * DT)
        for i, sing in enumerate(st.singularity):
            assert sing is not None
            want = {SingularityLevel.NORMAL: SafetyState.NORMAL, SingularityLevel.DECELERATE: SafetyState.DECELERATE,
                    SingularityLevel.HALT: SafetyState.SINGULAR_HALT}[sing.level]
            match &= st.states[i] is want
            if k < steps:
                levels[i].append(int(sing.level))
                sigmas[i].append(sing.sigma_min)
            else:
                away &= not sing.reducing
        res = st.result
        ratio = max(ratio, max(float(np.max(np.abs(qd) / a.v_max)) for qd, a in zip(res.qdot, cell.arms, strict=True)))
        if joint:
            mismatch = max(mismatch, float(res.twist_mismatch))
    seqs = tuple(tuple(dict.fromkeys(lv)) for lv in levels)
    return CellApproachResult(method, mode, seqs, tuple(float(min(sg)) for sg in sigmas), monitor.halt, ratio, away,
                              mismatch if joint else float("nan"), match)
