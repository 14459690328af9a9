"""Robustness measurements shared by the tests, the soak run and the report (``studies/robust``).

Every function is deterministic for a given seed (clocks are injected; the heartbeat
test with the real ``time.monotonic`` lives in the tests) and returns plain numbers in
dataclasses, so that the tests assert on them and the report prints them.

Models: ``"puma560"`` (6 dof), ``"panda"`` (7 dof), ``"dual_distributed"`` and
``"dual_stacked"`` (the two Pandas of ``dual_panda``, in separate mode and then grasped, under
:class:`~qprate.multiarm.DistributedCellController` or
:class:`~qprate.multiarm.StackedCellController`).
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import load_arm
from ..arm import Arm
from ..controller import RateController
from ..errors import QprateError
from ..multiarm import Cell, DistributedCellController, StackedCellController
from ..resolvers import QPResolver
from ..sources import ForceSource, JoystickSource, SummingJunction, VisionSource
from .singularity import SingularityLevel
from .supervisor import SafeCellController, SafeController, SafetyState

DT = 2e-3
#: Start configurations [rad].
Q0 = {
    "puma560": np.array([0.3, -0.6, 0.9, 0.4, 0.8, 0.2]),
    "panda": np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785]),
}
LIMIT_TOL = 1e-9
#: Round-off allowed on a capped tool-point speed [m/s].
SPEED_TOL = 1e-12
#: Intrinsics of the fuzz's tiny camera images (no marker is ever visible in them).
_K = np.array([[40.0, 0.0, 8.0], [0.0, 40.0, 8.0], [0.0, 0.0, 1.0]])


class _Clock:
    """A settable monotonic clock [s]."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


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
_NOT_NUMBERS: tuple[Any, ...] = ("not numbers", object(), {"gain": 1.0}, b"\x00\x01", ["0.1", "a"],
                                 "0.1", None, True, [1.0 + 2.0j], ["1.0"])


def _corrupt(rng: np.random.Generator, good: np.ndarray, kind: str, *, none: bool = True) -> Any:
    """A malformed version of ``good``: ``"nonfinite"`` (one entry NaN/+inf/-inf) or ``"shape"``.

    ``"shape"`` gives, with equal chances, a longer, a shorter or a stacked array, or a value
    that is not numbers (:data:`_NOT_NUMBERS`: strings, numeric strings, objects, dicts, bytes,
    None, a bool, complex numbers, or a sequence of the same length holding a string);
    ``none=False`` leaves out None (for arguments where None has a meaning).
    """
    if kind == "nonfinite":
        bad = np.array(good, dtype=float, copy=True)
        bad.flat[int(rng.integers(bad.size))] = rng.choice([np.nan, np.inf, -np.inf])
        return bad
    choice = int(rng.integers(4))
    if choice == 0:
        return np.zeros(good.size + 1 + int(rng.integers(3)))
    if choice == 1:
        return np.zeros(max(good.size - 1 - int(rng.integers(2)), 0))
    if choice == 2:
        return np.zeros((2, *good.shape))
    pool = [v for v in _NOT_NUMBERS if none or v is not None]
    k = int(rng.integers(len(pool) + 1))
    if k == len(pool):  # right length, one entry a string
        bad_list: list[Any] = np.asarray(good, dtype=float).ravel().tolist()
        bad_list[int(rng.integers(len(bad_list)))] = "x"
        return bad_list
    return pool[k]


def _outside(rng: np.random.Generator, arm: Arm, q: np.ndarray) -> np.ndarray:
    out = q.copy()
    j = int(rng.integers(arm.nv))
    excess = 10.0 ** rng.uniform(-6, -0.3)
    out[j] = arm.q_min[j] - excess if rng.random() < 0.5 else arm.q_max[j] + excess
    return out


