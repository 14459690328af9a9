"""Where does the soak's resident set grow? RSS over steps of isolated pieces of the soak loop.

Each piece runs in a fresh process (so pieces do not share heap state): a warm-up, glibc's
``malloc_trim(0)``, then ``--steps`` steps with the resident set sampled every tenth of
them, then ``malloc_trim(0)`` and one more sample. The resident set is split into its
anonymous part (the heap: Python objects, numpy buffers, the extensions' allocations) and
its file-backed part (the mapped code and data of Python and the shared libraries, which
grows as code paths are first run and which the kernel may reclaim and fault in again):
a leak shows in the anonymous part. Anonymous growth that ``malloc_trim`` gives back is
memory freed but kept by the allocator (fragmentation, a raised mmap threshold), not a
leak; what survives it is held. With ``--arena-max 2`` the pieces also run under
``MALLOC_ARENA_MAX=2`` (fewer per-thread glibc arenas).

Pieces:

* ``rig``: the soak's control step (:class:`studies.robust.harness.SoakRig`: inputs,
  kinematics, junction, supervised step) with no timing buffers.
* ``rig_old_timing``: the same with the soak's former step-time bookkeeping (a lazily mapped
  ``np.zeros`` buffer of all step times written step by step, and ``np.percentile`` of the
  growing slice every interval).
* ``rig_new_timing``: the same with :class:`studies.robust.harness.StepTimes`.
* ``old_timing``: the former bookkeeping alone (no control), ``new_timing``: StepTimes alone.
* ``qp``: ``QPResolver.resolve`` alone (Panda, random configurations and twists, warm starts).
* ``qp_recreate``: the same with the ProxQP solver object dropped and re-created every step.
* ``junction``: the joystick, force and vision sources and the summing junction alone.
* ``vision``: the vision source alone (poses, losses, its contribution).
* ``supervisor``: ``SafeController.step`` over a controller whose rates are always zero (the safety
  layer's own work: singularity filter, speed cap, box).
* ``numpy``: the numpy temporaries of a step (SVD of a 6 x 7 matrix, products, concatenations).

Usage::

    python studies/robust/rss_probe.py [--steps 100000] [--pieces rig,qp,...] [--arena-max 2]
        [--out studies/robust/rss_probe_output.txt]
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # this checkout's qprate, not another install

PIECES = ("rig", "rig_old_timing", "rig_new_timing", "old_timing", "new_timing", "qp", "qp_recreate", "junction",
          "vision", "supervisor", "numpy")
INTERVAL_OF_SOAK = 50_000  #: the soak's progress interval (its percentiles are taken this often)


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _trim() -> bool:
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    libc.malloc_trim(0)
    return True


def _piece(name: str, steps: int) -> Callable[[int], None]:
    """The per-step function of a piece (called with the step index)."""
    import pinocchio as pin

    from qprate import QPResolver, load_arm
    from qprate.safety import SafeController
    from qprate.sources import ForceSource, JoystickSource, SummingJunction, VisionSource
    from studies.robust import harness as H

    if name.startswith("rig"):
        rig = H.SoakRig(0)

        if name == "rig":
            def step(k: int) -> None:
                rig.control(rig.inputs())
            return step
        if name == "rig_old_timing":
            old = _old_timing(steps)

            def step(k: int) -> None:
                t = rig.inputs()
                t0 = time.perf_counter()
                rig.control(t)
                old(k, time.perf_counter() - t0)
            return step
        times = H.StepTimes(steps)

        def step(k: int) -> None:
            t = rig.inputs()
            t0 = time.perf_counter()
            rig.control(t)
            times.add(time.perf_counter() - t0)
            if (k + 1) % INTERVAL_OF_SOAK == 0:
                times.percentile(99, k + 1 - INTERVAL_OF_SOAK)
                times.percentile(99)
        return step
    if name == "old_timing":
        old = _old_timing(steps)
        return lambda k: old(k, 1e-3)
    if name == "new_timing":
        times = H.StepTimes(steps)

        def step(k: int) -> None:
            times.add(1e-3)
            if (k + 1) % INTERVAL_OF_SOAK == 0:
                times.percentile(99, k + 1 - INTERVAL_OF_SOAK)
                times.percentile(99)
        return step
    rng = np.random.default_rng(0)
    arm = load_arm("panda")
    arm.set_mrf("tool_tip")
    q0 = H.Q0["panda"]
    if name in ("qp", "qp_recreate"):
        res = QPResolver()
        prev = np.zeros(arm.nv)

        def step(k: int) -> None:
            nonlocal prev
            q = q0 + rng.normal(0.0, 0.05, arm.nv)
            arm.update(q)
            if name == "qp_recreate":
                res.backend.reset()
            prev = res.resolve(arm, arm.task(rng.normal(0.0, 0.1, 6), "world"), q, H.DT, prev).qdot
        return step
    if name in ("junction", "vision"):
        clock = H._Clock()
        vision = VisionSource(0.5, lens="ft_sensor", clock=clock)
        vision.set_reference_pose(pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.3])))
        stick = JoystickSource(np.array([0.2, 0.2, 0.2, 0.8, 0.8, 0.8]), coords="world", timeout=0.05,
                               max_rate_change=5.0, clock=clock)
        force = ForceSource(np.array([0.002, 0.002, 0.002, 0.02, 0.02, 0.02]), sensor="ft_sensor", clock=clock)
        sources = [vision] if name == "vision" else [stick, force, vision]
        junction = SummingJunction(sources, coords="world", clock=clock)
        arm.update(q0)

        def step(k: int) -> None:
            clock.t += H.DT
            t = clock.t
            if name == "junction":
                stick.push(rng.uniform(-1, 1, 6), t)
                w = rng.normal(0.0, 2.0, 6)
                if rng.random() < 0.01:
                    w[int(rng.integers(6))] = np.nan
                force.set_wrench(w, t)
            if rng.random() < 0.05:
                pose = pin.SE3(pin.exp3(rng.normal(0, 0.05, 3)), np.array([0.0, 0.0, 0.3]) + rng.normal(0, 0.02, 3))
                vision.set_pose(None if rng.random() < 0.2 else pose, t)
            junction.step(arm, t)
        return step
    if name == "supervisor":
        from qprate.control import StepResult
        from qprate.limits import JointBounds
        from qprate.resolvers import Path, RateSolution

        class _Plan:
            """The zero rates of a step, with the step's position/velocity box."""

            def __init__(self, lb: np.ndarray, ub: np.ndarray) -> None:
                self.qdot, self.lb, self.ub = np.zeros(lb.size), lb, ub

        class _ZeroController:
            """A one-arm controller whose solve always gives zero rate: the safety layer's own cost."""

            def __init__(self) -> None:
                self.arm, self.dt = arm, H.DT
                self._q, self._qdot = q0.copy(), np.zeros(arm.nv)
                self._bounds = JointBounds.from_arm(arm)
                self._plan: _Plan | None = None

            @property
            def q_cmd(self) -> np.ndarray:
                return self._q.copy()

            @property
            def qdot(self) -> np.ndarray:
                return self._qdot.copy()

            def reset(self, q: np.ndarray, qdot0: np.ndarray | None = None) -> None:
                self._q, self._qdot = np.array(q, dtype=float), np.zeros(arm.nv)

            def update(self, q_measured: np.ndarray | None = None) -> None:
                arm.update(self._q if q_measured is None else q_measured)

            def solve(self, xdot_mrf: np.ndarray, coords: str = "crf") -> _Plan:
                lb, ub, _report = self._bounds.box(self._q, self.dt)
                self._plan = _Plan(lb.copy(), ub.copy())
                return self._plan

            def commit(self, qdot: np.ndarray | None = None) -> Any:
                assert self._plan is not None
                qd = self._plan.qdot if qdot is None else np.clip(qdot, self._plan.lb, self._plan.ub)
                self._q = arm.integrate(self._q, qd, self.dt)
                self._qdot = qd.copy()
                sol = RateSolution(qdot=qd.copy(), path=Path.QP, sigma_min=1.0, singular=False, scaling=1.0,
                                   active_lower=np.zeros(arm.nv, bool), active_upper=np.zeros(arm.nv, bool))
                return StepResult(self._q.copy(), qd.copy(), solution=sol)

            def step(self, xdot_mrf: np.ndarray, coords: str = "crf", q_measured: np.ndarray | None = None) -> Any:
                self.update(q_measured)
                self.solve(xdot_mrf, coords)
                return self.commit()

        safe = SafeController(_ZeroController())

        def step(k: int) -> None:
            safe.step(rng.normal(0.0, 0.1, 6), "world", q0 + rng.normal(0.0, 1e-5, arm.nv), t=k * H.DT)
        return step
    if name == "numpy":
        def step(k: int) -> None:
            a = rng.normal(size=(6, 7))
            u, s, vt = np.linalg.svd(a, full_matrices=False)
            x = np.concatenate([a @ vt[0], s, u[:, -1]])
            np.clip(x, -1.0, 1.0, out=x)
            np.linalg.norm(a.T @ a @ x[:7])
        return step
    raise SystemExit(f"unknown piece {name!r}; known: {', '.join(PIECES)}")


