"""The safety layer on multi-arm cells: speed cap and singularity filter per arm, one factor in joint mode.

The measurements live in :mod:`studies.robust.harness` (``speed_cell``,
``cell_singularity_approach``); the ``slow`` test runs the speed cap over 10^5 commands
per controller and mode.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from qprate import Arm, QprateError
from qprate.errors import CellSizeError, FrameError, InvalidParameterError
from qprate.multiarm import Cell, CoupledCellController, DistributedCellController, mrf_jacobian
from qprate.safety import SafeCellController, SafetyState, SingularityLevel, SpeedCap, ToolPoint
from studies.robust import harness as H

METHODS = ("distributed", "coupled")
MODES = ("separate", "joint")
CONSISTENT = 1e-9  # [m/s, rad/s] closed-chain residual counted as equal MRF twists


def _controller(method: str, q0: list[np.ndarray] | None = None) -> tuple[Cell, Any]:
    cell = H.dual_cell()
    q0 = [H.Q0["panda"].copy(), H.Q0["panda"].copy()] if q0 is None else q0
    if method == "distributed":
        return cell, DistributedCellController(cell, "qp", H.DT, q0)
    return cell, CoupledCellController(cell, H.DT, q0)


def _assert_cell_speed(st: H.CellSpeedStats) -> None:
    for top, chord in zip(st.max_speed, st.max_chord_speed, strict=True):
        assert top <= st.v_max + H.SPEED_TOL, st
        assert chord <= st.v_max + H.SPEED_TOL, st
    assert st.capped > 0.5 * st.commands, "the commands are large enough to be capped most of the time"
    if st.mode == "joint":
        assert st.unequal_scales == 0, "one common factor for every arm"
        assert sum(st.limited_by) == st.capped and min(st.limited_by) > 0, "each arm limits sometimes, and is named"
        assert st.worst_mismatch_growth <= 1e-12, "capping never adds to the closed-chain residual"
        assert st.consistent > 0.3 * st.commands
        assert st.max_mismatch_consistent <= CONSISTENT, "equal MRF twists stay equal after the cap"
        if st.method == "coupled":
            assert st.max_mismatch <= CONSISTENT, "the coupled QP's equal twists stay equal after the cap"


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("method", METHODS)
def test_cell_speed_cap_short(method: str, mode: str) -> None:
    """400 random commands: no arm's tool point above 0.25 m/s; joint mode keeps the MRF twists equal."""
    st = H.speed_cell(method, mode, 400, seed=14)
    print(f"\n[cell speed] {st}")
    _assert_cell_speed(st)


@pytest.mark.slow
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("method", METHODS)
def test_cell_speed_cap_long(method: str, mode: str) -> None:
    """10^5 random commands per controller and mode."""
    _assert_cell_speed(H.speed_cell(method, mode, 100_000, seed=15))


def test_joint_mode_common_factor_is_the_smallest_and_names_its_arm() -> None:
    """One step by hand: the factor each arm needs, the common one, and the arm that set it."""
    for method in METHODS:
        cell, ctrl = _controller(method)
        H.grasp_midway(cell, ctrl.q_cmd)
        cap = SpeedCap(0.25)
        safe = SafeCellController(ctrl, speed_cap=cap, singularity=None)
        q_prev = ctrl.q_cmd
        x = np.array([0.3, -0.2, 0.4, 0.0, 0.0, 1.5])  # the MRF is between the tools: their speeds differ
        st = safe.step(x, "world", t=0.0)
        needed = st.needed_scales
        assert needed[0] != needed[1] and min(needed) < 1.0
        assert st.limiting_arm == int(np.argmin(needed))
        assert st.speed_scales[0] == st.speed_scales[1], "one common factor"
        if method == "coupled":
            assert st.command_scale == 1.0
            assert st.speed_scales[0] == pytest.approx(min(needed), rel=1e-6)
        else:  # the right arm's QP hits a bound on the full command, so the distributed arms disagree
            assert st.twist_mismatch_before > CONSISTENT
            assert st.command_scale == min(needed), "the shared command is scaled by the common factor"
            # resolved again, the right arm follows the slower command fully (no bound clips it),
            # so it is faster than its clipped first answer suggested: the rates are scaled once more
            assert st.speed_scales[0] < 1.0
        for i, arm in enumerate(cell.arms):
            arm.update(q_prev[i])
            assert float(np.max(cap.speeds(arm, st.result.qdot[i]))) <= 0.25 + H.SPEED_TOL
        assert max(st.tool_speed) == pytest.approx(0.25, rel=1e-6), "the limiting arm runs at the cap"
        assert min(st.tool_speed) < 0.25 * 0.999, "the other arm is slower"
        tw = []
        for i, arm in enumerate(cell.arms):
            arm.update(q_prev[i])
            tw.append(mrf_jacobian(arm) @ st.result.qdot[i])
        assert np.max(np.abs(tw[1] - tw[0])) <= CONSISTENT, "both arms still move the MRF alike"
        assert st.result.twist_mismatch <= CONSISTENT


