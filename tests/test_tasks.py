"""Task scripts: the TOML loader, the phase machine, the layering, validation, the shipped scripts.

The one TOML loader and phase machine of :mod:`qprate.tasks`, the package layering (nothing
below the task layer imports it), load-time validation, and the shipped shared-control and
hybrid scripts in MuJoCo.

Frames: World = CRF; MRF = the tool tip; S = the F/T sensor frame. Units: [m], [rad], [N], [s].
"""

from __future__ import annotations

import ast
import copy
import dataclasses
import subprocess
import sys
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest

from qprate.errors import QprateError, ScenarioError, TaskScriptError
from qprate.resolvers import QPResolver, ReferenceResolver
from qprate.resources import tasks_dir
from qprate.sim.scenario import load_scenario
from qprate.tasks import (
    Hold,
    PhaseMachine,
    build_task,
    load_beam_task,
    load_task_script,
    parse_task_script,
    run_task,
)
from qprate.tasks.script import TaskScript
from qprate.toml_loader import read_toml

ROOT = Path(__file__).resolve().parents[1]
TASKS = tasks_dir()
SHARED = TASKS / "shared_control_panda.toml"
HYBRID = TASKS / "hybrid_table_panda.toml"


def _base() -> dict[str, Any]:
    return read_toml(HYBRID)


def _error(data: dict[str, Any]) -> TaskScriptError:
    with pytest.raises(TaskScriptError) as info:
        parse_task_script(data, base_dir=TASKS)
    assert isinstance(info.value, QprateError) and isinstance(info.value, ScenarioError)
    assert info.value.field in str(info.value)
    return info.value


# ---------------------------------------------------------------------------- the one TOML loader
def test_one_toml_loader_names_the_file_and_line_for_every_format(tmp_path: Path) -> None:
    """Single-arm task scripts, cell task scripts and scenario files are read by the same function."""
    bad = tmp_path / "broken.toml"
    bad.write_text('name = "broken"\n[robot\nmodel = "panda"\n')
    loaders = ((load_task_script, TaskScriptError, "file"), (load_beam_task, TaskScriptError, "task script"),
               (load_scenario, ScenarioError, "scenario file"))
    for load, cls, what in loaders:
        with pytest.raises(ScenarioError) as info:
            load(bad)
        err = info.value
        print(f"{load.__name__}: {err}")
        assert type(err) is cls and err.field == ""
        assert str(err).startswith(f"{what} {str(bad)!r} is not valid TOML") and "line 2" in str(err)
        with pytest.raises(ScenarioError) as info:
            load(tmp_path / "missing.toml")
        assert type(info.value) is cls and "cannot be read" in str(info.value)
    assert read_toml(HYBRID) == read_toml(HYBRID, TaskScriptError, "task script")
    assert read_toml(HYBRID)["phase"][0]["name"] == "approach"


# ---------------------------------------------------------------------------- the phase machine
@dataclasses.dataclass(frozen=True)
class _Step:
    name: str
    kind: str


def test_phase_machine_runs_each_kind_in_order_and_stops_at_the_first_failure() -> None:
    ran: list[tuple[int, str]] = []

    def handler(k: int, phase: _Step) -> bool:
        ran.append((k, phase.name))
        return phase.name != "bad"

    phases = [_Step("one", "a"), _Step("two", "b"), _Step("bad", "a"), _Step("four", "b")]
    seen: list[bool] = []
    done = PhaseMachine({"a": handler, "b": handler}, failed=lambda ok: not ok).run(phases, on_phase=seen.append)
    assert ran == [(0, "one"), (1, "two"), (2, "bad")] and seen == [True, True, False]
    assert done.results == [True, True, False] and done.failed == 2 and done.not_run == ["four"]
    assert not done.success
    # Without a failure test every phase runs; an unknown kind is refused before any phase runs.
    ran.clear()
    assert PhaseMachine({"a": handler, "b": handler}).run(phases).results == [True, True, False, True]
    ran.clear()
    with pytest.raises(TaskScriptError) as info:
        PhaseMachine({"a": handler}).run(phases)
    assert info.value.field == "phase[1].kind" and "'b'" in str(info.value) and ran == []


def test_hold_counts_consecutive_samples() -> None:
    hold = Hold(3)
    assert [hold.update(ok) for ok in (True, True, False, True, True, True, True)] == [
        False, False, False, False, False, True, True]
    hold.reset()
    assert not hold.update(True)
    assert Hold(0).need == 1 and Hold(0).update(True)


# ---------------------------------------------------------------------------- layering
QPRATE = ROOT / "qprate"


