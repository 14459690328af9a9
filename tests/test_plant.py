"""Closed-loop tests of the MuJoCo plant, its sensors, cameras, logs, scenarios and ``qprate run``.

Frames: World (inertial); MRF = the tool tip; S = the F/T sensor frame; L = the lens
frame (OpenCV convention). Units: [m], [rad], [N], [N m], [px], [s].
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import qprate
import qprate.cli
from qprate.errors import PlantError, ScenarioError
from qprate.resolvers import QPResolver, ReferenceResolver
from qprate.resources import scenarios_dir
from qprate.sim import Camera, ClosedLoopRunner, ForceTorqueSensor, Plant, SceneItem
from qprate.sim import log as runlog
from qprate.sim.runner import RunState, converged
from qprate.sim.scenario import load_scenario, parse_scenario
from qprate.sim.scene import scenes_dir
from qprate.sources import PositionSource

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = scenarios_dir()
SEED = 20240611
NOMINAL = {
    "puma560": np.array([0.0, -0.6, 0.8, 0.0, 0.6, 0.0]),
    "panda": np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785]),
}
TOOL_MASS = 0.5  # [kg], models/generate.py
TOOL_COM = np.array([0.0, 0.0, 0.05])  # [m] in S
POS_TOL = 1e-3  # [m]
ANGLE_TOL = np.deg2rad(0.5)  # [rad]
FK_TOL = 1e-6  # [m] and [rad]


def _resolver(mode: str) -> QPResolver | ReferenceResolver:
    return QPResolver() if mode == "qp" else ReferenceResolver()


def _reach_setup(model: str, mode: str, seed: int, scene: tuple[SceneItem, ...] = ()):
    """Arm, plant, runner and source for a reach from a seeded random start to a reachable target."""
    rng = np.random.default_rng(seed)
    arm = qprate.load_arm(model)
    arm.set_mrf("tool_tip")
    q0 = NOMINAL[model] + rng.uniform(-0.3, 0.3, arm.nv)
    q_goal = NOMINAL[model] + rng.uniform(-0.3, 0.3, arm.nv)
    arm.update(q_goal)
    target = arm.crf_T_mrf()
    plant = Plant.from_shipped(model, scene)
    controller = qprate.RateController(arm, _resolver(mode), plant.control_period, q0)
    source = PositionSource(target, 3.0, max_linear=0.3, max_angular=1.0)
    sensor = ForceTorqueSensor(plant)
    runner = ClosedLoopRunner(plant, controller, [source], sensors={"ft": sensor}, mrf_site="tool_tip")
    runner.start(q0)
    return arm, plant, runner, source, sensor, q0


# ---------------------------------------------------------------------- closed-loop reach
@pytest.mark.parametrize("mode", ["qp", "reference"])
@pytest.mark.parametrize("model", ["puma560", "panda"])
def test_closed_loop_reaches_cartesian_target(model: str, mode: str) -> None:
    arm, plant, runner, source, _, q0 = _reach_setup(model, mode, SEED)
    arm.update(q0)
    start_error = np.linalg.norm(source.error(arm)[:3])
    stop = converged(source, 1e-4, np.deg2rad(0.05), hold=50)
    log = runner.run(6.0, stop)
    err = log.pose_error()
    fk = log.fk_mismatch()
    print(f"{model}/{mode}: start {start_error * 1e3:.1f} mm; converged at t={log['time'][-1]:.3f} s; "
          f"final {err[-1, 0] * 1e3:.4f} mm {np.rad2deg(err[-1, 1]):.4f} deg; "
          f"FK mismatch {fk[:, 0].max():.2e} m {fk[:, 1].max():.2e} rad")
    assert start_error > 0.05, "the start must be well away from the target"
    assert log.steps < round(6.0 / plant.control_period), "the stop condition never held"
    assert err[-1, 0] < POS_TOL
    assert err[-1, 1] < ANGLE_TOL
    # Pinocchio FK of the measured joints against MuJoCo's site pose, at every logged step.
    assert fk[:, 0].max() < FK_TOL
    assert fk[:, 1].max() < FK_TOL
    paths = set(log["path"].tolist())
    if mode == "qp":
        assert paths == {"qp"} and set(log["status"].tolist()) == {"solved"}
    else:
        assert paths <= {"lu", "pinv", "svd"} and set(log["status"].tolist()) == {"none"}
    # Commanded and measured joints stay close: the servos track the rate commands.
    assert np.abs(log["q_cmd"][:-1] - log["q"][1:]).max() < np.deg2rad(2.0)


# ---------------------------------------------------------------------- F/T sensing
def test_ft_reading_at_rest_equals_tool_weight_in_three_orientations() -> None:
    arm = qprate.load_arm("panda")
    plant = Plant.from_shipped("panda")
    sensor = ForceTorqueSensor(plant)
    assert sensor.tool.mass == pytest.approx(TOOL_MASS, rel=1e-12)
    np.testing.assert_allclose(sensor.tool.com, TOOL_COM, atol=1e-12)
    q_from = NOMINAL["panda"]
    tilts = []
    for q6, q7 in ((1.9, 0.785), (1.15, -0.4), (0.4, 1.2)):  # tool axis about 0, 45 and 90 deg from down
        q = NOMINAL["panda"].copy()
        q[5], q[6] = q6, q7
        plant.reset(q_from, arm)
        steps = 250  # ramp the servo reference over 0.5 s, then hold 1 s
        for k in range(1, 3 * steps + 1):
            plant.command(q_from + min(1.0, k / steps) * (q - q_from), arm)
            plant.step()
        q_meas = plant.read_joints(arm)
        arm.update(q_meas)
        S = arm.frame_pose("ft_sensor")
        f_g = TOOL_MASS * S.rotation.T @ np.array([0.0, 0.0, -9.81])
        expected = np.concatenate([f_g, np.cross(TOOL_COM, f_g)])
        reading = sensor.read()
        tilt = np.rad2deg(np.arccos(np.clip(-S.rotation[2, 2], -1.0, 1.0)))
        tilts.append(tilt)
        rel = np.linalg.norm(reading[:3] - expected[:3]) / np.linalg.norm(expected[:3])
        moment_err = np.linalg.norm(reading[3:] - expected[3:]) / (TOOL_MASS * 9.81 * np.linalg.norm(TOOL_COM))
        print(f"tilt {tilt:5.1f} deg: force error {rel * 100:.4f} %, moment error {moment_err * 100:.4f} % "
              f"(of m g |c|), servo error {np.abs(q_meas - q).max():.2e} rad")
        assert rel < 0.01
        assert moment_err < 0.01
        np.testing.assert_allclose(sensor.tool.compensate(reading, S.rotation.T), 0.0, atol=0.01 * TOOL_MASS * 9.81)
    assert min(tilts) < 10.0 and max(tilts) > 80.0 and any(30.0 < t < 60.0 for t in tilts)


def test_ft_bias_and_noise_are_applied_and_seeded() -> None:
    plant = Plant.from_shipped("panda")
    bias = np.array([1.0, -2.0, 3.0, 0.1, -0.2, 0.3])
    clean = ForceTorqueSensor(plant).read()
    a = ForceTorqueSensor(plant, bias=bias, noise_std=0.05, seed=3)
    b = ForceTorqueSensor(plant, bias=bias, noise_std=0.05, seed=3)
    ra, rb = a.read(), b.read()
    np.testing.assert_array_equal(ra, rb)
    assert 0.0 < np.abs(ra - clean - bias).max() < 0.5
    np.testing.assert_allclose(ForceTorqueSensor(plant, bias=bias).read(), clean + bias, atol=1e-12)
    with pytest.raises(PlantError, match="bias"):
        ForceTorqueSensor(plant, bias=np.zeros(5))
    with pytest.raises(PlantError, match="noise_std"):
        ForceTorqueSensor(plant, noise_std=-1.0)
    with pytest.raises(PlantError, match="ft_sensor"):
        ForceTorqueSensor(plant, "left_")


def test_pressing_into_a_wall_gives_force_along_its_normal() -> None:
    """The sensed wrench is the environment's on the tool: the wall pushes the tool back, out of the wall."""
    arm = qprate.load_arm("panda")
    arm.set_mrf("tool_tip")
    q0 = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 3.3, 0.785])  # tool roughly horizontal, along +x
    wall_x = 0.66
    # qprate/data/models/scenes/wall.xml: contact face in the local yz-plane at x = 0, outward normal -x.
    plant = Plant.from_shipped("panda", [SceneItem("wall", (wall_x, 0.0, 0.5))])
    normal = np.array([-1.0, 0.0, 0.0])
    sensor = ForceTorqueSensor(plant)
    controller = qprate.RateController(arm, QPResolver(), plant.control_period, q0)
    arm.update(q0)
    rot = arm.world_T_mrf.rotation
    axis = np.cross(rot[:, 2], [1.0, 0.0, 0.0])  # turn the tool axis exactly onto +x (the wall's inward normal)
    rot = pin.exp3(axis / np.linalg.norm(axis) * np.arcsin(np.linalg.norm(axis))) @ rot
    source = PositionSource(pin.SE3(rot, np.array([wall_x - 0.02, 0.0, 0.78])), 3.0, max_linear=0.3)
    runner = ClosedLoopRunner(plant, controller, [source], sensors={"ft": sensor}, mrf_site="tool_tip")
    runner.start(q0)
    approach = runner.run(4.0, converged(source, 2e-4, 1e-3, hold=10))
    assert approach.pose_error()[-1, 0] < 1e-3
    assert plant.data.ncon == 0

    def contact_force_world(state: RunState) -> np.ndarray:
        S = state.arm.frame_pose("ft_sensor")
        return S.rotation @ sensor.tool.compensate(state.wrenches["ft"], S.rotation.T)[:3]

    free = contact_force_world(RunState(0, 0.0, approach["q"][-1], approach["q_cmd"][-1], np.zeros(6), arm,
                                        {"ft": approach["wrench/ft"][-1]}))
    assert np.linalg.norm(free) < 0.05, "out of contact the compensated force must vanish"
    source.set_target(pin.SE3(rot, np.array([wall_x + 0.01, 0.0, 0.78])))  # 1 cm behind the face
    source.gains = np.full(6, 1.0)  # approach the face slowly: a quasi-static press, no impact
    press = runner.run(4.0, lambda s: float(contact_force_world(s) @ normal) > 15.0)
    arm.update(press["q"][-1])
    S = arm.frame_pose("ft_sensor")
    w_S = sensor.tool.compensate(press["wrench/ft"][-1], S.rotation.T)
    f_world = S.rotation @ w_S[:3]
    f_n = float(f_world @ normal)
    f_t = np.linalg.norm(f_world - f_n * normal)
    names = {(plant.model.geom(c.geom1).name, plant.model.geom(c.geom2).name)
             for c in plant.data.contact[: plant.data.ncon]}
    mu = float(plant.model.geom("wall/slab").friction[0])
    print(f"wall: normal force {f_n:.2f} N along the outward normal, tangential {f_t:.2f} N, "
          f"S-frame force {np.round(w_S[:3], 3).tolist()} N, contacts {sorted(names)}")
    assert press.steps < round(4.0 / plant.control_period)
    assert all("tool_geom" in a + b and "wall/slab" in (a, b) for a, b in names) and names
    assert f_n > 15.0  # documented sign: the wall pushes the tool out of the wall
    assert f_t <= mu * f_n  # the rest is friction, inside the cone
    assert w_S[2] < -0.9 * f_n  # in S: along -z (the tool axis points into the wall)


