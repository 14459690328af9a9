"""The compiled safety-layer calls (``qprate/_native/safety.c``) against plain Python oracles.

* ``safety_command``: zero twists and the singularity monitor's proof
  (:meth:`~qprate.safety.SingularityMonitor.proves_normal`) per arm;
* ``safety_rates``: the speed cap on a cell's solved rates (``qprate/safety/speed.py`` and
  ``speed_filter.py`` reimplemented plainly below, with the chord bound and the closed-chain residual
  of the library), and "nothing changed" whenever a case needs the Python filters;
* ``safety_copy`` / ``safety_copies``: validated copies;
* :class:`~qprate.safety.SafeCellController`: its compiled steady-state step gives the records of the
  Python filters, step for step, on random commands and configurations (``docs/architecture.md``, safety).
"""

from __future__ import annotations

import math
import types
from typing import Any

import numpy as np
import pytest

from qprate._fastmath import largest_difference
from qprate.multiarm import CoupledCellController, DistributedCellController
from qprate.qp.compiled import kernel_module
from qprate.safety import SafeCellController, SafeCellStep, SingularityMonitor, SpeedCap
from qprate.safety.filters import is_zero
from qprate.safety.speed import _chord_bound
from qprate.safety.steady_step import SteadyCellStep
from studies.robust import harness as H

K = kernel_module()
REL = 1e-12


def _with_sigma_min(rng: np.random.Generator, smin: float, nv: int = 7) -> np.ndarray:
    u, _, vt = np.linalg.svd(rng.normal(size=(6, nv)), full_matrices=False)
    sv = np.sort(rng.uniform(0.3, 1.5, size=6))[::-1]
    sv[-1] = smin
    return (u * sv) @ vt


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


# ------------------------------------------------------------------ safety_command
def command_oracle(x: np.ndarray, jacs: list[np.ndarray], mon: SingularityMonitor) -> int:
    """The cell supervisor's twist filters, as bits: zero twist of arm i (bit i), nonzero and not proven (n + i)."""
    n, code = len(jacs), 0
    for i, jac in enumerate(jacs):
        row = x if x.ndim == 1 else x[i]
        if is_zero(row):
            code |= 1 << i
        elif not mon.proves_normal(jac):
            code |= 1 << (n + i)
    return code


@pytest.mark.parametrize("measure", ["sigma_min", "condition"])
def test_safety_command_is_the_monitor_proof(measure: str) -> None:
    mon = SingularityMonitor(0.06, 0.02) if measure == "sigma_min" else SingularityMonitor(20.0, 60.0,
                                                                                            measure="condition")
    t2, relative = mon.proof_threshold()
    rng = np.random.default_rng(11)
    seen = set()
    for trial in range(400):
        n = int(rng.integers(1, 5))
        jacs = []
        for _ in range(n):
            kind = rng.integers(4)
            if kind == 0:
                jacs.append(_with_sigma_min(rng, float(rng.uniform(0.0, 0.2))))
            elif kind == 1:  # at the threshold, where the margin decides
                jacs.append(_with_sigma_min(rng, 0.06 * (1.0 + float(rng.uniform(-3e-6, 3e-6)))))
            elif kind == 2:
                jacs.append(np.asfortranarray(_with_sigma_min(rng, float(rng.uniform(0.0, 0.3)))))  # Pinocchio's order
            else:
                jacs.append(rng.normal(size=(6, int(rng.integers(3, 6)))))  # fewer than 6 columns: never proven
        shared = trial % 3 == 0
        x = rng.normal(size=6) if shared else rng.normal(size=(n, 6))
        if not shared:
            x[rng.random(n) < 0.3] = 0.0
            if trial % 7 == 0:
                x[0, 2] = np.nan  # NaN counts as nonzero
        elif trial % 6 == 0:
            x[:] = 0.0
        arms = tuple(types.SimpleNamespace(world_jacobian=j) for j in jacs)
        want = command_oracle(x, jacs, mon)
        got = K.safety_command(x, arms, t2, relative)
        if want == 0:
            assert type(got) is tuple and len(got) == n and all(g is j for g, j in zip(got, jacs, strict=True))
        else:
            assert got == want, (trial, got, want)
        seen.add(want == 0)
    assert seen == {True, False}


