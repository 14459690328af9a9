"""The ``qprate`` command line under hostile input: one line on stderr, exit status 2, no traceback.

Most reproductions go through :func:`qprate.cli.main`; the section "as a Unix tool" runs the
console entry (``python -m qprate``) in a subprocess. Bad input (a scenario or task field,
an option, the output folder, ``QPRATE_MODELS``) is refused before any work with exit status 2
and one line ``qprate <command>: error: ...`` naming the file, the field and what is allowed;
an unexpected internal error exits with status 1 and one line pointing to ``--debug``; files
are written only inside the output folder, and a file of an earlier run only with ``--force``.
Runs are a few control steps long.
"""

from __future__ import annotations

import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

import qprate.cli_run
import qprate.sim.scenario
from qprate.cli import COMMANDS, claim_output, main
from qprate.errors import ModelLoadError, OutputPathError, QprateError, ScenarioError, TaskScriptError
from qprate.resources import scenario_file, shipped_scenarios, task_file
from qprate.sim import load, load_scenario
from qprate.sim.log import check_output_folder, output_file
from qprate.tasks import load_task_script
from qprate.tasks.cell_script import load_beam_task

PUMA = scenario_file("reach_puma")
SHARED = task_file("shared_control_panda")
BEAM = task_file("beam_insertion")


def _error_line(capsys: pytest.CaptureFixture[str], rc: int, command: str, *needles: str) -> str:
    """Assert exit status 2 and exactly one ``qprate <command>: error:`` line holding ``needles``."""
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith(f"qprate {command}: error: "), lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def _scenario(tmp_path: Path, old: str, new: str, name: str = "s.toml") -> Path:
    """A copy of the PUMA reach scenario in ``tmp_path`` with ``old`` replaced by ``new``."""
    text = PUMA.read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path


def _task(tmp_path: Path, old: str, new: str) -> Path:
    """A copy of the shared-control task script in ``tmp_path`` (its scene file by absolute path)."""
    text = SHARED.read_text().replace('file = "obstacle_sphere.xml"',
                                      f'file = "{(SHARED.parent / "obstacle_sphere.xml").as_posix()}"')
    assert old in text
    path = tmp_path / "task.toml"
    path.write_text(text.replace(old, new))
    return path


def _files(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*")}


# ---------------------------------------------------------------------- 6. output paths stay inside
@pytest.mark.parametrize("name", ["/abs/dir", "../x", "a/b", "..", ".hidden", "", "x" * 65])
def test_scenario_name_that_is_not_a_plain_name_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                           name: str) -> None:
    path = _scenario(tmp_path, 'name = "reach_puma"', f'name = "{name}"')
    before = _files(tmp_path)
    rc = main(["run", str(path), "--out", str(tmp_path / "o"), "--no-progress"])
    _error_line(capsys, rc, "run", "'name'", "letters, digits")
    assert _files(tmp_path) == before  # nothing written, not even the output folder
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.field == "name"


