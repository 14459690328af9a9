"""Point 1 of the robustness work: random teleoperation with malformed inputs (single arms and a dual cell).

Every malformed input must raise a named :class:`~qprate.errors.QprateError` and leave the
state of the controller and the sources unchanged; see :func:`fuzz`.
"""

from __future__ import annotations

import math
import time
import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qprate import RateController, load_arm
from qprate.arm import Arm
from qprate.errors import QprateError
from qprate.multiarm import CoupledCellController, DistributedCellController
from qprate.resolvers import QPResolver, ReferenceResolver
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
    _same,
    dual_cell,
    grasp_midway,
)
from .inputs import bits, expect_refused, extreme_twist, pick_kind, represent, same_to_rounding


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
        checked_steps: per entry point, steps of a twin pair compared to 16 ulps (see
            :func:`fuzz`).
        repr_inputs: per representation kind (:data:`~.inputs.KINDS`), valid inputs delivered
            in it to the second controller of a pair.
        repr_steps: compared steps where at least one input was in another representation.
        mismatches: compared steps whose results (or error) differed from the native twin's.
        extreme_steps: steps given a twist of extreme magnitude (:func:`~.inputs.extreme_twist`),
            per entry point.
        extreme_raised: per error class name, extreme steps that raised a named error.
        limit_breaks: steps (QP mode, safety layer, cells) whose commanded angles left
            ``[q_min, q_max]`` or whose rates exceeded ``v_max``, in floating point with no
            tolerance.
        warnings: per entry point and message, warnings (numpy overflows) raised inside the library
            during the pairs' steps; not failures while the outputs are finite.
        failures: descriptions of the mismatches, limit breaks and unexpected errors of the pairs.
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
    checked_steps: Counter = field(default_factory=Counter)
    repr_inputs: Counter = field(default_factory=Counter)
    repr_steps: int = 0
    mismatches: int = 0
    extreme_steps: Counter = field(default_factory=Counter)
    extreme_raised: Counter = field(default_factory=Counter)
    limit_breaks: int = 0
    warnings: Counter = field(default_factory=Counter)
    failures: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """No unnamed error, no state change on bad input, no limit or rate violation, no NaN output, no mismatch.

        A mismatch is a result that differs from the native twin's; limits are also checked with no tolerance.
        """
        return (self.unnamed_errors == 0 and self.state_changed == 0 and self.limit_excess <= LIMIT_TOL
                and self.rate_excess <= LIMIT_TOL and self.speed_excess <= SPEED_TOL and self.nonfinite_outputs == 0
                and self.mismatches == 0 and self.limit_breaks == 0)

    def fail(self, text: str) -> None:
        """Keep the first descriptions of the pairs' failures."""
        if len(self.failures) < 50:
            self.failures.append(text[:300])


#: Probability per step of a twist of extreme magnitude, and of inputs in other representations.
P_EXTREME = 0.03
P_REPR = 0.25
#: Probability per step of an out-of-range setting at construction.
P_SETTING = 0.01


def _within(arm: Arm, q: np.ndarray, qdot: np.ndarray) -> bool:
    """``q_min <= q <= q_max`` and ``|qdot| <= v_max`` in floating point, no tolerance."""
    return bool(np.all(arm.q_min <= q) and np.all(q <= arm.q_max) and np.all(np.abs(qdot) <= arm.v_max))


