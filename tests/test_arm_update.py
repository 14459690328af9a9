"""The compiled update of an arm (``arm_update`` in qprate/_native/arm_step.c) against its Python oracle.

The oracle is the code the compiled call replaced: Pinocchio's ``getFrameJacobian`` of the Wrist in
``LOCAL_WORLD_ALIGNED`` axes and NumPy's ``np.dot(World_R_Wrist, [Wrist_R_MRF | Wrist_p_MRF])``. NumPy's
product is OpenBLAS's, whose accumulation depends on the CPU's kernel, so the products are compared to
a relative 1e-12 (equal to the last bit on the machines measured, not asserted); the read-only
arrays, their shapes and strides, and their lifetime (never changed by the next update) exactly.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import qprate
from qprate._native import _kernel as K

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def close(a: np.ndarray, b: np.ndarray) -> None:
    """Equal to 1e-12 relative to the larger of the two arrays' largest entries (and of 1)."""
    scale = max(1.0, float(np.max(np.abs(b))))
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, rtol=0.0, atol=1e-12 * scale)


def oracle(arm: qprate.Arm) -> tuple[np.ndarray, ...]:
    """``(world_jacobian, world_R_mrf, mrf_lever, world_p_mrf)`` as the Python computed them."""
    jac = pin.getFrameJacobian(arm.model, arm.data, arm.wrist_id, _LWA)
    both = np.dot(arm.world_R_wrist, arm.wrist_M_mrf)
    return jac, both[:, :3], both[:, 3], np.add(arm.world_p_wrist, both[:, 3])


def rand_se3(rng: np.random.Generator) -> pin.SE3:
    return pin.SE3(pin.exp3(rng.standard_normal(3) * 1.5), rng.standard_normal(3) * 0.3)


@pytest.mark.parametrize("prefix", ["left_", "right_"])
def test_update_trusted_derived_values_equal_the_python_oracle(prefix: str) -> None:
    rng = np.random.default_rng(31)
    arm = qprate.load_arm("dual_panda", prefix)
    ref = arm.model.createData()
    arm.update_trusted(arm.neutral())
    kept = []
    for k in range(40):
        if k % 10 == 0:
            arm.set_mrf(rand_se3(rng))
        q = arm.random_configuration(rng)
        arm.update_trusted(q)
        got = (arm.world_jacobian, arm.world_R_mrf, arm.mrf_lever, arm.world_p_mrf)
        pin.computeJointJacobians(arm.model, ref, q)
        want_j = pin.getFrameJacobian(arm.model, ref, arm.wrist_id, _LWA)
        want = oracle(arm)
        close(got[0], want_j)
        for g, w in zip(got, want, strict=True):
            close(g, w)
            assert not g.flags.writeable and g.dtype == np.float64 and g.strides == w.strides
        assert got[1].base is got[2].base  # two views of one (3, 4) product, as before
        np.testing.assert_array_equal(arm.q_view, q)
        kept.append(tuple(g.copy() for g in got) + got)
    for entry in kept:  # a quantity is never changed by a later update
        for c, g in zip(entry[:4], entry[4:], strict=True):
            np.testing.assert_array_equal(c, g)


def test_update_and_update_trusted_agree() -> None:
    rng = np.random.default_rng(32)
    a, b = qprate.load_arm("dual_panda", "left_"), qprate.load_arm("dual_panda", "left_")
    mrf = rand_se3(rng)
    a.set_mrf(mrf)
    b.set_mrf(mrf)
    a.update(a.neutral())
    b.update_trusted(b.neutral())
    for _ in range(10):
        q = a.random_configuration(rng)
        a.update(q)  # the lazy Python path
        b.update_trusted(q)  # the compiled one
        for name in ("world_jacobian", "world_R_mrf", "mrf_lever", "world_p_mrf", "world_R_wrist", "world_p_wrist"):
            close(getattr(b, name), getattr(a, name))
        assert b.update_count == a.update_count


def test_set_mrf_after_update_recomputes_the_mrf_quantities() -> None:
    rng = np.random.default_rng(33)
    arm = qprate.load_arm("dual_panda", "right_")
    arm.update_trusted(arm.neutral())
    arm.update_trusted(arm.random_configuration(rng))
    old = arm.world_R_mrf
    arm.set_mrf(rand_se3(rng))
    new = oracle(arm)
    close(arm.world_R_mrf, new[1])
    close(arm.mrf_lever, new[2])
    close(arm.world_p_mrf, new[3])
    assert arm.world_R_mrf is not old


