"""Points 2 and 3: commanded angles started outside the limits, and a QP backend that misbehaves.

:func:`recovery` integrates from angles past a limit; :class:`FlakyBackend` fails on chosen
calls (error, garbage, bound violation, NaN, iteration cap, infeasible problem) and
:func:`solver_trouble` runs a supervised Panda through it.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from qprate import RateController, load_arm
from qprate.resolvers import QPResolver
from qprate.safety import SafeController

from .common import DT, LIMIT_TOL, Q0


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
    from qprate.resolvers import Path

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
        from qprate.solvers import ProxQPDense, QpsolversBackend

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
        from qprate.solvers import QPProblem, Solution, SolverStatus, verify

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
    from qprate.resolvers import Path
    from qprate.solvers import ProxQPDense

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