def test_separate_mode_scales_each_arm_by_its_own_factor() -> None:
    for method in METHODS:
        _cell, ctrl = _controller(method)
        safe = SafeCellController(ctrl, singularity=None)
        x = np.array([[0.6, 0.0, 0.0, 0.0, 0.0, 0.0], [0.05, 0.0, 0.0, 0.0, 0.0, 0.0]])
        st = safe.step(x, "world", t=0.0)
        assert st.speed_scales[0] == st.needed_scales[0] < 1.0
        assert st.speed_scales[1] == st.needed_scales[1] == 1.0, "the slow arm is not slowed by the fast one"
        assert st.limiting_arm is None
        assert st.tool_speed[0] == pytest.approx(0.25, rel=1e-4) and st.tool_speed[1] < 0.25  # chord: a bit below


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("method", METHODS)
def test_cell_singularity_level_per_arm(method: str, mode: str) -> None:
    """The left arm is driven into its stretched elbow: NORMAL, DECELERATE, HALT; the right arm stays NORMAL."""
    res = H.cell_singularity_approach(method, mode, steps=600, rate=1.5)
    print(f"\n[cell singularity] {res}")
    assert res.sequences[0] == (0, 1, 2), res
    assert res.sequences[1] == (int(SingularityLevel.NORMAL),), res
    assert res.sigma_floor[0] >= 0.95 * res.halt_threshold, "the left arm stops at the halt threshold"
    assert res.sigma_floor[1] > 0.1
    assert res.states_match, "every arm's SafetyState is its own level"
    assert res.away_passed, "commands leading away pass unchanged"
    assert res.max_rate_ratio <= 1.0 + 1e-9
    if mode == "joint" and method == "coupled":
        assert res.max_mismatch <= CONSISTENT, "the filtered command is still one shared MRF twist"


class _Recording:
    """An extra rate filter (it acts after the built-in ones) that records the command each step solves."""

    def __init__(self) -> None:
        self.commands: list[np.ndarray] = []

    def filter_twist(self, controller: Any, xdot_mrf: np.ndarray, coords: str) -> np.ndarray:
        self.commands.append(np.array(xdot_mrf, dtype=float))
        return xdot_mrf

    def filter_rates(self, controller: Any, plan: Any) -> None:
        return None


def _mrf_twist(arm: Arm, wrist_twist: np.ndarray) -> np.ndarray:
    """Eq. 1 inverted, World axes: the MRF twist whose wrist twist this is."""
    r = arm.world_T_wrist.rotation @ arm.wrist_T_mrf.translation
    return pin.SE3(np.eye(3), r).actInv(pin.Motion(wrist_twist)).vector


def test_joint_filter_hands_every_arm_the_same_filtered_twist() -> None:
    """In joint mode the filter corrects the one shared MRF twist: both arms are handed the same one."""
    _arm, qs, j, centre = H.singular_case("panda_elbow")
    q_left = qs.copy()
    q_left[j] = centre + 0.08 if centre + 0.08 <= -0.0698 else centre - 0.08  # inside the decelerate band
    cell = H.dual_cell()
    rec = _Recording()
    q0 = [q_left, H.Q0["panda"].copy()]
    ctrl = DistributedCellController(cell, "qp", H.DT, q0)
    H.grasp_midway(cell, q0)
    safe = SafeCellController(ctrl, speed_cap=None, filters=[rec])
    left = cell.arms[0]
    left.update(q_left)
    direction = np.zeros(left.nv)
    direction[j] = -np.sign(q_left[j] - centre)  # the elbow towards its singular angle
    x = mrf_jacobian(left) @ direction * 0.5
    st = safe.step(x, "world", t=0.0)
    assert st.singularity[0].level is not SingularityLevel.NORMAL and st.singularity[0].reducing, st.singularity
    assert st.states[1] is SafetyState.NORMAL
    solved = rec.commands[-1]
    assert solved.shape == (6,), "joint mode: one shared MRF twist is solved"
    handed = []
    for i, arm in enumerate(cell.arms):
        arm.update(q0[i])
        handed.append(_mrf_twist(arm, arm.task(solved, "world").target))
    assert np.max(np.abs(handed[0] - handed[1])) <= 1e-12, "one shared MRF twist"
    assert np.max(np.abs(handed[0] - solved)) <= 1e-12
    left.update(q_left)
    removed = float(np.linalg.norm(left.task(solved, "world").target - left.task(x, "world").target))
    assert removed > 0.0
    assert removed == pytest.approx(st.singularity[0].removed, rel=1e-9), "exactly what the left arm's filter removed"