def test_arm_update_bad_arguments() -> None:
    arm = qprate.load_arm("dual_panda", "left_")
    arm.update_trusted(arm.neutral())
    place = arm._wrist_place
    q, q_out = arm.neutral(), np.zeros(arm.nq)
    ok = [*place, q, q_out, arm.data.J, arm.wrist_M_mrf]
    ok0 = ok
    def with_arg(k: int, value: object) -> list:  # the arguments with ok0[k] replaced
        return [*ok0[:k], value, *ok0[k + 1:]]

    with pytest.raises(TypeError, match="10 arguments"):
        K.arm_update(*ok[:9])
    assert len(K.arm_update(*ok)) == 4
    with pytest.raises(TypeError, match="wrist_M_mrf"):
        K.arm_update(*with_arg(9, np.zeros((3, 3))))
    with pytest.raises(TypeError, match="joint_jacobians"):
        K.arm_update(*with_arg(8, np.zeros((5, 7))))
    with pytest.raises(TypeError, match="joint_jacobians"):
        K.arm_update(*with_arg(8, np.zeros((6, 7), dtype=np.float32)))
    with pytest.raises(TypeError, match="q_out"):
        K.arm_update(*with_arg(7, np.zeros(arm.nq + 1)))
    with pytest.raises(TypeError, match="q must be"):
        K.arm_update(*with_arg(6, [0.0] * arm.nq))
    ro = np.zeros((3, 3))
    ro.flags.writeable = False
    before = np.array(place[4]), np.array(place[5])
    with pytest.raises(TypeError, match="rotation_out"):
        K.arm_update(*with_arg(4, ro))
    with pytest.raises(TypeError, match="placement_rotation"):
        K.arm_update(*with_arg(2, np.eye(3, dtype=np.float32)))
    np.testing.assert_array_equal(place[4], before[0])  # nothing written by a refused call
    np.testing.assert_array_equal(place[5], before[1])


# ---------------------------------------------------------------------------- the whole update
def assert_same_data(model: pin.Model, got: pin.Data, want: pin.Data) -> None:
    """data.J and every joint's oMi and liMi equal Pinocchio's to 1e-12."""
    close(got.J, want.J)
    for i in range(1, model.njoints):
        close(got.oMi[i].homogeneous, want.oMi[i].homogeneous)
        close(got.liMi[i].homogeneous, want.liMi[i].homogeneous)


def test_arm_update_trusted_kinematics_equal_pinocchio() -> None:
    rng = np.random.default_rng(35)
    arm = qprate.load_arm("dual_panda", "left_")
    ref = arm.model.createData()
    arm.update_trusted(arm.neutral())
    for _ in range(50):
        q = arm.random_configuration(rng)
        arm.update_trusted(q)
        pin.computeJointJacobians(arm.model, ref, q)
        assert_same_data(arm.model, arm.data, ref)
        want = pin.updateFramePlacement(arm.model, ref, arm.wrist_id)
        close(arm.world_R_wrist, want.rotation)
        close(arm.world_p_wrist, want.translation)
        for name in ("left_link3", "left_tool_tip"):  # frames placed on request read the update's oMi
            close(arm.frame_pose(name).homogeneous, pin.updateFramePlacement(
                arm.model, ref, arm.model.getFrameId(name)).homogeneous)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copied_arm_updates_its_own_data(how: str) -> None:
    import copy
    import pickle

    rng = np.random.default_rng(37)
    arm = qprate.load_arm("dual_panda", "left_")
    arm.update_trusted(arm.neutral())
    arm.set_mrf(rand_se3(rng))
    other = copy.deepcopy(arm) if how == "deepcopy" else pickle.loads(pickle.dumps(arm))
    ref = other.model.createData()
    q_arm = arm.q
    for _ in range(5):
        q = other.random_configuration(rng)
        other.update_trusted(q)
        pin.computeJointJacobians(other.model, ref, q)
        assert_same_data(other.model, other.data, ref)
        want = pin.updateFramePlacement(other.model, ref, other.wrist_id)
        close(other.world_R_wrist, want.rotation)
        close(other.world_p_wrist, want.translation)
        close(other.world_jacobian, pin.getFrameJacobian(other.model, ref, other.wrist_id, _LWA))
    np.testing.assert_array_equal(arm.q, q_arm)  # the original is untouched
    new = rand_se3(rng)
    other.set_mrf(new)
    close(other.mrf_offset, new.translation)