class _Pair:
    """Two controllers built alike, stepped in lockstep: ``a`` on native arrays, ``b`` on other representations.

    ``b`` is given the values ``a`` is given, in other representations on some steps; their results
    must agree to 16 units in the last place of each array's largest entry (:func:`same_to_rounding`); see :meth:`step`.

    Args:
        name: the entry point (``"qp"``, ``"reference"``, ``"safety"``, ``"cell"``, ``"safe_cell"``).
        a, b: the controllers.
        arms: per controller, its arms (for the limit checks).
        outputs: result -> (commanded angles, rates, extra floats such as tool speeds), lists per arm.
        snapshot: controller -> copies of its state.
        positions: whether position limits hold (not in the reference mode, the paper's method).
    """

    def __init__(self, name: str, a: Any, b: Any, arms: tuple[list[Arm], list[Arm]],
                 outputs: Callable[[Any], tuple[list, list, list]], snapshot: Callable[[Any], Any],
                 positions: bool = True, resync: Callable[[Any, Any], None] | None = None) -> None:
        self.name, self.a, self.b, self.arms = name, a, b, arms
        self.outputs, self.snapshot, self.positions = outputs, snapshot, positions
        self.resync = resync

    def _one(self, ctl: Any, call: Callable[[Any], Any]) -> tuple[Any, Any]:
        try:
            return call(ctl), None
        except QprateError as exc:
            return None, exc

    def step(self, stats: FuzzStats, call_a: Callable[[Any], Any], call_b: Callable[[Any], Any], *,
             extreme: bool, represented: bool) -> Any:
        """Step both; compare to 16 ulps; check finite outputs and exact limits; returns a's result (or None)."""
        st = stats
        st.checked_steps[self.name] += 1
        st.repr_steps += represented
        if extreme:
            st.extreme_steps[self.name] += 1
        before = self.snapshot(self.a)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            t0 = time.perf_counter()
            ra, ea = self._one(self.a, call_a)
            st.max_step_time = max(st.max_step_time, time.perf_counter() - t0)
            rb, eb = self._one(self.b, call_b)
        for w in caught:  # an overflow inside the library, on the way to a finite result
            st.warnings[f"{self.name}: {w.category.__name__}: {w.message}"] += 1
        if ea is not None or eb is not None:
            if type(ea) is not type(eb):
                st.mismatches += 1
                st.fail(f"{self.name}: native gave {ea!r}, other representation gave {eb!r}")
            if ea is not None:
                if not extreme:
                    st.unnamed_errors += 1
                    st.unnamed.append(f"{self.name}: valid input raised {type(ea).__name__}: {ea}"[:300])
                else:
                    st.extreme_raised[type(ea).__name__] += 1
                if not _same(before, self.snapshot(self.a)):
                    st.state_changed += 1
            return None
        qa, da, xa = self.outputs(ra)
        qb, db, xb = self.outputs(rb)
        if not same_to_rounding((qa, da, xa), (qb, db, xb)):
            st.mismatches += 1
            st.fail(f"{self.name}: results differ from the native twin's ({'extreme' if extreme else 'valid'} twist)")
        for arm, q, qd in zip(self.arms[0], qa, da, strict=True):
            q, qd = np.asarray(q), np.asarray(qd)
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
                st.nonfinite_outputs += 1
                st.fail(f"{self.name}: non-finite output ({'extreme' if extreme else 'valid'} twist)")
                continue
            ok = _within(arm, q, qd) if self.positions else bool(np.all(np.abs(qd) <= arm.v_max))
            if not ok:
                st.limit_breaks += 1
                st.fail(f"{self.name}: limits broken in floating point ({'extreme' if extreme else 'valid'} twist)")
        if self.resync is not None and bits(qa) != bits(qb):
            # rounding-level differences (accepted above) are not carried into the next step: each step
            # compares two representations from the same state
            self.resync(self.a, self.b)
        return ra


def _call(*args: Any) -> Callable[[Any], Any]:
    return lambda ctl: ctl.step(*args)


def _steps_of(twist: np.ndarray, coords: str, q: Any, phases: bool) -> Callable[[Any], Any]:
    if phases:
        def call(ctl: Any) -> Any:
            ctl.update(q)
            ctl.solve(twist, coords)
            return ctl.commit()
        return call
    return lambda ctl: ctl.step(twist, coords, q)


def _inputs(rng: np.random.Generator, st: FuzzStats, x: np.ndarray, q: Any, represented: bool) -> tuple[Any, ...]:
    """``(x_native, x_other, q_native, q_other)``; ``q`` is one configuration or a list of them (a cell)."""
    if not represented:
        return x, x, q, q
    kx = pick_kind(rng, rounding=bool(np.all(np.abs(x) < 1e6)))  # float32 and int hold small twists only
    xa, xb = represent(rng, x, kx)
    st.repr_inputs[kx] += 1
    if isinstance(q, list):
        qa, qb = [], []
        for qi in q:
            kq = pick_kind(rng, rounding=False) if rng.random() < 0.8 else "float32"
            a, b = represent(rng, qi, kq)
            st.repr_inputs[kq] += 1
            qa.append(a)
            qb.append(b)
        return xa, xb, qa, (tuple(qb) if rng.random() < 0.5 else qb)
    kq = pick_kind(rng, rounding=False) if rng.random() < 0.8 else "float32"
    qa, qb = represent(rng, q, kq)
    st.repr_inputs[kq] += 1
    return xa, xb, qa, qb


def _single_outputs(r: Any) -> tuple[list, list, list]:
    return [r.q_cmd], [r.qdot], []


def _rate_snapshot(c: Any) -> Any:
    return (c.q_cmd.copy(), c.qdot.copy())


#: Malformed values that are not numbers at all (the last five are also accepted by a bare
#: ``np.array(x, dtype=float)`` or ``float(x)``, which is why they are here).