def test_default_out_of_a_bad_name_writes_nowhere(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    path = _scenario(tmp_path, 'name = "reach_puma"', 'name = "../x"')
    monkeypatch.chdir(tmp_path)
    _error_line(capsys, main(["run", str(path), "--no-progress"]), "run", "'name'")
    assert not (tmp_path / "x").exists() and not (tmp_path / "out").exists()


def test_file_stem_that_cannot_be_a_name_needs_a_name_field(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    path = _scenario(tmp_path, 'name = "reach_puma"\n', "", name="...toml")  # stem ".."
    _error_line(capsys, main(["run", str(path), "--out", str(tmp_path / "o")]), "run", "'name' is missing")


def test_task_phase_name_is_checked_as_a_path_component(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _task(tmp_path, 'name = "steer"', 'name = "../../steer"')
    rc = main(["run", str(path), "--out", str(tmp_path / "o"), "--no-progress"])
    _error_line(capsys, rc, "run", "task script field 'phase[0].name'")
    with pytest.raises(TaskScriptError) as info:
        load_task_script(path)
    assert info.value.field == "phase[0].name"


def test_output_file_through_a_symbolic_link_out_of_the_folder_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, elsewhere = tmp_path / "o", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    (out / "log.npz").symlink_to(elsewhere / "log.npz")
    rc = main(["run", str(PUMA), "--out", str(out), "--duration", "0.01", "--no-progress"])
    _error_line(capsys, rc, "run", "'log.npz'", "outside the output folder")
    assert list(elsewhere.iterdir()) == []
    with pytest.raises(OutputPathError):
        output_file(out, "../log.npz")


def test_run_writes_only_inside_the_default_output_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(PUMA), "--duration", "0.01", "--no-progress"]) == 0
    out = tmp_path / "out" / "reach_puma"
    written = _files(tmp_path)
    assert out / "log.npz" in written
    assert all(p == tmp_path / "out" or p.is_relative_to(out) for p in written), written
    assert capsys.readouterr().err == ""


# ---------------------------------------------------------------------- 7. qprate demo
@pytest.mark.parametrize(("argv", "needle"), [
    (["--single-arm", "--rate", "0"], "--rate"),
    (["--single-arm", "--rate", "1e-6"], "--rate"),
    (["--single-arm", "--every", "0"], "--every"),
    (["--single-arm", "--duration", "nan"], "--duration"),
    (["--single-arm", "--duration", "1e12"], "--duration"),
    (["--single-arm", "--twist", "nan", "0", "0", "0", "0", "0"], "--twist"),
    (["--seed", "-1"], "--seed"),
    (["--every", "x"], "--every"),
    (["--resolver", "fast"], "--resolver"),
])
def test_demo_bad_option_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str],
                                     needle: str) -> None:
    rc = main(["demo", "--out", str(tmp_path / "o"), *argv])
    _error_line(capsys, rc, "demo", needle)
    assert not (tmp_path / "o").exists()