class _Fuzzer:
    """Bookkeeping for one fuzz run: deliver an input, expect a named error and no state change."""

    def __init__(self, stats: FuzzStats, snapshot: Callable[[], Any]) -> None:
        self.stats = stats
        self.snapshot = snapshot

    def expect_error(self, fieldname: str, call: Callable[..., Any], *args: Any) -> None:
        st = self.stats
        st.bad_inputs[fieldname] += 1
        before = self.snapshot()
        try:
            call(*args)
        except QprateError as exc:
            st.raised[type(exc).__name__] += 1
        except Exception as exc:
            st.unnamed_errors += 1
            st.unnamed.append(f"{fieldname}: {type(exc).__name__}: {exc}")
        else:
            st.unnamed_errors += 1
            st.unnamed.append(f"{fieldname}: no error for {args!r}"[:300])
        if not _same(before, self.snapshot()):
            st.state_changed += 1


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return a.shape == np.shape(b) and bool(np.array_equal(a, b, equal_nan=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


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
        model: ``"puma560"``, ``"panda"``, ``"dual_distributed"`` or ``"dual_stacked"``.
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
            stats.speed_excess = max(stats.speed_excess, res.tool_speed - safe.resolver.speed_cap.v_max)  # type: ignore[union-attr]
        stats.good_steps += 1
    stats.seconds = time.perf_counter() - t_start
    return stats


def _check_outputs(stats: FuzzStats, arm: Arm, q_cmd: np.ndarray, qdot: np.ndarray) -> None:
    if not (np.all(np.isfinite(q_cmd)) and np.all(np.isfinite(qdot))):
        stats.nonfinite_outputs += 1
        return
    stats.limit_excess = max(stats.limit_excess, float(np.max(arm.limit_violation(q_cmd))))
    stats.rate_excess = max(stats.rate_excess, float(np.max(np.abs(qdot) - arm.v_max)))


def dual_cell() -> Cell:
    """The two Pandas of ``dual_panda`` as a cell (separate mode, tool-tip MRFs)."""
    arms = [load_arm("dual_panda", p) for p in ("left_", "right_")]
    for a, p in zip(arms, ("left_", "right_"), strict=True):
        a.set_mrf(f"{p}tool_tip")
    return Cell(arms)


def grasp_midway(cell: Cell, q: list[np.ndarray]) -> None:
    """Grasp (joint mode) with the MRF midway between the arms' MRF origins, axes of the first arm's MRF."""
    import pinocchio as pin

    cell.update(q)
    poses = cell.mrf_poses()
    mid = np.mean([p.translation for p in poses], axis=0)
    cell.grasp(pin.SE3(poses[0].rotation, mid))


def _fuzz_cell(model: str, steps: int, seed: int) -> FuzzStats:
    """Fuzz of a dual-arm cell: separate mode for the first half of the steps, joint mode (grasped) after."""
    rng = np.random.default_rng(seed)
    clock = _Clock()
    cell = dual_cell()
    q0 = [Q0["panda"].copy(), Q0["panda"].copy()]
    if model == "dual_distributed":
        inner: Any = DistributedCellController(cell, "qp", DT, q0)
    else:
        inner = StackedCellController(cell, DT, q0)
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
                bad_x = rng.normal(0.0, 0.15, (2, 6))  # separate-mode twists while grasped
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


# ====================================================================== soak
@dataclass
class SoakProgress:
    """One progress line of :func:`soak`.

    Attributes:
        steps: steps done.
        seconds: wall time so far [s].
        rss_mb: resident set size [MB] (NaN where unavailable).
        traced_mb: current tracemalloc size [MB] (NaN when not tracing).
        p99_ms: 99th percentile of the step time over the last interval [ms].
        max_ms: slowest step of the last interval [ms].
        violations: limit or rate violations so far.
        errors: unhandled exceptions so far (the run stops at the first).
        switches: source switch events so far.
        p99_all_ms: 99th percentile of the step time over the whole run so far [ms].
        halts: halts commanded so far.
        watchdog_stops: steps stopped by the heartbeat watchdog so far.
        anon_mb: anonymous part of the resident set (the heap) [MB] (:func:`rss_parts_mb`).
        file_mb: file-backed part of the resident set (mapped code and data) [MB].
    """

    steps: int
    seconds: float
    rss_mb: float
    traced_mb: float
    p99_ms: float
    max_ms: float
    violations: int
    errors: int
    switches: int
    p99_all_ms: float = float("nan")
    halts: int = 0
    watchdog_stops: int = 0
    anon_mb: float = float("nan")
    file_mb: float = float("nan")


def rss_mb() -> float:
    """Resident set size of this process [MB] (Linux ``/proc``; NaN elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        import os

        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return float("nan")


def rss_parts_mb() -> tuple[float, float]:
    """``(anonymous, file-backed)`` parts of the resident set [MB] (``RssAnon``, ``RssFile`` of ``/proc/self/status``).

    The heap (Python objects, numpy buffers, the extensions' allocations) is anonymous memory;
    file-backed pages are the mapped code and data of Python and the shared libraries, which
    grow as new code paths are first run and which the kernel may reclaim and fault in again.
    A leak shows in the anonymous part. NaN where unavailable.
    """
    anon = file = float("nan")
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("RssAnon:"):
                    anon = int(line.split()[1]) / 1024.0
                elif line.startswith("RssFile:"):
                    file = int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return anon, file


class SoakRig:
    """The soak's controller, sources and random operator, one step at a time (shared with the RSS probe).

    A kinematic Panda (or PUMA) under a :class:`SafeController` (heartbeat timeout 0.1 s, default
    singularity filter and speed cap) fed by a junction of a joystick (with dropouts, so its
    watchdog fires), a force source (random wrenches, 1 % NaN) and a vision source (poses
    delivered directly, with losses), switched on and off at random; the operator heartbeat
    stops now and then and halts are commanded and released. The measured angles are the
    commanded ones plus encoder noise.

    Args:
        seed: random seed.
        model: ``"panda"`` or ``"puma560"``.
        resolver: the arm's resolver (default a :class:`QPResolver`).
    """

    def __init__(self, seed: int = 0, model: str = "panda", resolver: Any = None) -> None:
        import pinocchio as pin

        self._pin = pin
        self.rng = np.random.default_rng(seed)
        self.clock = _Clock()
        clock = self.clock
        self.arm = arm = load_arm(model)
        arm.set_mrf("tool_tip")
        self.ctrl = RateController(arm, QPResolver() if resolver is None else resolver, DT, Q0[model])
        self.safe = SafeController(self.ctrl, clock=clock, heartbeat_timeout=0.1)
        self.stick = JoystickSource(np.array([0.2, 0.2, 0.2, 0.8, 0.8, 0.8]), coords="world", timeout=0.05,
                                    max_rate_change=5.0, clock=clock)
        self.force = ForceSource(np.array([0.002, 0.002, 0.002, 0.02, 0.02, 0.02]), sensor="ft_sensor",
                                 clock=clock)
        self.vision = VisionSource(0.5, lens="ft_sensor", clock=clock)
        self.vision.set_reference_pose(pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.3])))
        self.junction = SummingJunction([self.stick, self.force, self.vision], coords="world", clock=clock)
        self.names = self.junction.names
        self.switches = self.halts = self.stops = 0
        self._stick_hold = np.zeros(6)
        self._beat = True
        self.q_meas = np.empty(arm.nv)

    def inputs(self) -> float:
        """Advance the clock one period and deliver one step's random operator and sensor inputs; the time [s]."""
        rng, pin = self.rng, self._pin
        self.clock.t += DT
        t = self.clock.t
        if rng.random() < 2e-3:
            name = self.names[int(rng.integers(len(self.names)))]
            self.junction.set_enabled(name, not self.junction.is_enabled(name))
            self.switches += 1
        if rng.random() < 0.02:
            self._stick_hold = rng.uniform(-1, 1, 6) * (rng.random() < 0.8)
        if rng.random() < 0.98:  # 2 % of samples lost: the watchdog fires on runs of losses
            self.stick.push(self._stick_hold, t)
        w = rng.normal(0.0, 2.0, 6)
        if rng.random() < 0.01:
            w[int(rng.integers(6))] = np.nan
        self.force.set_wrench(w, t)
        if rng.random() < 0.05:
            pose = pin.SE3(pin.exp3(rng.normal(0, 0.05, 3)), np.array([0.0, 0.0, 0.3]) + rng.normal(0, 0.02, 3))
            self.vision.set_pose(None if rng.random() < 0.2 else pose, t)
        if rng.random() < (2e-4 if self._beat else 4e-3):  # heartbeat lost about every 10 s, for about 0.5 s
            self._beat = not self._beat
        if self._beat:
            self.safe.heartbeat(t)
        if rng.random() < 5e-5:
            self.safe.halt()
            self.halts += 1
        elif self.safe.halted and rng.random() < 0.01:
            self.safe.reset_halt()
        np.add(self.ctrl.q_cmd, rng.normal(0.0, 1e-5, self.arm.nv), out=self.q_meas)
        return t

    def control(self, t: float) -> Any:
        """One control step at time ``t`` [s] (kinematics, junction, supervised step); the :class:`SafeStep`."""
        self.arm.update(self.q_meas)
        rec = self.junction.step(self.arm, t)
        res = self.safe.step(rec.total, rec.coords, self.q_meas, t)  # type: ignore[arg-type]
        self.stops += res.state is SafetyState.WATCHDOG_STOP
        return res

    def violated(self, res: Any) -> bool:
        """Whether a step's output broke a position limit or a velocity bound, or is non-finite."""
        arm = self.arm
        return bool(np.max(arm.limit_violation(res.q_cmd)) > LIMIT_TOL
                    or np.any(np.abs(res.qdot) > arm.v_max + LIMIT_TOL) or not np.all(np.isfinite(res.qdot)))


class StepTimes:
    """Step times in one preallocated, prefaulted buffer, with percentiles computed without temporaries.

    ``np.zeros`` of a large array maps zero pages lazily, so writing it step by step grows the
    resident set by 4 bytes per step; and ``np.percentile`` of a growing slice allocates a
    copy of it each time, which glibc serves from the heap once its dynamic mmap threshold
    has risen. Both show as RSS growth of the measuring loop itself. Here both buffers are
    touched at construction and percentiles partition a preallocated scratch copy in place.

    Args:
        capacity: number of step times the buffer holds.
    """

    def __init__(self, capacity: int) -> None:
        self.values = np.full(max(int(capacity), 1), 0.0, dtype=np.float32)  # written now: resident from the start
        self._scratch = np.full(self.values.shape, 0.0, dtype=np.float32)
        self.count = 0

    def add(self, seconds: float) -> None:
        """Record one step time [s]."""
        self.values[self.count] = seconds
        self.count += 1

    def percentile(self, p: float, start: int = 0) -> float:
        """The ``p``-th percentile [s] of the times recorded from index ``start`` on (linear interpolation)."""
        k = self.count - start
        if k <= 0:
            return float("nan")
        s = self._scratch[:k]
        s[:] = self.values[start:self.count]
        pos = p / 100.0 * (k - 1)
        lo, hi = math.floor(pos), math.ceil(pos)
        s.partition([lo, hi] if hi != lo else lo)
        return float(s[lo]) + (pos - lo) * (float(s[hi]) - float(s[lo]))

    def max(self, start: int = 0) -> float:
        """The slowest step [s] recorded from index ``start`` on."""
        return float(self.values[start:self.count].max()) if self.count > start else float("nan")


def soak(steps: int, seed: int = 0, *, model: str = "panda", interval: int = 50_000, resolver: Any = None,
         max_seconds: float = math.inf, trace: bool = False) -> Iterator[SoakProgress]:
    """Random teleoperation for ``steps`` steps with every source switching on and off (:class:`SoakRig`).

    Yields a :class:`SoakProgress` every ``interval`` steps and at the end. Step times
    (kinematics, junction and the supervised step) go to a :class:`StepTimes`, so the
    measuring itself allocates nothing per step.

    Args:
        steps: number of control steps.
        seed: random seed.
        model: ``"panda"`` or ``"puma560"``.
        interval: steps between progress reports.
        resolver: the arm's resolver (default a :class:`QPResolver`).
        max_seconds: stop early after this much wall time [s].
        trace: also trace Python allocations with :mod:`tracemalloc` (slower).
    """
    import tracemalloc

    rig = SoakRig(seed, model, resolver)
    times = StepTimes(steps)
    violations = errors = 0
    if trace:
        tracemalloc.start()
    t_start = time.perf_counter()
    k = 0
    window_start = 0
    while k < steps:
        t = rig.inputs()
        t0 = time.perf_counter()
        try:
            res = rig.control(t)
        except Exception:  # the soak reports any unhandled exception and stops
            errors += 1
            import traceback

            traceback.print_exc()
            break
        times.add(time.perf_counter() - t0)
        violations += rig.violated(res)
        k += 1
        elapsed = time.perf_counter() - t_start
        if k % interval == 0 or k == steps or elapsed > max_seconds:
            yield SoakProgress(k, elapsed, rss_mb(), _traced(trace), times.percentile(99, window_start) * 1e3,
                               times.max(window_start) * 1e3, violations, errors, rig.switches,
                               times.percentile(99) * 1e3, rig.halts, rig.stops, *rss_parts_mb())
            window_start = k
            if elapsed > max_seconds:
                break
    if errors:
        elapsed = time.perf_counter() - t_start
        yield SoakProgress(k, elapsed, rss_mb(), _traced(trace), float("nan"),
                           float("nan"), violations, errors, rig.switches, float("nan"), rig.halts, rig.stops,
                           *rss_parts_mb())
    if trace:
        tracemalloc.stop()


def _traced(trace: bool) -> float:
    import tracemalloc

    return tracemalloc.get_traced_memory()[0] / 2**20 if trace else float("nan")


# ====================================================================== out-of-limit starts
@dataclass(frozen=True)
class RecoveryRun:
    """Commanded angles started ``delta`` past one limit (point 2).

    Attributes:
        delta: start violation [rad].
        steps: steps until the joint was back inside.
        bound: ``ceil(delta / (v_max dt)) + 1``.
        monotone: the violation shrank at every step until inside.
        feasible: every step used a verified QP answer (the box was never empty).
        others_inside: every other joint stayed inside its limits.
    """

    delta: float
    steps: int
    bound: int
    monotone: bool
    feasible: bool
    others_inside: bool


def recovery(model: str, delta: float, joint: int, side: str, seed: int = 0, *,
             acceleration_limits: np.ndarray | None = None, resolver: Any = None,
             max_steps: int = 400) -> RecoveryRun:
    """Integrate from commanded angles ``delta`` [rad] past ``side`` limit of ``joint`` with a random command."""
    from ..resolvers import Path

    rng = np.random.default_rng(seed)
    arm = load_arm(model)
    res = QPResolver(acceleration_limits=acceleration_limits) if resolver is None else resolver
    q = arm.random_configuration(rng, margin=0.2)
    q[joint] = arm.q_min[joint] - delta if side == "lower" else arm.q_max[joint] + delta
    xdot = rng.normal(0.0, 0.2, 6)
    qdot_prev = np.zeros(arm.nv)
    violation = float(arm.limit_violation(q)[joint])
    bound = math.ceil(delta / (arm.v_max[joint] * DT)) + 1
    monotone = feasible = others = True
    steps = 0
    others_mask = np.arange(arm.nv) != joint
    while violation > 0.0 and steps < max_steps:
        arm.update(q)
        sol = res.resolve(arm, arm.task(xdot, "world"), q, DT, qdot_prev)
        feasible &= sol.path is Path.QP or (sol.path in (Path.LU, Path.PINV) and not sol.failure)
        q = arm.integrate(q, sol.qdot, DT)
        qdot_prev = sol.qdot
        new = float(arm.limit_violation(q)[joint])
        monotone &= new < violation or new == 0.0
        others &= bool(np.all(arm.limit_violation(q)[others_mask] <= LIMIT_TOL))
        violation = new
        steps += 1
    return RecoveryRun(delta, steps, bound, monotone, feasible, others)


# ====================================================================== solver trouble
class FlakyBackend:
    """A :class:`~qprate.solvers.QPBackend` that misbehaves on chosen calls, and logs every verdict.

    Args:
        inner: the backend used on good calls.
        mode: ``"error"`` (status ERROR), ``"garbage"`` (SOLVED, feasible but not optimal),
            ``"violating"`` (SOLVED, outside the box), ``"nan"`` (SOLVED, NaN), ``"max_iter"``
            (a real ``ProxQPDense(max_iter=1)``), ``"infeasible"`` (the problem gets two
            contradictory rows ``x_0 <= -1``, ``-x_0 <= -1`` and is solved by DAQP).
        bad_calls: the calls (0-based) to misbehave on.
    """

    name = "flaky"

    def __init__(self, inner: Any, mode: str, bad_calls: range) -> None:
        from ..solvers import ProxQPDense, QpsolversBackend

        self.inner = inner
        self.mode = mode
        self.bad_calls = bad_calls
        self.calls = 0
        self.verdicts: list[bool] = []
        self._capped = ProxQPDense(max_iter=1)
        self._daqp = QpsolversBackend("daqp") if mode == "infeasible" else None

    def reset(self) -> None:
        """Forget warm starts."""
        self.inner.reset()

    def solve(self, problem: Any, initial_guess: np.ndarray | None = None) -> Any:
        """Solve, or misbehave (see the class docstring)."""
        from ..solvers import QPProblem, Solution, SolverStatus, verify

        k = self.calls
        self.calls += 1
        n = problem.n
        if k not in self.bad_calls:
            sol = self.inner.solve(problem, initial_guess)
        elif self.mode == "error":
            sol = Solution.failure(n, SolverStatus.ERROR, self.name, "forced failure")
        elif self.mode in ("garbage", "violating", "nan"):
            lb, ub = problem.lb, problem.ub
            rng = np.random.default_rng(k)
            x = rng.uniform(lb, ub) if self.mode == "garbage" else (
                ub + 0.1 if self.mode == "violating" else np.full(n, np.nan))
            sol = Solution(SolverStatus.SOLVED, x, backend=self.name, message=f"forced {self.mode}")
        elif self.mode == "max_iter":
            sol = self._capped.solve(problem, initial_guess)
        else:
            g = np.zeros((2, n))
            g[0, 0], g[1, 0] = 1.0, -1.0
            bad = QPProblem(problem.P, problem.q, G=g, h=np.array([-1.0, -1.0]), lb=problem.lb, ub=problem.ub)
            sol = self._daqp.solve(bad)  # type: ignore[union-attr]
            problem = bad
        self.verdicts.append(verify(problem, sol).ok)
        return sol


@dataclass(frozen=True)
class TroubleRun:
    """A run with forced solver trouble on steps ``[start, stop)`` (point 3).

    Attributes:
        mode: the :class:`FlakyBackend` mode.
        unverified_used: steps whose QP path used an answer that failed verification.
        fallback_steps: steps in the window that fell back (path FALLBACK_REFERENCE or ZERO).
        window: steps in the window.
        degraded_reported: window steps whose :attr:`SafeStep.degraded` was set, among the fallbacks.
        max_accel: worst ``|qdot_k - qdot_(k-1)| / dt`` over the run, over joints whose
            acceleration bound was not dropped [rad/s^2].
        a_max: the acceleration limit [rad/s^2].
        resume_error: ``max |qdot - qdot_unperturbed|`` over the last 100 steps [rad/s].
        path_counts: every path taken, counted.
    """

    mode: str
    unverified_used: int
    fallback_steps: int
    window: int
    degraded_reported: int
    max_accel: float
    a_max: float
    resume_error: float
    path_counts: dict


def solver_trouble(mode: str, *, steps: int = 700, start: int = 200, stop: int = 300,
                   a_max: float = 20.0) -> TroubleRun:
    """Panda tracking a smooth command; the QP backend misbehaves on steps ``[start, stop)``."""
    from ..resolvers import Path
    from ..solvers import ProxQPDense

    def run(backend: Any) -> tuple[list[Any], np.ndarray]:
        arm = load_arm("panda")
        arm.set_mrf("tool_tip")
        acc = np.full(arm.nv, a_max)
        ctrl = RateController(arm, QPResolver(backend, acceleration_limits=acc), DT, Q0["panda"])
        safe = SafeController(ctrl, singularity=None, speed_cap=None)
        out, rates = [], np.zeros((steps, arm.nv))
        for k in range(steps):
            t = k * DT
            x = np.array([0.15 * math.sin(2.0 * t), 0.1 * math.cos(1.5 * t), 0.05, 0.0, 0.0, 0.4 * math.sin(t)])
            st = safe.step(x, "world", t=t)
            out.append(st)
            rates[k] = st.qdot
        return out, rates

    flaky = FlakyBackend(ProxQPDense(), mode, range(start, stop))
    _ref_steps, ref_rates = run(ProxQPDense())
    got, rates = run(flaky)
    unverified = sum(1 for st, ok in zip(got, flaky.verdicts, strict=True) if st.solution.path is Path.QP and not ok)
    window = got[start:stop]
    fallback = [st for st in window if st.solution.path in (Path.FALLBACK_REFERENCE, Path.ZERO)]
    accel = 0.0
    for k in range(1, steps):
        bounds = got[k].solution.bounds
        keep = np.ones(rates.shape[1], dtype=bool)
        # acceleration bounds are dropped only where they conflict with position limits (not here)
        if bounds is not None:
            keep &= ~bounds.acceleration_dropped
        accel = max(accel, float(np.max(np.abs(rates[k] - rates[k - 1])[keep], initial=0.0)) / DT)
    counts = Counter(st.solution.path.value for st in got)
    return TroubleRun(mode, unverified, len(fallback), len(window), sum(st.degraded for st in fallback), accel,
                      a_max, float(np.max(np.abs(rates[-100:] - ref_rates[-100:]))), dict(counts))


# ====================================================================== singularities
def widened_puma() -> Arm:
    """PUMA 560 with the elbow's lower limit widened to -2.5 rad, so that the stretched elbow is reachable."""
    from ..arm import Arm as _Arm
    from ..models import model_path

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
    """Set the swept joint on a grid through the singular angle; resolve a twist along the lost direction."""
    from .singularity import SingularityMonitor
    from .speed import SpeedCap
    from .supervisor import SafetyResolver

    arm, q0, j, centre = singular_case(case)
    monitor = SingularityMonitor()
    res = SafetyResolver(QPResolver(), monitor, SpeedCap(v_max=10.0))
    arm.update(q0)
    u = np.linalg.svd(arm.jacobian("base"))[0][:, -1]
    xdot = 0.3 * u
    grid = np.linspace(centre + width, centre - width, points)
    levels, ratio, consistent = [], 0.0, True
    for x in grid:
        q = q0.copy()
        q[j] = x
        arm.update(q)
        sol = res.resolve(arm, arm.task(xdot, "base"), q, DT)
        st = res.last_singularity
        assert st is not None
        levels.append(int(st.level))
        consistent &= st.level is monitor.level_of(st.sigma_min)
        ratio = max(ratio, float(np.max(np.abs(sol.qdot) / arm.v_max)))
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
    from .singularity import SingularityMonitor
    from .supervisor import SafeController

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
        method: ``"distributed"`` or ``"stacked"``.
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
    from ..multiarm import mrf_jacobian
    from .singularity import SingularityMonitor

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
                 else StackedCellController(cell, DT, q0))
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


# ====================================================================== watchdog and halt
@dataclass(frozen=True)
class WatchdogRun:
    """Stale joystick or stopped heartbeat, then resume (point 5).

    Attributes:
        kind: ``"joystick"`` or ``"heartbeat"``.
        timeout: the watchdog timeout [s].
        dt: control period [s].
        last_input: time of the last joystick sample / heartbeat before the dropout [s].
        first_zero: time of the first step with exactly zero rate [s].
        zero_after: ``first_zero - last_input`` [s] (must be <= timeout + dt).
        stayed_zero: every step of the dropout after ``first_zero`` had zero rate.
        resume_max_jump: largest ``|qdot_k - qdot_(k-1)|_inf`` in the 0.5 s after resuming [rad/s].
        steady_max_jump: the same before the dropout (the unperturbed motion) [rad/s].
    """

    kind: str
    timeout: float
    dt: float
    last_input: float
    first_zero: float
    zero_after: float
    stayed_zero: bool
    resume_max_jump: float
    steady_max_jump: float


def watchdog(kind: str, *, timeout: float = 0.1, dropout: tuple[float, float] = (0.6, 1.2),
             duration: float = 2.0, resume_time: float = 0.2) -> WatchdogRun:
    """Panda teleoperated by a joystick; samples (``kind="joystick"``) or heartbeats stop during ``dropout`` [s]."""
    clock = _Clock()
    arm = load_arm("panda")
    arm.set_mrf("tool_tip")
    safe = SafeController(RateController(arm, QPResolver(), DT, Q0["panda"]), clock=clock,
                          heartbeat_timeout=timeout if kind == "heartbeat" else None, resume_time=resume_time)
    stick = JoystickSource(np.array([0.1, 0.1, 0.1, 0.5, 0.5, 0.5]), coords="world", clock=clock,
                           timeout=timeout if kind == "joystick" else 10.0)
    junction = SummingJunction([stick], coords="world", clock=clock)
    n = round(duration / DT)
    rates = np.zeros((n, arm.nv))
    times = np.zeros(n)
    last_input = -math.inf
    for k in range(n):
        t = k * DT
        clock.t = t
        inside = dropout[0] <= t < dropout[1]
        sample = np.array([0.6, -0.3, 0.2, 0.3, 0.0, -0.4]) * math.sin(1.3 * t + 0.3)
        if kind == "joystick":
            if not inside:
                stick.push(sample, t)
                last_input = t if t < dropout[0] else last_input
            safe.heartbeat(t)
        else:
            stick.push(sample, t)
            if not inside:
                safe.heartbeat(t)
                last_input = t if t < dropout[0] else last_input
        arm.update(safe.q_cmd)
        rec = junction.step(arm, t)
        st = safe.step(rec.total, rec.coords, t=t)  # type: ignore[arg-type]
        rates[k] = st.qdot
        times[k] = t
    in_drop = (times >= dropout[0]) & (times < dropout[1])
    zero = np.all(rates == 0.0, axis=1)
    idx = np.flatnonzero(in_drop & zero)
    first = float(times[idx[0]]) if idx.size else math.inf
    after = (times >= first) & in_drop
    jumps = np.max(np.abs(np.diff(rates, axis=0)), axis=1)
    resume = (times[1:] >= dropout[1]) & (times[1:] < dropout[1] + 0.5)
    steady = (times[1:] > 0.1) & (times[1:] < dropout[0])
    return WatchdogRun(kind, timeout, DT, last_input, first, first - last_input, bool(np.all(zero[after])),
                       float(np.max(jumps[resume])), float(np.max(jumps[steady])))


# ====================================================================== direction and speed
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

    from ..resolvers import ScaledResolver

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

    from .speed import SpeedCap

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
        method: ``"distributed"`` or ``"stacked"``.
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

    from ..multiarm import mrf_jacobian
    from .speed import SpeedCap

    rng = np.random.default_rng(seed)
    cell = dual_cell()
    q0 = [Q0["panda"].copy(), Q0["panda"].copy()]
    ctrl: Any = (DistributedCellController(cell, "qp", DT, q0) if method == "distributed"
                 else StackedCellController(cell, DT, q0))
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


# ====================================================================== force control in MuJoCo
@dataclass(frozen=True)
class ForceRun:
    """The Panda pressing on a sprung plate under force control (point 7).

    Attributes:
        stiffness: the plate's spring stiffness [N/m].
        gain: ``K_F`` along the MRF z axis [m/(N s)].
        loop_gain: ``K_F k dt``.
        f_des: commanded pressing force [N].
        nan_samples: F/T samples replaced by NaN (and dropped by the force source).
        flagged: the force source's count of bad samples.
        peak: largest plant-side normal contact force [N].
        overshoot: ``(peak - f_des) / f_des``.
        final_mean: mean contact force over the last second [N].
        final_std: its standard deviation about its linear trend [N].
        spectral_peak: largest single-sided amplitude of the contact force over the last
            second, linear trend removed, above 1 Hz [N].
        spectral_freq: its frequency [Hz].
        nonfinite_commands: steps with a non-finite commanded angle.
        regulated_mean: mean over the last second of the regulated quantity, the tool's force
            on the plate along the MRF z axis from the compensated F/T readings [N] (its target
            is ``F_DES_z``).
        regulated_target: ``F_DES_z`` [N].
    """

    stiffness: float
    gain: float
    loop_gain: float
    f_des: float
    nan_samples: int
    flagged: int
    peak: float
    overshoot: float
    final_mean: float
    final_std: float
    spectral_peak: float
    spectral_freq: float
    nonfinite_commands: int
    regulated_mean: float = float("nan")
    regulated_target: float = float("nan")


def force_contact(stiffness: float, gain: float, *, f_des: float = 10.0, noise: float = 0.2, nan_rate: float = 0.1,
                  duration: float = 2.0, seed: int = 0, gap: float = 5e-4) -> ForceRun:
    """Press the Panda's tool tip on a plate on a vertical spring of ``stiffness`` [N/m].

    Scene: a 0.2 kg plate (gravity compensated) on a vertical slide whose joint stiffness is
    ``stiffness`` and damping ``0.1 * 2 sqrt(k m)``; its top face starts ``gap`` [m] below
    the tool tip; the tool/plate contact is stiff (``solref = (0.001, 1)``), so the spring
    sets the contact stiffness. Control: a :class:`~qprate.sources.ForceSource` with gain
    ``gain`` on the MRF z axis only (hybrid: the other axes hold), ``F_DES`` = ``f_des`` [N]
    pressing along World -z; the F/T sensor has Gaussian noise ``noise`` [N, N m] and a
    fraction ``nan_rate`` of its samples is replaced by NaN before reaching the source.
    """
    import mujoco

    from ..models import model_path
    from ..sim import ForceTorqueSensor, Plant
    from ..sim.scene import compose_spec

    rng = np.random.default_rng(seed)
    q0 = Q0["panda"]
    arm = load_arm("panda")
    arm.set_mrf("tool_tip")
    arm.update(q0)
    tip = arm.world_T_mrf.translation
    spec = compose_spec(model_path("panda", "mjcf"))
    mass = 0.2
    inertia = mass * (0.1**2 + 0.01**2) / 12.0
    body = spec.worldbody.add_body(name="plate", pos=[tip[0], tip[1], tip[2] - gap], gravcomp=1.0, mass=mass,
                                   inertia=[inertia, inertia, mass * 0.1**2 / 6.0], ipos=[0.0, 0.0, -0.005])
    body.add_joint(name="plate_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0.0, 0.0, 1.0],
                   stiffness=float(stiffness), damping=0.2 * math.sqrt(stiffness * mass), range=[-0.1, 0.1])
    body.add_geom(name="plate", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.005], pos=[0.0, 0.0, -0.005],
                  contype=3, conaffinity=3, solref=[0.001, 1.0], friction=[0.2, 0.005, 0.0001])
    plant = Plant(spec.compile(), model_name="panda")
    sensor = ForceTorqueSensor(plant, noise_std=noise, seed=seed)
    gains = np.array([0.0, 0.0, gain, 0.0, 0.0, 0.0])
    force = ForceSource.from_tool_load(sensor.tool, gains, sensor="ft_sensor", timeout=None)
    force.set_desired(np.concatenate([arm.world_T_mrf.rotation.T @ np.array([0.0, 0.0, -f_des]), np.zeros(3)]))
    ctrl = RateController(arm, QPResolver(), plant.control_period, q0)
    junction = SummingJunction([force])
    from ..sim.loop import StepLoop

    loop = StepLoop(plant, ctrl, junction, sensor=None)
    loop.start(q0)
    dt = plant.control_period
    n = round(duration / dt)
    contact = np.zeros(n)
    regulated = np.zeros(n)
    nan_count, nonfinite = 0, 0
    buf = np.zeros(6)
    for k in range(n):
        t = plant.time
        reading = sensor.read()
        if rng.random() < nan_rate:
            reading = reading.copy()
            reading[int(rng.integers(6))] = np.nan
            nan_count += 1
        q = plant.read_joints(arm)
        arm.update(q)
        force.set_wrench(reading, t)
        regulated[k] = force.applied_wrench(arm)[2]  # from the last good reading
        rec = junction.step(arm, t)
        res = ctrl.step(rec.total, rec.coords, q_measured=q)  # type: ignore[arg-type]
        if not np.all(np.isfinite(res.q_cmd)):
            nonfinite += 1
            break
        plant.command(res.q_cmd, arm)
        plant.step()
        d = plant.data
        for i in range(d.ncon):
            mujoco.mj_contactForce(plant.model, d, i, buf)
            contact[k] += buf[0]
    from scipy.signal import detrend

    last = contact[-round(1.0 / dt):]
    det = detrend(last)  # remove mean and linear drift: what is left is oscillation and noise
    amp = 2.0 * np.abs(np.fft.rfft(det)) / det.size
    freq = np.fft.rfftfreq(det.size, dt)
    band = freq >= 1.0
    i = int(np.argmax(amp[band]))
    peak = float(contact.max())
    return ForceRun(float(stiffness), float(gain), float(gain * stiffness * dt), f_des, nan_count, force.bad_samples,
                    peak, (peak - f_des) / f_des, float(last.mean()), float(det.std()), float(amp[band][i]),
                    float(freq[band][i]), nonfinite, float(regulated[-round(1.0 / dt):].mean()),
                    float(force.desired[2]))