def test_safety_command_refuses_bad_arguments() -> None:
    jac = _with_sigma_min(np.random.default_rng(0), 0.5)
    arms = (types.SimpleNamespace(world_jacobian=jac),)
    with pytest.raises(TypeError):
        K.safety_command(np.ones(6), arms, 0.01)
    with pytest.raises(TypeError):
        K.safety_command(np.ones((2, 6)), arms, 0.01, False)  # one arm: (1, 6) or (6,)
    with pytest.raises(TypeError):
        K.safety_command(np.ones(6, dtype=np.float32), arms, 0.01, False)
    with pytest.raises(TypeError):
        K.safety_command(np.ones(6), (types.SimpleNamespace(world_jacobian=jac[:5]),), 0.01, False)
    with pytest.raises(AttributeError):
        K.safety_command(np.ones(6), (object(),), 0.01, False)
    with pytest.raises(TypeError):
        K.safety_command(np.ones(6), jac, 0.01, False)
    with pytest.raises(ValueError):
        K.safety_command(np.ones(6), (), 0.01, False)
    with pytest.raises(ValueError):
        K.safety_command(np.ones(6), arms, -1.0, False)


# ------------------------------------------------------------------ safety_rates
def rates_oracle(qds: list[np.ndarray], jacs: list[np.ndarray], mrfs: list[np.ndarray], rots: list[np.ndarray],
                 levers: list[np.ndarray], reaches: np.ndarray, q_from: list[np.ndarray], q_views: list[np.ndarray],
                 dt: float, v_max: float, joint: bool, **_: Any) -> tuple[list[float], float] | None:
    """``(top speed per arm, residual before)`` when the cell supervisor's rate filters change nothing, else None.

    With every arm NORMAL and no zero twist the filters are the finite guard, the closed-chain residual
    before them and the speed cap (``SpeedCap.scale_list``: the point speeds from the wrist twist and the
    World levers, the factor, the chord bound; ``SpeedCapFilter``: the common factor), as ``qprate/safety``
    computes them; None for any case in which they would scale or evaluate a chord.
    """
    if not all(np.all(np.isfinite(q)) for q in qds):
        return None
    needed, top, mrf_tw = [], [], []
    for i in range(len(qds)):
        vx, vy, vz, wx, wy, wz = (jacs[i] @ qds[i]).tolist()
        rx, ry, rz = mrfs[i].tolist()
        mrf_tw.append((vx + (wy * rz - wz * ry), vy + (wz * rx - wx * rz), vz + (wx * ry - wy * rx), wx, wy, wz))
        sp = []
        for px, py, pz in np.dot(levers[i], rots[i].T).tolist():
            ux, uy, uz = vx + (wy * pz - wz * py), vy + (wz * px - wx * pz), vz + (wx * py - wy * px)
            sp.append(math.sqrt(ux * ux + uy * uy + uz * uz))
        t = max(sp)
        s = 1.0 if t <= v_max else v_max / t
        if t != 0.0:
            reach = None if math.isnan(reaches[i]) else float(reaches[i])
            arm = types.SimpleNamespace(q_view=q_views[i])
            if _chord_bound(reach, arm, q_from[i], s * qds[i] if s < 1.0 else qds[i], dt, s * t) > v_max * (1 - 1e-9):
                return None  # the chord is evaluated
        needed.append(s)
        top.append(t)
    if min(needed) < 1.0:
        return None  # scaled (never with a reach of a real chain: the chord is then evaluated)
    return top, largest_difference(mrf_tw) if joint else float("nan")


