"""Release, separate motion and re-grasp of the dual-arm beam in MuJoCo, in both resolver modes.

The task script ``qprate/data/tasks/regrasp_beam.toml`` starts with the beam welded to both
tools (joint mode, one shared MRF) above the receptacle nodes, lowers it into them, hands its
weight to them and opens the welds (separate mode: each arm's MRF is its own tool tip), moves
each arm to its own goal and back, re-grasps (welds closed, shared MRF re-defined from the
measured joints) and lifts the beam out jointly (a cell task of :mod:`qprate.tasks`, phase
kinds ``position``, ``release``, ``separate``, ``grasp``, on the beam cell of
:mod:`qprate.multiarm.beam_insertion` and :class:`qprate.multiarm.plant_loop.BeamCellLoop`).
Frames: World = CRF; lengths [m] (printed in mm), angles [rad] (printed in deg), forces [N],
joint rates [rad/s]. Figures are printed (run with ``-s``).
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from qprate import tasks
from qprate.errors import CellModeError, InputShapeError, InvalidParameterError, QprateError, TaskScriptError
from qprate.multiarm import GraspError, SeparateMotion
from qprate.multiarm import beam_insertion as bi
from qprate.multiarm.beam_scene import BEAM_MASS, BeamScene
from qprate.multiarm.plant_loop import BeamCellLoop, hold
from qprate.resolvers import QPResolver, ReferenceResolver

TASK = bi.tasks_dir() / "regrasp_beam.toml"
#: Separate-motion goal tolerances of the test [m, rad].
GOAL_POS_TOL, GOAL_ANG_TOL = 2e-3, np.deg2rad(0.5)
#: Largest change of any commanded joint rate from one control step to the next at a transition [rad/s].
RATE_JUMP_BOUND = 0.02


@dataclasses.dataclass
class Run:
    runner: tasks.BeamInsertion
    report: tasks.InsertionReport
    task: tasks.BeamTask

    def rows(self, name: str) -> np.ndarray:
        """Log rows of phase ``name``."""
        k = [p.name for p in self.task.phases].index(name)
        return np.flatnonzero(self.runner.log.view("phase") == k)


@pytest.fixture(scope="module", params=["qp", "reference"])
def run(request: pytest.FixtureRequest) -> Run:
    task = tasks.load_beam_task(TASK)
    runner = tasks.BeamInsertion(task, resolver=request.param)
    report = runner.run()
    print("\n" + report.summary() + f"\nwall {report.wall_time:.1f} s")
    return Run(runner, report, task)


# ---------------------------------------------------------------------------- the sequence
def test_script_runs_release_separate_grasp_joint(run: Run) -> None:
    rep, runner = run.report, run.runner
    assert rep.success, rep.reason
    assert [p.kind for p in rep.phases] == ["position", "release", "position", "position", "grasp", "position"]
    assert [p.motion for p in run.task.phases if p.kind == "position"] == ["joint", "separate", "separate", "joint"]
    want = QPResolver if rep.resolver == "qp" else ReferenceResolver
    assert runner.loop.controller is not None
    assert all(type(r) is want for r in runner.loop.controller.resolvers)
    lg = runner.log
    joint, welded = lg.view("joint"), lg.view("welded")
    # joint -> separate -> joint, once each way, and the welds follow the mode.
    assert np.count_nonzero(np.diff(joint.astype(int)) == -1) == 1
    assert np.count_nonzero(np.diff(joint.astype(int)) == 1) == 1
    np.testing.assert_array_equal(joint, welded)
    for name in ("back_off", "come_back"):
        assert not joint[run.rows(name)].any() and not welded[run.rows(name)].any()
    for name in ("set_down", "lift"):
        assert joint[run.rows(name)].all() and welded[run.rows(name)].all()
    assert runner.loop.mode == "joint" and runner.scene.grasped


def test_separate_motion_reaches_independent_goals(run: Run) -> None:
    """Each arm reaches its own goal (plant tool tips too), and the two goals are different motions."""
    runner, rep = run.runner, run.report
    grasps = runner.loop.grasp_poses  # World_T_Grasp_i at the release
    spec = next(p for p in run.task.phases if p.name == "back_off")
    goals = [g.pose(w) for g, w in zip(spec.goals, grasps, strict=True)]
    phase = next(p for p in rep.phases if p.name == "back_off")
    moves = np.array([g.translation - w.translation for g, w in zip(goals, grasps, strict=True)])
    turns = [pin.log3(w.rotation.T @ g.rotation) for g, w in zip(goals, grasps, strict=True)]
    last = run.rows("back_off")[-1]
    tips = runner.log.tool_tips[last]  # plant side
    for i, arm in enumerate(bi.ARM_NAMES):
        e_p, e_o = phase.arm_errors[i]
        plant = np.linalg.norm(tips[i] - goals[i].translation)
        print(f"back_off {arm}: goal {moves[i].round(4)} m / {np.rad2deg(turns[i]).round(2)} deg from its grasp pose; "
              f"error {e_p * 1e3:.3f} mm / {np.rad2deg(e_o):.3f} deg (plant tool tip {plant * 1e3:.3f} mm)")
        assert e_p < GOAL_POS_TOL and e_o < GOAL_ANG_TOL
        assert plant < GOAL_POS_TOL
        assert np.linalg.norm(moves[i]) > 0.04  # it really moved away
    # Independent motion: different displacements and opposite turns about the tool axis.
    assert np.linalg.norm(moves[0] - moves[1]) > 0.02
    assert np.dot(turns[0], turns[1]) < 0.0
    back = next(p for p in rep.phases if p.name == "come_back")
    print(f"come_back: errors {(back.arm_errors[:, 0] * 1e3).round(3)} mm / "
          f"{np.rad2deg(back.arm_errors[:, 1]).round(3)} deg")
    assert np.all(back.arm_errors[:, 0] < 5e-4) and np.all(back.arm_errors[:, 1] < np.deg2rad(0.2))
    # The beam stayed where it was set down while the arms moved.
    for p in (phase, back):
        assert p.beam_error[0] < 1e-4 and p.beam_error[1] < 1e-3


def test_release_opens_welds_and_ft_drops_to_tool_weight(run: Run) -> None:
    runner = run.runner
    lg, bl = runner.log, runner.loop.log
    share = 0.5 * BEAM_MASS * 9.81
    held = lg.load[run.rows("set_down")[-1]]
    rel = run.rows("let_go")
    opened = rel[np.flatnonzero(~lg.welded[rel])[0]]
    free = np.concatenate([run.rows("back_off"), run.rows("come_back")])
    tool = np.array([s.tool.mass * 9.81 for s in runner.scene.sensors])  # tool weight [N]
    raw = np.linalg.norm(bl.wrench_S[free, :, :3], axis=2)  # (n, 2) raw F/T force magnitude [N]
    phase = next(p for p in run.report.phases if p.name == "let_go")
    spec = next(p for p in run.task.phases if p.name == "let_go")
    print(f"F/T minus tool weight: carrying {held.round(2)} N (half the beam {share:.2f} N), when the welds opened "
          f"{lg.load[opened - 1].round(2)} N, end of release {phase.arm_loads.round(3)} N, during separate motion "
          f"max {lg.load[free].max(axis=0).round(3)} N; raw |F| {raw.min(axis=0).round(3)}.."
          f"{raw.max(axis=0).round(3)} N vs tool weight {tool.round(3)} N")
    assert np.all(np.abs(held - share) < 0.1 * share)
    assert np.all(lg.load[opened - 1] < spec.force_tolerance)
    assert np.all(phase.arm_loads < 0.1)
    assert np.all(lg.load[free] < 0.5)
    assert np.all(np.abs(raw - tool) < 0.5)
    # The plant's welds are off from the opening until the re-grasp.
    assert not lg.welded[opened:run.rows("regrasp")[0]].any()


def test_regrasp_redefines_the_mrf_from_the_measured_state_and_joint_motion_tracks(run: Run) -> None:
    runner, rep = run.runner, run.report
    bl = runner.loop.log
    grasp = next(p for p in rep.phases if p.name == "regrasp")
    after = np.concatenate([run.rows("regrasp"), run.rows("lift")])
    div = bl.divergence[after]
    first = run.rows("regrasp")[0]
    # The MRF seen through both arms agrees, the whole joint motion long.
    print(f"regrasp: grasp offsets {(grasp.arm_errors[:, 0] * 1e3).round(3)} mm / "
          f"{np.rad2deg(grasp.arm_errors[:, 1]).round(3)} deg; shared-command error at the first joint step "
          f"{np.abs(bl.mrf_error[first]).max():.2e}; divergence during regrasp + lift max "
          f"{div[:, 0].max() * 1e3:.4f} mm / {div[:, 1].max():.2e} rad")
    assert np.all(grasp.arm_errors[:, 0] < 2e-3)
    assert np.abs(bl.mrf_error[first]).max() < 1e-6  # the hold starts at the re-defined MRF
    assert div[:, 0].max() < 1e-3 and div[:, 1].max() < 0.01
    # The joint motion tracks: the MRF at its goal, and the plant's beam where the goal puts it.
    lift = next(p for p in rep.phases if p.name == "lift")
    spec = next(p for p in run.task.phases if p.name == "lift")
    assert spec.goal is not None
    beam_goal = spec.goal * bi.MRF_POINTS["mid"].inverse()
    beam = runner.scene.beam_pose()
    mrf = runner.loop.cell.world_T_mrf()
    truth = beam * bi.MRF_POINTS["mid"]
    off = np.linalg.norm(beam.translation - beam_goal.translation)
    est = np.linalg.norm(mrf.translation - truth.translation)
    est_a = np.linalg.norm(pin.log3(truth.rotation.T @ mrf.rotation))
    print(f"lift: MRF error {lift.control_error[0] * 1e3:.3f} mm / {np.rad2deg(lift.control_error[1]):.3f} deg; plant "
          f"beam {off * 1e3:.3f} mm from the goal; MRF estimate vs plant {est * 1e3:.3f} mm / {est_a:.2e} rad; "
          f"beam lifted {(beam.translation[2] - bi.ASSEMBLED.translation[2]) * 1e3:.1f} mm")
    assert lift.success
    assert off < 1.5e-3 and est < 1e-3 and est_a < 0.01
    assert beam.translation[2] - bi.ASSEMBLED.translation[2] > 0.04  # out of the sockets (0.03 m walls)


def test_no_commanded_rate_jump_at_the_transitions(run: Run) -> None:
    """At every phase start and at the weld opening and closing, the commanded rates change smoothly."""
    runner = run.runner
    qdot = runner.loop.log.view("qdot")  # (N, 2, 7)
    step = np.abs(np.diff(qdot, axis=0)).max(axis=(1, 2))  # step[k - 1]: change into row k
    welded = runner.log.view("welded")
    phase = runner.log.view("phase")
    marks = {f"start of {run.task.phases[phase[k]].name}": k for k in np.flatnonzero(np.diff(phase)) + 1}
    for k in np.flatnonzero(np.diff(welded.astype(int))) + 1:
        marks[f"welds {'closed' if welded[k] else 'opened'}"] = int(k)
    jumps = {name: float(step[k - 1]) for name, k in marks.items()}
    smooth = float(step[np.concatenate([run.rows("back_off"), run.rows("come_back")])[1:] - 1].max())
    print("largest joint-rate change into the step [rad/s]: " + ", ".join(f"{n} {v:.4f}" for n, v in jumps.items())
          + f"; within the separate motion {smooth:.4f}")
    assert len(marks) == 7  # five phase starts, one opening, one closing
    assert max(jumps.values()) < RATE_JUMP_BOUND


# ---------------------------------------------------------------------------- a grasp from too far
SHORT = """
name = "regrasp_too_far"
resolver = "{resolver}"
control_rate = 250.0
[start]
beam_position = [0.45, 0.0, 0.25]
beam_rpy_deg = [0.0, 0.0, 90.0]
[fma]
gains = [0.0005, 0.0005, 0.0005, 0.0025, 0.0025, 0.0025]
[[phase]]
name = "open"
kind = "release"
fma = false
unload = 0.0
settle = 0.1
force_tolerance = 2.0
[[phase]]
name = "away"
kind = "position"
motion = "separate"
duration = 0.5
gains = 3.0
position_tolerance = 0.002
angle_tolerance_deg = 0.5
hold = 0.05
timeout = 2.0
[phase.goals.left]
position = [0.0, 0.0, -0.03]
[[phase]]
name = "grab"
kind = "grasp"
max_distance = 0.002
max_angle_deg = 1.0
[[phase]]
name = "lift"
kind = "position"
goal_position = [0.45, 0.0, 0.32]
goal_rpy_deg = [0.0, 0.0, 90.0]
duration = 1.0
gains = 2.0
position_tolerance = 0.001
angle_tolerance_deg = 0.3
timeout = 2.0
"""


@pytest.mark.parametrize("resolver", ["qp", "reference"])
def test_grasp_too_far_from_the_grasp_point_fails_naming_the_arm(tmp_path: Path, resolver: str) -> None:
    path = tmp_path / "too_far.toml"
    path.write_text(SHORT.format(resolver=resolver))
    runner = tasks.BeamInsertion(tasks.load_beam_task(path))
    report = runner.run()
    print("\n" + report.summary() + f"\nwall {report.wall_time:.1f} s")
    failed = report.failed_phase
    assert not report.success and failed is not None and failed.name == "grab"
    assert report.not_run == ["lift"]
    release = report.phases[0]
    assert release.success, release.reason  # opened at once (FMA off), the beam stays in the nodes
    distance = failed.arm_errors[0, 0]
    assert abs(distance - 0.03) < 2e-3 and failed.arm_errors[1, 0] < 1e-3  # the left arm moved, the right held
    assert re.search(r"the left arm's tool tip is \d+\.\d\d mm / \d+\.\d\d deg from its grasp point beam/grasp_a",
                     report.reason), report.reason
    assert f"{distance * 1e3:.2f} mm" in report.reason and "allowed 2.00 mm / 1.00 deg" in report.reason
    assert "right arm" not in report.reason
    assert failed.duration == 0.0  # reported at once, no waiting
    assert not runner.scene.grasped and runner.loop.mode == "separate"


# ---------------------------------------------------------------------------- the loop's API
@pytest.fixture(scope="module")
def loop() -> BeamCellLoop:
    scene = BeamScene(bi.PRE_INSERT)
    loop = BeamCellLoop(scene, bi.grasp_configurations(bi.PRE_INSERT), steps=50)
    loop.start()
    return loop


def test_loop_mode_errors_and_grasp_check_change_nothing(loop: BeamCellLoop) -> None:
    assert loop.mode == "joint"
    with pytest.raises(CellModeError):
        loop.grasp(2e-3, np.deg2rad(1.0))
    with pytest.raises(InvalidParameterError):
        loop.set_load_scale(1.5)
    assert loop.load_scale == 1.0
    loop.step(hold(loop.cell.world_T_mrf()))
    tips = [a.world_T_mrf for a in loop.arms]
    with pytest.raises(CellModeError):  # one MRF per arm needs separate mode
        SeparateMotion(tips, tips, 0.0, 1.0)(0.0, loop.cell)
    poses = loop.release()
    assert loop.mode == "separate" and not loop.scene.grasped
    assert [p.isApprox(a.frame_pose(f"{pre}tool_tip")) for p, a, pre in
            zip(poses, loop.arms, ("left_", "right_"), strict=True)] == [True, True]
    with pytest.raises(CellModeError):
        loop.release()
    with pytest.raises(CellModeError):
        loop.move_mrf(pin.SE3.Identity())
    # A shared (6,) twist is no separate-mode command: refused before anything is commanded.
    count, q_cmd = loop.log.count, loop.controller.q_cmd  # type: ignore[union-attr]
    with pytest.raises(InputShapeError):
        loop.step(lambda t, c: np.zeros(6))
    assert loop.log.count == count
    for now, q in zip(loop.controller.q_cmd, q_cmd, strict=True):  # type: ignore[union-attr]
        np.testing.assert_array_equal(now, q)
    # The beam (free, not stepped) moved 5 mm along World x: both tools are off their grasp points.
    beam = loop.scene.beam_pose()
    loop.scene.place_beam(pin.SE3(beam.rotation, beam.translation + np.array([0.005, 0.0, 0.0])))
    with pytest.raises(GraspError) as info:
        loop.grasp(2e-3, np.deg2rad(1.0))
    err = info.value
    print(f"GraspError: {err}")
    assert isinstance(err, QprateError) and err.arm == "left" and abs(err.distance - 0.005) < 1e-6
    assert "left arm" in str(err) and "right arm" in str(err) and "5.00 mm" in str(err)
    assert loop.mode == "separate" and not loop.scene.grasped
    loop.scene.place_beam(beam)
    mrf = loop.grasp(2e-3, np.deg2rad(1.0))
    assert loop.mode == "joint" and loop.scene.grasped and loop.load_scale == 0.0
    assert loop.cell.divergence().position < 1e-12
    assert np.linalg.norm(mrf.translation - loop.cell.world_T_mrf().translation) < 1e-12


# ---------------------------------------------------------------------------- the script format
def _blocks() -> tuple[str, dict[str, str]]:
    """The regrasp script's text before the first phase, and each phase's block by name."""
    text = TASK.read_text()
    head, *parts = text.split("[[phase]]")
    blocks = {re.search(r'name = "(\w+)"', p).group(1): "[[phase]]" + p for p in parts}  # type: ignore[union-attr]
    return head, blocks


def _script(tmp_path: Path, *phases: str) -> Path:
    head, _ = _blocks()
    path = tmp_path / "bad.toml"
    path.write_text(head + "\n".join(phases))
    return path


def test_task_script_errors_name_the_field(tmp_path: Path) -> None:
    _, b = _blocks()
    force = ('[[phase]]\nname = "push"\nkind = "force"\nforce = 20.0\nthreshold = 10.0\ngains = 0.002\n'
             'depth_tolerance = 0.002\ntimeout = 1.0\n')
    back = b["back_off"]
    down, let_go = b["set_down"], b["let_go"]
    cases = [
        ("phase[1].kind", [down, b["regrasp"]]),  # grasp while already grasped
        ("phase[2].kind", [down, let_go, let_go.replace('"let_go"', '"again"')]),  # released twice
        ("phase[1].motion", [down, back]),  # separate motion while grasped
        ("phase[2].motion", [down, let_go, b["lift"]]),  # joint motion while released
        ("phase[2].kind", [down, let_go, force]),  # force phase while released
        ("phase[0].goals", [down + "\n[phase.goals.left]\nposition = [0.0, 0.0, 0.01]\n"]),  # joint phase
        ("phase[2].goals.middle", [down, let_go,
                                   back.replace("[phase.goals.left]", "[phase.goals.middle]")]),  # unknown arm
        ("phase[2].goals.left.position", [down, let_go,
                                          back.replace("position = [0.0, -0.03, -0.05]", "position = [0.0, -0.03]")]),
        ("phase[2].goals.left.frame", [down, let_go, back.replace('frame = "grasp"', 'frame = "tool"', 1)]),
        ("phase[2].goals.left.speed", [down, let_go, back.replace('frame = "grasp"', "speed = 1.0", 1)]),
        ("phase[2].goal_position", [down, let_go, back.replace('motion = "separate"',
                                                               'motion = "separate"\ngoal_position = [0, 0, 0]')]),
        ("phase[2].motion", [down, let_go, back.replace('motion = "separate"', 'motion = "apart"')]),
        ("phase[2].goals", [down, let_go,
                            back.split("[phase.goals.left]")[0].replace("timeout = 3.0", "timeout = 3.0\ngoals = {}")]),
        ("phase[1].unload", [down, let_go.replace("unload = 0.5", "unload = 0.5\nfma = false")]),
        ("phase[1].timeout", [down, let_go.replace("timeout = 2.0", "timeout = 0.2")]),
        ("phase[1].hold", [down, let_go.replace("settle = 0.2", "settle = 0.2\nhold = 0.1")]),
        ("phase[4].timeout", [down, let_go, back, b["come_back"],
                              b["regrasp"].replace("load = 0.5", "load = 0.5\ntimeout = 1.0")]),
        ("phase[0].fma_gains", [down.replace("gains = 2.0", "gains = 2.0\nfma_gains = [0.001, 0.001]")]),
    ]
    for fld, phases in cases:
        with pytest.raises(TaskScriptError) as info:
            tasks.load_beam_task(_script(tmp_path, *phases))
        print(f"{fld}: {info.value}")
        assert isinstance(info.value, QprateError)
        assert info.value.field == fld
        assert fld in str(info.value)


def test_shipped_script_loads_with_the_documented_goals() -> None:
    task = tasks.load_beam_task(TASK)
    back = next(p for p in task.phases if p.name == "back_off")
    left, right = back.goals
    assert left is not None and right is not None and left.frame == right.frame == "grasp"
    assert left.position != right.position and left.rpy != right.rpy
    # A grasp-frame goal equals the World goal of the README's example for the right arm's grasp pose.
    grasp = pin.SE3(np.diag([1.0, -1.0, -1.0]), np.array([0.45, -0.40, 0.275]))
    world = tasks.ArmGoal((0.47, -0.40, 0.335), tuple(np.deg2rad([180.0, 0.0, 0.0])), "world").pose(grasp)
    relative = dataclasses.replace(right, rpy=(0.0, 0.0, 0.0)).pose(grasp)
    assert relative.isApprox(world, 1e-12)
    release = next(p for p in task.phases if p.kind == "release")
    assert release.timeout == pytest.approx(2.0 + release.settle) and release.unload == 0.5
