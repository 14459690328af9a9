"""Point 6: direction preservation of the scaled resolver and the Cartesian speed cap (arms and cells)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from qprate import RateController, load_arm
from qprate.multiarm import CoupledCellController, DistributedCellController, mrf_jacobian
from qprate.resolvers import QPResolver
from qprate.safety import SafeCellController, SafeController, SpeedCap

from .common import DT, Q0, dual_cell, grasp_midway


@dataclass(frozen=True)
class DirectionStats:
    """Direction preservation of :class:`~qprate.resolvers.ScaledResolver` (point 6).

    Attributes:
        model: the model.
        samples: random (configuration, command) pairs.
        feasible: samples with ``s = 1``.
        worst_parallel_error: ``max |J qdot - s X| / |X|`` over all samples.
        worst_s_gap: ``max |s - s_LP|`` against an independent LP in ``(qdot, s)`` (HiGHS).
        box_excess: worst bound violation [rad/s].
    """

    model: str
    samples: int
    feasible: int
    worst_parallel_error: float
    worst_s_gap: float
    box_excess: float


def direction(model: str, samples: int, seed: int = 0, lp_check: int = 200) -> DirectionStats:
    """Random configurations, commands (log-uniform size 1e-3 to 3) and previous rates, with acceleration limits."""
    from scipy.optimize import linprog

    from qprate.resolvers import ScaledResolver

    rng = np.random.default_rng(seed)
    arm = load_arm(model)
    acc = np.full(arm.nv, 30.0)
    res = ScaledResolver(acceleration_limits=acc)
    feasible, worst, gap, excess = 0, 0.0, 0.0, 0.0
    for k in range(samples):
        q = arm.random_configuration(rng, margin=0.0)
        arm.update(q)
        x = rng.normal(size=6)
        x *= 10.0 ** rng.uniform(-3, 0.5) / np.linalg.norm(x)
        prev = rng.uniform(-0.8, 0.8, arm.nv) * acc * DT  # the box then contains zero rate
        task = arm.task(x, "world")
        sol = res.resolve(arm, task, q, DT, prev)
        lb, ub, _ = res.bounds_for(arm).box(q, DT, prev)
        excess = max(excess, float(np.max(np.maximum(lb - sol.qdot, sol.qdot - ub))))
        if not np.isfinite(sol.scaling):
            continue
        s = sol.scaling
        feasible += s == 1.0
        worst = max(worst, float(np.linalg.norm(task.jacobian @ sol.qdot - s * task.target) / np.linalg.norm(x)))
        if k < lp_check:
            n = arm.nv
            cost = np.zeros(n + 1)
            cost[-1] = -1.0
            a_eq = np.hstack([task.jacobian, -task.target[:, None]])
            lp = linprog(cost, A_eq=a_eq, b_eq=np.zeros(6), bounds=[*zip(lb, ub, strict=True), (0.0, 1.0)],
                         method="highs")
            if lp.status == 0:
                gap = max(gap, abs(float(lp.x[-1]) - s))
    return DirectionStats(model, samples, feasible, worst, gap, excess)


@dataclass(frozen=True)
class SpeedStats:
    """Speed cap over random commands (point 6).

    Attributes:
        model: the model.
        commands: random commands.
        capped: commands the cap scaled.
        v_max: the cap [m/s].
        max_speed: largest instantaneous tool-point speed ``|J_P qdot|`` after the cap [m/s].
        max_chord_speed: largest ``|p(q+) - p(q)| / dt`` of the integrated step [m/s].
    """

    model: str
    commands: int
    capped: int
    v_max: float
    max_speed: float
    max_chord_speed: float


def speed(model: str, commands: int, seed: int = 0, v_max: float = 0.25) -> SpeedStats:
    """Random configurations and commands (up to 2 m/s, 6 rad/s) through a :class:`SafeController`."""
    import pinocchio as pin


    rng = np.random.default_rng(seed)
    arm = load_arm(model)
    arm.set_mrf("tool_tip")
    cap = SpeedCap(v_max)
    safe = SafeController(RateController(arm, QPResolver(), DT, Q0[model]), speed_cap=cap, singularity=None)
    data = arm.model.createData()
    pts = cap.points_for(arm)
    capped, top, chord = 0, 0.0, 0.0
    for k in range(commands):
        if k % 20 == 0:
            safe.reset(arm.random_configuration(rng, margin=0.05))
        q = safe.q_cmd
        x = np.concatenate([rng.normal(0, 0.7, 3), rng.normal(0, 2.0, 3)])
        st = safe.step(x, "world", t=k * DT)
        capped += st.speed_scale < 1.0
        arm.update(q)
        top = max(top, float(np.max(cap.speeds(arm, st.qdot))))
        pin.framesForwardKinematics(arm.model, data, q)
        p0 = [data.oMf[f].act(o) for f, o in pts]
        pin.framesForwardKinematics(arm.model, data, st.q_cmd)
        p1 = [data.oMf[f].act(o) for f, o in pts]
        chord = max(chord, max(float(np.linalg.norm(b - a)) / DT for a, b in zip(p0, p1, strict=True)))
    return SpeedStats(model, commands, capped, v_max, top, chord)


@dataclass(frozen=True)
class CellSpeedStats:
    """Speed cap on every arm of a dual-arm cell over random commands (point 6, cells).

    Attributes:
        method: ``"distributed"`` or ``"coupled"``.
        mode: ``"separate"`` or ``"joint"``.
        commands: random commands.
        capped: commands where at least one arm's rates were scaled.
        v_max: the cap [m/s].
        max_speed: per arm, largest instantaneous tool-point speed after the cap [m/s],
            recomputed from Pinocchio frame Jacobians at the step's angles.
        max_chord_speed: per arm, largest ``|p(q+) - p(q)| / dt`` of the integrated step [m/s].
        limited_by: joint mode: per arm, the capped commands whose common factor it set.
        unequal_scales: joint mode: commands where the arms' applied factors differed.
        max_mismatch: joint mode: largest closed-chain residual ``max |J_MRF,i qdot_i - J_MRF,1 qdot_1|``
            of the rates after the cap, recomputed [m/s, rad/s] (NaN in separate mode).
        consistent: joint mode: commands whose rates *before* the cap had a residual <= 1e-9.
        max_mismatch_consistent: the largest residual after the cap over those commands.
        worst_mismatch_growth: largest ``after - s * before`` with ``s`` the common factor of
            the first answer: the residual never exceeds that of the first answer's rates scaled
            by ``s`` (resolving the scaled command again is kept only when it does better).
        rescaled: joint mode, distributed: commands resolved a second time at the common
            factor because an arm could not follow the full one (``command_scale < 1``).
        consistent_after: joint mode: commands whose rates after the safety layer had a
            residual <= 1e-9.
    """

    method: str
    mode: str
    commands: int
    capped: int
    v_max: float
    max_speed: tuple[float, ...]
    max_chord_speed: tuple[float, ...]
    limited_by: tuple[int, ...]
    unequal_scales: int
    max_mismatch: float
    consistent: int
    max_mismatch_consistent: float
    worst_mismatch_growth: float
    rescaled: int = 0
    consistent_after: int = 0


def _random_twist(rng: np.random.Generator) -> np.ndarray:
    """A twist of random direction, linear size log-uniform in 0.02-2 m/s, angular in 0.05-6 rad/s."""
    v, w = rng.normal(size=3), rng.normal(size=3)
    size_v = 10.0 ** rng.uniform(math.log10(0.02), math.log10(2.0))
    size_w = 10.0 ** rng.uniform(math.log10(0.05), math.log10(6.0))
    return np.concatenate([v * size_v / np.linalg.norm(v), w * size_w / np.linalg.norm(w)])


def speed_cell(method: str, mode: str, commands: int, seed: int = 0, v_max: float = 0.25) -> CellSpeedStats:
    """Random configurations and MRF twists (:func:`_random_twist`) through a :class:`SafeCellController`.

    Every 20 commands both Pandas restart from new configurations (the start configuration
    plus up to +-0.6 rad per joint, inside the limits); in joint mode the cell then grasps
    with the MRF midway between the tool tips.
    """
    import pinocchio as pin


    rng = np.random.default_rng(seed)
    cell = dual_cell()
    q0 = [Q0["panda"].copy(), Q0["panda"].copy()]
    ctrl: Any = (DistributedCellController(cell, "qp", DT, q0) if method == "distributed"
                 else CoupledCellController(cell, DT, q0))
    cap = SpeedCap(v_max)
    safe = SafeCellController(ctrl, speed_cap=cap, singularity=None)
    arms = cell.arms
    datas = [a.model.createData() for a in arms]
    pts = [cap.points_for(a) for a in arms]
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    n = len(arms)
    top, chord = [0.0] * n, [0.0] * n
    limited = [0] * n
    capped = unequal = consistent = rescaled = consistent_after = 0
    worst_mm, worst_cons, growth = 0.0, 0.0, -math.inf
    joint = mode == "joint"
    jac = [np.empty((6, a.nv)) for a in arms]

    def start() -> list[np.ndarray]:
        qs = []
        for a in arms:
            q = Q0["panda"] + rng.uniform(-0.6, 0.6, a.nv)
            qs.append(np.clip(q, a.q_min + 0.05, a.q_max - 0.05))
        return qs

    for k in range(commands):
        if k % 20 == 0:
            qs = start()
            if cell.mode == "joint":
                cell.release()
            ctrl.reset(qs)
            if joint:
                grasp_midway(cell, qs)
        x = _random_twist(rng) if joint else np.array([_random_twist(rng) for _ in range(n)])
        q_prev = ctrl.q_cmd
        st = safe.step(x, "world", t=k * DT)
        res = st.result
        capped += min(st.speed_scales) < 1.0 or st.command_scale < 1.0
        rescaled += st.command_scale < 1.0
        if joint:
            unequal += len(set(st.speed_scales)) > 1
            if st.limiting_arm is not None:
                limited[st.limiting_arm] += 1
        for i, a in enumerate(arms):
            d = datas[i]
            qd = res.qdot[i]
            pin.computeJointJacobians(a.model, d, q_prev[i])
            pin.updateFramePlacements(a.model, d)
            p0 = [d.oMf[f].act(o) for f, o in pts[i]]
            for f, o in pts[i]:
                jf = pin.getFrameJacobian(a.model, d, f, lwa)
                v = jf[:3] @ qd + np.cross(jf[3:] @ qd, d.oMf[f].rotation @ o)
                top[i] = max(top[i], float(np.linalg.norm(v)))
            pin.framesForwardKinematics(a.model, d, res.q_cmd[i])
            p1 = [d.oMf[f].act(o) for f, o in pts[i]]
            chord[i] = max(chord[i], max(float(np.linalg.norm(b - c)) / DT for c, b in zip(p0, p1, strict=True)))
        if joint:
            for i, a in enumerate(arms):
                a.update(q_prev[i])
                mrf_jacobian(a, jac[i])
            tw = [jac[i] @ res.qdot[i] for i in range(n)]
            mm = max(float(np.max(np.abs(tw[i] - tw[0]))) for i in range(1, n))
            worst_mm = max(worst_mm, mm)
            before = st.twist_mismatch_before
            plain = st.command_scale if st.command_scale < 1.0 else st.speed_scales[0]  # the first common factor
            growth = max(growth, mm - plain * before)
            consistent_after += mm <= 1e-9
            if before <= 1e-9:
                consistent += 1
                worst_cons = max(worst_cons, mm)
    nan = float("nan")
    return CellSpeedStats(method, mode, commands, capped, v_max, tuple(top), tuple(chord), tuple(limited), unequal,
                          worst_mm if joint else nan, consistent, worst_cons if joint else nan,
                          growth if joint else nan, rescaled, consistent_after)