def _case(rng: np.random.Generator, n: int, joint: bool) -> dict[str, Any]:
    nv = [7 if k % 2 == 0 else int(rng.integers(6, 8)) for k in range(n)]
    qd = [rng.normal(scale=10.0 ** rng.uniform(-2.5, 0.5), size=m) for m in nv]
    if rng.random() < 0.2:
        qd[0][:] = 0.0
    if joint and rng.random() < 0.4:  # equal MRF twists: the same rates on the same Jacobian and lever
        qd = [qd[0].copy() for _ in range(n)] if len(set(nv)) == 1 else qd
    box = [float(rng.uniform(0.2, 3.0)) for _ in range(n)]
    lb = [np.minimum(-box[k] * rng.uniform(0.5, 1.0, m), q) if rng.random() < 0.5 else -box[k] * np.ones(m)
          for k, (m, q) in enumerate(zip(nv, qd, strict=True))]
    ub = [np.maximum(box[k] * rng.uniform(0.5, 1.0, m), q) if rng.random() < 0.5 else box[k] * np.ones(m)
          for k, (m, q) in enumerate(zip(nv, qd, strict=True))]
    j0 = rng.normal(scale=0.4, size=(6, nv[0]))
    jacs = [np.asfortranarray(j0 if (joint and k > 0 and nv[k] == nv[0] and rng.random() < 0.5)
                              else rng.normal(scale=0.4, size=(6, m))) for k, m in enumerate(nv)]
    mrf0 = rng.normal(scale=0.2, size=3)
    mrfs = [mrf0 if joint and rng.random() < 0.5 else rng.normal(scale=0.2, size=3) for _ in range(n)]
    rots = [_rotation(rng) for _ in range(n)]
    levers = [rng.normal(scale=0.1, size=(int(rng.integers(1, 4)), 3)) for _ in range(n)]
    # a capped step's chord bound exceeds the cap by the reach's term, unless the reach is tiny
    tiny = rng.random() < 0.2
    reaches = np.array([np.nan if rng.random() < 0.05 else float(rng.uniform(0.5, 1.5)) * (1e-14 if tiny else 1.0)
                        for _ in range(n)])
    q_views = [rng.normal(size=m) for m in nv]
    q_from = [qv + rng.normal(scale=10.0 ** rng.uniform(-5, -1), size=qv.size) for qv in q_views]
    if rng.random() < 0.05:
        qd[-1][0] = np.inf if rng.random() < 0.5 else np.nan
    return dict(qds=qd, lbs=lb, ubs=ub, jacs=jacs, mrfs=mrfs, rots=rots, levers=levers, reaches=reaches,
                q_from=q_from, q_views=q_views, dt=float(rng.choice([2e-3, 4e-3])),
                v_max=float(rng.choice([0.25, 0.1, 1.0])), joint=joint)


def _call(c: dict[str, Any], out: np.ndarray, coords_rot: list[np.ndarray] | None = None) -> Any:
    plans = [types.SimpleNamespace(qdot=q, lb=lb, ub=ub) for q, lb, ub in zip(c["qds"], c["lbs"], c["ubs"],
                                                                           strict=True)]
    crs = coords_rot if coords_rot is not None else c["rots"]
    arms = [types.SimpleNamespace(mrf_lever=m, world_R_wrist=r, q_view=qv, rotation_to=lambda coords, cr=cr: cr)
            for m, r, qv, cr in zip(c["mrfs"], c["rots"], c["q_views"], crs, strict=True)]
    return K.safety_rates(tuple(plans), arms, c["jacs"], c["levers"], c["reaches"], c["q_from"], "crf", c["dt"],
                          c["v_max"], c["joint"], out)


def test_safety_rates_is_the_speed_cap_filter() -> None:
    rng = np.random.default_rng(5)
    outcomes = {"none": 0, "proven": 0, "capped": 0}
    for trial in range(3000):
        n = int(rng.integers(1, 4))
        c = _case(rng, n, joint=trial % 2 == 0)
        before_call = [q.copy() for q in c["qds"]]
        want = rates_oracle(**c)
        out = np.full(n + 1, -7.0)
        got = _call(c, out)
        assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(c["qds"], before_call, strict=True))
        if want is None:
            assert got is None, trial
            assert np.all(out == -7.0), "nothing written"
            outcomes["none"] += 1
            outcomes["capped"] += any(float(np.max(np.abs(j @ q))) > 5.0 * c["v_max"]
                                      for j, q in zip(c["jacs"], c["qds"], strict=True))
            continue
        assert got is not None, trial
        assert len(got) == 2 * n and all(g is m for g, m in zip(got[:n], c["mrfs"], strict=True))
        assert all(g is r for g, r in zip(got[n:], c["rots"], strict=True))
        top, before = want
        np.testing.assert_allclose(out[:n], top, rtol=REL, atol=1e-300)
        if c["joint"]:
            assert out[n] == pytest.approx(before, rel=1e-9, abs=1e-15)
        else:
            assert math.isnan(out[n])
        outcomes["proven"] += 1
    assert min(outcomes.values()) > 100, outcomes


def test_safety_rates_refuses_bad_arguments() -> None:
    rng = np.random.default_rng(2)
    c = _case(rng, 2, joint=True)
    c["qds"] = [np.zeros(m) for m in (c["jacs"][0].shape[1], c["jacs"][1].shape[1])]
    good = np.empty(3)
    assert _call(c, good) is not None  # zero rates: nothing to cap
    with pytest.raises(TypeError):
        _call(c, np.empty(4))  # out of the wrong size
    with pytest.raises(TypeError):
        K.safety_rates(1, 2, 3)
    bad = dict(c, reaches=np.ones(3))
    with pytest.raises(TypeError):
        _call(bad, good)
    bad = dict(c, levers=[np.ones((2, 2)), c["levers"][1]])
    with pytest.raises(TypeError):
        _call(bad, good)
    bad = dict(c, mrfs=[np.ones(4), c["mrfs"][1]])
    with pytest.raises(TypeError):
        _call(bad, good)
    bad = dict(c, dt=0.0)
    with pytest.raises(ValueError):
        _call(bad, good)
    bad = dict(c, q_from=[c["q_from"][0]])
    with pytest.raises(ValueError):
        _call(bad, good)
    ro = c["qds"][0].copy()
    ro.flags.writeable = False
    with pytest.raises(TypeError):
        _call(dict(c, qds=[ro, c["qds"][1]]), good)
    with pytest.raises(TypeError):
        _call(c, good, coords_rot=[np.eye(2), np.eye(3)])