# ---------------------------------------------------------------------- camera
def test_camera_sees_sphere_where_intrinsics_predict() -> None:
    arm = qprate.load_arm("panda")
    q = NOMINAL["panda"]
    arm.update(q)
    world_T_lens = arm.frame_pose("camera")  # controller-side (Pinocchio) lens pose, OpenCV convention
    for p_lens in ((0.0, 0.0, 0.4), (0.08, -0.05, 0.35), (-0.1, 0.07, 0.45)):
        p_world = world_T_lens.act(np.array(p_lens))
        plant = Plant.from_shipped("panda", [SceneItem("target", tuple(p_world.tolist()))])
        plant.reset(q, arm)
        with Camera(plant, width=320, height=240) as camera:
            k = camera.intrinsics
            f = 120.0 / np.tan(np.deg2rad(30.0))
            assert (k.fx, k.fy, k.cx, k.cy) == pytest.approx((f, f, 159.5, 119.5))
            np.testing.assert_allclose(camera.world_T_lens(), world_T_lens.homogeneous, atol=1e-9)
            image = camera.render()
        assert image.shape == (240, 320, 3) and image.dtype == np.uint8
        r, g, b = (image[..., i].astype(int) for i in range(3))
        rows, cols = np.nonzero((r > 60) & (r > 2 * g + 20) & (r > 2 * b + 20))
        assert rows.size > 50, "the red sphere is not in the image"
        predicted = k.project(np.array(p_lens))[0]
        seen = np.array([cols.mean(), rows.mean()])
        print(f"sphere at L {p_lens}: predicted {np.round(predicted, 2).tolist()} px, "
              f"seen {np.round(seen, 2).tolist()} px, error {np.linalg.norm(seen - predicted):.3f} px, "
              f"backend {camera.backend}")
        assert np.linalg.norm(seen - predicted) < 2.0


