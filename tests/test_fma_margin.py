"""FMA gains and differential factor from the loop model: ``[fma] margin``, ``differential = "model"``.

Parsing (exclusive fields, bad values named before anything is built), the setting chosen per
phase and mode (qprate.tasks.cell_gains), and its record in the phase report.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import numpy as np
import pytest

from qprate.errors import InputShapeError, InvalidParameterError, TaskScriptError
from qprate.multiarm.cell_stiffness import CLOSED_CHAIN_FACTOR, contact_chain_stiffness, servo_stiffness
from qprate.resources import task_file
from qprate.safety.loop_model import ForceLoopModel
from qprate.tasks.cell import BeamInsertion
from qprate.tasks.cell_gains import (
    contact_differential,
    margin_gains,
    model_differential,
    phase_setting,
    servo_derivative_gains,
    servo_gains,
)
from qprate.tasks.cell_report import FmaSetting, PhaseReport
from qprate.tasks.cell_script import load_beam_task, parse_beam_task
from qprate.tasks.fma_fields import CONTACT_MARGIN
from qprate.toml_loader import read_toml

SHIPPED = task_file("beam_insertion")


def _parse(fma: dict[str, Any]) -> Any:
    data = copy.deepcopy(read_toml(SHIPPED, TaskScriptError, "task script"))
    data["fma"] = fma
    return parse_beam_task(data, base_dir=SHIPPED.parent)


@pytest.mark.parametrize(("fma", "field", "words"), [
    ({"margin": 0.5, "gains": 0.002}, "fma.margin", "exclusive"),
    ({"margin": 1.5}, "fma.margin", "margin"),
    ({"margin": 0.0}, "fma.margin", "margin"),
    ({"margin": "half"}, "fma.margin", "margin"),
    ({"gains": [0.002, -0.001, 0.002, 0.01, 0.01, 0.01]}, "fma.gains", ">= 0"),
    ({"margin": 0.5, "differential": "modle"}, "fma.differential", "'model'"),
    ({"gains": 0.002, "differential": "model"}, "fma.differential", "needs a margin"),
    ({"margin": 0.5, "differential": 0.25, "differential_margin": 0.5}, "fma.differential_margin", "only"),
    ({"margin": 0.5, "differential": "model", "differential_margin": 2.0}, "fma.differential_margin", "1"),
    ({"margin": 0.5, "differential": [0.5, 1.2, 0, 0, 0, 0]}, "fma.differential", "[0, 1]"),
    ({"margin": 0.5, "differential_model": True}, "fma.differential_model", "unknown"),
])
def test_bad_fma_tables_name_the_field(fma: dict[str, Any], field: str, words: str) -> None:
    with pytest.raises(TaskScriptError) as info:
        _parse(fma)
    print(f"{field}: {info.value}")
    assert info.value.field == field and field in str(info.value) and words in str(info.value)


def test_good_fma_tables() -> None:
    task = _parse({"margin": 0.4, "differential": "model"})
    assert task.fma_gains == () and task.fma_margin == 0.4 and task.fma_differential is None
    assert task.differential_margin == 0.4
    task = _parse({"gains": 0.003, "differential": "model", "differential_margin": 0.3})
    assert task.fma_gains == (0.003,) * 6 and task.fma_margin is None and task.differential_margin == 0.3
    task = _parse({"margin": 0.5, "differential": 0.25})
    assert task.fma_differential == (0.25,) * 6 and task.differential_margin == 0.5
    task = _parse({})  # neither: the default gains, plain per-arm FMA
    assert task.fma_gains == (0.002, 0.002, 0.002, 0.01, 0.01, 0.01) and task.fma_differential == (1.0,) * 6
    for name in ("beam_insertion", "beam_insertion_near_limits", "regrasp_beam"):
        shipped = load_beam_task(task_file(name))
        assert shipped.fma_margin == 0.5 and shipped.fma_differential is None and shipped.fma_gains == (), name


def test_a_task_built_in_code_is_checked_too() -> None:
    task = load_beam_task(SHIPPED)
    with pytest.raises(TaskScriptError, match="not both") as info:
        dataclasses.replace(task, fma_gains=(0.002,) * 6)  # a margin and gains
    assert info.value.field == "fma.margin"
    with pytest.raises(TaskScriptError, match="required") as info:
        dataclasses.replace(task, fma_margin=None)  # neither
    assert info.value.field == "fma.gains"
    with pytest.raises(TaskScriptError, match="needs a margin"):
        dataclasses.replace(task, fma_margin=None, fma_gains=(0.002,) * 6)  # a model beta without a margin
    fixed = dataclasses.replace(task, fma_margin=None, fma_gains=(0.002,) * 6, fma_differential_margin=0.5)
    assert fixed.differential_margin == 0.5


def test_the_phase_setting_follows_the_task() -> None:
    """Model gains and beta in joint mode at the start; a phase's own fma_gains and script numbers win."""
    task = load_beam_task(SHIPPED)
    run = BeamInsertion(task, video=False)
    run.loop.start()
    approach = task.phases[0]
    setting = phase_setting(run, approach)
    gains = margin_gains(run, 0.5)
    k_par, k_ser = servo_stiffness(run.arms, servo_gains(run))
    l_mono = ForceLoopModel(run.dt).monotone_gain_bound()
    assert setting.mode == "joint" and setting.source == "model/model" and setting.step == run.log.count
    np.testing.assert_array_equal(setting.gains, np.tile(gains, (2, 1)))
    np.testing.assert_allclose(setting.gains[0] / 2 * np.diag(k_par) * run.dt, 0.5 * l_mono, rtol=1e-12)
    beta = np.minimum(1.0, 0.5 * l_mono / (2 * gains * CLOSED_CHAIN_FACTOR * np.diag(k_ser) * run.dt))
    np.testing.assert_allclose(setting.differential, beta, rtol=1e-12)
    np.testing.assert_array_equal(setting.differential, model_differential(run, gains, 0.5))
    own = phase_setting(run, dataclasses.replace(approach, fma_gains=(0.001,) * 6))
    assert own.source == "script/model"
    np.testing.assert_array_equal(own.gains, np.full((2, 6), 0.001))
    np.testing.assert_allclose(own.differential, model_differential(run, np.full(6, 0.001), 0.5), rtol=0)
    run2 = BeamInsertion(dataclasses.replace(task, fma_differential=(0.3,) * 6), video=False)
    run2.loop.start()
    fixed = phase_setting(run2, approach)
    assert fixed.source == "model/script"
    np.testing.assert_array_equal(fixed.differential, np.full(6, 0.3))


