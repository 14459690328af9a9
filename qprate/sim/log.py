"""The closed-loop run log and its ``.npz`` file format.

One row per control step ``k`` (``N`` steps, ``nv`` joints of the controlled arm). Frames:
World (inertial), CRF, MRF as in docs/equations.md, "Frames"; poses are ``(4, 4)``
homogeneous matrices ``a_T_b`` [m]; twists ``(v, w)`` [m/s, rad/s]; wrenches ``(f, m)``
[N, N m].

File keys (``numpy.savez_compressed``; load with ``numpy.load`` without pickles):

==========================  ===============  ===========================================================
key                         shape, dtype     meaning [unit]
==========================  ===============  ===========================================================
``format``                  (), str          ``"qprate-runlog"``
``version``                 (), int64        format version, currently 1
``meta``                    (), str          JSON object: scenario name, model, arm, mode, rates, gains
``time``                    (N,) float64     simulated time of the step's measurement [s]
``q``                       (N, nv) float64  encoder readings (measured joints) [rad]
``q_cmd``                   (N, nv) float64  commanded joint angles after the step [rad]
``qdot_cmd``                (N, nv) float64  commanded joint rates of the step [rad/s]
``joint_names``             (nv,) str        the arm's joint names (columns of the joint arrays)
``q_min``, ``q_max``        (nv,) float64    joint position limits [rad] (+-inf for none)
``v_max``                   (nv,) float64    joint rate limits [rad/s]
``world_T_mrf``             (N, 4, 4)        MRF pose from Pinocchio FK of the measured joints [m]
``world_T_mrf_site``        (N, 4, 4)        pose of the MRF-equivalent MuJoCo site (plant side) [m]
``world_T_crf``             (N, 4, 4)        CRF pose used by the step [m]
``target``                  (4, 4) float64   ``CRF_T_DES`` of the position source; NaN-filled if none
``xdot_cmd``                (N, 6) float64   commanded MRF twist (sum of sources), CRF coords [m/s, rad/s]
``source/<name>``           (N, 6) float64   contribution of source ``<name>`` (e.g. ``position``),
                                             CRF coords [m/s, rad/s]; one key per source of the
                                             summing junction, zero rows while it is off or invalid;
                                             ``xdot_cmd`` is their sum
``source_status/<name>``    (N,) str         that source's status each step (``ok``, ``disabled``,
                                             ``stale``, ``no_input``, ``bad_sample``, ...); optional
                                             (absent in logs written before it was added)
``wrench/<sensor>``         (N, 6) float64   F/T reading of sensor ``<sensor>`` (e.g. ``ft``, ``left_ft``):
                                             wrench of the environment on the tool, S coords, about
                                             the S origin, tool weight included [N, N m]
``path``                    (N,) str         resolver path of the step (``lu``, ``pinv``, ``svd``, ``qp``,
                                             ``fallback_reference``, ``zero``)
``status``                  (N,) str         QP solver status (``solved``, ``max_iter``, ...); ``none`` in
                                             reference mode
``solve_time``              (N,) float64     wall time of the resolve call [s]
``sigma_min``               (N,) float64     smallest singular value of the task Jacobian [mixed]
``scaling``                 (N,) float64     rate scaling applied by the resolver [1]
``task_error``              (N,) float64     ``|J qdot - X|`` of the step [mixed m/s, rad/s]
==========================  ===============  ===========================================================

:func:`save` and :func:`load` round-trip every array exactly (same values, shapes, dtypes).

Output folders: :func:`check_output_folder` checks, before any work, that a folder can be
written (it exists as a writable folder, or can be created), and :func:`output_file` gives
the path of a file inside it, refusing any name that would lead outside it (a separator,
``..``, or a symbolic link pointing elsewhere).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..errors import LogFormatError, OutputPathError

FORMAT = "qprate-runlog"
VERSION = 1
STR_DTYPE = "<U24"

#: Per-step keys and their trailing shapes (None marks the joint dimension nv).
STEP_KEYS: dict[str, tuple[int | None, ...]] = {
    "time": (),
    "q": (None,),
    "q_cmd": (None,),
    "qdot_cmd": (None,),
    "world_T_mrf": (4, 4),
    "world_T_mrf_site": (4, 4),
    "world_T_crf": (4, 4),
    "xdot_cmd": (6,),
    "path": (),
    "status": (),
    "solve_time": (),
    "sigma_min": (),
    "scaling": (),
    "task_error": (),
}
STATIC_KEYS = ("joint_names", "q_min", "q_max", "v_max", "target")
_STR_KEYS = ("path", "status")


@dataclass
class RunLog:
    """Arrays of one closed-loop run; see the module docstring for every key, shape and unit.

    Attributes:
        arrays: per-step and static arrays by key (no ``source/``, ``wrench/`` prefixes).
        sources: source name -> ``(N, 6)`` contribution [m/s, rad/s].
        wrenches: sensor name -> ``(N, 6)`` F/T readings [N, N m].
        meta: JSON-serialisable description of the run.
        statuses: source name -> ``(N,)`` status strings (may be empty for old logs).
    """

    arrays: dict[str, np.ndarray]
    sources: dict[str, np.ndarray] = field(default_factory=dict)
    wrenches: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    statuses: dict[str, np.ndarray] = field(default_factory=dict)

    @classmethod
    def allocate(cls, steps: int, joint_names: tuple[str, ...], q_min: np.ndarray, q_max: np.ndarray,
                 v_max: np.ndarray, sources: tuple[str, ...], wrenches: tuple[str, ...],
                 target: np.ndarray | None = None, meta: dict[str, Any] | None = None) -> RunLog:
        """A log with every per-step array preallocated for ``steps`` rows (NaN / empty strings)."""
        nv = len(joint_names)
        arrays: dict[str, np.ndarray] = {}
        for key, tail in STEP_KEYS.items():
            shape = (steps, *(nv if t is None else t for t in tail))
            arrays[key] = np.zeros(shape, dtype=STR_DTYPE) if key in _STR_KEYS else np.full(shape, np.nan)
        arrays["joint_names"] = np.array(joint_names, dtype=str).reshape(nv)
        arrays["q_min"] = np.array(q_min, dtype=float)
        arrays["q_max"] = np.array(q_max, dtype=float)
        arrays["v_max"] = np.array(v_max, dtype=float)
        arrays["target"] = np.full((4, 4), np.nan) if target is None else np.array(target, dtype=float)
        return cls(
            arrays,
            {name: np.full((steps, 6), np.nan) for name in sources},
            {name: np.full((steps, 6), np.nan) for name in wrenches},
            dict(meta or {}),
            {name: np.zeros(steps, dtype=STR_DTYPE) for name in sources},
        )

    def truncate(self, steps: int) -> None:
        """Keep the first ``steps`` rows of every per-step array (after a run that stopped early)."""
        for key in STEP_KEYS:
            self.arrays[key] = self.arrays[key][:steps].copy()
        for table in (self.sources, self.wrenches, self.statuses):
            for name in table:
                table[name] = table[name][:steps].copy()

    # ------------------------------------------------------------------ access
    def __getitem__(self, key: str) -> np.ndarray:
        """Array by file key (``"q"``, ``"source/position"``, ``"wrench/ft"``, ...)."""
        kind, _, name = key.partition("/")
        if name and kind == "source":
            return self.sources[name]
        if name and kind == "source_status":
            return self.statuses[name]
        if name and kind == "wrench":
            return self.wrenches[name]
        return self.arrays[key]

    @property
    def steps(self) -> int:
        """Number of logged control steps N."""
        return int(self.arrays["time"].shape[0])

    def keys(self) -> list[str]:
        """Every file key of the log (without ``format``, ``version``, ``meta``)."""
        return [*self.arrays, *(f"source/{n}" for n in self.sources), *(f"wrench/{n}" for n in self.wrenches),
                *(f"source_status/{n}" for n in self.statuses)]

    @property
    def has_target(self) -> bool:
        """Whether a position target was logged."""
        return bool(np.all(np.isfinite(self.arrays["target"])))

    def crf_T_mrf(self) -> np.ndarray:
        """``(N, 4, 4)`` MRF pose in the CRF from the logged Pinocchio poses [m]."""
        return np.linalg.solve(self.arrays["world_T_crf"], self.arrays["world_T_mrf"])

    def pose_error(self) -> np.ndarray:
        """``(N, 2)``: distance [m] and rotation angle [rad] from the MRF to the target (NaN if none)."""
        out = np.full((self.steps, 2), np.nan)
        if not self.has_target:
            return out
        target = self.arrays["target"]
        poses = self.crf_T_mrf()
        out[:, 0] = np.linalg.norm(poses[:, :3, 3] - target[:3, 3], axis=1)
        for k in range(self.steps):
            out[k, 1] = np.linalg.norm(pin.log3(poses[k, :3, :3].T @ target[:3, :3]))
        return out

    def fk_mismatch(self) -> np.ndarray:
        """``(N, 2)``: position [m] and rotation [rad] difference Pinocchio FK vs MuJoCo site, per step."""
        a, b = self.arrays["world_T_mrf"], self.arrays["world_T_mrf_site"]
        out = np.empty((self.steps, 2))
        out[:, 0] = np.linalg.norm(a[:, :3, 3] - b[:, :3, 3], axis=1)
        for k in range(self.steps):
            out[k, 1] = np.linalg.norm(pin.log3(a[k, :3, :3].T @ b[k, :3, :3]))
        return out


def check_output_folder(path: str | Path, option: str = "--out") -> Path:
    """Check that ``path`` can serve as an output folder, without creating anything; return it.

    Allowed: a writable folder, or a path whose nearest existing ancestor is a writable folder
    (the missing folders are created when the first file is written).

    Raises:
        OutputPathError: ``path`` is a file, is a folder that is not writable, or cannot be
            created (an ancestor is a file or is not writable); the message names ``option``
            and the path.
    """
    p = Path(path)
    text = f"{option} {str(p)!r}"
    if p.exists() and not p.is_dir():
        raise OutputPathError(f"{text} is a file, not a folder; name a folder (it is created if missing)", str(p))
    if p.is_dir():
        if not os.access(p, os.W_OK | os.X_OK):
            raise OutputPathError(f"{text} is a folder that is not writable; name a writable folder", str(p))
        return p
    anc = p.absolute().parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise OutputPathError(f"{text} cannot be created: {str(anc)!r} is a file, not a folder", str(p))
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputPathError(f"{text} cannot be created: folder {str(anc)!r} is not writable", str(p))
    return p


def output_file(folder: str | Path, name: str) -> Path:
    """The path of file ``name`` inside output folder ``folder``.

    Raises:
        OutputPathError: the path would lie outside ``folder`` (``name`` holds a separator or
            ``..``, or a symbolic link leads elsewhere), or it is an existing folder.
    """
    base = Path(folder)
    path = base / name
    inside = Path(os.path.realpath(base))
    target = Path(os.path.realpath(path))
    if Path(name).name != name or name in ("", ".", "..") or target.parent != inside:
        raise OutputPathError(f"output file {name!r} would lie outside the output folder {str(base)!r}; files are "
                              "written only inside it", str(path))
    if path.is_dir():
        raise OutputPathError(f"output file {str(path)!r} is an existing folder; remove it or choose another "
                              "output folder", str(path))
    return path


def save(log: RunLog, path: str | Path) -> Path:
    """Write ``log`` to ``path`` (``.npz``; parent folders are created). Returns the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    payload: dict[str, np.ndarray] = {
        "format": np.array(FORMAT),
        "version": np.array(VERSION, dtype=np.int64),
        "meta": np.array(json.dumps(log.meta, sort_keys=True)),
    }
    payload.update(log.arrays)
    payload.update({f"source/{n}": a for n, a in log.sources.items()})
    payload.update({f"wrench/{n}": a for n, a in log.wrenches.items()})
    payload.update({f"source_status/{n}": a for n, a in log.statuses.items()})
    with p.open("wb") as fh:
        np.savez_compressed(fh, **payload)
    return p


