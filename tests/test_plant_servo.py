"""The compiled servo sub-step (``_kernel.plant_servo``) against its numpy twin, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from qprate._native import _kernel
from qprate.sim.servo import servo_substep


def _state(rng: np.random.Generator, n: int = 7, nu: int = 9, res: float = 0.0, act: np.ndarray | None = None):
    nq = n + 5
    qpos = rng.normal(size=nq)
    qadr = rng.permutation(nq)[:n].astype(np.int64)
    gains = np.abs(rng.normal(size=(3, n))) * np.array([[1500.0], [750.0], [75.0]])
    effort = np.abs(rng.normal(size=n)) * 20.0
    effort[0] = np.inf
    act = rng.permutation(nu)[:n].astype(np.int64) if act is None else act
    return (qpos, qadr, res, rng.normal(size=n), rng.normal(size=n), rng.normal(size=n), rng.normal(size=n) * 0.01,
            gains, effort, 5e-4, np.zeros(n), 1.0 / rng.uniform(0.5, 2.0, size=n), act, np.zeros(nu))


def _copy(state):
    return tuple(s.copy() if isinstance(s, np.ndarray) else s for s in state)


@pytest.mark.parametrize("res", [0.0, 1e-3])
def test_servo_substep_matches_numpy_twin_exactly(res: float) -> None:
    rng = np.random.default_rng(7)
    saturated = 0
    for _ in range(300):
        a = _state(rng, res=res)
        b = _copy(a)
        tj = float(rng.uniform(0.0, 4e-3))
        _kernel.plant_servo(a, tj)
        servo_substep(b, tj)
        for x, y in zip(a, b, strict=True):
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y)
        saturated += int(np.sum(np.abs(a[10]) == a[8]))
    assert saturated > 50  # the clipped and anti-windup branch ran


def test_servo_substep_law_by_hand() -> None:
    """One joint, no saturation: the PID law of the plant's module doc."""
    qpos, h = np.array([0.1]), 1e-3
    state = (qpos, np.array([0], np.int64), 0.0, np.array([0.2]), np.array([1.0]), np.array([0.09]), np.array([0.5]),
             np.array([[10.0], [2.0], [1.0]]), np.array([100.0]), h, np.zeros(1), np.array([0.5]),
             np.array([0], np.int64), np.zeros(1))
    _kernel.plant_servo(state, 0.002)
    e = (0.002 * 1.0 + 0.2) - 0.1
    v = (0.1 - 0.09) * (1.0 / h)
    raw = (10.0 * e + 2.0 * 0.5) + 1.0 * (1.0 - v)
    assert state[5][0] == 0.1 and state[10][0] == raw and state[13][0] == raw * 0.5
    assert state[6][0] == 0.5 + e * h


def test_servo_substep_bad_arguments() -> None:
    rng = np.random.default_rng(1)
    good = _state(rng)
    with pytest.raises(TypeError):
        _kernel.plant_servo(good)
    with pytest.raises(TypeError):
        _kernel.plant_servo(good[:-1], 0.0)
    with pytest.raises(TypeError):
        _kernel.plant_servo(good, "x")
    bad = list(_copy(good))
    bad[1] = good[1].astype(np.int32)
    with pytest.raises(TypeError):
        _kernel.plant_servo(tuple(bad), 0.0)
    bad = list(_copy(good))
    bad[1] = good[1].copy()
    bad[1][0] = 99
    with pytest.raises(ValueError):
        _kernel.plant_servo(tuple(bad), 0.0)
    bad = list(_copy(good))
    bad[12] = np.array([0, 1, 2, 3, 4, 5, 100], np.int64)
    with pytest.raises(ValueError):
        _kernel.plant_servo(tuple(bad), 0.0)
    bad = list(_copy(good))
    bad[7] = np.zeros((2, 7))
    with pytest.raises(TypeError):
        _kernel.plant_servo(tuple(bad), 0.0)
    bad = list(_copy(good))
    bad[10] = np.zeros(7)[::-1]
    with pytest.raises(TypeError):
        _kernel.plant_servo(tuple(bad), 0.0)
    bad = list(_copy(good))
    bad[6] = bad[5]
    with pytest.raises(ValueError):
        _kernel.plant_servo(tuple(bad), 0.0)


# ------------------------------------------------------------------ Plant.joint_io and the resolution
def test_joint_io_reads_and_commands_as_the_checked_calls() -> None:
    from qprate.errors import PlantError
    from qprate.sim.plant import Plant

    plant = Plant.from_shipped("panda", encoder_resolution=1e-3)
    offset = np.linspace(-1e-3, 1e-3, plant.n)
    out = np.zeros(plant.n)
    read, command = plant.joint_io(out, offset)
    plant.step()
    read()
    np.testing.assert_array_equal(out, plant.read_joints() + offset)
    plant.encoder_resolution = 0.0  # read in place by the bound read
    read()
    np.testing.assert_array_equal(out, plant.data.qpos[plant._qadr] + offset)
    parts = (np.full(3, 0.1), np.full(plant.n - 3, 0.2))
    assert command(parts) is True
    np.testing.assert_array_equal(plant.reference, np.concatenate(parts) - offset)
    ref = plant.reference
    assert command((parts[0], np.full(plant.n - 3, np.nan))) is False
    np.testing.assert_array_equal(plant.reference, ref)
    with pytest.raises(TypeError):  # too short for the offset
        command((parts[0],))
    with pytest.raises(PlantError):
        plant.joint_io(np.zeros(plant.n + 1), offset)
    with pytest.raises(PlantError):
        plant.joint_io(out, np.zeros(2))
    with pytest.raises(PlantError, match="encoder_resolution"):
        plant.encoder_resolution = -1.0
    with pytest.raises(PlantError, match="encoder_resolution"):
        plant.encoder_resolution = float("nan")
    assert plant.encoder_resolution == 0.0