def test_camera_renders_with_osmesa_in_a_fresh_process() -> None:
    code = textwrap.dedent(
        """
        import qprate.sim
        from qprate.sim import Camera, Plant
        camera = Camera(Plant.from_shipped("puma560"), width=64, height=48)
        image = camera.render()
        print(camera.backend, image.shape)
        """
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")}
    env["MUJOCO_GL"] = "osmesa"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[:1] == ["osmesa"]


def test_camera_arguments_are_validated() -> None:
    plant = Plant.from_shipped("panda")
    with pytest.raises(PlantError, match="width"):
        Camera(plant, width=0)
    with pytest.raises(PlantError, match="camera"):
        Camera(plant, "right_")


# ---------------------------------------------------------------------- plant
def test_plant_validates_its_arguments_and_maps_joints_by_name() -> None:
    with pytest.raises(PlantError, match="control_rate"):
        Plant.from_shipped("panda", control_rate=300.0)  # 3.33 ms is not a whole number of 0.5 ms steps
    with pytest.raises(PlantError, match="control_rate"):
        Plant.from_shipped("panda", control_rate=-1.0)
    with pytest.raises(PlantError, match="unknown model"):
        Plant.from_shipped("kuka")
    with pytest.raises(PlantError, match="unknown joint"):
        Plant.from_shipped("panda", gains={"joint9": (1.0, 0.0, 0.0)})
    with pytest.raises(PlantError, match=">= 0"):
        Plant.from_shipped("panda", gains={"joint1": (-1.0, 0.0, 0.0)})
    with pytest.raises(PlantError, match="encoder_resolution"):
        Plant.from_shipped("panda", encoder_resolution=-1e-3)
    plant = Plant.from_shipped("dual_panda", control_rate=250.0)
    assert plant.substeps == 8 and set(plant.arms) == {"left_", "right_"}
    right = qprate.load_arm("dual_panda", "right_")
    q = np.linspace(-0.5, 0.5, 7) + NOMINAL["panda"]
    plant.reset(q, right)
    np.testing.assert_allclose(plant.read_joints(right), q, atol=1e-12)
    np.testing.assert_allclose(plant.read_joints("right_"), q, atol=1e-12)
    assert plant.arm("right_").joints == right.joint_names
    with pytest.raises(PlantError, match="shape"):
        plant.command(np.zeros(6), right)
    with pytest.raises(PlantError, match="outside its range"):
        plant.reset(np.full(7, 5.0), right)
    with pytest.raises(PlantError, match="does not servo"):
        plant.read_joints(qprate.load_arm("puma560"))
    held = Plant.from_shipped("puma560", interpolate=False)
    held.reset(NOMINAL["puma560"], "")
    goal = NOMINAL["puma560"] + 0.05
    for _ in range(500):  # zero-order hold of a 0.05 rad step for 1 s
        held.command(goal, "")
        held.step()
    np.testing.assert_allclose(held.read_joints(""), goal, atol=1e-3)
    quantised = Plant.from_shipped("puma560", encoder_resolution=1e-3)
    quantised.reset(NOMINAL["puma560"] + 3.3e-4, "")
    reading = quantised.read_joints("")
    np.testing.assert_allclose(reading / 1e-3, np.round(reading / 1e-3), atol=1e-9)


def test_scene_files_compose_and_collide_with_the_arm() -> None:
    files = sorted(scenes_dir().glob("*.xml"))
    assert {f.stem for f in files} >= {"table", "wall", "peg_in_hole", "nodes", "target"}
    items = [SceneItem(f.stem, (0.6, 0.0, 0.0)) for f in files]
    model = Plant.from_shipped("panda", items).model
    colliding: set[str] = set()
    for g in range(model.ngeom):
        name = model.geom(g).name
        if "/" in name:  # a scene geom: collides with arms and scene (3, 3), or is visual only (0, 0)
            pair = (int(model.geom_contype[g]), int(model.geom_conaffinity[g]))
            assert pair in ((3, 3), (0, 0)), name
            if pair == (3, 3):
                colliding.add(name.split("/", 1)[0])
    assert colliding == {f.stem for f in files}  # every scene file has geoms that make contact
    with pytest.raises(PlantError, match="not found"):
        Plant.from_shipped("panda", [SceneItem("no_such_scene")])
    with pytest.raises(PlantError, match="distinct"):
        Plant.from_shipped("panda", [SceneItem("wall"), SceneItem("wall")])
    data = _with(_shipped_panda(), "scene", [{"file": "no_such_scene", "pos": [0.0, 0.0, 0.0]}])
    with pytest.raises(ScenarioError, match=r"scene\[0\]\.file") as info:
        parse_scenario(data)
    assert info.value.field == "scene[0].file"


def test_runner_on_a_cell_arm_logs_the_mrf_from_the_wrist_site() -> None:
    """With no MRF site given, the plant-side MRF is the wrist site composed with ``Wrist_T_MRF``."""
    arm = qprate.load_arm("dual_panda", "right_")
    arm.set_mrf("right_tool_tip")
    plant = Plant.from_shipped("dual_panda")
    q0 = NOMINAL["panda"]
    controller = qprate.RateController(arm, QPResolver(), plant.control_period, q0)
    source = PositionSource(np.eye(4), 0.0)
    runner = ClosedLoopRunner(plant, controller, [source], sensors={"right_ft": ForceTorqueSensor(plant, "right_")})
    runner.start(q0)
    log = runner.run(0.1)
    assert log.fk_mismatch().max() < FK_TOL
    np.testing.assert_allclose(log["world_T_mrf_site"][-1], plant.site_pose("right_tool_tip"), atol=1e-9)
    np.testing.assert_allclose(log["q"], np.broadcast_to(q0, log["q"].shape), atol=1e-6)  # zero gain: holds still
    with pytest.raises(PlantError, match="control period"):
        ClosedLoopRunner(plant, qprate.RateController(arm, QPResolver(), 0.001, q0), [source])
    with pytest.raises(PlantError, match="distinct"):
        ClosedLoopRunner(plant, controller, [source, PositionSource(np.eye(4))])


# ---------------------------------------------------------------------- log
def test_saved_log_reloads_to_identical_arrays(tmp_path: Path) -> None:
    _, _, runner, _, _, _ = _reach_setup("puma560", "qp", SEED + 1)
    log = runner.run(0.2)
    assert log.steps == 100
    path = runlog.save(log, tmp_path / "run" / "log.npz")
    again = runlog.load(path)
    assert runlog.equal(log, again)
    assert sorted(again.keys()) == sorted(log.keys())
    for key in log.keys():
        assert again[key].dtype == log[key].dtype and again[key].shape == log[key].shape, key
        assert np.array_equal(again[key], log[key]), key
    assert again.meta == log.meta
    assert log["source/position"].shape == (100, 6) and log["wrench/ft"].shape == (100, 6)
    np.testing.assert_array_equal(log["xdot_cmd"], log["source/position"])
    with np.load(path) as raw:
        assert "source/position" in raw.files and str(raw["format"]) == "qprate-runlog"


# ---------------------------------------------------------------------- scenarios
def _shipped_panda() -> dict:
    with (SCENARIOS / "reach_panda.toml").open("rb") as fh:
        return tomllib.load(fh)


def _without(data: dict, dotted: str) -> dict:
    out = copy.deepcopy(data)
    *parents, last = dotted.split(".")
    node = out
    for p in parents:
        node = node[p]
    del node[last]
    return out


def _with(data: dict, dotted: str, value: object) -> dict:
    out = copy.deepcopy(data)
    *parents, last = dotted.split(".")
    node = out
    for p in parents:
        node = node[p]
    node[last] = value
    return out


@pytest.mark.parametrize("dotted", ["duration", "robot", "robot.model", "robot.start", "controller.mode",
                                    "controller.gains", "controller.target", "controller.target.position"])
def test_scenario_missing_field_names_it(dotted: str) -> None:
    with pytest.raises(ScenarioError, match=dotted.replace(".", r"\.")) as info:
        parse_scenario(_without(_shipped_panda(), dotted))
    assert info.value.field == dotted and "missing" in str(info.value)


@pytest.mark.parametrize(
    ("dotted", "value"),
    [
        ("duration", "long"),
        ("seed", 1.5),
        ("robot.model", 7),
        ("robot.start", ["a"] * 7),
        ("robot.start", [0.0] * 6),
        ("controller.mode", "fast"),
        ("controller.rate", True),
        ("controller.gains", "high"),
        ("controller.target.rpy", [0.0, 0.0]),
        ("stop.hold", "0.1"),
        ("robot.colour", "red"),
    ],
)
def test_scenario_wrong_field_names_it(dotted: str, value: object) -> None:
    with pytest.raises(ScenarioError, match=dotted.replace(".", r"\.")) as info:
        parse_scenario(_with(_shipped_panda(), dotted, value))
    assert info.value.field == dotted


def test_scenario_unknown_model_names_the_field(tmp_path: Path) -> None:
    text = (SCENARIOS / "reach_panda.toml").read_text().replace('model = "panda"', 'model = "kuka_iiwa"')
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=r"robot\.model.*kuka_iiwa") as info:
        load_scenario(path)
    assert info.value.field == "robot.model"
    assert isinstance(info.value, qprate.QprateError)