# ------------------------------------------------------------------ copies
def test_safety_copies_are_validated_copies() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=(2, 6))
    got = K.safety_copy(x, 2, 6)
    assert got is not x and np.array_equal(got, x) and got.flags.c_contiguous and got.flags.writeable
    assert np.array_equal(K.safety_copy(x[0], 6, 0), x[0])
    assert np.array_equal(K.safety_copy(np.asfortranarray(x), 2, 6), x)
    sub = type("Sub", (np.ndarray,), {})
    for bad in (x.astype(np.float32), x.astype(">f8"), x[:, :5], x.tolist(), None, x.view(sub)):
        assert K.safety_copy(bad, 2, 6) is None
    y = x.copy()
    y[1, 3] = np.inf
    assert K.safety_copy(y, 2, 6) is None
    qs = [rng.normal(size=7), rng.normal(size=6)]
    got = K.safety_copies(qs, (7, 6))
    assert type(got) is list and all(g is not q and np.array_equal(g, q) for g, q in zip(got, qs, strict=True))
    assert K.safety_copies(tuple(qs), (7, 6)) is not None
    assert K.safety_copies(qs, (7, 7)) is None
    assert K.safety_copies(qs[:1], (7, 6)) is None
    assert K.safety_copies([qs[0], np.full(6, np.nan)], (7, 6)) is None
    with pytest.raises(TypeError):
        K.safety_copies(qs, [7, 6])
    with pytest.raises(ValueError):
        K.safety_copy(x, -1, 6)
    with pytest.raises(TypeError):
        K.safety_copy(x, 2)


# ------------------------------------------------------------------ the supervisor, both paths
def _same_status(sa: Any, sb: Any) -> None:
    """Singularity statuses (or per-arm sequences of them) alike: levels exact, values to rounding.

    The two paths' statuses come from the arms' Jacobians at angles that agree to rounding only
    (the compiled and numpy summation orders differ by a few ulps), so their values may too.
    """
    if isinstance(sa, (tuple, list)):
        assert isinstance(sb, (tuple, list)) and len(sa) == len(sb)
        for x, y in zip(sa, sb, strict=True):
            _same_status(x, y)
        return
    if sa is None or sb is None:
        assert sa is sb
        return
    assert (sa.level, sa.reducing) == (sb.level, sb.reducing)
    for f in ("sigma_min", "condition", "health", "scale", "removed"):
        assert getattr(sa, f) == pytest.approx(getattr(sb, f), rel=1e-9, abs=1e-15), f


def _same_step(a: Any, b: Any) -> None:
    for f in ("state", "states", "limiting_arm", "ramp", "time"):
        assert getattr(a, f) == getattr(b, f), f
    assert a.command_scale == pytest.approx(b.command_scale, rel=REL, abs=1e-300)
    _same_status(a.singularity, b.singularity)
    for f in ("speed_scales", "needed_scales", "tool_speed"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=REL, atol=1e-300, err_msg=f)
    assert a.twist_mismatch_before == pytest.approx(b.twist_mismatch_before, rel=1e-9, abs=1e-15, nan_ok=True)
    ra, rb = a.result, b.result
    if ra is None:
        assert rb is None
        return
    assert type(ra) is type(rb) and ra.method == rb.method and ra.failure == rb.failure
    assert ra.reestimated == rb.reestimated
    for qa, qb in zip(ra.q_cmd + ra.qdot, rb.q_cmd + rb.qdot, strict=True):
        np.testing.assert_allclose(qa, qb, rtol=REL, atol=1e-15)
    assert ra.twist_mismatch == pytest.approx(rb.twist_mismatch, rel=1e-9, abs=1e-15, nan_ok=True)
    assert (ra.divergence is None) == (rb.divergence is None)
    assert len(ra.solutions) == len(rb.solutions)
    for sa, sb in zip(ra.solutions, rb.solutions, strict=True):
        assert sa.path == sb.path
        assert sa.scaling == pytest.approx(sb.scaling, rel=REL, abs=1e-300)
        assert sa.task_error == pytest.approx(sb.task_error, rel=1e-9, abs=1e-15)
        np.testing.assert_allclose(sa.qdot, sb.qdot, rtol=REL, atol=1e-15)


