"""``_kernel.safety_record`` (the steady step's record in one call) against the Python builders it replaces."""

from __future__ import annotations

import numpy as np
import pytest

from qprate.multiarm.result import CellStepResult
from qprate.qp.compiled import kernel_module
from qprate.safety.state import SafeCellStep, SafeSolutions, SafetyState

K = kernel_module()


def _inputs(rng: np.random.Generator, n: int, joint: bool):
    sols = ("sol",) * n  # the controller's solutions: kept, never read by the record
    res = CellStepResult(tuple(rng.normal(size=7) for _ in range(n)), tuple(rng.normal(size=7) for _ in range(n)),
                         sols, "distributed", None, 0.0)
    out = rng.normal(size=n + 1)
    kept = tuple(rng.normal(size=3) for _ in range(n)) + tuple(np.eye(3) for _ in range(n))
    x = rng.normal(size=6) if joint else rng.normal(size=(n, 6))
    jacs = tuple(rng.normal(size=(6, 7)) for _ in range(n))
    return res, float(rng.uniform(0.0, 10.0)), out, kept, x, "crf", jacs, "sigma_min", joint


def _python(res, t, out, kept, x, coords, jacs, measure, joint):
    vals = out.tolist()
    res.solutions = SafeSolutions.deferred(res.solutions, res.qdot, vals, kept, x, coords, jacs)
    return SafeCellStep.deferred(res, t, vals, jacs, measure, joint)


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("joint", [True, False])
def test_record_is_the_python_builders(n: int, joint: bool) -> None:
    rng = np.random.default_rng(10 * n + joint)
    args = _inputs(rng, n, joint)
    res, t, out, kept, x, coords, jacs, measure, _ = args
    twin = CellStepResult(res.q_cmd, res.qdot, res.solutions, res.method, res.divergence, res.twist_mismatch)
    orig = res.solutions
    got = K.safety_record(SafeCellStep, SafeSolutions, *args)
    want = _python(twin, *args[1:])
    assert type(got) is SafeCellStep and got.result is res and got.time is t
    assert type(res.solutions) is SafeSolutions and len(res.solutions) == n
    vals, gj, gm, gjoint = got.__dict__["_deferred"]
    assert vals == out.tolist() and gj is jacs and gm == measure and gjoint is joint
    assert set(got.__dict__) == set(want.__dict__)
    sol, wsol = res.solutions, twin.solutions
    assert sol._rows is None and wsol._rows is None
    assert sol._built == wsol._built and all(b is orig for b in sol._built)
    src, wsrc = sol._src, wsol._src
    assert src[0] is res.qdot and src[1] is vals and src[2] is kept and src[3] is x and src[4] == coords
    assert src[5] is jacs and wsrc[1] == src[1]
    for f in ("state", "states", "speed_scales", "needed_scales", "limiting_arm", "tool_speed", "ramp",
              "command_scale"):
        assert getattr(got, f) == getattr(want, f), f
    assert got.state is SafetyState.NORMAL
    a, b = got.twist_mismatch_before, want.twist_mismatch_before
    assert a == b if joint else (np.isnan(a) and np.isnan(b))
    assert got.singularity == want.singularity


def test_record_refuses_bad_arguments_and_changes_nothing() -> None:
    rng = np.random.default_rng(3)
    args = list(_inputs(rng, 2, True))
    res = args[0]
    orig = res.solutions
    bad = [
        (TypeError, [SafeCellStep, SafeSolutions, *args[:-1]]),  # too few
        (TypeError, [1, SafeSolutions, *args]),  # not a class
        (TypeError, [SafeCellStep, SafeSolutions, res, 1, *args[2:]]),  # t not a float
        (TypeError, [SafeCellStep, SafeSolutions, *args[:2], np.zeros(2), *args[3:]]),  # out of the wrong shape
        (TypeError, [SafeCellStep, SafeSolutions, *args[:2], args[2].astype(np.float32), *args[3:]]),
        (ValueError, [SafeCellStep, SafeSolutions, *args[:3], args[3][:3], *args[4:]]),  # kept too short
        (TypeError, [SafeCellStep, SafeSolutions, *args[:6], list(args[6]), *args[7:]]),  # jacobians not a tuple
        (TypeError, [SafeCellStep, SafeSolutions, *args[:-1], 1]),  # joint not a bool
        (AttributeError, [SafeCellStep, SafeSolutions, object(), *args[1:]]),  # no result
    ]
    for exc, call in bad:
        with pytest.raises(exc):
            K.safety_record(*call)
        assert res.solutions is orig
