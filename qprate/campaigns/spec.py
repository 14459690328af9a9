"""Campaign specs: a beam cell task script and the axes to sweep, read strictly from TOML.

A campaign spec (format in ``docs/campaigns.md``; shipped ones in ``problems/campaigns/``)
names a cell task script (``task``: a shipped task's name, or a path relative to the spec)
and the axes of the sweep:

* ``[axes]``: ``resolver`` (``"qp"``, ``"reference"``), ``seed`` (of the start perturbation),
  ``start_position`` [m] and ``start_angle_deg`` [deg] (bounds of the seeded start offset of
  :func:`~qprate.multiarm.beam_insertion.perturbed_start`), ``grasp_position`` [m] and
  ``grasp_angle_deg`` [deg] (size of the grasp / MRF calibration error), ``sensor_bias_force``
  [N] and ``sensor_bias_torque`` [N m] (size of each F/T sensor's constant bias) and
  ``contact_stiffness`` [N/m] (sockets on springs, :mod:`qprate.campaigns.contact`). An axis
  left out takes the task's value (resolver, seed, perturbation) or none (the others).
* ``[[gain]]`` tables: an axis of gains, ``name`` (its column), ``phase`` (a phase of the task,
  or ``"fma"`` for the task's FMA gains ``[fma] gains``), ``components`` (indices 0-5 of the
  six gains it sets, default all) and its ``values``.

Each axis is a grid or a seeded random sample: a value, a list, ``{ range = [a, b] }``
(integers ``a .. b - 1``), ``{ linspace = [lo, hi], count = n }``,
``{ logspace = [lo, hi], count = n }`` (geometric), ``{ uniform = [lo, hi], count = n, seed = s }``,
``{ log_uniform = [lo, hi], count = n, seed = s }`` or, for ``seed``,
``{ sample = n, seed = s }`` (``n`` distinct seeds). The runs are the Cartesian product of
all axes, each a :class:`RunParams` with a stable id (a hash of its parameters and of the
task file's bytes). ``[run]`` sets ``retries`` (resubmissions of a run whose worker died) and
``batch`` (finished runs per written results part), ``[report]`` the gain axis of the
stability map (``stability_gain``).

Every problem raises :class:`~qprate.errors.ScenarioError` whose message names the spec
file and the field (dotted, e.g. ``"axes.seed.range"``) and what is allowed, and whose
``field`` attribute is that name, before any run starts.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError
from ..sim.scenario import _MISSING, _Table
from ..toml_loader import SEED_RANGE, check_name, read_toml
from .columns import RESULT_COLUMNS

#: The axes of ``[axes]`` in the order of the product: name -> (type, unit, lowest, highest).
AXES: dict[str, tuple[str, str, float, float]] = {
    "resolver": ("str", "", 0.0, 0.0),
    "seed": ("int", "", float(SEED_RANGE[0]), float(SEED_RANGE[1])),
    "start_position": ("float", "m", 0.0, 0.1),
    "start_angle_deg": ("float", "deg", 0.0, 30.0),
    "grasp_position": ("float", "m", 0.0, 0.05),
    "grasp_angle_deg": ("float", "deg", 0.0, 10.0),
    "sensor_bias_force": ("float", "N", 0.0, 100.0),
    "sensor_bias_torque": ("float", "N m", 0.0, 10.0),
    "contact_stiffness": ("float", "N/m", 1.0, 1e7),
}
#: Resolver modes.
RESOLVERS = ("qp", "reference")
#: Largest gain value an axis may set.
GAIN_MAX = 1e3
#: Most runs a campaign may have, most values one axis may have.
RUNS_MAX = 100_000
VALUES_MAX = 10_000
#: Bounds of ``[run] retries`` and ``[run] batch``.
RETRIES_RANGE = (0, 10)
BATCH_RANGE = (1, 10_000)
_SAMPLE_KEYS = ("range", "linspace", "logspace", "uniform", "log_uniform", "sample")


@dataclass(frozen=True)
class GainAxis:
    """An axis of gains: ``values`` set components ``components`` of phase ``phase``'s six gains.

    Attributes:
        name: the column name of the results.
        phase: a phase name of the task, or ``"fma"`` for the task's FMA gains.
        components: indices 0-5 (forces x, y, z, moments x, y, z) the value is written into.
        values: the axis's values (``K_P``, ``K_V`` [1/s]; ``K_F`` [m/(N s)] or [1/(N m s)]).
    """

    name: str
    phase: str
    components: tuple[int, ...]
    values: tuple[float, ...]


@dataclass(frozen=True)
class RunParams:
    """The parameters of one run; its :attr:`run_id` is a hash of them (module doc).

    Attributes:
        task: the task script: a shipped task's name or an absolute path (where the workers read it).
        task_label: the task as the spec names it (a name, or a path relative to the spec).
        task_name / task_sha: its ``name`` and the SHA-256 of its file's bytes.
        resolver / seed / start_position / start_angle_deg / grasp_position / grasp_angle_deg /
        sensor_bias_force / sensor_bias_torque / contact_stiffness: the axes of ``[axes]``
            (units in :data:`AXES`; ``contact_stiffness`` None for the task's rigid sockets).
        gains: per gain axis ``(name, phase, components, value)``.
    """

    task: str
    task_label: str
    task_name: str
    task_sha: str
    resolver: str
    seed: int
    start_position: float
    start_angle_deg: float
    grasp_position: float
    grasp_angle_deg: float
    sensor_bias_force: float
    sensor_bias_torque: float
    contact_stiffness: float | None
    gains: tuple[tuple[str, str, tuple[int, ...], float], ...] = ()

    @property
    def run_id(self) -> str:
        """16 hex digits of the SHA-256 of the parameters (the task by name and content, not by path)."""
        data = asdict(self)
        data.pop("task")
        data.pop("task_label")
        data["gains"] = [[n, p, list(c), v] for n, p, c, v in self.gains]
        text = json.dumps(data, sort_keys=True, allow_nan=False)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]

    def columns(self) -> dict[str, Any]:
        """The parameters as result columns (each gain axis under its name)."""
        row: dict[str, Any] = {k: getattr(self, k) for k in ("task_name", "task_sha", *AXES)}
        row["task"] = self.task_label
        row.update({name: value for name, _, _, value in self.gains})
        return row


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign spec (module doc).

    Attributes:
        name / description: of the campaign.
        path: the spec file (None for a spec parsed from a mapping).
        task: the task script (a shipped name or an absolute path).
        task_label: the task as the spec names it.
        task_name / task_sha: the task's name and the SHA-256 of its file.
        phases: ``(name, kind)`` of the task's phases, in order.
        control_rate: the task's control rate [Hz].
        axes: per axis of :data:`AXES` its values (defaults filled in).
        gains: the gain axes.
        retries: resubmissions of a run whose worker died.
        batch: finished runs per results part.
        stability_gain: the gain axis of the stability map, or None.
        text: the spec file's text (kept with the results).
    """

    name: str
    description: str
    path: Path | None
    task: str
    task_label: str
    task_name: str
    task_sha: str
    phases: tuple[tuple[str, str], ...]
    control_rate: float
    axes: dict[str, tuple[Any, ...]]
    gains: tuple[GainAxis, ...]
    retries: int = 2
    batch: int = 10
    stability_gain: str | None = None
    text: str = field(default="", repr=False)

    def runs(self) -> list[RunParams]:
        """Every run: the Cartesian product of the axes (``[axes]`` in :data:`AXES` order, then the gains)."""
        names = list(AXES)
        lists = [self.axes[n] for n in names] + [g.values for g in self.gains]
        out = []
        for combo in itertools.product(*lists):
            base = dict(zip(names, combo[: len(names)], strict=True))
            gains = tuple((g.name, g.phase, g.components, float(v))
                          for g, v in zip(self.gains, combo[len(names):], strict=True))
            out.append(RunParams(self.task, self.task_label, self.task_name, self.task_sha, gains=gains, **base))
        return out

    @property
    def run_count(self) -> int:
        """The number of runs."""
        return math.prod(len(v) for v in self.axes.values()) * math.prod(len(g.values) for g in self.gains)


# ---------------------------------------------------------------------------- loading
@contextmanager
def _named(path: Path | None) -> Iterator[None]:
    """Re-raise a field reader's :class:`ScenarioError` naming the spec file."""
    where = "campaign spec" if path is None else f"campaign spec {str(path)!r}:"
    try:
        yield
    except ScenarioError as exc:
        text = str(exc).replace("scenario field", "field")
        if not text.startswith("campaign spec"):
            text = f"{where} {text}"
        raise ScenarioError(text, exc.field) from exc


def _error(name: str, message: str) -> ScenarioError:
    return ScenarioError(f"field {name!r} {message}", name)


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and check a campaign spec (TOML; module doc).

    Raises:
        ScenarioError: unreadable file, bad TOML, or a missing, mistyped, out-of-range or
            unknown field (named, with the file), or a task script that does not load.
    """
    path = Path(path)
    with _named(path):
        data = read_toml(path, ScenarioError, "campaign spec")
        return parse_spec(data, path=path, text=path.read_text(encoding="utf-8"))


def parse_spec(data: Mapping[str, Any], *, path: Path | None = None, text: str = "") -> CampaignSpec:
    """Check a campaign spec given as a parsed TOML mapping (see :func:`load_spec`).

    Args:
        data: the parsed document.
        path: the spec file: task paths are relative to its folder (default the working folder).
        text: the file's text, kept with the results.
    """
    from ..tasks.cell_script import load_beam_task

    with _named(path):
        top = _Table(data, "")
        name = check_name(top.string("name", path.stem if path is not None else "campaign"), "name")
        description = top.string("description", "")
        task_text = top.string("task")
        task_path = _task_path(task_text, path)
        try:
            task = load_beam_task(task_path)
        except ScenarioError as exc:
            raise _error("task", f"= {task_text!r} does not load: {exc}") from exc
        sha = hashlib.sha256(task_path.read_bytes()).hexdigest()
        task_ref = task_text if _is_name(task_text) else str(task_path.resolve())
        raw_axes = top.table("axes", False) or _Table({}, "axes")
        axes = {n: _axis(raw_axes, n, task) for n in AXES}
        raw_axes.finish()
        phases = {p.name: p for p in task.phases}
        gains = _gain_axes(top.raw("gain", False), phases, task.fma_margin is not None)
        run = top.table("run", False) or _Table({}, "run")
        retries = run.integer("retries", 2, RETRIES_RANGE)
        batch = run.integer("batch", 10, BATCH_RANGE)
        run.finish()
        report = top.table("report", False) or _Table({}, "report")
        stability = report.string("stability_gain", "") or None
        report.finish()
        names = [g.name for g in gains]
        if stability is not None and stability not in names:
            raise _error("report.stability_gain", f"= {stability!r} names no gain axis; gain axes: {names}")
        if stability is None:
            stability = next((g.name for g in gains if g.phase in phases and phases[g.phase].kind == "force"), None)
        top.finish()
        spec = CampaignSpec(name, description, path, task_ref, task_text, task.name, sha,
                            tuple((p.name, p.kind) for p in task.phases), task.control_rate, axes, tuple(gains),
                            retries, batch, stability, text)
        if spec.run_count > RUNS_MAX:
            raise _error("axes", f"give {spec.run_count} runs (the product of the axes); at most {RUNS_MAX} are "
                                 "allowed")
    return spec


def _is_name(text: str) -> bool:
    return not (text.endswith(".toml") or "/" in text or "\\" in text)


def _task_path(text: str, spec_path: Path | None) -> Path:
    """The task script's file: a shipped name (:func:`qprate.resources.task_file`) or a path relative to the spec."""
    if _is_name(text):
        from ..resources import task_file

        try:
            return task_file(text)
        except ScenarioError as exc:
            raise _error("task", f"names no shipped task script: {exc}") from exc
    p = Path(text)
    if not p.is_absolute() and spec_path is not None:
        p = spec_path.parent / p
    if not p.is_file():
        raise _error("task", f"= {text!r}: no such file ({str(p)!r}); give a shipped task's name or a path "
                             "relative to the spec file")
    return p


def _axis(axes: _Table, name: str, task: Any) -> tuple[Any, ...]:
    """The values of axis ``name`` (its default when the spec leaves it out)."""
    kind, unit, low, high = AXES[name]
    where = f"axes.{name}"
    if name not in axes.data:
        axes.seen.add(name)
        defaults = {"resolver": task.resolver, "seed": task.seed, "start_position": task.perturbation[0],
                    "start_angle_deg": float(np.rad2deg(task.perturbation[1])), "contact_stiffness": None}
        return (defaults.get(name, 0.0),)
    value = axes.raw(name, True)
    if kind == "str":
        values = [value] if isinstance(value, str) else value
        if not isinstance(values, list) or not values or any(v not in RESOLVERS for v in values):
            raise _error(where, f"must be a mode or a list of modes from {list(RESOLVERS)}; got {value!r}")
        return _distinct(tuple(values), where)
    values = _values(value, where, kind)
    for v in values:
        if not low <= v <= high:
            raise _error(where, f"has value {v:g}; allowed: {low:g} <= value <= {high:g}"
                                + (f" [{unit}]" if unit else ""))
    return _distinct(tuple(int(v) if kind == "int" else float(v) for v in values), where)


def _distinct(values: tuple[Any, ...], where: str) -> tuple[Any, ...]:
    if len(set(values)) != len(values):
        raise _error(where, f"repeats a value ({values}); the values of an axis must be distinct")
    if len(values) > VALUES_MAX:
        raise _error(where, f"has {len(values)} values; at most {VALUES_MAX} are allowed")
    return values


def _number(value: Any, where: str, kind: str) -> float:
    ok = isinstance(value, int) if kind == "int" else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok or not math.isfinite(float(value)):
        raise _error(where, f"must be {'an integer' if kind == 'int' else 'a finite number'}; got {value!r}")
    return value


def _values(value: Any, where: str, kind: str) -> list[Any]:
    """A grid or sample of numbers: a value, a list or one of the tables of the module doc."""
    if isinstance(value, list):
        if not value:
            raise _error(where, "is an empty list; give at least one value")
        return [_number(v, f"{where}[{k}]", kind) for k, v in enumerate(value)]
    if not isinstance(value, Mapping):
        return [_number(value, where, kind)]
    keys = [k for k in _SAMPLE_KEYS if k in value]
    allowed = ["range", "sample"] if kind == "int" else ["linspace", "logspace", "uniform", "log_uniform"]
    if len(keys) != 1 or keys[0] not in allowed:
        raise _error(where, f"must be a value, a list, or a table with one of {allowed}; got keys {sorted(value)}")
    key = keys[0]
    t = _Table(value, where)
    if key == "range":
        a, b = (int(_number(x, f"{where}.range", "int")) for x in _pair(t.raw("range", True), f"{where}.range"))
        if b <= a or b - a > VALUES_MAX:
            raise _error(f"{where}.range", f"= [{a}, {b}] must have a < b and at most {VALUES_MAX} values")
        t.finish()
        return list(range(a, b))
    count = t.integer("sample" if key == "sample" else "count", 1, (1, VALUES_MAX))
    if "seed" not in value and key in ("sample", "uniform", "log_uniform"):
        raise _error(f"{where}.seed", "is missing: a random sample needs its seed")
    if key == "sample":
        rng = np.random.default_rng(t.integer("seed", 0, SEED_RANGE))
        t.finish()
        return [int(s) for s in rng.choice(SEED_RANGE[1] + 1, size=count, replace=False)]
    lo, hi = (float(_number(x, f"{where}.{key}", "float")) for x in _pair(t.raw(key, True), f"{where}.{key}"))
    if hi < lo or (key in ("logspace", "log_uniform") and lo <= 0.0):
        raise _error(f"{where}.{key}", f"= [{lo:g}, {hi:g}] must have low <= high"
                                       + (" and low > 0" if key.startswith("log") else ""))
    if key in ("linspace", "logspace"):
        t.finish()
        grid = np.linspace(lo, hi, count) if key == "linspace" else np.geomspace(lo, hi, count)
        return [float(v) for v in grid]
    rng = np.random.default_rng(t.integer("seed", 0, SEED_RANGE))
    t.finish()
    sample = rng.uniform(lo, hi, count) if key == "uniform" else np.exp(rng.uniform(math.log(lo), math.log(hi), count))
    return [float(v) for v in sample]


def _pair(value: Any, where: str) -> tuple[Any, Any]:
    if not isinstance(value, list) or len(value) != 2:
        raise _error(where, f"must be a list of two numbers [low, high]; got {value!r}")
    return value[0], value[1]


def _gain_axes(raw: Any, phases: Mapping[str, Any], fma_margin: bool = False) -> list[GainAxis]:
    if raw is _MISSING:
        return []
    if not isinstance(raw, list):
        raise _error("gain", "must be an array of tables ([[gain]])")
    out: list[GainAxis] = []
    for k, item in enumerate(raw):
        where = f"gain[{k}]"
        t = _Table(item, where)
        name = check_name(t.string("name"), f"{where}.name")
        if name in AXES or name in {g.name for g in out} or name in RESULT_COLUMNS or name.startswith(_PREFIXES):
            raise _error(f"{where}.name", f"= {name!r} is taken (an axis, another gain axis or a result column)")
        phase = t.string("phase")
        if phase != "fma" and phase not in phases:
            raise _error(f"{where}.phase", f"= {phase!r} names no phase of the task; phases: {list(phases)} or 'fma'")
        if phase == "fma" and fma_margin:
            raise _error(f"{where}.phase", "= 'fma': the task chooses its FMA gains from [fma] margin (no gains to "
                                           "sweep); sweep a task whose [fma] names gains")
        if phase != "fma" and getattr(phases[phase], "margin", None) is not None:
            raise _error(f"{where}.phase", f"= {phase!r} chooses its gains from a margin (no gains to sweep); sweep a "
                                           "phase that names gains, or give the phase gains instead of the margin")
        comps_raw = t.raw("components", False)
        comps = tuple(range(6)) if comps_raw is _MISSING else _components(comps_raw, f"{where}.components")
        values = _values(t.raw("values", True), f"{where}.values", "float")
        for v in values:
            if not 0.0 <= v <= GAIN_MAX:
                raise _error(f"{where}.values", f"has value {v:g}; gains must be in [0, {GAIN_MAX:g}]")
        t.finish()
        out.append(GainAxis(name, phase, comps, _distinct(tuple(float(v) for v in values), f"{where}.values")))
    return out


def _components(value: Any, where: str) -> tuple[int, ...]:
    if (not isinstance(value, list) or not value or len(set(map(repr, value))) != len(value)
            or any(isinstance(c, bool) or not isinstance(c, int) or not 0 <= c <= 5 for c in value)):
        raise _error(where, f"must be a list of distinct indices 0-5 (forces x, y, z, moments x, y, z); got {value!r}")
    return tuple(sorted(value))


#: Prefixes of result columns a gain axis's name may not start with.
_PREFIXES = ("duration_", "version_")

__all__ = ["AXES", "RESOLVERS", "RUNS_MAX", "CampaignSpec", "GainAxis", "RunParams", "load_spec", "parse_spec"]