def _module_level_imports(path: Path) -> set[str]:
    """Absolute names of the modules ``path`` imports at module level (not in functions or TYPE_CHECKING)."""
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts)
    if path.name != "__init__.py":
        package = package.rsplit(".", 1)[0]
    else:
        package = package.removesuffix(".__init__")
    names: set[str] = set()

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, ast.If):
                if "TYPE_CHECKING" not in ast.unparse(node.test):
                    visit(node.body)
                visit(node.orelse)
            elif isinstance(node, ast.Try):
                visit(node.body)
                for h in node.handlers:
                    visit(h.body)
            elif isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = package.split(".")
                base = base[: len(base) - node.level + 1] if node.level else []
                mod = ".".join([*base, node.module] if node.module else base)
                names.add(mod)
                names.update(f"{mod}.{a.name}" for a in node.names)

    visit(ast.parse(path.read_text()).body)
    return names


def test_no_module_below_the_task_layer_imports_it_at_module_level() -> None:
    """``qprate.tasks`` imports the simulator and the cell; they (and the rest of the library) never import it.

    Only the applications above the task layer may: the command line, the demo, the campaigns and
    the operator station.
    """
    offenders = []
    for path in sorted(QPRATE.rglob("*.py")):
        rel = path.relative_to(QPRATE)
        if rel.parts[0] in ("tasks", "campaigns", "operator") or rel.name in ("cli.py", "demo.py"):
            continue
        hits = sorted(n for n in _module_level_imports(path) if n == "qprate.tasks" or n.startswith("qprate.tasks."))
        if hits:
            offenders.append(f"{rel}: {hits}")
    assert offenders == []
    # The loader is a leaf: the standard library and the errors only.
    loader = _module_level_imports(QPRATE / "toml_loader.py")
    assert {n for n in loader if n.startswith("qprate")} <= {"qprate.errors", "qprate.errors.ScenarioError",
                                                              "qprate.errors.TaskScriptError"}
    code = ("import sys, qprate.toml_loader, qprate.tasks.phases; "
            "print(sorted(m for m in sys.modules if m.startswith(('qprate.sim', 'qprate.tasks.', 'mujoco'))))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['qprate.tasks.phases']"


def test_task_system_modules_stay_small() -> None:
    sizes = {p.name: len(p.read_text().splitlines()) for p in (QPRATE / "tasks").glob("*.py")}
    sizes["beam_insertion.py"] = len((QPRATE / "multiarm" / "beam_insertion.py").read_text().splitlines())
    print(sizes)
    assert max(sizes.values()) <= 600


# ---------------------------------------------------------------------------- single-arm scripts
def test_shipped_scripts_load() -> None:
    for path in (SHARED, HYBRID):
        script = load_task_script(path)
        assert script.phases and script.source_file == str(path)


def test_unknown_source_is_named() -> None:
    d = _base()
    d["phase"][1]["sources"] = ["position", "laser"]
    assert _error(d).field == "phase[1].sources"
    d = _base()
    d["sources"]["laser"] = {}
    assert _error(d).field == "sources.laser"


def test_gain_of_wrong_length_is_named() -> None:
    d = _base()
    d["phase"][1]["gains"]["position"] = [1.0, 2.0, 3.0]
    assert _error(d).field == "phase[1].gains.position"
    d = _base()
    d["sources"]["force"]["gains"] = [0.0] * 5
    assert _error(d).field == "sources.force.gains"
    d = _base()
    d["phase"][3]["gains"]["position"] = [[0.0, 1.0], [1.0, [1.0, 2.0]]]
    assert _error(d).field == "phase[3].gains.position[1]"
    d = _base()
    d["phase"][3]["gains"]["position"] = [[1.0, 1.0], [0.5, 2.0]]
    assert _error(d).field == "phase[3].gains.position"


def test_unevaluable_end_conditions_are_named() -> None:
    d = _base()  # force condition without a force source
    del d["sources"]["force"]
    for ph in d["phase"]:
        ph["sources"] = [s for s in ph["sources"] if s != "force"]
        ph.get("target", {}).pop("force", None)
    err = _error(d)
    assert err.field == "phase[1].end[0]" and "force source" in str(err)
    d = _base()  # pose condition without a target
    d["phase"][0]["sources"] = []
    del d["phase"][0]["target"]
    err = _error(d)
    assert err.field == "phase[0].end[0]" and "target" in str(err)
    d = _base()  # force condition on an arm without an F/T sensor frame in its model
    d["phase"][1]["end"][0]["axis"] = "w"
    assert _error(d).field == "phase[1].end[0].axis"


def test_other_fields_are_named() -> None:
    cases = [
        (lambda d: d["phase"][0].pop("timeout"), "phase[0].timeout"),
        (lambda d: d["phase"][0].update(colour="red"), "phase[0].colour"),
        (lambda d: d["controller"].update(gains=1.0), "controller.gains"),
        (lambda d: d["robot"].update(model="no_such_robot"), "robot.model"),
        (lambda d: d["phase"][1]["target"].update(force=[1.0, 2.0]), "phase[1].target.force"),
        (lambda d: d["phase"][1].update(mrf="no_such_frame"), "phase[1].mrf"),
        (lambda d: d["phase"][1]["target"].update(joystick={"segments": [[1.0, [0.0] * 6]]}),
         "phase[1].target.joystick"),
        (lambda d: d.pop("phase"), "phase"),
    ]
    for mutate, name in cases:
        d = copy.deepcopy(_base())
        mutate(d)
        assert _error(d).field == name, name


def _min_obstacle_distance(setup: Any, log: Any) -> float:
    """Smallest signed distance [m] between the sphere and any arm geom over the logged joints."""
    m = setup.plant.model
    d = mujoco.MjData(m)
    ball = m.geom("obstacle/ball").id
    robot = [g for g in range(m.ngeom) if m.geom_contype[g] == 2]
    idx = setup.plant.joint_index(setup.runner.arm)
    qadr = m.jnt_qposadr[setup.plant._jid[idx]]
    best = np.inf
    for q in log["q"][::2]:
        d.qpos[qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        for g in robot:
            best = min(best, mujoco.mj_geomDistance(m, d, ball, g, 0.5, None))
    return float(best)


def _in_mode(path: Path, mode: str) -> TaskScript:
    script = load_task_script(path)
    return dataclasses.replace(script, scenario=dataclasses.replace(script.scenario, mode=mode))


def _check_mode(setup: Any, mode: str) -> None:
    assert isinstance(setup.controller.resolver, QPResolver if mode == "qp" else ReferenceResolver)


@pytest.mark.parametrize("mode", ["qp", "reference"])
def test_shared_control_steers_around_the_obstacle_and_reaches_the_target(mode: str) -> None:
    script = _in_mode(SHARED, mode)
    setup = build_task(script)
    _check_mode(setup, mode)
    centre = setup.plant.site_pose("obstacle/centre")[:3, 3]
    radius = float(setup.plant.model.geom("obstacle/ball").size[0])
    arm = setup.runner.arm
    arm.update(setup.q0)
    start = arm.crf_T_mrf().translation
    outcomes = run_task(setup)
    for o in outcomes:
        print(o.summary())
    steer, release = outcomes
    goal = steer.log["target"][:3, 3]
    # The straight line from the start to the target goes through the obstacle.
    s = np.clip((centre - start) @ (goal - start) / ((goal - start) @ (goal - start)), 0.0, 1.0)
    assert np.linalg.norm(start + s * (goal - start) - centre) < radius
    dist = min(_min_obstacle_distance(setup, steer.log), _min_obstacle_distance(setup, release.log))
    tip = np.concatenate([steer.log.crf_T_mrf()[:, :3, 3], release.log.crf_T_mrf()[:, :3, 3]])
    lift = tip[:, 2].max() - start[2]
    print(f"shared control: min arm-obstacle distance {dist * 1e3:.1f} mm, tool lifted {lift * 1e3:.0f} mm; "
          f"final error {release.position_error * 1e3:.3f} mm, {np.rad2deg(release.orientation_error):.3f} deg")
    assert dist > 0.0
    assert steer.ended_by.endswith(":time") and np.any(steer.log["source/joystick"][:, 2] > 0.2)
    # After the stick is back at zero the joystick contributes nothing, and the target is reached.
    assert np.all(release.log["source/joystick"] == 0.0)
    assert release.ended_by.endswith(":pose")
    assert release.position_error < 1e-3 and release.orientation_error < np.deg2rad(0.5)
    np.testing.assert_allclose(release.log["target"], steer.log["target"])


@pytest.mark.parametrize("mode", ["qp", "reference"])
def test_hybrid_force_regulation_while_sliding(mode: str) -> None:
    script = _in_mode(HYBRID, mode)
    setup = build_task(script)
    _check_mode(setup, mode)
    outcomes = run_task(setup)
    for o in outcomes:
        print(o.summary())
    approach, touch, _settle, slide = outcomes
    assert approach.ended_by.endswith(":pose") and touch.ended_by.endswith(":force")
    assert np.all(approach.log["source_status/force"] == "disabled")
    fz = slide.wrench_mrf[:, 2]
    y = slide.log.crf_T_mrf()[:, 1, 3]
    speed = np.gradient(y, setup.plant.control_period)
    steady = (np.arange(fz.size) * setup.plant.control_period > 0.3) & (speed > 0.05)
    dev = np.abs(fz[steady] - 10.0)
    print(f"hybrid: {steady.sum()} sliding steps at >= 0.05 m/s: f_z mean {fz[steady].mean():.2f} N, "
          f"std {fz[steady].std():.2f} N, max |f_z - 10| {dev.max():.2f} N; slid {y[-1] - y[0]:.3f} m")
    assert steady.sum() > 500 and y[-1] - y[0] > 0.2
    assert dev.max() < 1.0


def test_vision_source_needs_a_readable_reference_image(tmp_path: Path) -> None:
    d = _base()
    d["phase"][0]["sources"] = ["position", "vision"]
    assert _error(d).field == "sources.vision.reference_image"  # missing
    d["sources"]["vision"] = {"gains": 1.0, "reference_image": "nowhere.png"}
    assert _error(d).field == "sources.vision.reference_image"  # no such file
    d["sources"]["vision"] = {"gains": 1.0, "reference_image": str(HYBRID), "every": 0}
    assert _error(d).field == "sources.vision.every"
    d["sources"]["vision"] = {"gains": 1.0, "reference_image": str(HYBRID)}
    script = parse_task_script(d, base_dir=TASKS)  # parses; the image itself is read at build time
    with pytest.raises(TaskScriptError) as info:
        build_task(script)
    assert info.value.field == "sources.vision.reference_image"


@pytest.mark.parametrize("mode", ["qp", "reference"])
def test_vision_phase_servos_to_the_stored_image(tmp_path: Path, mode: str) -> None:
    """A task phase with only the vision source on: rendered images, not ground truth, drive the arm."""
    import cv2
    import pinocchio as pin
    from test_vision import Q_REF, REF_VIEW, _lens_ik

    from qprate import load_arm
    from qprate.sim import Camera, Plant, SceneItem

    arm = load_arm("panda")
    arm.set_mrf("tool_tip")
    arm.update(Q_REF)
    world_T_item = arm.frame_pose("camera") * REF_VIEW
    item = {"file": "fiducial", "pos": world_T_item.translation.tolist(),
            "rpy": pin.rpy.matrixToRpy(world_T_item.rotation).tolist()}
    plant = Plant.from_shipped("panda", [SceneItem("fiducial", tuple(item["pos"]), tuple(item["rpy"]))])
    plant.reset(Q_REF, arm)
    with Camera(plant, width=640, height=480) as camera:
        reference = camera.render()
        world_T_capture = pin.SE3(camera.world_T_lens())
    assert cv2.imwrite(str(tmp_path / "reference.png"), reference[:, :, ::-1])
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    offset = pin.SE3(pin.exp3(np.deg2rad(10.0) * axis), np.array([-0.06, 0.04, -0.07]))  # 10 cm, 10 deg
    q0 = _lens_ik(arm, Q_REF, world_T_capture * offset)
    data = {
        "name": "vision_servo", "seed": 0,
        "robot": {"model": "panda", "mrf": "tool_tip", "start": q0.tolist()},
        "scene": [item],
        "controller": {"mode": mode, "rate": 500.0},
        "sources": {"vision": {"gains": 2.0, "max_linear": 0.2, "max_angular": 1.0,
                               "reference_image": "reference.png", "width": 640, "height": 480, "every": 10}},
        "phase": [{"name": "servo", "sources": ["vision"], "timeout": 4.0, "end": [{"kind": "time", "after": 4.0}]}],
    }
    setup = build_task(parse_task_script(data, base_dir=tmp_path))
    _check_mode(setup, mode)
    (outcome,) = run_task(setup)
    print(outcome.summary())
    err = world_T_capture.actInv(pin.SE3(setup.plant.site_pose("camera")))
    pos_err, ang_err = float(np.linalg.norm(err.translation)), float(np.linalg.norm(pin.log3(err.rotation)))
    statuses = set(outcome.log["source_status/vision"].tolist())
    print(f"vision phase ({mode}): final lens error {pos_err * 1e3:.3f} mm, {np.rad2deg(ang_err):.3f} deg; "
          f"statuses {sorted(statuses)}")
    assert "ok" in statuses and "no_target" not in statuses
    assert pos_err < 2e-3 and ang_err < np.deg2rad(0.5)