def test_demo_missing_task_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["demo", "--task", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")])
    _error_line(capsys, rc, "demo", "nope.toml", "does not exist", "shipped task scripts: beam_insertion")
    assert not (tmp_path / "o").exists()


def test_demo_out_that_is_a_file_is_refused_first(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    hostname = tmp_path / "hostname"
    hostname.write_text("box\n")
    rc = main(["demo", "--task", str(tmp_path / "nope.toml"), "--out", str(hostname)])
    _error_line(capsys, rc, "demo", f"--out {str(hostname)!r} is a file")
    assert hostname.read_text() == "box\n"


def test_demo_cell_task_out_of_range_names_the_field(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for old, new, field in (("control_rate = 250.0", "control_rate = 1e-6", "control_rate"),
                            ("seed = 0", "seed = -1", "seed"),
                            ("width = 640", "width = " + "9" * 400, "camera.width"),
                            ("dt = 0.01, max_rate_change", "dt = 1e-300, max_rate_change", "phase[0].joystick.dt"),
                            ("timeout = 4.0", "timeout = 1e12", "phase[0].timeout")):
        path = tmp_path / "beam.toml"
        path.write_text(BEAM.read_text().replace(old, new, 1))
        rc = main(["demo", "--task", str(path), "--out", str(tmp_path / "o")])
        _error_line(capsys, rc, "demo", f"'{field}'")
        with pytest.raises(TaskScriptError) as info:
            load_beam_task(path)
        assert info.value.field == field


# ---------------------------------------------------------------------- 8. qprate run
def test_run_non_utf8_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(PUMA.read_bytes().replace(b"PUMA 560:", b"PUMA 560 \xe9:"))
    _error_line(capsys, main(["run", str(path), "--out", str(tmp_path / "o")]), "run", "not UTF-8", "latin1.toml")
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(path)


@pytest.mark.parametrize(("old", "new", "field"), [
    ("seed = 11", "seed = -1", "seed"),
    ("seed = 11", "seed = 4294967296", "seed"),
    ("seed = 11", "seed = " + "9" * 400, "seed"),
    ("duration = 5.0", "duration = " + "9" * 400, "duration"),
    ("gains = 3.0", "gains = [" + "9" * 400 + ", 1, 1, 1, 1, 1]", "controller.gains[0]"),
    ("duration = 5.0", "duration = 1e12", "duration"),
    ("duration = 5.0", "duration = inf", "duration"),
    ("rate = 500.0", "rate = 1e-6", "controller.rate"),
    ("rate = 500.0", "dt = 1e-9", "controller.dt"),
    ("hold = 0.1", "hold = 1e300", "stop.hold"),
])
def test_run_field_out_of_range_names_the_field(tmp_path: Path, capsys: pytest.CaptureFixture[str], old: str,
                                                new: str, field: str) -> None:
    path = _scenario(tmp_path, old, new)
    rc = main(["run", str(path), "--out", str(tmp_path / "o"), "--no-progress"])
    line = _error_line(capsys, rc, "run", f"scenario field '{field}'")
    assert "9" * 50 not in line  # a huge integer is not echoed whole
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.field == field


def test_run_control_steps_are_capped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _scenario(tmp_path, "rate = 500.0", "rate = 10000.0")
    path.write_text(path.read_text().replace("duration = 5.0", "duration = 600.0"))  # 6e6 steps
    rc = main(["run", str(path), "--out", str(tmp_path / "o"), "--no-progress"])
    _error_line(capsys, rc, "run", "scenario field 'duration'", "control steps")


@pytest.mark.parametrize("value", ["nan", "0", "-1", "1e12"])
def test_run_duration_option_out_of_range(tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str) -> None:
    rc = main(["run", str(PUMA), "--out", str(tmp_path / "o"), "--duration", value, "--no-progress"])
    _error_line(capsys, rc, "run", "--duration", "<= 600")


def test_run_joystick_dt_too_small(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _task(tmp_path, "1.5, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]], dt = 0.01",
                 "1.5, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]], dt = 1e-300")
    rc = main(["run", str(path), "--out", str(tmp_path / "o"), "--no-progress"])
    _error_line(capsys, rc, "run", "'phase[0].target.joystick.dt'", ">= 0.0001")
    path = _task(tmp_path, "[[1.0, [0.0, 0.0, 1.0", "[[1e12, [0.0, 0.0, 1.0")
    rc = main(["run", str(path), "--out", str(tmp_path / "o"), "--no-progress"])
    _error_line(capsys, rc, "run", "'phase[0].target.joystick.segments[0]'", "<= 600")


def test_run_task_timeouts_are_capped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _task(tmp_path, "timeout = 6.0", "timeout = 1e12")
    _error_line(capsys, main(["run", str(path), "--out", str(tmp_path / "o")]), "run", "'phase[1].timeout'")
    path = _task(tmp_path, "timeout = 6.0", "timeout = 599.0")
    _error_line(capsys, main(["run", str(path), "--out", str(tmp_path / "o")]), "run", "'phase'", "add up")


def test_run_out_is_checked_before_any_work(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    def no_build(*_: object) -> None:
        raise AssertionError("built before the output folder was checked")

    monkeypatch.setattr(qprate.sim.scenario, "build", no_build)
    afile = tmp_path / "afile"
    afile.write_text("keep\n")
    earlier = tmp_path / "earlier"
    earlier.mkdir()
    (earlier / "wrench.png").write_text("keep\n")
    for out, needle in ((afile, "is a file"), (afile / "sub", "cannot be created"),
                        (Path("/proc/qprate-out"), "cannot be written"), (earlier, "already holds 'wrench.png'")):
        rc = main(["run", str(PUMA), "--out", str(out), "--no-progress"])
        _error_line(capsys, rc, "run", f"--out {str(out)!r}", needle)
    assert afile.read_text() == "keep\n" and (earlier / "wrench.png").read_text() == "keep\n"
    assert sorted(p.name for p in earlier.iterdir()) == ["wrench.png"]


def test_run_out_not_writable(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                              monkeypatch: pytest.MonkeyPatch) -> None:
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):  # privileged user: report the folder as read-only
            real = os.access
            monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if Path(p) == locked else real(p, mode, **kw))
        for out, needle in ((locked, "is a folder that is not writable"), (locked / "new", "cannot be created")):
            rc = main(["run", str(PUMA), "--out", str(out), "--no-progress"])
            _error_line(capsys, rc, "run", f"--out {str(out)!r}", needle)
            with pytest.raises(OutputPathError):
                check_output_folder(out)
        assert list(locked.iterdir()) == []
    finally:
        locked.chmod(0o700)


@pytest.mark.parametrize("kind", ["missing", "file", "empty"])
def test_run_bad_models_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                               monkeypatch: pytest.MonkeyPatch, kind: str) -> None:
    folder = tmp_path / "models"
    if kind == "file":
        folder.write_text("")
    elif kind == "empty":
        folder.mkdir()
    monkeypatch.setenv("QPRATE_MODELS", str(folder))
    rc = main(["run", str(PUMA), "--out", str(tmp_path / "o"), "--no-progress"])
    _error_line(capsys, rc, "run", "QPRATE_MODELS", str(folder))
    with pytest.raises(ModelLoadError, match="QPRATE_MODELS"):
        load_scenario(PUMA)


# ---------------------------------------------------------------------- the top-level handler
def test_usage_errors_are_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main([])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and err.startswith("qprate: error: ")
    rc = main(["run"])
    _error_line(capsys, rc, "run", "scenario")
    rc = main(["run", str(PUMA), "--bogus"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "--bogus" in err


def test_internal_error_is_one_line_pointing_to_debug(capsys: pytest.CaptureFixture[str],
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(_: object) -> int:
        raise RuntimeError("a defect")

    monkeypatch.setattr(qprate.cli_run, "main", broken)
    rc = main(["run", str(PUMA)])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("qprate run: internal error: RuntimeError: a defect") and "--debug" in err
    rc = main(["--debug", "run", str(PUMA)])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" in err and "RuntimeError: a defect" in err


def test_debug_shows_the_traceback_of_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["--debug", "demo", "--single-arm", "--rate", "0", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" in err and "UsageError" in err
    assert err.strip().splitlines()[-1].startswith("qprate demo: error: --rate")


def test_every_error_is_a_qprate_error() -> None:
    for cls in (OutputPathError, ModelLoadError, ScenarioError, TaskScriptError):
        assert issubclass(cls, QprateError)


# ---------------------------------------------------------------------- as a Unix tool (subprocess)
def _cli(*argv: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``python -m qprate ARGV`` (the console entry) and return the finished process."""
    return subprocess.run([sys.executable, "-m", "qprate", *map(str, argv)], capture_output=True, text=True,
                          cwd=cwd, timeout=300, check=False)


def _one_error_line(run: subprocess.CompletedProcess[str], command: str, *needles: str) -> str:
    """Assert exit status 2, exactly one stderr line ``qprate <command>: error: ...`` holding ``needles``."""
    lines = run.stderr.splitlines()
    assert run.returncode == 2, run.stderr
    assert len(lines) == 1, run.stderr
    assert "Traceback" not in run.stderr
    assert lines[0].startswith(f"qprate {command}: error: "), lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def _bad_files(folder: Path) -> dict[str, tuple[Path, tuple[str, ...]]]:
    """Broken copies of the PUMA reach scenario: case -> (file, what its error line must name)."""
    text = PUMA.read_text()
    cases = {
        "syntax": ('duration = 5.0', 'duration = 5.0 x', ("at line {line}, column 16", "not valid TOML")),
        "unknown field": ('seed = 11', 'seed = 11\nspeed = 3', ("'speed'", "is unknown", "allowed", "'seed'")),
        "unknown model": ('model = "puma560"', 'model = "puma9"', ("'robot.model'", "'puma9'", "puma560, panda")),
        "bad value": ('duration = 5.0', 'duration = -1', ("'duration'", "must be > 0 and <= 600", "got -1")),
    }
    out = {}
    for case, (old, new, needles) in cases.items():
        assert old in text
        path = folder / f"{case.replace(' ', '_')}.toml"
        path.write_text(text.replace(old, new, 1))
        line = text[: text.index(old)].count("\n") + 1
        out[case] = (path, (str(path), *(n.format(line=line) for n in needles)))
    return out


def test_each_user_error_is_one_line_naming_file_and_field(tmp_path: Path) -> None:
    for case, (path, needles) in _bad_files(tmp_path).items():
        run = _cli("run", path, "--out", tmp_path / "o")
        print(case, "->", _one_error_line(run, "run", *needles))
    missing = tmp_path / "missing.toml"
    shipped = ", ".join(shipped_scenarios())
    assert {"reach_panda", "reach_puma"} <= set(shipped_scenarios())
    _one_error_line(_cli("run", missing), "run", str(missing), "does not exist", f"shipped scenarios: {shipped}")
    _one_error_line(_cli("run", "reach_pandaa"), "run", "'reach_pandaa'", f"shipped: {shipped}")
    _one_error_line(_cli("demo", "--task", missing, "--out", tmp_path / "o"), "demo", str(missing),
                    "does not exist", "beam_insertion")
    _one_error_line(_cli("demo", "--seed", "-1", "--out", tmp_path / "o"), "demo", "--seed", "[0, 2**32 - 1]")
    _one_error_line(_cli("run", "reach_puma", "--mode", "fast"), "run", "--mode", "'qp', 'reference'")
    assert not (tmp_path / "o").exists()


def test_output_folder_errors_are_one_line(tmp_path: Path) -> None:
    afile = tmp_path / "afile"
    afile.write_text("keep\n")
    _one_error_line(_cli("run", "reach_puma", "--out", "/proc/qprate-out"), "run", "--out '/proc/qprate-out'",
                    "cannot be written", "name a folder you can write to")
    _one_error_line(_cli("run", "reach_puma", "--out", afile), "run", f"--out {str(afile)!r}", "is a file")
    _one_error_line(_cli("demo", "--out", "/proc/qprate-out"), "demo", "--out '/proc/qprate-out'", "cannot be written")
    assert afile.read_text() == "keep\n"


def test_debug_prints_the_traceback(tmp_path: Path) -> None:
    path, needles = _bad_files(tmp_path)["unknown field"]
    run = _cli("--debug", "run", path, "--out", tmp_path / "o")
    assert run.returncode == 2 and "Traceback (most recent call last)" in run.stderr
    assert "ScenarioError" in run.stderr
    last = run.stderr.splitlines()[-1]
    assert last.startswith("qprate run: error: ") and all(n in last for n in needles)


def test_existing_output_is_replaced_only_with_force(tmp_path: Path) -> None:
    out = tmp_path / "o"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")  # a file the run does not write: no reason to refuse
    run = _cli("run", "reach_puma", "--duration", "0.01", "--no-progress", "--out", out)
    assert run.returncode == 0 and run.stderr == "", run.stderr
    first = load(out / "log.npz")
    assert first.steps == 5 and (out / "notes.txt").read_text() == "mine\n"
    (out / "log.npz").write_bytes(b"an earlier run")
    run = _cli("run", "reach_puma", "--duration", "0.01", "--no-progress", "--out", out)
    _one_error_line(run, "run", f"--out {str(out)!r}", "already holds 'log.npz'", "--force")
    assert (out / "log.npz").read_bytes() == b"an earlier run"
    run = _cli("run", "reach_puma", "--duration", "0.01", "--no-progress", "--out", out, "--force")
    assert run.returncode == 0, run.stderr
    again = load(out / "log.npz")
    np.testing.assert_array_equal(again["q"], first["q"])  # the same seeded run, written again
    assert (out / "notes.txt").read_text() == "mine\n"


def test_demo_refuses_to_overwrite_before_any_work(tmp_path: Path) -> None:
    out = tmp_path / "o"
    out.mkdir()
    (out / "summary.txt").write_text("an earlier run\n")
    _one_error_line(_cli("demo", "--out", out), "demo", f"--out {str(out)!r}", "already holds 'summary.txt'",
                    "--force")
    (out / "qp").mkdir()
    (out / "qp" / "joints.png").write_text("an earlier run\n")
    _one_error_line(_cli("demo", "--single-arm", "--out", out), "demo", "already holds 'joints.png'", "--force")
    assert (out / "summary.txt").read_text() == (out / "qp" / "joints.png").read_text() == "an earlier run\n"
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == ["qp", "qp/joints.png", "summary.txt"]


def test_version() -> None:
    run = _cli("--version")
    assert run.returncode == 0 and run.stderr == ""
    assert run.stdout == f"qprate {metadata.version('qprate')}\n"
    assert qprate.__version__ == metadata.version("qprate")  # the source tree and the installed metadata agree


def _installed_commands() -> list[str]:
    import importlib.util

    found = []
    for name, (module, _) in COMMANDS.items():
        try:
            if importlib.util.find_spec(module) is not None:
                found.append(name)
        except ModuleNotFoundError:
            pass
    return found


def test_help_of_every_command() -> None:
    top = _cli("--help")
    assert top.returncode == 0 and top.stderr == ""
    installed = _installed_commands()
    assert {"demo", "run"} <= set(installed)
    for name in COMMANDS:
        assert (f"    {name} " in top.stdout) == (name in installed), (name, top.stdout)
    helps = {}
    for name in installed:
        run = _cli(name, "--help")
        assert run.returncode == 0 and run.stderr == "", (name, run.stderr)
        assert run.stdout.startswith(f"usage: qprate {name} "), run.stdout
        assert "-h, --help" in run.stdout
        helps[name] = " ".join(run.stdout.split())
    demo, run = helps["demo"], helps["run"]
    for needle in ("--out OUT", "(default: out/demo)", "--force", "--resolver {qp,reference}", "(default: 500.0)",
                   "--model {panda,puma560}", "(default: panda)", "[0, 2**32 - 1]"):
        assert needle in demo, needle
    for needle in ("--list", "--force", "--mode {qp,reference}", "(default: out/<scenario name>)", "<= 600"):
        assert needle in run, needle


def test_run_list_prints_the_shipped_scenarios() -> None:
    run = _cli("run", "--list")
    assert run.returncode == 0 and run.stderr == ""
    names = [line.split()[0] for line in run.stdout.splitlines()]
    assert names == list(shipped_scenarios()) and {"reach_panda", "reach_puma"} <= set(names)
    puma = next(line for line in run.stdout.splitlines() if line.startswith("reach_puma "))
    assert puma.split(None, 1)[1] == "PUMA 560: random-ish start to a Cartesian target (reference mode)"


def test_run_missing_scenario_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    _error_line(capsys, main(["run"]), "run", "give a scenario", "--list")


# ---------------------------------------------------------------------- --mode, output claims, dispatcher
def test_mode_option_replaces_the_files_mode(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert load_scenario(PUMA).mode == "reference"
    rc = main(["run", "reach_puma", "--mode", "qp", "--record-qps", "--duration", "0.01", "--no-progress",
               "--out", str(tmp_path / "qp")])
    assert rc == 0
    log = load(tmp_path / "qp" / "log.npz")
    assert log.meta["mode"] == "qp" and set(log["path"].tolist()) <= {"qp", "interior"}
    assert (tmp_path / "qp" / "qps.npz").is_file()
    rc = main(["run", "reach_puma", "--record-qps", "--duration", "0.01", "--no-progress", "--out", str(tmp_path)])
    _error_line(capsys, rc, "run", "--record-qps needs the QP resolver mode", "--mode qp")


def test_claim_output_leaves_no_trace(tmp_path: Path) -> None:
    nested = tmp_path / "a" / "b" / "c"
    paths = claim_output(nested, ["log.npz", "x.png"], force=False)
    assert paths == [nested / "log.npz", nested / "x.png"]
    assert list(tmp_path.iterdir()) == []  # the folders made to test writing are removed again
    nested.mkdir(parents=True)
    (nested / "x.png").write_text("old")
    with pytest.raises(OutputPathError, match=r"already holds 'x\.png'.*--force") as info:
        claim_output(nested, ["log.npz", "x.png"], force=False)
    assert info.value.path == str(nested / "x.png")
    assert claim_output(nested, ["log.npz", "x.png"], force=True) == paths
    assert sorted(p.name for p in nested.iterdir()) == ["x.png"]
    with pytest.raises(OutputPathError, match="outside the output folder"):
        claim_output(nested, ["../log.npz"], force=True)


def test_file_errors_name_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _task(tmp_path, 'name = "steer"', 'name = "../../steer"')
    line = _error_line(capsys, main(["run", str(path), "--out", str(tmp_path / "o")]), "run",
                       f"{path}: task script field 'phase[0].name'")
    assert line.count(str(path)) == 1
    beam = tmp_path / "beam.toml"
    beam.write_text(BEAM.read_text().replace("seed = 0", "seed = -1", 1))
    _error_line(capsys, main(["demo", "--task", str(beam), "--out", str(tmp_path / "o")]), "demo",
                f"{beam}: task script field 'seed'")


def test_missing_command_module_is_left_out_but_a_broken_one_is_reported(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "qprate_test_broken_cmd.py").write_text("import qprate_test_no_such_dependency\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(COMMANDS, "ghost", ("qprate.no_such_package.cli", "a command that is not installed"))
    monkeypatch.setitem(COMMANDS, "broken", ("qprate_test_broken_cmd", "a command whose own import fails"))
    assert main(["--help"]) == 0
    listing = capsys.readouterr().out
    assert "ghost" not in listing and "    broken " in listing and "    run " in listing
    rc = main(["ghost"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("qprate: error: argument COMMAND: invalid choice: 'ghost'"), err
    rc = main(["broken"])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1, err
    assert "ModuleNotFoundError" in err and "qprate_test_no_such_dependency" in err
