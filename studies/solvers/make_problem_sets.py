"""Generate the shipped QP problem sets in ``qprate/data/qpsets/`` (deterministic, seeded).

Runs qprate's :class:`~qprate.resolvers.QPResolver` kinematically (no MuJoCo): a
:class:`~qprate.RateController` steps each arm while a recording resolver captures the QP
that :meth:`QPResolver.build` produces each step. Each problem is stored with its
reference solution ``x_ref`` (quadprog, cross-checked against daqp at primal tolerance
1e-12), the number of box bounds active there, and ``sigma_min``/``damping``.

Sets:

* ``teleop_panda.npz``: a 7-dof Panda teleoperated by a smooth random MRF twist, fast
  enough that joints run onto their velocity and position limits (most steps have
  active bounds).
* ``singular_puma.npz``: a PUMA 560 tracking the MRF path of a joint sweep that crosses
  the wrist singularity (``q5 = 0``) and the elbow singularity (arm stretched).
* ``dual_panda_chain.npz``: two Panda arms of ``dual_panda`` rigidly holding one payload;
  one stacked 14-variable QP per step (each arm's task term for the same MRF twist, the
  6 closed-chain equalities ``J_left(MRF) qdot_left - J_right(MRF) qdot_right = 0`` and
  both arms' boxes).

Usage::

    python studies/solvers/make_problem_sets.py [--out qprate/data/qpsets] [--steps N]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pinocchio as pin
import qpsolvers

import qprate
from qprate import Arm, QPResolver, RateController
from qprate.arm import TwistTask
from qprate.solvers import QPProblem
from qprate.solvers.problemset import ProblemSetWriter

ROOT = Path(__file__).resolve().parents[2]
#: Where the shipped sets live: the package data of this checkout.
DEFAULT_OUT = ROOT / "qprate" / "data" / "qpsets"
DT = 0.01  # control period [s]
SEED = 20240611
PANDA_READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
ACTIVE_TOL = 1e-9


def reference_solution(problem: QPProblem) -> np.ndarray:
    """Exact solution: quadprog, which must agree with daqp (primal_tol 1e-12) to 1e-9."""
    args = problem.as_dict()
    x = qpsolvers.solve_qp(**args, solver="quadprog")
    y = qpsolvers.solve_qp(**args, solver="daqp", primal_tol=1e-12)
    if x is None or y is None or np.max(np.abs(x - y)) > 1e-9:
        raise RuntimeError(f"reference solvers disagree or fail on {problem.metadata}")
    return np.asarray(x, dtype=float)


def active_bounds(problem: QPProblem, x: np.ndarray) -> int:
    """Number of box bounds active at ``x`` (within 1e-9 relative)."""
    assert problem.lb is not None and problem.ub is not None
    tol = ACTIVE_TOL * np.maximum(1.0, np.abs(x))
    return int(np.sum((x <= problem.lb + tol) | (x >= problem.ub - tol)))


class RecordingResolver(QPResolver):
    """A :class:`QPResolver` that keeps every QP its :meth:`build` produces."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.records: list[tuple[QPProblem, float, float]] = []

    def build(self, arm: Arm, task: TwistTask, q: np.ndarray, dt: float,
              qdot_prev: np.ndarray | None = None) -> tuple:
        """Build as the parent does and record ``(problem, sigma_min, damping)``."""
        out = super().build(arm, task, q, dt, qdot_prev)
        self.records.append((out[0], float(out[2]), float(out[3])))
        return out


def smooth_signal(rng: np.random.Generator, steps: int, dim: int, amplitude: np.ndarray,
                  n_modes: int = 4, max_freq: float = 0.6) -> np.ndarray:
    """``(steps, dim)`` sum of random low-frequency sinusoids, scaled per column."""
    t = np.arange(steps) * DT
    out = np.zeros((steps, dim))
    for k in range(dim):
        freqs = rng.uniform(0.05, max_freq, n_modes)
        phases = rng.uniform(0, 2 * np.pi, n_modes)
        amps = rng.normal(size=n_modes)
        out[:, k] = np.sin(2 * np.pi * freqs[None, :] * t[:, None] + phases[None, :]) @ amps
    out /= np.max(np.abs(out), axis=0, keepdims=True)
    return out * amplitude