def test_shipped_scenarios_load() -> None:
    panda = load_scenario(SCENARIOS / "reach_panda.toml")
    puma = load_scenario(SCENARIOS / "reach_puma.toml")
    assert (panda.model, panda.mode, puma.model, puma.mode) == ("panda", "qp", "puma560", "reference")
    assert panda.rate == 500.0 and panda.scene[0].label == "table"
    robots = {path.stem: load_scenario(path).robot_name for path in sorted(SCENARIOS.glob("*.toml"))}
    assert robots.items() >= {("reach_kinova", "kinova"), ("reach_panda", "panda"), ("reach_puma", "puma560"),
                              ("reach_panda_urdf", "panda.urdf"), ("reach_ur5", "ur5_robot.urdf")}


# ---------------------------------------------------------------------- command line
def test_qprate_run_writes_log_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "reach"
    code = qprate.cli.main(["run", str(SCENARIOS / "reach_panda.toml"), "--out", str(out), "--no-progress"])
    assert code == 0
    log = runlog.load(out / "log.npz")
    assert log.meta["scenario"] == "reach_panda"
    err = log.pose_error()[-1]
    assert err[0] < POS_TOL and err[1] < ANGLE_TOL
    for name in ("joints", "pose_error", "wrench", "solve_time"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_qprate_run_view_without_display_exits_2(monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert qprate.cli.main(["run", str(SCENARIOS / "reach_puma.toml"), "--view"]) == 2
    assert "display" in capsys.readouterr().err


def test_qprate_run_bad_scenario_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.toml"
    path.write_text((SCENARIOS / "reach_puma.toml").read_text().replace("duration = 5.0\n", ""))
    assert qprate.cli.main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "'duration'" in capsys.readouterr().err

