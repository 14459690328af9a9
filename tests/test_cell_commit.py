"""The compiled commit of a two-arm cell (``cell_commit2`` in qprate/_native/motion.c) against the Python one.

The oracle is the same controller on a :class:`Cell` subclass, which takes the Python path
(``CompiledEngine.commit_batch`` and ``finish_step``: ``Cell.divergence`` and the arms'
``mrf_twist_values``). Configurations, rates and the solutions' reports come from the same kernel
and are compared exactly; the divergence and the twist mismatch (NumPy's products on one side) to
1e-12; the result's types, its lifetime and the re-estimation exactly. Plus bad arguments.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import qprate
from qprate._native import _kernel as K
from qprate.multiarm import Cell, CellStepResult, DistributedCellController
from qprate.multiarm.cell import Divergence
from qprate.multiarm.result import StepSolutions
from qprate.qp.step import StepBatch

DT = 2e-3
Q_LEFT = np.array([-0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8])
Q_RIGHT = np.array([0.5, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8])


class PlainCell(Cell):
    """A subclass: the controllers take the Python path for it."""


def cell_of(cls: type[Cell], offset: float) -> Cell:
    left = qprate.load_arm("dual_panda", "left_")
    right = qprate.load_arm("dual_panda", "right_")
    cell = cls([left, right], position_tolerance=1e-3, angle_tolerance=1e-2)
    cell.update([Q_LEFT, Q_RIGHT])
    mid = 0.5 * (left.world_T_wrist.translation + right.world_T_wrist.translation)
    cell.grasp(pin.SE3(np.eye(3), mid))
    if offset:  # a calibration error: the MRF seen through the right arm is off by `offset` [m]
        right.set_mrf(right.wrist_T_mrf * pin.SE3(np.eye(3), np.array([0.0, offset, 0.0])))
    return cell


def assert_same_result(got: CellStepResult, want: CellStepResult) -> None:
    assert type(got) is CellStepResult and type(got.solutions) is StepSolutions
    assert type(got.q_cmd) is tuple and type(got.qdot) is tuple
    for g, w in zip(got.q_cmd + got.qdot, want.q_cmd + want.qdot, strict=True):
        np.testing.assert_array_equal(g, w)
    assert got.method == want.method and got.failure == want.failure and got.reestimated == want.reestimated
    assert type(got.divergence) is Divergence
    np.testing.assert_allclose([got.divergence.position, got.divergence.angle],
                               [want.divergence.position, want.divergence.angle], rtol=1e-12, atol=1e-15)
    assert abs(got.twist_mismatch - want.twist_mismatch) <= 1e-12 * max(1.0, abs(want.twist_mismatch))
    assert len(got.solutions) == len(want.solutions) == 2
    for g, w in zip(got.solutions, want.solutions, strict=True):
        np.testing.assert_array_equal(g.qdot, w.qdot)
        assert (g.path, g.sigma_min, g.singular, g.damping, g.scaling, g.task_error) == \
            (w.path, w.sigma_min, w.singular, w.damping, w.scaling, w.task_error)
        np.testing.assert_array_equal(g.active_lower, w.active_lower)
        np.testing.assert_array_equal(g.active_upper, w.active_upper)


@pytest.mark.parametrize(("offset", "auto"), [(0.0, False), (0.004, True), (0.004, False)])
def test_commit_equals_the_python_commit(offset: float, auto: bool) -> None:
    rng = np.random.default_rng(41)
    cells = cell_of(Cell, offset), cell_of(PlainCell, offset)
    ctls = [DistributedCellController(c, "qp", DT, [Q_LEFT, Q_RIGHT], auto_reestimate=auto) for c in cells]
    kept = []
    for k in range(60):
        x = rng.standard_normal(6) * np.array([0.05, 0.05, 0.05, 0.2, 0.2, 0.2])
        if k % 20 == 7:
            x *= 40.0  # rates at the box: active bounds, scaling
        res = []
        for ctl in ctls:
            ctl.update_trusted(ctl.q_cmd)
            ctl.solve(x, "crf")
            res.append(ctl.commit())
        assert_same_result(*res)
        kept.append((res[0], [a.copy() for a in res[0].q_cmd + res[0].qdot], res[0].divergence,
                     res[0].twist_mismatch, res[0].solutions[0].qdot.copy()))
    assert len(cells[0].events) == len(cells[1].events)
    assert (len(cells[0].events) > 0) == auto  # the calibration error (and the clipped steps) trigger it
    for r, arrays, div, mis, sol in kept:  # a result never changes after the next step
        for a, b in zip(r.q_cmd + r.qdot, arrays, strict=True):
            np.testing.assert_array_equal(a, b)
        assert r.divergence is div and r.twist_mismatch == mis
        np.testing.assert_array_equal(r.solutions[0].qdot, sol)


def test_commit_without_solve_raises_and_separate_mode_takes_the_python_path() -> None:
    cell = cell_of(Cell, 0.0)
    ctl = DistributedCellController(cell, "qp", DT, [Q_LEFT, Q_RIGHT])
    ctl.update_trusted(ctl.q_cmd)
    with pytest.raises(qprate.errors.PhaseError):
        ctl.commit()
    cell.release()
    ctl.update_trusted(ctl.q_cmd)
    ctl.solve(np.zeros((2, 6)), "crf")
    res = ctl.commit()
    assert res.divergence is None and np.isnan(res.twist_mismatch)


def test_cell_commit2_bad_arguments() -> None:
    cell = cell_of(Cell, 0.0)
    ctl = DistributedCellController(cell, "qp", DT, [Q_LEFT, Q_RIGHT])
    a, b = cell.arms
    q, qd = np.zeros(14), np.zeros(14)
    types = (StepBatch, StepSolutions, CellStepResult, Divergence)
    args = [None, q, DT, qd, np.zeros(8, dtype=np.uint8), 7, (2, 14, 8, 8), 0.04, 0.0, None, None, 0,
            a.update_values, b.update_values, *types, "distributed", "", 1e-3, 1e-2]
    with pytest.raises(TypeError, match="22 arguments"):
        K.cell_commit2(*args[:21])
    with pytest.raises(TypeError, match="q must be"):
        K.cell_commit2(args[0], q.astype(np.float32), *args[2:])
    with pytest.raises(TypeError, match="qdot must be"):
        K.cell_commit2(*args[:3], np.zeros(13), *args[4:])
    with pytest.raises(ValueError, match="n0"):
        K.cell_commit2(*args[:5], 14, *args[6:])
    with pytest.raises(TypeError, match="values"):
        K.cell_commit2(*args[:12], (a.world_jacobian,), *args[13:])
    with pytest.raises(TypeError, match="world_jacobian"):
        K.cell_commit2(*args[:12], (np.zeros((6, 6)), *a.update_values[1:]), *args[13:])
    with pytest.raises(TypeError, match="types"):
        K.cell_commit2(*args[:14], 1, *args[15:])
    with pytest.raises(TypeError, match="method"):
        K.cell_commit2(*args[:18], 3, "", 1e-3, 1e-2)
    with pytest.raises(TypeError, match="dt"):
        K.cell_commit2(args[0], q, "x", *args[3:])
    assert ctl.q_cmd[0].tolist() == Q_LEFT.tolist()  # nothing changed


def test_q_cmd_views_are_read_only_views_of_the_commanded_configuration() -> None:
    cell = cell_of(Cell, 0.0)
    ctl = DistributedCellController(cell, "qp", DT, [Q_LEFT, Q_RIGHT])
    views = ctl.q_cmd_views
    assert ctl.q_cmd_views is views and len(views) == 2
    for v, q in zip(views, ctl.q_cmd, strict=True):
        assert not v.flags.writeable
        np.testing.assert_array_equal(v, q)
        with pytest.raises(ValueError):
            v[0] = 1.0
    for _ in range(3):
        ctl.update_trusted(ctl.q_cmd_views)
        ctl.solve(np.full(6, 0.02), "crf")
        res = ctl.commit()
        for v, q in zip(views, res.q_cmd, strict=True):  # the same values as the result's copies
            np.testing.assert_array_equal(v, q)
    ctl.reset([Q_LEFT, Q_RIGHT])
    np.testing.assert_array_equal(views[1], Q_RIGHT)