def record(writer: ProblemSetWriter, problem: QPProblem, scenario: str, step: int, robot: str,
           sigma_min: float, damping: float) -> np.ndarray:
    """Solve for the reference, append to ``writer`` and return the reference solution."""
    x = reference_solution(problem)
    meta = {"scenario": scenario, "step": step, "robot": robot, "dof": problem.n,
            "active_bounds": active_bounds(problem, x), "dt": DT, "sigma_min": sigma_min,
            "damping": damping, "x_ref": x}
    writer.append(QPProblem(problem.P, problem.q, problem.G, problem.h, problem.A, problem.b,
                            problem.lb, problem.ub), meta)
    return x


def teleop_panda(out: Path, steps: int) -> Path:
    """Single Panda under a fast smooth random twist (bounds active on most steps)."""
    rng = np.random.default_rng(SEED)
    arm = qprate.load_arm("panda")
    resolver = RecordingResolver("qpsolvers:quadprog")
    ctrl = RateController(arm, resolver, DT, PANDA_READY)
    # fast enough (up to 0.8 m/s, 3 rad/s per axis) to run joints onto their rate and position limits
    twist = smooth_signal(rng, steps, 6, np.array([0.8, 0.8, 0.8, 3.0, 3.0, 3.0]))
    writer = ProblemSetWriter(out / "teleop_panda.npz", {"generator": "studies/solvers/make_problem_sets.py",
                                                          "seed": SEED, "dt": DT, "steps": steps})
    for k in range(steps):
        ctrl.step(twist[k], coords="world")
        problem, sigma_min, damping = resolver.records[-1]
        record(writer, problem, "teleop_panda", k, arm.name, sigma_min, damping)
    return writer.save()


def _pose_error_twist(current: pin.SE3, target: pin.SE3, gain: float, limit: np.ndarray) -> np.ndarray:
    """World-axis MRF twist ``gain * (p_d - p, R log3(R^T R_d))``, clipped per axis."""
    v = gain * (target.translation - current.translation)
    w = gain * (current.rotation @ pin.log3(current.rotation.T @ target.rotation))
    return np.clip(np.concatenate([v, w]), -limit, limit)


def singular_puma(out: Path, steps: int) -> Path:
    """PUMA 560 tracking a joint sweep through the wrist and the elbow singularities."""
    rng = np.random.default_rng(SEED + 1)
    arm = qprate.load_arm("puma560")
    desired = qprate.load_arm("puma560")
    resolver = RecordingResolver("qpsolvers:quadprog")
    # elbow singular angle: where sigma_min is smallest along a q3 sweep
    q = np.array([0.0, -0.8, 0.6, 0.0, 0.6, 0.0])
    grid = np.linspace(arm.q_min[2] + 0.05, arm.q_max[2] - 0.05, 400)
    smin = []
    for q3 in grid:
        q[2] = q3
        desired.update(q)
        smin.append(np.linalg.svd(desired.jacobian("world"), compute_uv=False)[-1])
    q3_sing = float(grid[int(np.argmin(smin))])
    t = np.linspace(0.0, 1.0, steps)
    q_d = np.zeros((steps, 6))
    q_d[:, 0] = 0.4 * np.sin(2 * np.pi * t)
    q_d[:, 1] = -0.8 + 0.2 * np.sin(4 * np.pi * t)
    q_d[:, 2] = q3_sing + 0.5 * np.cos(3 * np.pi * t)          # crosses the elbow singularity
    q_d[:, 3] = 0.5 * np.sin(2 * np.pi * t + rng.uniform(0, 1))
    q_d[:, 4] = 0.6 * np.cos(5 * np.pi * t)                     # crosses q5 = 0 (wrist)
    q_d[:, 5] = 0.5 * np.sin(2 * np.pi * t)
    ctrl = RateController(arm, resolver, DT, q_d[0])
    writer = ProblemSetWriter(out / "singular_puma.npz", {"generator": "studies/solvers/make_problem_sets.py",
                                                           "seed": SEED + 1, "dt": DT, "steps": steps,
                                                           "elbow_singular_q3": q3_sing})
    limit = np.array([1.0, 1.0, 1.0, 3.0, 3.0, 3.0])
    for k in range(steps):
        desired.update(q_d[min(k + 1, steps - 1)])
        arm.update(ctrl.q_cmd)
        ctrl.step(_pose_error_twist(arm.world_T_mrf, desired.world_T_mrf, 1.0 / (3 * DT), limit),
                  coords="world")
        problem, sigma_min, damping = resolver.records[-1]
        record(writer, problem, "singular_puma", k, arm.name, sigma_min, damping)
    return writer.save()


