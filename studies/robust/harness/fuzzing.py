"""Point 1 of the robustness work: random teleoperation with malformed inputs (single arms and a dual cell).

Every malformed input must raise a named :class:`~qprate.errors.QprateError` and leave the
state of the controller and the sources unchanged; see :func:`fuzz`.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qprate import RateController, load_arm
from qprate.arm import Arm
from qprate.multiarm import CoupledCellController, DistributedCellController
from qprate.resolvers import QPResolver
from qprate.safety import SafeCellController, SafeController
from qprate.sources import ForceSource, JoystickSource, SummingJunction, VisionSource

from .common import (
    _K,
    _NOT_NUMBERS,
    DT,
    LIMIT_TOL,
    Q0,
    SPEED_TOL,
    _Clock,
    _corrupt,
    _Fuzzer,
    _outside,
    dual_cell,
    grasp_midway,
)


@dataclass
class FuzzStats:
    """What :func:`fuzz` measured.

    Attributes:
        model: the model key.
        steps: control steps attempted.
        good_steps: steps that ran (all inputs valid).
        bad_inputs: per field, the number of malformed inputs delivered.
        raised: per error class name, how many bad inputs raised it.
        unnamed_errors: bad inputs that raised something other than a QprateError, or nothing.
        state_changed: bad inputs after which the snapshot differed.
        dropped_wrenches: NaN/inf wrench samples flagged and dropped by the force source.
        limit_excess: worst commanded-angle excess over a position limit after a step [rad].
        rate_excess: worst ``|qdot| - v_max`` [rad/s].
        speed_excess: worst tool-point speed over the Cartesian speed cap, as the supervisor
            reports it after the cap [m/s].
        nonfinite_outputs: steps with a NaN or inf in the commanded angles or rates.
        max_step_time: slowest step [s] (a hang would show here).
        seconds: wall time of the run [s].
        unnamed: descriptions of the unnamed errors.
    """

    model: str
    steps: int = 0
    good_steps: int = 0
    bad_inputs: Counter = field(default_factory=Counter)
    raised: Counter = field(default_factory=Counter)
    unnamed_errors: int = 0
    state_changed: int = 0
    dropped_wrenches: int = 0
    limit_excess: float = 0.0
    rate_excess: float = -math.inf
    speed_excess: float = -math.inf
    nonfinite_outputs: int = 0
    max_step_time: float = 0.0
    seconds: float = 0.0
    unnamed: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """No unnamed error, no state change on bad input, no limit or rate violation, no NaN output."""
        return (self.unnamed_errors == 0 and self.state_changed == 0 and self.limit_excess <= LIMIT_TOL
                and self.rate_excess <= LIMIT_TOL and self.speed_excess <= SPEED_TOL and self.nonfinite_outputs == 0)


#: Malformed values that are not numbers at all (the last five are also accepted by a bare
#: ``np.array(x, dtype=float)`` or ``float(x)``, which is why they are here).


def _single(model: str, clock: _Clock) -> tuple[SafeController, SummingJunction, JoystickSource, ForceSource,
                                                  VisionSource]:
    arm = load_arm(model)
    arm.set_mrf("tool_tip")
    ctrl = RateController(arm, QPResolver(), DT, Q0[model])
    safe = SafeController(ctrl, clock=clock, heartbeat_timeout=None)
    stick = JoystickSource(np.array([0.2, 0.2, 0.2, 0.8, 0.8, 0.8]), coords="world", timeout=0.05, clock=clock)
    force = ForceSource(np.array([0.002, 0.002, 0.002, 0.02, 0.02, 0.02]), sensor="ft_sensor", clock=clock,
                        timeout=0.05)
    vision = VisionSource(0.5, lens="ft_sensor", intrinsics=_K, clock=clock)
    vision.set_reference_pose(np.eye(4))
    junction = SummingJunction([stick, force, vision], coords="world", clock=clock)
    return safe, junction, stick, force, vision


def fuzz(model: str, steps: int, seed: int = 0) -> FuzzStats:
    """Random teleoperation with malformed inputs (point 1 of the robustness issue).

    Per step each input field is malformed with probability 5 % (NaN or inf in one entry)
    plus 5 % (wrong shape or not numbers, see :func:`_corrupt`): joystick sample, joystick
    gains, F/T wrench, camera image, extra twist, encoder readings; gain changes are also
    negative (5 %) or not numbers at all (5 %: strings, numeric strings, objects, None,
    bools, complex; counted as ``gains_not_numbers``); 5 % of steps also try a restart from angles
    outside the joint limits (1e-6 to 0.5 rad past one limit), which must be refused. Every
    malformed input must raise a named :class:`~qprate.errors.QprateError` and leave the
    snapshot of the controller and source state unchanged, except NaN/inf wrench samples,
    which the force source flags and drops by design (counted, no error).

    Args:
        model: ``"puma560"``, ``"panda"``, ``"dual_distributed"`` or ``"dual_coupled"``.
        steps: number of control steps.
        seed: random seed.
    """
    if model.startswith("dual"):
        return _fuzz_cell(model, steps, seed)
    rng = np.random.default_rng(seed)
    clock = _Clock()
    safe, junction, stick, force, vision = _single(model, clock)
    arm = safe.arm
    stats = FuzzStats(model)

    def snapshot() -> tuple[Any, ...]:
        return (safe.snapshot(), stick.gains.copy(), stick.sample, stick.sample_time, force.reading,
                force.bad_samples, vision.lost_images, vision.measurement is None)

    fz = _Fuzzer(stats, snapshot)
    t_start = time.perf_counter()
    for _ in range(steps):
        stats.steps += 1
        clock.t += DT
        t = clock.t
        ok_step = True
        # Joystick sample.
        sample = rng.uniform(-1, 1, 6) * (rng.random() < 0.9)
        r = rng.random()
        if r < 0.05:
            fz.expect_error("joystick", stick.push, _corrupt(rng, sample, "nonfinite"), t)
        elif r < 0.10:
            fz.expect_error("joystick", stick.push, _corrupt(rng, sample, "shape"), t)
        elif r < 0.97:
            stick.push(sample, t)
        # Gains (occasionally changed).
        if rng.random() < 0.1:
            g = rng.uniform(0.0, 0.3, 6)
            r = rng.random()
            if r < 0.05:
                fz.expect_error("gains", stick.set_gains, _corrupt(rng, g, "nonfinite"))
            elif r < 0.10:
                fz.expect_error("gains", stick.set_gains, _corrupt(rng, g, "shape"))
            elif r < 0.15:
                fz.expect_error("gains", stick.set_gains, -g - 0.01)
            elif r < 0.20:  # strings, numeric strings, objects, None, bools, complex: not numbers
                junk = _NOT_NUMBERS[int(rng.integers(len(_NOT_NUMBERS)))]
                fz.expect_error("gains_not_numbers", stick.set_gains, junk)
            else:
                stick.set_gains(g)
        # Wrench.
        wrench = rng.normal(0.0, 3.0, 6)
        r = rng.random()
        if r < 0.05:
            stats.bad_inputs["wrench"] += 1
            before = force.bad_samples
            accepted = force.set_wrench(_corrupt(rng, wrench, "nonfinite"), t)
            if accepted or force.bad_samples != before + 1:
                stats.unnamed_errors += 1
            stats.dropped_wrenches += 1
        elif r < 0.10:
            fz.expect_error("wrench", force.set_wrench, _corrupt(rng, wrench, "shape"), t)
        else:
            force.set_wrench(wrench, t)
        # Image (a tiny noise image: never a marker), every few steps.
        if rng.random() < 0.1:
            img = rng.integers(0, 255, (16, 16, 3), dtype=np.uint8)
            r = rng.random()
            if r < 0.05:
                fz.expect_error("image", vision.set_image, np.full((16, 16, 3), np.nan), t)
            elif r < 0.10:
                shape_bad = int(rng.integers(3))
                fz.expect_error("image", vision.set_image, img[:, :, :2].copy() if shape_bad == 0 else (
                    img.astype(float) if shape_bad == 1 else _NOT_NUMBERS[int(rng.integers(len(_NOT_NUMBERS)))]), t)
            else:
                vision.set_image(img, t)
        # Restart attempts from outside the limits.
        if rng.random() < 0.05:
            fz.expect_error("q0_outside", safe.reset, _outside(rng, arm, safe.q_cmd))
        # Encoder readings and the extra twist, then the step.
        q_meas = safe.q_cmd + rng.normal(0.0, 1e-4, arm.nv)
        extra = rng.normal(0.0, 0.05, 6)
        r = rng.random()
        if r < 0.05:
            fz.expect_error("q_measured", safe.step, extra, "world",
                            _corrupt(rng, q_meas, "nonfinite"), t)
            ok_step = False
        elif r < 0.10:
            fz.expect_error("q_measured", safe.step, extra, "world",
                            _corrupt(rng, q_meas, "shape", none=False), t)
            ok_step = False
        r = rng.random()
        if ok_step and r < 0.05:
            fz.expect_error("twist", safe.step, _corrupt(rng, extra, "nonfinite"), "world", q_meas, t)
            ok_step = False
        elif ok_step and r < 0.10:
            fz.expect_error("twist", safe.step, _corrupt(rng, extra, "shape"), "world", q_meas, t)
            ok_step = False
        if not ok_step:
            continue
        if rng.random() < 0.05:  # encoders may read outside the limits (servo overshoot): allowed
            q_meas = np.clip(_outside(rng, arm, q_meas), arm.q_min - 1e-3, arm.q_max + 1e-3)
        arm.update(q_meas)
        rec = junction.step(arm, t)
        t0 = time.perf_counter()
        res = safe.step(rec.total + extra, rec.coords, q_meas, t)  # type: ignore[arg-type]
        stats.max_step_time = max(stats.max_step_time, time.perf_counter() - t0)
        _check_outputs(stats, arm, res.q_cmd, res.qdot)
        if np.isfinite(res.tool_speed):
            stats.speed_excess = max(stats.speed_excess, res.tool_speed - safe.speed_cap.v_max)  # type: ignore[union-attr]
        stats.good_steps += 1
    stats.seconds = time.perf_counter() - t_start
    return stats


def _check_outputs(stats: FuzzStats, arm: Arm, q_cmd: np.ndarray, qdot: np.ndarray) -> None:
    if not (np.all(np.isfinite(q_cmd)) and np.all(np.isfinite(qdot))):
        stats.nonfinite_outputs += 1
        return
    stats.limit_excess = max(stats.limit_excess, float(np.max(arm.limit_violation(q_cmd))))
    stats.rate_excess = max(stats.rate_excess, float(np.max(np.abs(qdot) - arm.v_max)))


def _fuzz_cell(model: str, steps: int, seed: int) -> FuzzStats:
    """Fuzz of a dual-arm cell: separate mode for the first half of the steps, joint mode (grasped) after."""
    rng = np.random.default_rng(seed)
    clock = _Clock()
    cell = dual_cell()
    q0 = [Q0["panda"].copy(), Q0["panda"].copy()]
    if model == "dual_distributed":
        inner: Any = DistributedCellController(cell, "qp", DT, q0)
    else:
        inner = CoupledCellController(cell, DT, q0)
    safe = SafeCellController(inner, clock=clock)
    v_max = safe.speed_cap.v_max  # type: ignore[union-attr]
    stats = FuzzStats(model)
    fz = _Fuzzer(stats, safe.snapshot)
    t_start = time.perf_counter()
    for k in range(steps):
        if k == steps // 2:
            grasp_midway(cell, safe.controller.q_cmd)
        joint = cell.mode == "joint"
        stats.steps += 1
        clock.t += DT
        t = clock.t
        x = rng.normal(0.0, 0.15, 6 if joint else (2, 6))
        qm = [q + rng.normal(0.0, 1e-4, q.shape) for q in safe.controller.q_cmd]
        r = rng.random()
        if r < 0.05:
            fz.expect_error("twist", safe.step, _corrupt(rng, x, "nonfinite"), "world", qm, t)
            continue
        if r < 0.10:
            bad_x = _corrupt(rng, x, "shape")
            if joint and rng.random() < 0.25:
                bad_x = rng.normal(0.0, 0.15, (3, 6))  # one twist per arm, for three arms, while grasped
            fz.expect_error("twist", safe.step, bad_x, "world", qm, t)
            continue
        r = rng.random()
        if r < 0.05:
            i = int(rng.integers(2))
            bad = list(qm)
            bad[i] = _corrupt(rng, qm[i], "nonfinite")
            fz.expect_error("q_measured", safe.step, x, "world", bad, t)
            continue
        if r < 0.10:
            c = int(rng.integers(3))
            if c == 0:
                bad = [qm[0]] if rng.random() < 0.5 else [qm[0], qm[1], qm[0]]  # 1 or 3 arms
            elif c == 1:  # one arm's reading of the wrong shape or not numbers
                i = int(rng.integers(2))
                bad = list(qm)
                bad[i] = _corrupt(rng, qm[i], "shape")
            else:  # not a sequence of readings at all
                bad = [v for v in _NOT_NUMBERS if v is not None][int(rng.integers(len(_NOT_NUMBERS) - 1))]
            fz.expect_error("q_measured", safe.step, x, "world", bad, t)
            continue
        if rng.random() < 0.05:
            qs = [safe.controller.q_cmd[0], _outside(rng, cell.arms[1], safe.controller.q_cmd[1])]
            fz.expect_error("q0_outside", safe.controller.reset, qs)
        t0 = time.perf_counter()
        st = safe.step(x, "world", qm, t)
        stats.max_step_time = max(stats.max_step_time, time.perf_counter() - t0)
        res = st.result
        for a, qc, qd in zip(cell.arms, res.q_cmd, res.qdot, strict=True):
            _check_outputs(stats, a, qc, qd)
        stats.speed_excess = max(stats.speed_excess, max(st.tool_speed) - v_max)
        stats.good_steps += 1
    stats.seconds = time.perf_counter() - t_start
    return stats
