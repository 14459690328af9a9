"""Per-step latency of the control step a user runs, against Pink, mink and the raw floor.

Times, in one run and interleaved round by round (so that machine load affects every
method alike), one control step of:

* ``qprate QP``: ``RateController(arm, QPResolver())`` with default settings (one arm), or a
  ``DistributedCellController`` with ``QPResolver()`` (a cell: one compiled kernel, one block
  per arm): Pinocchio kinematics, then one call of the compiled kernel (task, Eq. 1, box,
  conditioning, assembly, DAQP, verification, integration) -- the default path of the library;
* ``qprate reference``: ``RateController(arm, ReferenceResolver())``, the paper's inverse, compiled;
* ``numpy pinv``: the same kinematics, ``numpy.linalg.pinv(J) @ X`` and velocity scaling;
* ``qprate QP (ProxQP backend)``: ``QPResolver("proxqp_dense")``, the same specification built in
  Python and solved by a named backend (for studies and replay; for context);
* ``Pink`` and ``mink``: ``solve_ik`` on the same model file (URDF for Pink, MJCF for mink),
  one ``FrameTask`` per wrist whose target is the wrist pose advanced by the commanded twist
  over ``dt``, the same position limits (gain 1) and velocity limits, each with its fastest
  solver among those that agree with an exact active-set solve of its own QP;
* ``floor``: raw Pinocchio kinematics (``computeJointJacobians`` + ``getFrameJacobian``
  per wrist) plus one raw call of the fastest exact solver on the very matrices qprate
  built at that step.

A second workload replays the fast teleoperation of the shipped ``teleop_panda`` problem set
(up to 0.8 m/s and 3 rad/s per axis, same seed), where most steps have an active bound.

Reports median, p90 and p99 per step after warm-up, ratios, accuracy against an exact
active-set solution (quadprog), scaling over 6, 7, 14 and 28 dof, a profile of one step and
the environment, into ``studies/speed/REPORT.md`` and ``studies/speed/speed.png``.

Usage::

    python studies/speed/run.py [--steps N] [--rounds R]
    python studies/speed/run.py --soak [--soak-steps 1000000]
    python studies/speed/run.py --cycle

A third section (``--cycle``, also part of the full run) times the full control cycle of the
main job, the dual-arm beam insertion of ``qprate demo`` in the MuJoCo plant, in both resolver
modes: every step of ``BeamCellLoop.step`` without the physics (encoders, both F/T sensors,
the sources the insertion runs -- position with the scripted joystick, vision's twist, force
with FMA on both arms --, the summing of their twists, the load balancing, the safety layer
``SafeCellController``, the cell controller of both arms, the MRF bookkeeping -- divergence,
re-estimation, twist mismatch --, the commands and the loop's own log row); the wrist-camera
rendering and marker detection run between steps and are not in it. Beside it, Pink's one-arm
step (7 dof) from the same run, and the demo's real-time factor (simulated seconds over the wall
seconds of the run, start-up excluded, camera rendering included). Results go to
``studies/speed/cycle.json`` and into the report.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small problems: threading only adds latency
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import cProfile
import datetime
import io
import json
import platform
import pstats
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np
import pinocchio as pin
from cycle_parts import breakdown_section, cycle_breakdown  # studies/speed/cycle_parts.py

import qprate
from qprate import Arm, QPResolver, RateController, ReferenceResolver
from qprate.multiarm import Cell, DistributedCellController
from qprate.qp.compiled import kernel_available

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
DT = 0.01  # control period [s]
PANDA_READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
PUMA_READY = np.array([0.0, -0.6, 0.9, 0.0, 0.8, 0.0])
CELLS = {  # dof -> (model, arm prefixes)
    6: ("puma560", ("",)),
    7: ("panda", ("",)),
    14: ("dual_panda", ("left_", "right_")),
    28: ("quad_panda", ("a_", "b_", "c_", "d_")),
}
EXACT = "quadprog"


def _twist(k: int, arm_index: int) -> np.ndarray:
    """Commanded MRF twist at step ``k`` for arm ``arm_index`` [m/s, rad/s]: smooth teleoperation."""
    t = k * DT
    phase = np.arange(6) * 0.9 + arm_index * 1.7
    amp = np.array([0.12, 0.12, 0.12, 0.4, 0.4, 0.4])
    return amp * np.sin((0.6 + 0.13 * np.arange(6)) * t + phase)


_TWISTS: dict[int, np.ndarray] = {}


def twist(k: int, arm_index: int) -> np.ndarray:
    """:func:`_twist`, precomputed (a table look-up, so that no method's timing includes it)."""
    table = _TWISTS.get(arm_index)
    if table is None or k >= table.shape[0]:
        n = max(20000, 2 * k + 1)
        table = _TWISTS[arm_index] = np.array([_twist(i, arm_index) for i in range(n)])
    return table[k]


def ready(model: str) -> np.ndarray:
    return PUMA_READY if model == "puma560" else PANDA_READY


# ---------------------------------------------------------------------------------------
# Methods: each is an object with step(k) -> None; state lives in the object.
# ---------------------------------------------------------------------------------------


@dataclass
class Method:
    """One timed method at one problem size."""

    name: str
    step: Callable[[int], None]
    accuracy: float = float("nan")  # worst |x - x_exact|_inf over the accuracy pass [rad/s]
    note: str = ""
    times: list[float] = field(default_factory=list)


def arms_of(dof: int) -> list[Arm]:
    model, prefixes = CELLS[dof]
    return [qprate.load_arm(model, p) for p in prefixes]


def controller_of(dof: int, resolver: object) -> RateController | DistributedCellController:
    """What a user writes: ``RateController(arm, resolver)``, or a cell controller for several arms."""
    arms = arms_of(dof)
    q0 = ready(CELLS[dof][0])
    if len(arms) == 1:
        return RateController(arms[0], resolver, DT, q0)
    cell = Cell(arms, name=CELLS[dof][0])  # separate mode: each wrist tracks its own twist
    return DistributedCellController(cell, resolver, DT, [q0] * len(arms))  # type: ignore[arg-type]


class QprateStep:
    """``RateController(arm, resolver).step`` (one arm) or the cell controller's step (one kernel, one block per arm).

    With ``record`` the step's QP (the compiled kernel's own assembled matrices) and start
    configuration are kept for the floor and the accuracy pass.
    """

    def __init__(self, dof: int, resolver: object | None = None, record: bool = False,
                 twists: np.ndarray | None = None) -> None:
        self.ctl = controller_of(dof, QPResolver() if resolver is None else resolver)
        self.single = isinstance(self.ctl, RateController)
        self.n_arms = len(arms_of(dof))
        self.record = record
        self.problems: dict[int, tuple[np.ndarray, ...]] = {}
        self.twists = twists
        self._table: np.ndarray | None = None

    def command(self, k: int) -> np.ndarray:
        """The commanded twist(s) of step ``k`` [m/s, rad/s]: a row of a precomputed table."""
        if self.twists is not None:
            return self.twists[k % self.twists.shape[0]]
        if self.single:
            return twist(k, 0)
        table = self._table
        if table is None or k >= table.shape[0]:
            n = max(20000, 2 * k + 1)
            table = self._table = np.array([[_twist(j, i) for i in range(self.n_arms)] for j in range(n)])
        return table[k]

    def step(self, k: int) -> None:
        """One control step at step index ``k``."""
        q = (self.ctl.q_cmd if self.single else np.concatenate(self.ctl.q_cmd)) if self.record else None
        r = self.ctl.step(self.command(k))
        if self.record:
            eng = self.ctl.engine if self.single else self.ctl._engines[0]
            prob = eng.last_problem()
            x = r.qdot if self.single else np.concatenate(r.qdot)
            self.problems[k] = (q, prob.P, prob.q, prob.lb, prob.ub, np.array(x))


class NumpyPinv:
    """Same kinematics, ``numpy.linalg.pinv`` on the same task, velocity scaling, integration."""

    def __init__(self, dof: int) -> None:
        self.arms = arms_of(dof)
        q0 = ready(CELLS[dof][0])
        self.qs = [q0.copy() for _ in self.arms]

    def step(self, k: int) -> None:
        """One control step at step index ``k``."""
        for i, arm in enumerate(self.arms):
            arm.update_trusted(self.qs[i])
            task = arm.task(twist(k, i), "world")
            qdot = np.linalg.pinv(task.jacobian) @ task.target
            ratio = float(np.max(np.abs(qdot) / arm.v_max))
            if ratio > 1.0:
                qdot /= ratio
            self.qs[i] += qdot * DT


def _raw_solvers() -> dict[str, Callable[..., np.ndarray]]:
    import daqp
    import quadprog

    def daqp_raw(H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
        n = g.shape[0]
        x, _, _, _ = daqp.solve(H, g, np.zeros((0, n)), ub, lb, np.zeros(n, dtype=np.int32), primal_tol=1e-12)
        return x

    def quadprog_raw(H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
        n = g.shape[0]
        eye = np.eye(n)
        return quadprog.solve_qp(H, -g, np.hstack([eye, -eye]), np.concatenate([lb, -ub]))[0]

    return {"daqp": daqp_raw, "quadprog": quadprog_raw}


class Floor:
    """Raw Pinocchio kinematics on the full model plus one raw solver call on qprate's matrices."""

    def __init__(
        self, dof: int, recorded: dict[int, tuple[np.ndarray, ...]], solver: Callable[..., np.ndarray]
    ) -> None:
        model_name, prefixes = CELLS[dof]
        self.model = pin.buildModelFromUrdf(str(qprate.model_path(model_name)))
        self.data = self.model.createData()
        self.fids = [self.model.getFrameId(f"{p}wrist") for p in prefixes]
        self.recorded = recorded
        self.solver = solver
        self.jac = np.zeros((6, self.model.nv))
        assert self.model.nv == dof

    def step(self, k: int) -> None:
        """One control step at step index ``k``."""
        q, H, g, lb, ub, _ = self.recorded[k]
        pin.computeJointJacobians(self.model, self.data, q)
        for fid in self.fids:
            pin.getFrameJacobian(self.model, self.data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        self.solver(H, g, lb, ub)


def _target(pose: pin.SE3, xd: np.ndarray) -> pin.SE3:
    """Wrist pose advanced by the twist ``xd`` (world axes, wrist origin) over ``DT``."""
    return pin.SE3(pin.exp3(xd[3:] * DT) @ pose.rotation, pose.translation + xd[:3] * DT)


class PinkIK:
    """Pink on the URDF: one FrameTask per wrist, position (gain 1) and velocity limits."""

    def __init__(self, dof: int, solver: str) -> None:
        import pink
        from pink.limits import ConfigurationLimit, VelocityLimit
        from pink.tasks import FrameTask

        self.pink = pink
        model_name, prefixes = CELLS[dof]
        model = pin.buildModelFromUrdf(str(qprate.model_path(model_name)))
        arms = arms_of(dof)
        v_max = np.concatenate([a.v_max for a in arms])
        q0 = np.concatenate([ready(model_name)] * len(prefixes))
        self.conf = pink.Configuration(model, model.createData(), q0)
        self.frames = [f"{p}wrist" for p in prefixes]
        self.tasks = [FrameTask(f, position_cost=1.0, orientation_cost=1.0) for f in self.frames]
        self.limits = [ConfigurationLimit(model, config_limit_gain=1.0), VelocityLimit(model, v_max)]
        self.solver = solver
        self.velocity = np.zeros(model.nv)

    def set_targets(self, k: int) -> None:
        """Wrist targets: current poses advanced by the commanded twists over ``DT``."""
        for i, (f, task) in enumerate(zip(self.frames, self.tasks, strict=True)):
            task.set_target(_target(self.conf.get_transform_frame_to_world(f), twist(k, i)))

    def step(self, k: int) -> None:
        """One control step at step index ``k``."""
        self.set_targets(k)
        self.velocity = self.pink.solve_ik(self.conf, self.tasks, DT, solver=self.solver, limits=self.limits)
        self.conf.integrate_inplace(self.velocity, DT)

    def problem(self, k: int) -> object:
        """The peer's own QP at step ``k`` (qpsolvers Problem), targets set."""
        self.set_targets(k)
        return self.pink.build_ik(self.conf, self.tasks, DT, limits=self.limits)


class MinkIK:
    """mink on the MJCF: one FrameTask per wrist site, position (gain 1) and velocity limits."""

    def __init__(self, dof: int, solver: str) -> None:
        import mink
        import mujoco

        self.mink = mink
        model_name, prefixes = CELLS[dof]
        model = mujoco.MjModel.from_xml_path(str(qprate.model_path(model_name, "mjcf")))
        assert model.nv == dof
        arms = arms_of(dof)
        vel = {}
        for p, a in zip(prefixes, arms, strict=True):
            for j, name in enumerate(a.joint_names):
                vel[name if name.startswith(p) else f"{p}{name}"] = float(a.v_max[j])
        self.conf = mink.Configuration(model)
        self.conf.update(np.concatenate([ready(model_name)] * len(prefixes)))
        self.frames = [f"{p}wrist" for p in prefixes]
        self.tasks = [mink.FrameTask(f, "site", position_cost=1.0, orientation_cost=1.0) for f in self.frames]
        self.limits = [mink.ConfigurationLimit(model, gain=1.0), mink.VelocityLimit(model, vel)]
        self.solver = solver
        self.velocity = np.zeros(model.nv)

    def set_targets(self, k: int) -> None:
        """Wrist targets: current poses advanced by the commanded twists over ``DT``."""
        mink = self.mink
        for i, (f, task) in enumerate(zip(self.frames, self.tasks, strict=True)):
            cur = self.conf.get_transform_frame_to_world(f, "site")
            xd = twist(k, i)
            rot = pin.exp3(xd[3:] * DT) @ cur.rotation().as_matrix()
            target = mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(rot), cur.translation() + xd[:3] * DT)
            task.set_target(target)

    def step(self, k: int) -> None:
        """One control step at step index ``k``."""
        self.set_targets(k)
        self.velocity = self.mink.solve_ik(self.conf, self.tasks, DT, solver=self.solver, limits=self.limits)
        self.conf.integrate_inplace(self.velocity, DT)

    def problem(self, k: int) -> object:
        """The peer's own QP at step ``k`` (qpsolvers Problem), targets set."""
        self.set_targets(k)
        return self.mink.build_ik(self.conf, self.tasks, DT, limits=self.limits)


# ---------------------------------------------------------------------------------------
# Measurement
# ---------------------------------------------------------------------------------------


def exact_solve(
    P: np.ndarray,
    q: np.ndarray,
    G: np.ndarray | None = None,
    h: np.ndarray | None = None,
    lb: np.ndarray | None = None,
    ub: np.ndarray | None = None,
) -> np.ndarray:
    import qpsolvers

    x = qpsolvers.solve_qp(P, q, G=G, h=h, lb=lb, ub=ub, solver=EXACT)
    if x is None:
        raise RuntimeError("exact solve failed")
    return x


def peer_accuracy(factory: Callable[[str], PinkIK | MinkIK], solver: str, steps: int) -> float:
    """Worst deviation of the peer's solve_ik answer from the exact solution of its own QP."""
    import qpsolvers

    peer = factory(solver)
    worst = 0.0
    for k in range(steps):
        prob = peer.problem(k)
        x_exact = exact_solve(prob.P, prob.q, prob.G, prob.h, prob.lb, prob.ub)
        x = qpsolvers.solve_problem(prob, solver=solver).x
        if x is None:
            return float("inf")
        worst = max(worst, float(np.max(np.abs(x - x_exact))))
        peer.conf.integrate_inplace(x_exact, DT)
    return worst


def fastest_correct(
    factory: Callable[[str], PinkIK | MinkIK], candidates: list[str], steps: int
) -> tuple[str, dict[str, tuple[float, float]]]:
    """The candidate solver with the lowest median step time among those within 1e-6 of exact."""
    import qpsolvers

    table: dict[str, tuple[float, float]] = {}
    for s in candidates:
        if s not in qpsolvers.available_solvers:
            continue
        acc = peer_accuracy(factory, s, 60)
        peer = factory(s)
        ts = []
        for k in range(steps):
            t0 = time.perf_counter()
            peer.step(k)
            ts.append(time.perf_counter() - t0)
        table[s] = (float(np.median(ts[steps // 4 :])), acc)
    ok = {s: v for s, v in table.items() if v[1] <= 1e-6}
    pool = ok or table
    return min(pool, key=lambda s: pool[s][0]), table


def run_interleaved(methods: list[Method], warmup: int, steps: int, rounds: int) -> None:
    """Warm up every method, then time ``steps`` steps each in ``rounds`` interleaved blocks."""
    for m in methods:
        for k in range(warmup):
            m.step(k)
    block = steps // rounds
    perf = time.perf_counter
    for r in range(rounds):
        for m in methods:
            k0 = warmup + r * block
            ts = m.times
            step = m.step
            for k in range(k0, k0 + block):
                t0 = perf()
                step(k)
                ts.append(perf() - t0)


def stats(ts: list[float]) -> dict[str, float]:
    a = np.asarray(ts) * 1e6
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)), "p99": float(np.percentile(a, 99))}


def qprate_accuracy(rec: dict[int, tuple[np.ndarray, ...]]) -> tuple[float, float]:
    """Worst |x - x_exact| of qprate's recorded steps, and the fraction with an active bound."""
    worst, active = 0.0, 0
    for _, H, g, lb, ub, x in rec.values():
        xe = exact_solve(H, g, lb=lb, ub=ub)
        worst = max(worst, float(np.max(np.abs(x - xe))))
        active += bool(np.any(x <= lb + 1e-9) or np.any(x >= ub - 1e-9))
    return worst, active / max(1, len(rec))


def floor_accuracy(rec: dict[int, tuple[np.ndarray, ...]], solver: Callable[..., np.ndarray]) -> float:
    worst = 0.0
    for _, H, g, lb, ub, _x in list(rec.values())[:500]:
        worst = max(worst, float(np.max(np.abs(solver(H, g, lb, ub) - exact_solve(H, g, lb=lb, ub=ub)))))
    return worst


def fastest_raw(rec: dict[int, tuple[np.ndarray, ...]]) -> tuple[str, dict[str, tuple[float, float]]]:
    table = {}
    items = list(rec.values())[:400]
    for name, fn in _raw_solvers().items():
        ts = []
        for _, H, g, lb, ub, _x in items:
            t0 = time.perf_counter()
            fn(H, g, lb, ub)
            ts.append(time.perf_counter() - t0)
        table[name] = (float(np.median(ts)), floor_accuracy(rec, fn))
    ok = {s: v for s, v in table.items() if v[1] <= 1e-6} or table
    return min(ok, key=lambda s: ok[s][0]), table


def profile_step(dof: int, steps: int = 3000) -> str:
    qp = QprateStep(dof)
    for k in range(300):
        qp.step(k)
    prof = cProfile.Profile()
    prof.enable()
    for k in range(300, 300 + steps):
        qp.step(k)
    prof.disable()
    out = io.StringIO()
    st = pstats.Stats(prof, stream=out)
    st.sort_stats("tottime").print_stats(18)
    text = out.getvalue()
    lines = [ln for ln in text.splitlines() if ln.strip()]
    start = next(i for i, ln in enumerate(lines) if ln.lstrip().startswith("ncalls"))
    head = next(ln for ln in lines if "function calls" in ln).strip()
    body = [ln.replace(str(ROOT) + "/", "").replace(sys.prefix, "<prefix>") for ln in lines[start:]]
    return f"{head} ({steps} steps)\n" + "\n".join(body)


def environment() -> dict[str, str]:
    pkgs = ["numpy", "scipy", "pin", "proxsuite", "daqp", "quadprog", "qpsolvers", "pin-pink", "mink", "mujoco"]
    env = {"python": platform.python_version(), "platform": platform.platform()}
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor()
    env["cpu"] = f"{cpu}, {os.cpu_count()} logical CPUs"
    try:
        env["load average (1/5/15 min) at start"] = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        pass
    env["OPENBLAS_NUM_THREADS"] = os.environ.get("OPENBLAS_NUM_THREADS", "")
    for p in pkgs:
        try:
            env[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            env[p] = "not installed"
    return env


# ---------------------------------------------------------------------------------------
# Soak
# ---------------------------------------------------------------------------------------


def rss_kib() -> int:
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) for ln in f if ln.startswith("VmRSS:"))


_SOAK_PERIOD = 20000


def soak(n_steps: int) -> dict[str, object]:
    """Step the 7-dof compiled QP controller ``n_steps`` times; RSS and tracemalloc figures.

    The commanded twist repeats every :data:`_SOAK_PERIOD` steps, so that the benchmark's own
    twist table stays the same size and only qprate's memory is measured.
    """
    import tracemalloc

    qp = QprateStep(7)
    c = qp.ctl.engine
    ids = (id(c.kernel), id(c.plans[0]), id(c.H), id(c.lb))
    for k in range(2000):
        qp.step(k % _SOAK_PERIOD)
    samples = []
    rss0 = rss_kib()
    t0 = time.perf_counter()
    chunk = max(1, n_steps // 10)
    for k in range(2000, 2000 + n_steps):
        qp.step(k % _SOAK_PERIOD)
        if (k - 2000 + 1) % chunk == 0:
            samples.append((k - 2000 + 1, rss_kib()))
            print(f"soak: {k - 2000 + 1:>8d} steps, RSS {samples[-1][1]} KiB", flush=True)
    elapsed = time.perf_counter() - t0
    tracemalloc.start()
    for k in range(20000):
        qp.step(k % _SOAK_PERIOD)
    m1 = tracemalloc.get_traced_memory()[0]
    for k in range(20000, 120000):
        qp.step(k % _SOAK_PERIOD)
    m2 = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    same = ids == (id(c.kernel), id(c.plans[0]), id(c.H), id(c.lb))
    result = {
        "steps": n_steps,
        "rss_start_kib": rss0,
        "rss_end_kib": samples[-1][1],
        "samples": samples,
        "mean_step_us": elapsed / n_steps * 1e6,
        "tracemalloc_growth_bytes_100k_steps": m2 - m1,
        "same_solver_objects": same,
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
    }
    print(
        f"soak: RSS {rss0} -> {samples[-1][1]} KiB over {n_steps} steps "
        f"({samples[-1][1] - rss0:+d} KiB); tracemalloc growth over 100k steps: {m2 - m1} B; "
        f"solver objects reused: {same}"
    )
    return result


# ---------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------


def plot(results: dict[int, dict[str, dict[str, float]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5))
    names = [n for n in results[7] if n in results[14]]
    width = 0.38
    x = np.arange(len(names))
    for j, dof in enumerate((7, 14)):
        med = [results[dof][n]["median"] for n in names]
        lo = [results[dof][n]["median"] - results[dof][n]["median"] for n in names]
        hi = [results[dof][n]["p99"] - results[dof][n]["median"] for n in names]
        ax1.bar(
            x + (j - 0.5) * width, med, width, yerr=[lo, hi], capsize=3, label=f"{dof} dof (bar: median, whisker: p99)"
        )
    ax1.set_xticks(x, names, rotation=30, ha="right")
    ax1.set_yscale("log")
    ax1.set_ylabel("time per step [µs]")
    ax1.set_title("Per-step latency (same run)")
    ax1.legend(fontsize=8)
    dofs = sorted(results)
    for n in names:
        pts = [(d, results[d][n]["median"]) for d in dofs if n in results[d]]
        ax2.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=n)
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xticks(dofs, [str(d) for d in dofs])
    ax2.set_xlabel("degrees of freedom")
    ax2.set_ylabel("median time per step [µs]")
    ax2.set_title("Scaling (6: PUMA, 7: Panda, 14: two Pandas, 28: four Pandas)")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def growth_exponent(results: dict[int, dict[str, dict[str, float]]], name: str) -> float:
    d = np.array([k for k in sorted(results) if name in results[k] and k >= 7], dtype=float)
    t = np.array([results[int(k)][name]["median"] for k in d])
    return float(np.polyfit(np.log(d), np.log(t), 1)[0])


def cycle_benchmark(rounds: int = 3, pink_steps: int = 700) -> dict[str, object]:
    """The main job's control cycle in both modes, Pink's one-arm step and the demo's real-time factor.

    ``rounds`` interleaved rounds, each one run of the shipped insertion per mode and ``pink_steps``
    timed steps of Pink's one-arm step (after 300 untimed ones in the first round), so that a spell
    of load on a shared machine spreads over both modes and Pink instead of falling on one of them;
    the statistics pool every step of every round.

    Returns:
        ``{"modes": {mode: {median, p90, p99 [µs], tail (p99 / median), physics_median [µs],
        steps, runs, success, simulated, wall, real_time_factor (the median over the rounds), phases}},
        "pink": {solver, median, p90, p99 [µs]}, "parts", "rounds", "date"}``.
    """
    from qprate.tasks.cell import BeamInsertion
    from qprate.tasks.cell_script import load_beam_task

    task = load_beam_task(None)
    solver, _ = fastest_correct(lambda s: PinkIK(7, s), ["daqp", "quadprog", "proxqp", "osqp"], 300)
    pink = PinkIK(7, solver)
    for k in range(300):
        pink.step(k)
    pink_ts: list[float] = []
    pooled: dict[str, dict[str, list]] = {m: {"cycle": [], "physics": [], "phase": [], "reports": []}
                                          for m in ("qp", "reference")}
    for r in range(rounds):
        for mode in ("qp", "reference"):
            run = BeamInsertion(task, resolver=mode, video=False)  # start-up (models, scene, renderers) here
            report = run.run()
            log, acc = run.loop.log, pooled[mode]
            acc["cycle"].append(np.asarray(log.view("cycle_time")) * 1e6)
            acc["physics"].append(np.asarray(log.view("physics_time")) * 1e6)
            acc["phase"].append(np.asarray(run.log.view("phase")))
            acc["reports"].append(report)
            run.close()
            print(f"  round {r + 1} {mode:9s} cycle median {np.median(acc['cycle'][-1]):7.1f} µs, "
                  f"{report.real_time_factor:.2f}x real time ({'success' if report.success else 'FAILED'})",
                  flush=True)
        for k in range(pink_steps):
            t0 = time.perf_counter()
            pink.step(300 + r * pink_steps + k)
            pink_ts.append(time.perf_counter() - t0)
    modes: dict[str, dict[str, object]] = {}
    for mode, acc in pooled.items():
        cyc, phase_of_row = np.concatenate(acc["cycle"]), np.concatenate(acc["phase"])
        reports = acc["reports"]
        row: dict[str, object] = dict(stats(list(cyc * 1e-6)))
        row["tail"] = row["p99"] / row["median"]  # type: ignore[operator]
        row["physics_median"] = float(np.median(np.concatenate(acc["physics"])))
        row["steps"] = int(cyc.size)
        row["runs"] = len(reports)
        row["success"] = all(rep.success for rep in reports)
        row["simulated"] = float(np.median([rep.simulated_time for rep in reports]))
        row["wall"] = float(np.median([rep.wall_time for rep in reports]))
        row["real_time_factor"] = float(np.median([rep.real_time_factor for rep in reports]))
        row["phases"] = {spec.name: {"steps": int(np.sum(phase_of_row == k)),
                                     "median": float(np.median(cyc[phase_of_row == k])),
                                     "p99": float(np.percentile(cyc[phase_of_row == k], 99))}
                         for k, spec in enumerate(task.phases) if np.any(phase_of_row == k)}
        modes[mode] = row
        print(f"  cycle {mode:9s} median {row['median']:8.1f}  p90 {row['p90']:8.1f}  p99 {row['p99']:8.1f} µs  "
              f"p99/median {row['tail']:.2f}; physics median {row['physics_median']:.1f} µs; {rounds} runs, "
              f"median {row['real_time_factor']:.2f}x real time ({'success' if row['success'] else 'FAILED'})",
              flush=True)
    pk: dict[str, object] = {"solver": solver, **stats(pink_ts)}
    print(f"  Pink ({solver}) one-arm step median {pk['median']:.1f}  p99 {pk['p99']:.1f} µs", flush=True)
    parts = cycle_breakdown("qp")
    print("  cycle parts (QP mode, mean µs per step): "
          + ", ".join(f"{k} {v:.1f}" for k, v in parts["parts"].items()), flush=True)  # type: ignore[attr-defined]
    return {"modes": modes, "pink": pk, "parts": parts, "rounds": rounds,
            "date": datetime.datetime.now().isoformat(timespec="seconds")}


def cycle_section(cyc: dict[str, object] | None) -> list[str]:
    """The report's section on the main job's control cycle (from :func:`cycle_benchmark`)."""
    L = ["## Control cycle of the main job (beam insertion)\n"]
    if cyc is None:
        return [*L, "No cycle run recorded yet: run `python studies/speed/run.py --cycle`.\n"]
    pk: dict[str, float] = cyc["pink"]  # type: ignore[assignment]
    modes: dict[str, dict[str, float]] = cyc["modes"]  # type: ignore[assignment]
    L.append(
        f"From the run of {cyc['date']} ({cyc.get('rounds', 1)} interleaved rounds, each one run per mode and "
        "Pink's step; every step of every round pooled): every control step of the dual-arm beam insertion of "
        "`qprate demo` "
        "in the MuJoCo plant (`BeamCellLoop.step`, 250 Hz), timed without the physics: encoders, both F/T "
        "sensors, the sources the insertion runs (position with the scripted joystick, the vision source's "
        "twist, force with FMA on both arms) summed per arm, the load balancing, the safety layer "
        "(`SafeCellController` with its defaults: singularity filter, 250 mm/s speed cap), the cell controller "
        "of both arms, the MRF bookkeeping (divergence, re-estimation, twist mismatch), the commands and the "
        "loop's log row, each part's per-step math in the compiled kernel (`docs/architecture.md`, \"The "
        "compiled control cycle\"). Physics, wrist-camera rendering and marker detection are not in the cycle. "
        f"Pink's one-arm step (7 dof, {pk['solver']}) is timed in the same run. Target: median ≤ 100 µs, "
        "p99 ≤ 3 x median; `qprate demo --no-video` at ≥ 2 x real time (start-up excluded, rendering included).\n"
    )
    L.append("| mode | cycle median [µs] | p90 [µs] | p99 [µs] | p99 / median | cycle ÷ Pink one-arm median | "
             "physics median [µs] | steps | real-time factor | result |")
    L.append("|---|---|---|---|---|---|---|---|---|---|")
    for mode, r in modes.items():
        L.append(f"| {mode} | {r['median']:.1f} | {r['p90']:.1f} | {r['p99']:.1f} | {r['tail']:.2f} | "
                 f"{r['median'] / pk['median']:.2f} | {r['physics_median']:.1f} | {r['steps']} | "
                 f"{r['real_time_factor']:.2f} (median run: {r['simulated']:.2f} s in {r['wall']:.2f} s) | "
                 f"{'success' if r['success'] else 'FAILED'} |")
    L.append(f"| Pink one-arm step | {pk['median']:.1f} | {pk['p90']:.1f} | {pk['p99']:.1f} | "
             f"{pk['p99'] / pk['median']:.2f} | 1 | | | | |\n")
    qp = modes.get("qp")
    if qp is not None:
        ok_cycle = qp["median"] <= 100.0 and qp["tail"] <= 3.0
        ok_rtf = qp["real_time_factor"] >= 2.0
        L.append(f"QP mode (the demo's): cycle target {'met' if ok_cycle else '**not met**'} "
                 f"({qp['median']:.0f} µs median, p99/median {qp['tail']:.2f}); real-time target "
                 f"{'met' if ok_rtf else '**not met**'} ({qp['real_time_factor']:.2f} x real time).\n")
        phases: dict[str, dict[str, float]] = qp.get("phases", {})  # type: ignore[assignment]
        if phases:
            L.append("Per phase of the task (QP mode): "
                     + "; ".join(f"{name} {p['steps']} steps, median {p['median']:.1f} µs, p99 {p['p99']:.1f} µs"
                                 for name, p in phases.items()) + ".\n")
    L += breakdown_section(cyc.get("parts"))  # type: ignore[arg-type]
    return L


def write_report(ctx: dict[str, object], path: Path) -> None:
    results: dict[int, dict[str, dict[str, float]]] = ctx["results"]  # type: ignore[assignment]
    acc: dict[int, dict[str, float]] = ctx["accuracy"]  # type: ignore[assignment]
    L: list[str] = []
    L.append("# Per-step latency: the step users run, Pink, mink and the floor\n")
    L.append(
        "Generated by `python studies/speed/run.py` — do not edit by hand "
        f"(run of {ctx['date']}, {ctx['steps']} timed steps per method and size after "
        f"{ctx['warmup']} warm-up steps, in {ctx['rounds']} interleaved rounds; dt = {DT} s).\n"
    )
    L.append("## Setup\n")
    L.append(
        "* Task: each wrist tracks a smooth commanded twist (sinusoids, up to 0.12 m/s and "
        "0.4 rad/s per axis) from the ready pose; both arms' wrists in the dual cell, all four in the quad cell."
    )
    L.append(
        "* qprate QP: what a user writes, `RateController(arm, QPResolver())` with default settings (one arm), or "
        "`DistributedCellController(cell, QPResolver(), ...)` for the dual and quad cells (separate mode, each "
        "wrist its own twist; one compiled kernel with one block per arm): no objectives, `mu = 1e-2`, "
        "threshold 0.04, position and velocity bounds. Per step: `Arm.update_trusted` (Pinocchio's "
        "`computeJointJacobians` and `updateFramePlacements` on each arm's model), then one call of the compiled "
        "kernel (`qprate/_native`: the spatial Jacobian shifted to the wrist, task axes, Eq. 1, box, Cholesky "
        "conditioning proof or one-sided Jacobi SVD, assembly, the interior minimiser or DAQP, verification, "
        "integration), then the step's result."
    )
    L.append(
        "* qprate reference: `RateController(arm, ReferenceResolver())`, the paper's inverse, compiled (LU, "
        "pseudoinverse or damped SVD, velocity scaling); numpy pinv: the same kinematics, "
        "`numpy.linalg.pinv(J) @ X`, velocity scaling."
    )
    L.append(
        "* qprate QP (ProxQP backend): `QPResolver(\"proxqp_dense\")`, the same specification built in Python and "
        "solved by a named backend, verified (for studies and replay; for context)."
    )
    L.append(
        "* Pink / mink: `solve_ik` with one `FrameTask` per wrist (position and orientation cost 1), target = current "
        "wrist pose advanced by the commanded twist over dt, `ConfigurationLimit` (gain 1) and `VelocityLimit` "
        "with qprate's velocity limits; Pink on the URDF, mink on the MJCF of the same model. Each with its "
        "fastest solver among those within 1e-6 of an exact solve of its own QP (see below)."
    )
    L.append(
        "* Floor: `computeJointJacobians` + `getFrameJacobian` per wrist on the full Pinocchio model, plus one "
        f"raw call of the fastest exact solver (raw {ctx['floor_solver']}) on the matrices qprate built at that step."
    )
    L.append(
        f"* Accuracy: worst `|qdot - qdot_exact|_inf` [rad/s] against {EXACT} (exact active set) on each "
        "method's own QP, over all timed qprate steps and 60 steps for the peers.\n"
    )
    for dof in (7, 14):
        L.append(f"## {dof} dof ({CELLS[dof][0]})\n")
        L.append(
            "| method | median [µs] | p90 [µs] | p99 [µs] | p99/median | median ratio to qprate QP | accuracy [rad/s] |"
        )
        L.append("|---|---:|---:|---:|---:|---:|---:|")
        base = results[dof]["qprate QP"]["median"]
        for name, s in results[dof].items():
            a = acc[dof].get(name, float("nan"))
            a_txt = f"{a:.1e}" if np.isfinite(a) else "not measured"
            L.append(
                f"| {name} | {s['median']:.1f} | {s['p90']:.1f} | {s['p99']:.1f} | {s['p99'] / s['median']:.2f} | "
                f"{s['median'] / base:.2f} | {a_txt} |"
            )
        L.append("")
        L.append(f"Share of qprate QP steps with an active bound: {ctx['active'][dof]:.0%}.\n")  # type: ignore[index]
    tl = ctx.get("teleop")
    if tl:
        L.append("## 7 dof under fast teleoperation (`teleop_panda` workload)\n")
        L.append(
            "The commanded twists of the shipped `qprate/data/qpsets/teleop_panda.npz` (up to 0.8 m/s and 3 rad/s per "
            f"axis, same generator and seed), replayed through every method: {tl['active']:.0%} of the qprate QP "
            f"steps have an active bound (against {ctx['active'][7]:.0%} above); worst deviation of qprate QP "  # type: ignore[index]
            f"from an exact solve {tl['accuracy']:.1e} rad/s.\n"
        )
        L.append("| method | median [µs] | p90 [µs] | p99 [µs] | median ratio to qprate QP |")
        L.append("|---|---:|---:|---:|---:|")
        base_t = tl["results"]["qprate QP"]["median"]
        for name, st in tl["results"].items():
            ratio = st["median"] / base_t
            L.append(f"| {name} | {st['median']:.1f} | {st['p90']:.1f} | {st['p99']:.1f} | {ratio:.2f} |")
        L.append("")
    L.append("## Targets (ratios from this run)\n")
    L.append("| target | 7 dof | 14 dof | met |")
    L.append("|---|---:|---:|---|")
    targets = ctx["targets"]  # type: ignore[assignment]
    for row in targets:  # type: ignore[attr-defined]
        L.append(f"| {row[0]} | {row[1]} | {row[2]} | {row[3]} |")
    L.append("")
    L.append("## Scaling\n")
    L.append("| method | " + " | ".join(f"{d} dof" for d in sorted(results)) + " | growth exponent (7→28) |")
    L.append("|---|" + "---:|" * (len(results) + 1))
    for name in results[7]:
        if name not in results[28]:
            continue
        cells = [f"{results[d][name]['median']:.1f}" if name in results[d] else "-" for d in sorted(results)]
        L.append(f"| {name} | " + " | ".join(cells) + f" | {growth_exponent(results, name):.2f} |")
    L.append("")
    L.append(str(ctx["scaling_text"]) + "\n")
    L.append("![latency and scaling](speed.png)\n")
    L.append("## Solver choice for the peers and the floor\n")
    for label, table, chosen in ctx["solver_tables"]:  # type: ignore[attr-defined]
        L.append(
            f"* {label}: chosen **{chosen}**; "
            + "; ".join(f"{s}: median {v[0] * 1e6:.0f} µs, accuracy {v[1]:.1e}" for s, v in table.items())
        )
    L.append("")
    L.append("## Where the time goes (7 dof, cProfile of the qprate QP step, sorted by own time)\n")
    L.append(
        "cProfile adds per-call overhead, so absolute times are inflated; the distribution is what matters. "
        "`RateKernel.step` is the one compiled call (task axes, Eq. 1, box, conditioning, assembly, DAQP, "
        "verification, integration); Pinocchio's `computeJointJacobians` and `updateFramePlacements` are "
        "inside `Arm.update_trusted`; the rest is the Python around them.\n"
    )
    L.append("```\n" + str(ctx["profile"]) + "\n```\n")
    L.append("## Steady state\n")
    soak_path = HERE / "soak.json"
    if soak_path.is_file():
        sk = json.loads(soak_path.read_text())
        L.append(
            f"From `python studies/speed/run.py --soak` ({sk['date']}): {sk['steps']:,} steps of the 7-dof compiled QP "
            f"controller, RSS {sk['rss_start_kib']} → {sk['rss_end_kib']} KiB "
            f"({sk['rss_end_kib'] - sk['rss_start_kib']:+d} KiB); tracemalloc growth over a further 100,000 steps: "
            f"{sk['tracemalloc_growth_bytes_100k_steps']} bytes; solver objects reused: {sk['same_solver_objects']}; "
            f"mean step {sk['mean_step_us']:.1f} µs.\n"
        )
        L.append("RSS samples (steps, KiB): " + ", ".join(f"{s[0]:,}: {s[1]}" for s in sk["samples"]) + "\n")
    else:
        L.append("No soak run recorded yet: run `python studies/speed/run.py --soak`.\n")
    L.append(
        "Per step the compiled path allocates only the step's result (copies of the commanded angles and "
        "rates, and one bytes copy of the report buffer from which the `RateSolution` is built on request): "
        "the kernel reads Pinocchio's Jacobian and the wrist pose in place, its workspace (DAQP's included) is "
        "allocated once, and the Hessian, bounds, rates and report are buffers the engine owns. No Python "
        "loop runs over joints; the loops over joints are in C.\n"
    )
    cycle_path = HERE / "cycle.json"
    cyc = ctx.get("cycle") or (json.loads(cycle_path.read_text()) if cycle_path.is_file() else None)
    L += cycle_section(cyc)  # type: ignore[arg-type]
    L.append("## Environment\n")
    for k, v in ctx["env"].items():  # type: ignore[attr-defined]
        L.append(f"* {k}: {v}")
    L.append("")
    path.write_text("\n".join(L))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="timed steps per method and size")
    ap.add_argument("--rounds", type=int, default=10, help="interleaved rounds")
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--soak", action="store_true", help="run the memory soak only")
    ap.add_argument("--soak-steps", type=int, default=1_000_000)
    ap.add_argument("--cycle", action="store_true",
                    help="time the main job's control cycle only (beam insertion, both modes; Pink beside it)")
    ap.add_argument("--dofs", type=int, nargs="+", default=[6, 7, 14, 28], choices=[6, 7, 14, 28],
                    help="sizes to time (a quick look; the report needs all four)")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    if not kernel_available():
        raise SystemExit("qprate's compiled kernel is not built: reinstall with `pip install -e .`")
    if args.soak:
        res = soak(args.soak_steps)
        (HERE / "soak.json").write_text(json.dumps(res, indent=1))
        return
    if args.cycle:
        print("== control cycle of the main job", flush=True)
        (HERE / "cycle.json").write_text(json.dumps(cycle_benchmark(), indent=1))
        print(f"wrote {HERE / 'cycle.json'} (the report's cycle section reads it)")
        return
    env = environment()
    date = datetime.datetime.now().isoformat(timespec="seconds")
    total = args.warmup + args.steps + 10
    results: dict[int, dict[str, dict[str, float]]] = {}
    accuracy: dict[int, dict[str, float]] = {}
    active: dict[int, float] = {}
    solver_tables = []
    for dof in args.dofs:
        print(f"== {dof} dof", flush=True)
        rec = QprateStep(dof, record=True)
        for k in range(total):
            rec.step(k)
        floor_name, floor_table = fastest_raw(rec.problems)
        solver_tables.append((f"floor raw solver, {dof} dof", floor_table, floor_name))
        floor_fn = _raw_solvers()[floor_name]
        pink_name, pink_table = fastest_correct(
            lambda s, d=dof: PinkIK(d, s), ["daqp", "quadprog", "proxqp", "osqp"], 300
        )
        mink_name, mink_table = fastest_correct(
            lambda s, d=dof: MinkIK(d, s), ["daqp", "quadprog", "proxqp", "osqp"], 300
        )
        solver_tables.append((f"Pink, {dof} dof", pink_table, pink_name))
        solver_tables.append((f"mink, {dof} dof", mink_table, mink_name))
        methods = [
            Method("qprate QP", QprateStep(dof).step),
            Method("floor", Floor(dof, rec.problems, floor_fn).step),
            Method("qprate reference", QprateStep(dof, ReferenceResolver()).step),
            Method("numpy pinv", NumpyPinv(dof).step),
            Method(f"Pink ({pink_name})", PinkIK(dof, pink_name).step),
            Method(f"mink ({mink_name})", MinkIK(dof, mink_name).step),
        ]
        steps = args.steps
        if dof in (7, 14):
            methods.append(Method("qprate QP (ProxQP backend)", QprateStep(dof, QPResolver("proxqp_dense")).step))
        run_interleaved(methods, args.warmup, steps, args.rounds)
        res = {}
        for m in methods:
            key = m.name.split(" (")[0] if m.name.startswith(("Pink", "mink")) else m.name
            res[key] = stats(m.times)
            res[key]["solver"] = m.name  # type: ignore[assignment]
        results[dof] = {k: {kk: vv for kk, vv in v.items() if kk != "solver"} for k, v in res.items()}
        worst, frac = qprate_accuracy(rec.problems)
        active[dof] = frac
        accuracy[dof] = {
            "qprate QP": worst,
            "floor": floor_table[floor_name][1],
            "Pink": pink_table[pink_name][1],
            "mink": mink_table[mink_name][1],
        }
        for k, v in results[dof].items():
            print(f"  {k:22s} median {v['median']:8.1f}  p90 {v['p90']:8.1f}  p99 {v['p99']:8.1f} µs", flush=True)
    if sorted(args.dofs) != [6, 7, 14, 28]:
        return
    # reference accuracy: against the straightforward ReferenceResolver / exact pinv on the same task
    for dof in (7, 14):
        accuracy[dof]["qprate reference"] = reference_accuracy(dof)
        accuracy[dof]["qprate QP (ProxQP backend)"] = general_accuracy(dof)
    targets = []

    def fmt(x: float, op: str, lim: float) -> str:
        return f"{x:.2f} ({op} {lim})"

    rows = {}
    for dof in (7, 14):
        r = results[dof]
        peer = min(r["Pink"]["median"], r["mink"]["median"])
        rows[dof] = {
            "peer": peer / r["qprate QP"]["median"],
            "floor": r["qprate QP"]["median"] / r["floor"]["median"],
            "tail": r["qprate QP"]["p99"] / r["qprate QP"]["median"],
            "acc": accuracy[dof]["qprate QP"],
            "ref": r["numpy pinv"]["median"] / r["qprate reference"]["median"],
            "ref_peer": peer / r["qprate reference"]["median"],
            "ref_qp": r["qprate reference"]["median"] / r["qprate QP"]["median"],
        }

    def met(key: str, ok: Callable[[float], bool]) -> str:
        return "yes" if all(ok(rows[d][key]) for d in (7, 14)) else "**no**"

    targets.append(
        (
            "faster Pink/mink median ÷ `RateController(arm, QPResolver())` median",
            fmt(rows[7]["peer"], "≥", 20),
            fmt(rows[14]["peer"], "≥", 15),
            "yes" if rows[7]["peer"] >= 20 and rows[14]["peer"] >= 15 else "**no**",
        )
    )
    targets.append(
        (
            "faster Pink/mink median ÷ `RateController(arm, ReferenceResolver())` median",
            fmt(rows[7]["ref_peer"], "≥", 10),
            f"{rows[14]['ref_peer']:.2f}",
            "yes" if rows[7]["ref_peer"] >= 10 else "**no**",
        )
    )
    targets.append(
        (
            "reference median ÷ QP median",
            fmt(rows[7]["ref_qp"], "≤", 2),
            fmt(rows[14]["ref_qp"], "≤", 2),
            met("ref_qp", lambda v: v <= 2),
        )
    )
    targets.append(
        (
            "qprate QP median ÷ floor median",
            fmt(rows[7]["floor"], "≤", 1.3),
            fmt(rows[14]["floor"], "≤", 1.3),
            met("floor", lambda v: v <= 1.3),
        )
    )
    targets.append(
        (
            "qprate QP p99 ÷ median",
            fmt(rows[7]["tail"], "≤", 3),
            fmt(rows[14]["tail"], "≤", 3),
            met("tail", lambda v: v <= 3),
        )
    )
    targets.append(
        (
            "worst deviation from exact [rad/s]",
            f"{rows[7]['acc']:.1e} (≤ 1e-6)",
            f"{rows[14]['acc']:.1e} (≤ 1e-6)",
            met("acc", lambda v: v <= 1e-6),
        )
    )
    targets.append(
        (
            "numpy pinv median ÷ qprate reference median",
            fmt(rows[7]["ref"], ">", 1),
            fmt(rows[14]["ref"], ">", 1),
            met("ref", lambda v: v > 1),
        )
    )
    exps = {n: growth_exponent(results, n) for n in results[7] if n in results[28]}
    scaling_text = (
        "Growth of the median step time with the number of joints, as the exponent `a` of a power-law "
        "fit `t ~ n^a` over 7, 14 and 28 dof: "
        + ", ".join(f"{n} {a:.2f}" for n, a in exps.items())
        + f". qprate QP: {results[6]['qprate QP']['median']:.0f} / {results[7]['qprate QP']['median']:.0f} / "
        f"{results[14]['qprate QP']['median']:.0f} / {results[28]['qprate QP']['median']:.0f} µs at "
        "6 / 7 / 14 / 28 dof: one Pinocchio pass per arm, then the kernel works block by block "
        "(one 7 x 7 block per arm), so the step grows about linearly with the number of arms."
    )
    print("== 7 dof, teleop_panda workload", flush=True)
    teleop = teleop_workload(args.warmup, args.steps, args.rounds, pink_choice=solver_tables)
    print("profiling", flush=True)
    prof = profile_step(7)
    print("== control cycle of the main job", flush=True)
    cycle = cycle_benchmark()
    (HERE / "cycle.json").write_text(json.dumps(cycle, indent=1))
    ctx = {
        "results": results,
        "accuracy": accuracy,
        "active": active,
        "targets": targets,
        "env": env,
        "date": date,
        "steps": args.steps,
        "warmup": args.warmup,
        "rounds": args.rounds,
        "floor_solver": ", ".join(sorted({t[2] for t in solver_tables if t[0].startswith("floor")})),
        "solver_tables": solver_tables,
        "profile": prof,
        "scaling_text": scaling_text,
        "teleop": teleop,
        "cycle": cycle,
    }
    plot(results, HERE / "speed.png")
    write_report(ctx, HERE / "REPORT.md")
    (HERE / "results.json").write_text(
        json.dumps({"results": results, "accuracy": accuracy, "active": active, "env": env, "date": date}, indent=1)
    )
    for row in targets:
        print(" | ".join(row))
    print(f"wrote {HERE / 'REPORT.md'} and {HERE / 'speed.png'}")


def teleop_table(steps: int) -> np.ndarray:
    """The commanded twists of the shipped ``teleop_panda`` problem set (same generator and seed)."""
    sys.path.insert(0, str(ROOT / "studies" / "solvers"))
    from make_problem_sets import SEED, smooth_signal

    rng = np.random.default_rng(SEED)
    return smooth_signal(rng, steps, 6, np.array([0.8, 0.8, 0.8, 3.0, 3.0, 3.0]))


def teleop_workload(warmup: int, steps: int, rounds: int, pink_choice: list) -> dict[str, object]:
    """The 7-dof Panda under the fast ``teleop_panda`` teleoperation: most steps have an active bound.

    Every method is handed the same commanded twists (the table of :func:`teleop_table` replaces
    the smooth default for arm 0 while this runs); Pink and mink use the solvers chosen above.
    """
    total = warmup + steps + 10
    _TWISTS.clear()
    _TWISTS[0] = np.vstack([teleop_table(max(total, 20000))])
    try:
        rec = QprateStep(7, record=True)
        for k in range(total):
            rec.step(k)
        worst, frac = qprate_accuracy(rec.problems)
        chosen = {label.split(",")[0]: name for label, _, name in pink_choice if label.endswith(", 7 dof")}
        methods = [
            Method("qprate QP", QprateStep(7).step),
            Method("qprate reference", QprateStep(7, ReferenceResolver()).step),
            Method(f"Pink ({chosen['Pink']})", PinkIK(7, chosen["Pink"]).step),
            Method(f"mink ({chosen['mink']})", MinkIK(7, chosen["mink"]).step),
        ]
        run_interleaved(methods, warmup, steps, rounds)
    finally:
        _TWISTS.clear()
    res = {(m.name.split(" (")[0] if m.name.startswith(("Pink", "mink")) else m.name): stats(m.times) for m in methods}
    for k, v in res.items():
        print(f"  {k:22s} median {v['median']:8.1f}  p90 {v['p90']:8.1f}  p99 {v['p99']:8.1f} µs", flush=True)
    return {"results": res, "active": frac, "accuracy": worst}


def reference_accuracy(dof: int, steps: int = 300) -> float:
    """Worst deviation of the compiled reference step from the specification's reference rates, same tasks."""
    from qprate.qp import spec

    worst = 0.0
    for i, arm in enumerate(arms_of(dof)):
        ctl = RateController(arm, ReferenceResolver(), DT, ready(CELLS[dof][0]))
        for k in range(steps):
            arm.update(ctl.q_cmd)
            task = arm.task(twist(k, i))
            want = spec.velocity_scaled(spec.reference_rates(task.jacobian, task.target, None, 0.04)[0], arm.v_max)[0]
            got = ctl.step(twist(k, i)).qdot
            worst = max(worst, float(np.max(np.abs(got - want))))
    return worst


def general_accuracy(dof: int, steps: int = 300) -> float:
    """Worst deviation of the ProxQP backend from the exact solution of the same specification."""
    worst = 0.0
    for i, arm in enumerate(arms_of(dof)):
        res = QPResolver("proxqp_dense")
        ctl = RateController(arm, res, DT, ready(CELLS[dof][0]))
        for k in range(steps):
            q, qd = ctl.q_cmd, ctl.qdot
            arm.update(q)
            prob = res.build(arm, arm.task(twist(k, i)), q, DT, qd)[0]
            x = ctl.step(twist(k, i)).qdot
            worst = max(worst, float(np.max(np.abs(x - exact_solve(prob.P, prob.q, lb=prob.lb, ub=prob.ub)))))
    return worst


if __name__ == "__main__":
    main()
