"""The safety layer's shortcuts give the answers of the full computations they skip.

* :meth:`SingularityMonitor.proves_normal` (one Cholesky factorisation) never claims NORMAL
  for a Jacobian whose SVD says otherwise, and a deferred status reports the SVD's values;
* :meth:`SpeedCap.chord_bound` is an upper bound of the chord speed it stands for;
* :meth:`SafeCellController.update` + :meth:`SafeCellController.step_updated` is
  :meth:`SafeCellController.step`, record for record.

See ``docs/architecture.md`` (safety).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from qprate.errors import PhaseError
from qprate.multiarm import DistributedCellController
from qprate.safety import SafeCellController, SingularityLevel, SingularityMonitor, SingularityStatus, SpeedCap
from studies.robust import harness as H


def _with_sigma_min(rng: np.random.Generator, smin: float) -> np.ndarray:
    u, _, vt = np.linalg.svd(rng.normal(size=(6, 7)), full_matrices=False)
    sv = np.sort(rng.uniform(0.3, 1.5, size=6))[::-1]
    sv[-1] = smin
    return (u * sv) @ vt


@pytest.mark.parametrize("measure", ["sigma_min", "condition"])
def test_proves_normal_agrees_with_the_svd(measure: str) -> None:
    mon = SingularityMonitor(0.06, 0.02) if measure == "sigma_min" else SingularityMonitor(20.0, 60.0,
                                                                                            measure="condition")
    rng = np.random.default_rng(4)
    for smin in np.concatenate([np.linspace(0.0, 0.2, 41), [0.06 * (1 + 1e-9), 0.06 * (1 + 2e-6)]]):
        jac = _with_sigma_min(rng, float(smin))
        sv = np.linalg.svd(jac, compute_uv=False)
        if mon.proves_normal(jac):
            assert mon.level_of(mon.health_of(sv)) is SingularityLevel.NORMAL, smin
    jac = _with_sigma_min(rng, 0.5)
    assert SingularityMonitor(0.06, 0.02).proves_normal(jac)
    out, st = SingularityMonitor(0.06, 0.02).filter(None, jac, np.ones(6))  # type: ignore[arg-type]
    sv = np.linalg.svd(jac, compute_uv=False)
    assert np.array_equal(out, np.ones(6)) and st.level is SingularityLevel.NORMAL and not st.reducing
    assert st.sigma_min == pytest.approx(sv[-1], rel=1e-12)
    assert st.condition == pytest.approx(sv[0] / sv[-1], rel=1e-12)
    assert st == SingularityStatus(SingularityLevel.NORMAL, st.sigma_min, st.condition, st.health, 1.0, False, 0.0)
    with pytest.raises(AttributeError):
        st.level = SingularityLevel.HALT  # type: ignore[misc]


def test_chord_bound_bounds_the_chord() -> None:
    arm = H.dual_cell().arms[0]
    cap = SpeedCap()
    rng = np.random.default_rng(7)
    for _ in range(50):
        qu = H.Q0["panda"] + rng.normal(scale=0.2, size=7)
        arm.update(qu)
        q = qu + rng.normal(scale=0.02, size=7)
        qdot = rng.normal(scale=1.0, size=7)
        top = float(np.max(cap.speeds(arm, qdot)))
        assert cap.chord_speed(arm, q, qdot, 0.004) <= cap.chord_bound(arm, q, qdot, 0.004, top) + 1e-12


def _pair() -> tuple[SafeCellController, SafeCellController]:
    out = []
    for _ in range(2):
        cell = H.dual_cell()
        q0 = [H.Q0["panda"].copy(), H.Q0["panda"].copy()]
        cell.update(q0)
        cell.grasp(cell.arms[0].world_T_wrist * pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.1])))
        out.append(SafeCellController(DistributedCellController(cell, "qp", H.DT, q0), clock=lambda: 0.0))
    return out[0], out[1]


def test_update_then_step_updated_is_step() -> None:
    a, b = _pair()
    rng = np.random.default_rng(2)
    q = a.controller.q_cmd
    for k in range(40):
        x = np.zeros((2, 6)) if k % 10 == 9 else rng.normal(scale=[0.2, 0.2, 0.2, 0.5, 0.5, 0.5], size=(2, 6))
        ra = a.step(x, "crf", q, t=k * H.DT)
        b.update(q)
        rb = b.step_updated(x, "crf", t=k * H.DT)
        for qa, qb in zip(ra.result.q_cmd, rb.result.q_cmd, strict=True):
            assert np.array_equal(qa, qb)
        assert ra.speed_scales == rb.speed_scales and ra.states == rb.states
        for sa, sb in zip(ra.result.solutions, rb.result.solutions, strict=True):
            assert sa.task_error == sb.task_error and sa.scaling == sb.scaling
        q = [qi + 1e-4 * rng.normal(size=7) for qi in ra.result.q_cmd]
    with pytest.raises(PhaseError):
        b.step_updated(np.zeros((2, 6)), "crf", t=1.0)