def test_a_setting_that_applied_to_no_step_is_replaced() -> None:
    rep = PhaseReport("p", "grasp")
    a = FmaSetting(3, "separate", np.zeros((2, 6)), np.full(6, np.nan), "model/-")
    b = FmaSetting(3, "joint", np.ones((2, 6)), np.ones(6), "model/model")
    c = FmaSetting(9, "joint", np.ones((2, 6)), np.ones(6), "model/model")
    rep.record_fma(a)
    rep.record_fma(b)
    assert rep.fma == [b]
    rep.record_fma(c)
    assert rep.fma == [b, c]
    assert "beta [1, 1, 1, 1, 1, 1]" in b.describe() and "beta" not in a.describe()
    d = FmaSetting(9, "separate", np.array([[1e-3] * 6, [2e-3] * 6]), np.full(6, np.nan), "model/-")
    assert "left [0.001," in d.describe() and "right [0.002," in d.describe()


# ---------------------------------------------------------------------------- in contact
def _parse_force(fields: dict[str, Any]) -> Any:
    data = copy.deepcopy(read_toml(SHIPPED, TaskScriptError, "task script"))
    insert = next(p for p in data["phase"] if p["kind"] == "force")
    for key in ("differential", "differential_margin"):
        insert.pop(key, None)
    insert.update(fields)
    return parse_beam_task(data, base_dir=SHIPPED.parent)


@pytest.mark.parametrize(("fields", "field", "words"), [
    ({"differential": "contacts"}, "phase[2].differential", "'contact'"),
    ({"differential": 0.25, "differential_margin": 0.5}, "phase[2].differential_margin", "'contact' only"),
    ({"differential_margin": 0.5}, "phase[2].differential_margin", "'contact' only"),
    ({"differential": "contact", "differential_margin": 1.5}, "phase[2].differential_margin", "1"),
    ({"differential": "contact", "differential_margin": 0.0}, "phase[2].differential_margin", "margin"),
    ({"differential": [0.2, 0.2, 1.1, 0.2, 0.2, 0.2]}, "phase[2].differential", "[0, 1]"),
])
def test_bad_force_phase_differentials_name_the_field(fields: dict[str, Any], field: str, words: str) -> None:
    assert [p.kind for p in load_beam_task(SHIPPED).phases].index("force") == 2  # the fields name phase[2]
    with pytest.raises(TaskScriptError) as info:
        _parse_force(fields)
    print(f"{field}: {info.value}")
    assert info.value.field == field and field in str(info.value) and words in str(info.value)