def _old_timing(steps: int) -> Callable[[int, float], None]:
    """The soak's former bookkeeping: lazily mapped buffer, ``np.percentile`` of growing slices."""
    window = np.zeros(INTERVAL_OF_SOAK)
    all_times = np.zeros(steps, dtype=np.float32)

    def record(k: int, seconds: float) -> None:
        window[k % INTERVAL_OF_SOAK] = all_times[k] = seconds
        if (k + 1) % INTERVAL_OF_SOAK == 0:
            np.percentile(window, 99)
            np.percentile(all_times[: k + 1], 99)
    return record


def _sample() -> tuple[float, float, float]:
    from studies.robust.harness import rss_parts_mb

    return (_rss_mb(), *rss_parts_mb())


def run_piece(name: str, steps: int, warmup: int) -> dict:
    """Run one piece in this process; ``(RSS, anonymous, file-backed)`` samples [MB]."""
    step = _piece(name, steps + warmup)
    for k in range(warmup):
        step(k)
    _trim()  # the baseline without memory the allocator kept from the set-up
    samples = [_sample()]
    t0 = time.perf_counter()
    tenth = max(steps // 10, 1)
    for k in range(warmup, warmup + steps):
        step(k)
        if (k - warmup + 1) % tenth == 0:
            samples.append(_sample())
    seconds = time.perf_counter() - t0
    trimmed = _sample() if _trim() else (float("nan"),) * 3
    return {"piece": name, "steps": steps, "seconds": seconds, "samples": samples, "after_trim": trimmed}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--warmup", type=int, default=10_000)
    parser.add_argument("--pieces", default=",".join(PIECES))
    parser.add_argument("--arena-max", type=int, default=0, help="also run every piece with MALLOC_ARENA_MAX=N")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # child mode: run one piece, print JSON
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("rss_probe_output.txt"))
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(run_piece(args.one, args.steps, args.warmup)), flush=True)
        return 0
    envs = [("default", {})]
    if args.arena_max:
        envs.append((f"MALLOC_ARENA_MAX={args.arena_max}", {"MALLOC_ARENA_MAX": str(args.arena_max)}))
    lines = [f"rss_probe: {args.steps} steps per piece after {args.warmup} warm-up steps, started "
             f"{time.strftime('%Y-%m-%d %H:%M:%S')}",
             "growth per 10^5 steps [MB]: RSS, its anonymous part (heap) and its file-backed part (mapped code "
             "and data); 'heap kept' = anonymous growth still there after malloc_trim(0) at the end",
             f"{'piece':<16} {'allocator':<18} {'us/step':>8} {'RSS start':>9} {'RSS end':>8} {'RSS':>7} "
             f"{'anon':>7} {'file':>7} {'heap kept':>9}"]
    print("\n".join(lines), flush=True)
    for name in args.pieces.split(","):
        for label, extra in envs:
            out = subprocess.run([sys.executable, __file__, "--one", name, "--steps", str(args.steps),
                                  "--warmup", str(args.warmup)], env={**os.environ, **extra},
                                 capture_output=True, text=True, check=False)
            if out.returncode != 0:
                line = f"{name:<16} {label:<18} failed: {out.stderr.strip().splitlines()[-1:]}"
            else:
                r = json.loads(out.stdout.strip().splitlines()[-1])
                first, last, trim = r["samples"][0], r["samples"][-1], r["after_trim"]
                per = 1e5 / r["steps"]
                line = (f"{name:<16} {label:<18} {r['seconds'] / r['steps'] * 1e6:8.1f} {first[0]:9.2f} "
                        f"{last[0]:8.2f} {(last[0] - first[0]) * per:+7.3f} {(last[1] - first[1]) * per:+7.3f} "
                        f"{(last[2] - first[2]) * per:+7.3f} {(trim[1] - first[1]) * per:+9.3f}")
            print(line, flush=True)
            lines.append(line)
    args.out.write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