@pytest.mark.parametrize("method", ["distributed", "coupled"])
@pytest.mark.parametrize("mode", ["separate", "joint"])
def test_compiled_step_gives_the_records_of_the_filters(method: str, mode: str,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """Two supervisors in lockstep, one on the compiled steady-state step, one on the Python filters only."""
    rng = np.random.default_rng(21)
    runs = []
    for compiled in (True, False):
        if not compiled:
            monkeypatch.setattr(SteadyCellStep, "usable", staticmethod(lambda arms, cap: False))
        cell = H.dual_cell()
        q0 = [H.Q0["panda"].copy(), H.Q0["panda"].copy()]
        ctl = DistributedCellController(cell, "qp", H.DT, q0) if method == "distributed" else \
            CoupledCellController(cell, H.DT, q0)
        safe = SafeCellController(ctl, singularity=SingularityMonitor(0.06, 0.02), speed_cap=SpeedCap(0.25))
        assert (safe._fast is not None) == compiled
        runs.append((cell, ctl, safe))
    taken = {"compiled": 0, "filters": 0}
    fast_step = SteadyCellStep.step

    def counted(self: SteadyCellStep, *args: Any) -> Any:
        got = fast_step(self, *args)
        if got is not None:
            taken["compiled" if type(got) is SafeCellStep else "filters"] += 1
        return got

    monkeypatch.setattr(SteadyCellStep, "step", counted)
    n = 2
    for k in range(240):
        if k % 40 == 0:
            qs = [np.clip(H.Q0["panda"] + rng.uniform(-0.6, 0.6, 7), a.q_min + 0.05, a.q_max - 0.05)
                  for a in runs[0][0].arms]
            if k == 120:  # near the singularity of the stretched elbow: the bands and the filters' own path
                qs = [q.copy() for q in qs]
                for q in qs:
                    q[3] = -0.08
            for cell, ctl, _safe in runs:
                if cell.mode == "joint":
                    cell.release()
                ctl.reset([q.copy() for q in qs])
                if mode == "joint":
                    H.grasp_midway(cell, [q.copy() for q in qs])
        size = 10.0 ** rng.uniform(-2.5, 0.3)
        x = rng.normal(scale=size, size=(n, 6))
        if mode == "joint" and rng.random() < 0.5:
            x[1] = x[0]
        if rng.random() < 0.1:
            x[int(rng.integers(n))] = 0.0
        q_meas = [q + rng.normal(scale=1e-4, size=7) for q in runs[0][1].q_cmd]
        steps = []
        for _cell, _ctl, safe in runs:
            if k % 3 == 0:
                steps.append(safe.step(x.copy(), "world", [q.copy() for q in q_meas], t=k * H.DT))
            else:
                safe.update([q.copy() for q in q_meas])
                steps.append(safe.step_updated(x.copy(), "crf", t=k * H.DT))
        _same_step(steps[0], steps[1])
        for qa, qb in zip(runs[0][1].q_cmd, runs[1][1].q_cmd, strict=True):
            np.testing.assert_allclose(qa, qb, rtol=REL, atol=1e-14)
    assert taken["compiled"] > 50 and taken["filters"] > 20, taken  # both ends of the compiled step


def test_deferred_record_reads_like_an_eager_one() -> None:
    import dataclasses
    import pickle

    cell = H.dual_cell()
    ctl = DistributedCellController(cell, "qp", H.DT, [H.Q0["panda"].copy(), H.Q0["panda"].copy()])
    safe = SafeCellController(ctl)
    safe.update(ctl.q_cmd)
    st = safe.step_updated(np.full((2, 6), 0.01), "crf", t=0.0)
    assert "_deferred" in st.__dict__, "the compiled step's record"
    copy = pickle.loads(pickle.dumps(st))
    fields = {f.name: getattr(st, f.name) for f in dataclasses.fields(st)}
    eager = type(st)(**fields)
    assert eager == st and st == eager and dataclasses.replace(st, time=1.0).time == 1.0
    assert copy.speed_scales == st.speed_scales and repr(eager) == repr(st)
    with pytest.raises(AttributeError):
        st.no_such_field  # noqa: B018
    with pytest.raises(dataclasses.FrozenInstanceError):
        st.time = 2.0  # type: ignore[misc]
    assert st.singularity[0].sigma_min > 0.06
