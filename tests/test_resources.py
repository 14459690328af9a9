"""The package data of ``qprate/data/`` and :mod:`qprate.resources`.

Every shipped file that a generator writes equals what the generator writes now (run into a
temporary folder): XML and URDF byte for byte, PNG by decoded pixels (the encoder belongs to
OpenCV or zlib, whose bytes may change between versions), ``.npz`` array by array. The other
shipped files are hand-written sources (listed in :data:`HAND_WRITTEN`). Every shipped model
loads, every shipped scenario and task script parses, and the lookups fail with named errors.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import re
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import cv2
import numpy as np
import pytest

import qprate
from qprate import resources
from qprate.errors import ModelLoadError, ProblemSetFormatError, ScenarioError, TaskScriptError
from qprate.models import SHIPPED, load_arm, model_path
from qprate.sim import load_scenario
from qprate.sources.reflection import load_hand_controller
from qprate.tasks import load_beam_task, load_task_script
from qprate.toml_loader import is_cell_task, read_toml

ROOT = Path(__file__).resolve().parents[1]
DATA = resources.data_dir()
#: Shipped files with no generator (paths relative to the data folder, glob patterns).
HAND_WRITTEN = (
    "models/hand_controller.urdf",
    "models/scenes/*.xml",
    "models/scenes/README.md",
    "scenarios/*.toml",
    "tasks/*.toml",
    "tasks/obstacle_sphere.xml",
)


@functools.cache
def _module(relative: str) -> ModuleType:
    """Import (once) a generator script of the repository (``relative`` to its root) as a module."""
    name = "qprate_gen_" + relative.replace("/", "_").removesuffix(".py")
    spec = importlib.util.spec_from_file_location(name, ROOT / relative)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def _files(folder: Path) -> set[str]:
    """Every file under ``folder``, as POSIX paths relative to it."""
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}


def _same_pixels(fresh: Path, shipped: Path) -> None:
    a = cv2.imread(str(fresh), cv2.IMREAD_UNCHANGED)
    b = cv2.imread(str(shipped), cv2.IMREAD_UNCHANGED)
    assert a is not None and b is not None, shipped
    assert a.dtype == b.dtype == np.uint8 and a.shape == b.shape, shipped
    assert np.array_equal(a, b), f"{shipped} is stale: {np.count_nonzero(a != b)} values differ"


#: QP sets record a closed-loop controller; its floating-point results may differ in the last digits
#: between CPUs and library builds, so recorded numbers are compared to this relative tolerance.
RECORDED_RTOL = 1e-9


def _close(x: object, y: object) -> bool:
    """JSON-like values equal, numbers to :data:`RECORDED_RTOL`."""
    if isinstance(x, dict) and isinstance(y, dict):
        return x.keys() == y.keys() and all(_close(x[k], y[k]) for k in x)
    if isinstance(x, list) and isinstance(y, list):
        return len(x) == len(y) and all(_close(a, b) for a, b in zip(x, y, strict=True))
    if isinstance(x, float) or isinstance(y, float):
        return isinstance(x, (int, float)) and isinstance(y, (int, float)) and bool(
            np.isclose(x, y, rtol=RECORDED_RTOL, atol=0.0, equal_nan=True))
    return x == y


def _same_arrays(fresh: Path, shipped: Path) -> None:
    with np.load(fresh, allow_pickle=False) as a, np.load(shipped, allow_pickle=False) as b:
        assert sorted(a.files) == sorted(b.files), shipped
        for key in a.files:
            x, y = a[key], b[key]
            assert x.dtype == y.dtype and x.shape == y.shape, f"{shipped}: {key} differs in dtype or shape"
            if x.dtype.kind in "fc":
                scale = float(np.max(np.abs(y))) if y.size else 0.0
                assert np.allclose(x, y, rtol=RECORDED_RTOL, atol=RECORDED_RTOL * scale, equal_nan=True), \
                    f"{shipped}: {key} differs beyond {RECORDED_RTOL:g} relative"
            elif x.dtype.kind == "U" and x.ndim == 0 and str(y)[:1] in "{[":  # recorded JSON (the meta)
                assert _close(json.loads(str(x)), json.loads(str(y))), f"{shipped}: {key} differs"
            else:
                assert np.array_equal(x, y), f"{shipped}: {key} differs"


def _compare(out: Path, rel_out: str, shipped_rel: str) -> None:
    """Compare generated file ``out/rel_out`` with shipped ``DATA/shipped_rel`` by its kind."""
    fresh, shipped = out / rel_out, DATA / shipped_rel
    assert fresh.is_file() and shipped.is_file(), shipped_rel
    if shipped.suffix == ".png":
        _same_pixels(fresh, shipped)
    elif shipped.suffix == ".npz":
        _same_arrays(fresh, shipped)
    else:
        assert fresh.read_bytes() == shipped.read_bytes(), f"{shipped_rel} is stale"


# ---------------------------------------------------------------------------- the generators
def _models(out: Path) -> dict[str, str]:
    gen = _module("models/generate.py")
    assert gen.DEFAULT_OUT == DATA / "models"
    assert gen.main(["--out", str(out)]) == 0
    return {n: f"models/{n}" for n in gen.generated_files()}


def _textures(out: Path) -> dict[str, str]:
    gen = _module("models/make_textures.py")
    assert gen.OUT.parent == DATA / "models" / "textures"
    assert gen.main(["--out", str(out)]) == 0
    return {gen.FILE_NAME: f"models/textures/{gen.FILE_NAME}"}


def _beam_assets(out: Path) -> dict[str, str]:
    gen = _module("problems/make_beam_insertion_assets.py")
    assert gen.DEFAULT_OUT == DATA
    assert gen.main(["--out", str(out)]) == 0
    names = ("models/textures/aruco_4x4_50_id1.png", "models/textures/aruco_4x4_50_id2.png",
             "models/textures/aruco_4x4_50_id3.png", "models/textures/aruco_4x4_50_id4.png",
             "tasks/beam_node_a_ref.png", "tasks/beam_node_b_ref.png")
    return {n: n for n in names}


def _qpsets(out: Path) -> dict[str, str]:
    gen = _module("studies/solvers/make_problem_sets.py")
    assert gen.DEFAULT_OUT == DATA / "qpsets"
    gen.main(["--out", str(out)])
    return {f"{n}.npz": f"qpsets/{n}.npz" for n in ("teleop_panda", "singular_puma", "dual_panda_chain")}


GENERATORS: dict[str, Callable[[Path], dict[str, str]]] = {
    "models/generate.py": _models,
    "models/make_textures.py": _textures,
    "problems/make_beam_insertion_assets.py": _beam_assets,
    "studies/solvers/make_problem_sets.py": _qpsets,
}


@pytest.mark.parametrize("generator", list(GENERATORS))
def test_shipped_files_are_what_the_generator_writes(generator: str, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    written = GENERATORS[generator](tmp_path)
    capsys.readouterr()
    assert _files(tmp_path) == set(written), "the generator writes files the test does not compare"
    for rel_out, shipped_rel in written.items():
        _compare(tmp_path, rel_out, shipped_rel)
    print(f"{generator}: {len(written)} shipped files reproduced")


def test_every_shipped_file_has_a_generator_or_is_a_source() -> None:
    generated = {
        *(f"models/{n}.{ext}" for n in ("panda", "puma560", "dual_panda", "quad_panda") for ext in ("urdf", "xml")),
        "models/textures/aruco_4x4_50_id0.png", "models/textures/aruco_4x4_50_id1.png",
        "models/textures/aruco_4x4_50_id2.png", "models/textures/aruco_4x4_50_id3.png",
        "models/textures/aruco_4x4_50_id4.png", "tasks/beam_node_a_ref.png", "tasks/beam_node_b_ref.png",
        "qpsets/teleop_panda.npz", "qpsets/singular_puma.npz", "qpsets/dual_panda_chain.npz",
    }
    shipped = _files(DATA)
    sources = {f for f in shipped if any(Path(f).match(pattern) and f.count("/") == pattern.count("/")
                                         for pattern in HAND_WRITTEN)}
    assert generated <= shipped
    assert shipped - sources == generated, sorted(shipped - sources - generated)
    assert {f"models/{n}.urdf" for n in SHIPPED} <= generated  # every load_arm model is generated


# ---------------------------------------------------------------------------- the shipped files load
def test_data_folder_is_the_package_s_own() -> None:
    assert DATA == Path(qprate.__file__).resolve().parent / "data"
    assert resources.models_dir() == DATA / "models"
    assert (resources.tasks_dir(), resources.scenarios_dir(), resources.qpsets_dir()) == (
        DATA / "tasks", DATA / "scenarios", DATA / "qpsets")


@pytest.mark.parametrize("name", list(SHIPPED))
def test_every_shipped_model_loads(name: str) -> None:
    gen = _module("models/generate.py")
    dof = len(gen.ROBOTS[name].arm.joints)
    for kind in ("urdf", "mjcf"):
        assert model_path(name, kind).parent == DATA / "models"
        for prefix in SHIPPED[name]:
            arm = load_arm(name, prefix, kind)
            assert arm.nv == dof and (arm.base_frame, arm.wrist_frame) == (f"{prefix}base", f"{prefix}wrist")


def test_hand_controller_loads() -> None:
    arm = load_hand_controller()
    assert arm.nv == 6


def test_every_shipped_scenario_parses() -> None:
    shipped = resources.shipped_scenarios()
    assert {"reach_panda", "reach_puma"} <= set(shipped)
    assert list(shipped) == sorted(shipped)
    for name, path in shipped.items():
        assert path == DATA / "scenarios" / f"{name}.toml" and resources.scenario_file(name) == path
        scenario = load_scenario(path)
        assert scenario.source_file == str(path) and scenario.duration > 0.0


def test_every_shipped_task_script_parses() -> None:
    shipped = resources.shipped_tasks()
    assert set(shipped) >= {"beam_insertion", "regrasp_beam", "shared_control_panda", "hybrid_table_panda"}
    for name, path in shipped.items():
        assert resources.task_file(name) == path
        if is_cell_task(read_toml(path)):
            assert len(load_beam_task(path).phases) >= 1, name
        else:
            assert len(load_task_script(path).phases) >= 1, name


def test_every_shipped_qpset_is_found_by_name() -> None:
    shipped = resources.shipped_qpsets()
    assert set(shipped) == {"teleop_panda", "singular_puma", "dual_panda_chain"}
    for name, path in shipped.items():
        assert resources.qpset_file(name) == resources.qpset_file(f"{name}.npz") == path


# ---------------------------------------------------------------------------- errors are named
def test_unknown_names_raise_naming_the_shipped_ones(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"no shipped scenario named 'reach_pandas'.*reach_panda"):
        resources.scenario_file("reach_pandas")
    with pytest.raises(TaskScriptError, match=r"no shipped task script named 'beam'.*beam_insertion"):
        resources.task_file("beam")
    with pytest.raises(ProblemSetFormatError, match=r"no shipped QP problem set named 'teleop'.*teleop_panda"):
        resources.qpset_file("teleop")
    missing = tmp_path / "missing.toml"
    with pytest.raises(ScenarioError, match=r"does not exist.*reach_panda"):
        resources.scenario_file(missing)
    with pytest.raises(ScenarioError, match="is not a file"):
        resources.scenario_file(tmp_path)
    with pytest.raises(TaskScriptError, match="does not exist"):
        resources.task_file(str(missing))
    with pytest.raises(TaskScriptError, match=r"does not exist \(the shipped task script is named 'regrasp_beam'"):
        resources.task_file("regrasp_beam.toml")  # a shipped name with its extension, not a file here
    with pytest.raises(ScenarioError, match="must be a name or a path; got int"):
        resources.scenario_file(3)  # type: ignore[arg-type]
    own = tmp_path / "mine.toml"
    own.write_text("")
    assert resources.scenario_file(own) == own == resources.task_file(str(own))


@pytest.mark.parametrize("kind", ["missing", "file"])
def test_models_override_must_be_a_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, kind: str) -> None:
    folder = tmp_path / "m"
    if kind == "file":
        folder.write_text("")
    monkeypatch.setenv("QPRATE_MODELS", str(folder))
    state = "does not exist" if kind == "missing" else "is a file, not a folder"
    with pytest.raises(ModelLoadError, match=re.escape(f"QPRATE_MODELS names folder '{folder}', which {state}")):
        resources.models_dir()
    folder.unlink(missing_ok=True)
    folder.mkdir()
    assert resources.models_dir() == folder
    with pytest.raises(ModelLoadError, match=re.escape("has no model file 'panda.urdf'")):
        model_path("panda")


def test_data_outside_the_file_system_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    archive = tmp_path / "qprate.zip"
    with zipfile.ZipFile(archive, "w") as z:
        z.writestr("qprate/data/models/panda.urdf", "<robot/>")
    monkeypatch.setattr(resources, "files", lambda package: zipfile.Path(archive, f"{package}/"))
    with pytest.raises(ModelLoadError, match="not a file-system folder"):
        resources.data_dir()
    with pytest.raises(ModelLoadError, match="not a file-system folder"):
        resources.scenario_file("reach_panda")
    monkeypatch.setattr(resources, "files", lambda package: tmp_path / package)
    with pytest.raises(ModelLoadError, match=r"data folder .* is missing"):
        resources.models_dir()
    (tmp_path / "qprate" / "data").mkdir(parents=True)
    with pytest.raises(ModelLoadError, match="has no 'scenarios' folder"):
        resources.shipped_scenarios()