def _insert(fields: dict[str, Any]) -> Any:
    return next(p for p in _parse_force(fields).phases if p.kind == "force")


def test_good_force_phase_differentials() -> None:
    insert = _insert({"differential": "contact"})
    assert insert.contact_margin == CONTACT_MARGIN and insert.differential is None
    insert = _insert({"differential": "contact", "differential_margin": 0.3})
    assert insert.contact_margin == 0.3
    insert = _insert({"differential": 0.2})
    assert insert.contact_margin is None and insert.differential == (0.2,) * 6
    insert = _insert({})
    assert insert.contact_margin is None and insert.differential is None  # the task's [fma] factor


def test_contact_chain_stiffness_is_each_arms_servos_per_period() -> None:
    """``k_d = max_i diag(K_i)`` with ``K_i`` the arm's servo stiffness at ``kp + kd / dt`` (closed form)."""
    run = BeamInsertion(load_beam_task(SHIPPED), video=False)
    run.loop.start()
    run.move_mrf("mid")
    kp, kd, dt = servo_gains(run), servo_derivative_gains(run), run.dt
    per_arm = [np.diag(servo_stiffness([a], [p + d / dt])[0]) for a, p, d in zip(run.arms, kp, kd, strict=True)]
    k_d = contact_chain_stiffness(run.arms, kp, kd, dt)
    np.testing.assert_array_equal(k_d, np.maximum(*per_arm))
    # no derivative action: the static stiffness of the stiffer arm; and K(kp + kd/dt) > K(kp) on every axis
    static = contact_chain_stiffness(run.arms, kp, [np.zeros_like(d) for d in kd], dt)
    np.testing.assert_array_equal(static, np.maximum(*[np.diag(servo_stiffness([a], [p])[0])
                                                       for a, p in zip(run.arms, kp, strict=True)]))
    assert np.all(k_d > 5.0 * static)  # the Panda's kd / kp is 0.025-0.05 s against dt = 4 ms
    # stiffness is linear in the gains: doubling kp and kd doubles it (to rounding)
    np.testing.assert_allclose(contact_chain_stiffness(run.arms, [2 * p for p in kp], [2 * d for d in kd], dt),
                               2 * k_d, rtol=1e-9)
    with pytest.raises(InputShapeError, match="derivative servo gains"):
        contact_chain_stiffness(run.arms, kp, [kd[0][:3], kd[1]], dt)
    with pytest.raises(InputShapeError, match=">= 0"):
        contact_chain_stiffness(run.arms, kp, [-kd[0], kd[1]], dt)
    with pytest.raises(InvalidParameterError, match="dt"):
        contact_chain_stiffness(run.arms, kp, kd, 0.0)


def test_contact_beta_puts_the_loop_at_the_margin_of_its_stable_bound() -> None:
    """``beta = min(1, m L_stable / (2 K_F k_d dt))`` per axis, the phase records it as the contact model's."""
    task = load_beam_task(SHIPPED)
    run = BeamInsertion(task, video=False)
    run.loop.start()
    run.move_mrf("mid")
    gains = margin_gains(run, 0.5)
    k_d = contact_chain_stiffness(run.arms, servo_gains(run), servo_derivative_gains(run), run.dt)
    l_stable = ForceLoopModel(run.dt).stable_gain_bound()
    beta = contact_differential(run, gains, 0.5)
    np.testing.assert_allclose(beta, np.minimum(1.0, 0.5 * l_stable / (2 * gains * k_d * run.dt)), rtol=1e-12)
    assert np.all((beta > 0.0) & (beta < 1.0))
    # at beta the in-contact loop gain is exactly half the stable bound
    np.testing.assert_allclose(2 * beta * gains * k_d * run.dt, 0.5 * l_stable, rtol=1e-12)
    # tiny gains: no bound binds, beta = 1
    np.testing.assert_array_equal(contact_differential(run, np.full(6, 1e-9), 0.5), np.ones(6))
    insert = next(p for p in task.phases if p.kind == "force")
    assert insert.contact_margin == 0.5  # the shipped insertion uses it