def _tool_arm(model: str) -> Arm:
    arm = load_arm(model)
    arm.set_mrf("tool_tip")
    return arm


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
    rng2 = np.random.default_rng([seed, 1])  # the new input kinds: their own stream, the old ones' draws unchanged
    arm_b = _tool_arm(model)
    safe_b = SafeController(RateController(arm_b, QPResolver(), DT, Q0[model]), clock=clock, heartbeat_timeout=None)
    pairs = [_Pair("safety", safe, safe_b, ([arm], [arm_b]),
                   lambda r: ([r.q_cmd], [r.qdot], [r.tool_speed]), lambda c: c.snapshot())]
    for name, make in (("qp", QPResolver), ("reference", ReferenceResolver)):
        arms = [_tool_arm(model), _tool_arm(model)]
        a, b = (RateController(x, make(), DT, Q0[model]) for x in arms)
        pairs.append(_Pair(name, a, b, ([arms[0]], [arms[1]]), _single_outputs, _rate_snapshot,
                           positions=name == "qp"))
    t_start = time.perf_counter()
    for _ in range(steps):
        if rng2.random() < P_SETTING:
            expect_refused(stats, rng2, arm.nv)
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
        x = rec.total + extra
        extreme = rng2.random() < P_EXTREME
        if extreme:
            x = extreme_twist(rng2)
        represented = rng2.random() < P_REPR
        for pair in pairs[1:]:  # the direct controllers, QP and reference mode, step or phases
            qm = pair.a.q_cmd + rng2.normal(0.0, 1e-4, arm.nv)
            xa, xb, qa, qb = _inputs(rng2, stats, x, qm, represented)
            phases = rng2.random() < 0.5
            pair.step(stats, _steps_of(xa, rec.coords, qa, phases), _steps_of(xb, rec.coords, qb, phases),
                      extreme=extreme, represented=represented)
        xa, xb, qa, qb = _inputs(rng2, stats, x, q_meas, represented)
        res = pairs[0].step(stats, _call(xa, rec.coords, qa, t), _call(xb, rec.coords, qb, t),
                            extreme=extreme, represented=represented)
        if res is None:  # an extreme twist refused by a named error
            continue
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
    rng2 = np.random.default_rng([seed, 1])  # the new input kinds: their own stream, the old ones' draws unchanged
    cells = [dual_cell() for _ in range(4)]
    q0 = [Q0["panda"].copy(), Q0["panda"].copy()]

    def make(c: Any) -> Any:
        if model == "dual_distributed":
            return DistributedCellController(c, "qp", DT, q0)
        return CoupledCellController(c, DT, q0)

    cell = cells[0]
    safe = SafeCellController(make(cell), clock=clock)
    safe_b = SafeCellController(make(cells[1]), clock=clock)
    direct = _Pair("cell", make(cells[2]), make(cells[3]), (cells[2].arms, cells[3].arms),
                   lambda r: (list(r.q_cmd), list(r.qdot), []),
                   lambda c: ([q.copy() for q in c.q_cmd], [q.copy() for q in c.qdot]),
                   resync=lambda a, b: b.reset(a.q_cmd))
    safe_pair = _Pair("safe_cell", safe, safe_b, (cell.arms, cells[1].arms),
                      lambda s: (list(s.result.q_cmd), list(s.result.qdot), list(s.tool_speed)),
                      lambda c: c.snapshot(), resync=lambda a, b: b.controller.reset(a.controller.q_cmd))
    v_max = safe.speed_cap.v_max  # type: ignore[union-attr]
    stats = FuzzStats(model)
    fz = _Fuzzer(stats, safe.snapshot)
    t_start = time.perf_counter()
    for k in range(steps):
        if rng2.random() < P_SETTING:
            expect_refused(stats, rng2, 7)
        if k == steps // 2:
            grasp_midway(cell, safe.controller.q_cmd)
            grasp_midway(cells[1], safe_b.controller.q_cmd)
            grasp_midway(cells[2], direct.a.q_cmd)
            grasp_midway(cells[3], direct.b.q_cmd)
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
        extreme = rng2.random() < P_EXTREME
        if extreme:
            x = extreme_twist(rng2, x.shape)
        represented = rng2.random() < P_REPR
        qd = [q + rng2.normal(0.0, 1e-4, q.shape) for q in direct.a.q_cmd]
        xa, xb, qa, qb = _inputs(rng2, stats, x, qd, represented)
        direct.step(stats, _call(xa, "world", qa), _call(xb, "world", qb),
                    extreme=extreme, represented=represented)
        xa, xb, qa, qb = _inputs(rng2, stats, x, qm, represented)
        st = safe_pair.step(stats, _call(xa, "world", qa, t), _call(xb, "world", qb, t),
                            extreme=extreme, represented=represented)
        if st is None:  # an extreme twist refused by a named error
            continue
        res = st.result
        for a, qc, qd in zip(cell.arms, res.q_cmd, res.qdot, strict=True):
            _check_outputs(stats, a, qc, qd)
        stats.speed_excess = max(stats.speed_excess, max(st.tool_speed) - v_max)
        stats.good_steps += 1
    stats.seconds = time.perf_counter() - t_start
    return stats