def test_cell_halt_and_heartbeat_stop_hold_every_arm() -> None:
    for method in METHODS:
        _cell, ctrl = _controller(method)
        safe = SafeCellController(ctrl, heartbeat_timeout=0.05, resume_time=0.0)
        x = np.full((2, 6), 0.01)
        safe.heartbeat(0.0)
        st = safe.step(x, "world", t=0.0)
        assert st.state is SafetyState.NORMAL and st.result is not None
        st = safe.step(x, "world", t=0.1)  # heartbeat 0.1 s old
        assert st.state is SafetyState.WATCHDOG_STOP and st.result is None
        assert st.states == (SafetyState.WATCHDOG_STOP,) * 2
        measured = [q + 1e-3 for q in ctrl.q_cmd]
        safe.heartbeat(0.1)
        safe.halt()
        st = safe.step(x, "world", measured, t=0.11)
        assert st.state is SafetyState.HALTED
        assert all(np.array_equal(a, b) for a, b in zip(ctrl.q_cmd, measured, strict=True))
        safe.reset_halt()
        safe.heartbeat(0.12)
        assert safe.step(x, "world", t=0.12).state is SafetyState.NORMAL


def test_cell_supervisor_validates_before_any_state_change() -> None:
    _cell, ctrl = _controller("coupled")
    safe = SafeCellController(ctrl)
    before = safe.snapshot()
    for bad in ("not arms", object(), 3.0, b"ab", [np.zeros(7)], {"left": np.zeros(7)}):
        with pytest.raises(CellSizeError):
            safe.step(np.zeros((2, 6)), "world", bad, t=0.0)
    for bad_x in ("x", None, np.zeros(6), np.full((2, 6), np.nan), [[0.0] * 6, ["a"] * 6]):
        with pytest.raises(QprateError):
            safe.step(bad_x, "world", t=0.0)
    with pytest.raises(QprateError):
        safe.step(np.zeros((2, 6)), "nowhere", t=0.0)
    assert H._same(before, safe.snapshot())


def test_cell_supervisor_configuration_errors_name_the_field() -> None:
    _cell, ctrl = _controller("distributed")
    with pytest.raises(InvalidParameterError, match="speed_cap"):
        SafeCellController(ctrl, speed_cap=0.25)  # type: ignore[arg-type]
    with pytest.raises(InvalidParameterError, match="singularity"):
        SafeCellController(ctrl, singularity="on")  # type: ignore[arg-type]
    with pytest.raises(FrameError, match="nowhere"):
        SafeCellController(ctrl, speed_cap=SpeedCap(points=[ToolPoint("nowhere")]))
    with pytest.raises(InvalidParameterError, match="resume_time"):
        SafeCellController(ctrl, resume_time="0.1")  # type: ignore[arg-type]

    class _Other:  # a step-only object: no phases for the rate filters to act between
        cell = ctrl.cell
        dt = H.DT

        def step(self, *args: object) -> None:
            return None

    for kwargs in ({}, {"speed_cap": None, "singularity": None}):
        with pytest.raises(InvalidParameterError, match="CellController"):
            SafeCellController(_Other(), **kwargs)  # type: ignore[arg-type]


def test_default_tool_points_are_found_under_the_arm_prefix() -> None:
    cell = H.dual_cell()
    cap = SpeedCap()
    for arm, prefix in zip(cell.arms, ("left_", "right_"), strict=True):
        names = [arm.model.frames[f].name for f, _ in cap.points_for(arm)]
        assert names == [f"{prefix}tool_tip", f"{prefix}flange"]


@pytest.mark.parametrize("method", METHODS)
def test_wrapping_leaves_the_cell_controller_untouched(method: str) -> None:
    """The safety layer acts through the public phases only: wrapping changes nothing of the controller."""
    _cell_a, wrapped = _controller(method)
    _cell_b, plain = _controller(method)
    before = dict(vars(wrapped))
    SafeCellController(wrapped, singularity=None)
    assert vars(wrapped).keys() == before.keys() and all(vars(wrapped)[k] is v for k, v in before.items())
    x = np.array([[0.8, 0.0, 0.0, 0.0, 0.0, 0.0]] * 2)
    got, want = wrapped.step(x, "world"), plain.step(x, "world")
    for a, b in zip(got.qdot, want.qdot, strict=True):
        assert np.array_equal(a, b), "a direct step is the unwrapped controller's step"


def test_cell_fuzz_covers_joint_mode() -> None:
    """The cell fuzz grasps half way: joint-mode twists of the wrong shape raise too."""
    st = H.fuzz("dual_coupled", 400, seed=3)
    assert st.ok, st.unnamed[:3]
    assert st.speed_excess <= H.SPEED_TOL
    assert st.bad_inputs["twist"] > 0 and st.good_steps > 200