def mrf_jacobian(arm: Arm) -> np.ndarray:
    """``(6, nv)`` world-axis Jacobian of the MRF origin: ``v_M = v_W + w x r``."""
    jac = arm.jacobian("world")
    r = arm.world_T_wrist.rotation @ arm.wrist_T_mrf.translation
    shift = np.eye(6)
    shift[:3, 3:] = -pin.skew(r)
    return shift @ jac


def stacked_chain_qp(arms: tuple[Arm, Arm], resolvers: tuple[QPResolver, QPResolver],
                     qs: tuple[np.ndarray, np.ndarray], xdot: np.ndarray) -> tuple[QPProblem, float, float]:
    """The dual-arm closed-chain QP over ``(qdot_left, qdot_right)``, 14 variables.

    Each arm contributes its :meth:`QPResolver.build` cost and box for the same MRF
    twist (through its own ``Wrist_T_MRF``); the 6 equalities keep the two MRF twists
    equal: ``J_left(MRF) qdot_left - J_right(MRF) qdot_right = 0``.
    """
    parts, smins, damps = [], [], []
    for arm, res, q in zip(arms, resolvers, qs, strict=True):
        arm.update(q)
        problem, _, smin, damp = res.build(arm, arm.task(xdot, "world"), q, DT)
        parts.append(problem)
        smins.append(smin)
        damps.append(damp)
    n0, n1 = parts[0].n, parts[1].n
    P = np.zeros((n0 + n1, n0 + n1))
    P[:n0, :n0], P[n0:, n0:] = parts[0].P, parts[1].P
    A = np.hstack([mrf_jacobian(arms[0]), -mrf_jacobian(arms[1])])
    problem = QPProblem(P, np.concatenate([parts[0].q, parts[1].q]), A=A, b=np.zeros(6),
                        lb=np.concatenate([parts[0].lb, parts[1].lb]),
                        ub=np.concatenate([parts[0].ub, parts[1].ub]))
    return problem, float(min(smins)), float(max(damps))


def dual_panda_chain(out: Path, steps: int) -> Path:
    """Two Panda arms holding one payload under a smooth random twist."""
    rng = np.random.default_rng(SEED + 2)
    arms = (qprate.load_arm("dual_panda", "left_"), qprate.load_arm("dual_panda", "right_"))
    resolvers = (QPResolver("qpsolvers:quadprog"), QPResolver("qpsolvers:quadprog"))
    qs = [PANDA_READY.copy(), PANDA_READY.copy()]
    for arm, q in zip(arms, qs, strict=True):
        arm.update(q)
    mid = 0.5 * (arms[0].world_T_wrist.translation + arms[1].world_T_wrist.translation)
    world_T_payload = pin.SE3(arms[0].world_T_wrist.rotation, mid)
    for arm in arms:  # the payload frame is rigid with both wrists
        arm.set_mrf(arm.world_T_wrist.actInv(world_T_payload))
    twist = smooth_signal(rng, steps, 6, np.array([0.35, 0.35, 0.35, 0.8, 0.8, 0.8]))
    writer = ProblemSetWriter(out / "dual_panda_chain.npz", {"generator": "studies/solvers/make_problem_sets.py",
                                                              "seed": SEED + 2, "dt": DT, "steps": steps})
    for k in range(steps):
        problem, smin, damp = stacked_chain_qp(arms, resolvers, (qs[0], qs[1]), twist[k])
        x = record(writer, problem, "dual_panda_chain", k, "dual_panda", smin, damp)
        qs = [arms[0].integrate(qs[0], x[:7], DT), arms[1].integrate(qs[1], x[7:], DT)]
    return writer.save()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help="output folder (default: qprate/data/qpsets of this checkout)")
    parser.add_argument("--steps", type=int, default=300, help="problems per set")
    args = parser.parse_args(argv)
    for make in (teleop_panda, singular_puma, dual_panda_chain):
        path = make(args.out, args.steps)
        probs = np.load(path)
        count = int(probs["count"])
        print(f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}: {count} problems, "
              f"{path.stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