def load(path: str | Path) -> RunLog:
    """Read a log written by :func:`save`.

    Raises:
        LogFormatError: not a readable qprate log, unknown version, missing keys or
            inconsistent row counts.
    """
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise LogFormatError(f"{str(p)!r} is not a readable .npz run log: {exc}") from exc
    if str(data.get("format", "")) != FORMAT:
        raise LogFormatError(f"{str(p)!r} is not a qprate run log (key 'format' != {FORMAT!r})")
    if int(data["version"]) != VERSION:
        raise LogFormatError(f"{str(p)!r} has log format version {int(data['version'])}; this qprate reads {VERSION}")
    missing = [k for k in (*STEP_KEYS, *STATIC_KEYS, "meta") if k not in data]
    if missing:
        raise LogFormatError(f"{str(p)!r} lacks the keys {missing}")
    arrays = {k: data[k] for k in (*STEP_KEYS, *STATIC_KEYS)}
    sources = {k.partition("/")[2]: v for k, v in data.items() if k.startswith("source/")}
    wrenches = {k.partition("/")[2]: v for k, v in data.items() if k.startswith("wrench/")}
    statuses = {k.partition("/")[2]: v for k, v in data.items() if k.startswith("source_status/")}
    per_step = {**{k: arrays[k] for k in STEP_KEYS}, **sources, **wrenches,
                **{f"source_status/{k}": v for k, v in statuses.items()}}
    rows = {k: v.shape[0] for k, v in per_step.items()}
    if len(set(rows.values())) > 1:
        raise LogFormatError(f"{str(p)!r} has per-step arrays of different lengths: {rows}")
    return RunLog(arrays, sources, wrenches, json.loads(str(data["meta"])), statuses)


def equal(a: RunLog, b: RunLog) -> bool:
    """Whether two logs hold identical arrays (values, shapes, dtypes; NaN == NaN) and metadata."""
    if sorted(a.keys()) != sorted(b.keys()) or a.meta != b.meta:
        return False
    for key in a.keys():
        x, y = a[key], b[key]
        if x.dtype != y.dtype or x.shape != y.shape:
            return False
        if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            return False
    return True
