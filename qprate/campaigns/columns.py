"""The columns of a campaign's results: one row per run (``docs/campaigns.md``, "Results").

Types are named as pyarrow names them (``"string"``, ``"int64"``, ``"float64"``, ``"bool"``),
so that this module needs no pyarrow; :mod:`qprate.campaigns.store` builds the schema.
Every column may be null (a run that raised has no peak forces, a run without a force
phase no oscillation figures). Units: [N], [m], [rad], [s].
"""

from __future__ import annotations

#: The run's parameters (:class:`~qprate.campaigns.spec.RunParams`), before the gain axes.
PARAM_COLUMNS: dict[str, str] = {
    "run_id": "string",
    "task": "string",  # the task script as the spec names it (a shipped name, or a path relative to the spec)
    "task_name": "string",
    "task_sha": "string",
    "resolver": "string",
    "seed": "int64",
    "start_position": "float64",
    "start_angle_deg": "float64",
    "grasp_position": "float64",
    "grasp_angle_deg": "float64",
    "sensor_bias_force": "float64",
    "sensor_bias_torque": "float64",
    "contact_stiffness": "float64",
}

#: What the run did (after the gain axes; then one ``duration_<phase>`` per phase, then the versions).
RESULT_COLUMNS: dict[str, str] = {
    "status": "string",  # "ok" (success), "failed" (a phase failed), "error" (the run raised)
    "success": "bool",
    "failed_phase": "string",  # name of the phase that failed
    "failed_kind": "string",  # its kind
    "failure": "string",  # its reason (a sentence with the quantity and its value)
    "failure_class": "string",  # the reason without its figures ("jammed", "timeout", "error: PlantError", ...)
    "reason": "string",  # the run's verdict
    "error": "string",  # "Type: message" of the exception of a run that raised
    "traceback": "string",  # its last frames
    "peak_contact": "float64",  # largest total contact force beam / nodes, plant side [N]
    "peak_internal": "float64",  # largest |(f_1 - f_2) / 2| on the beam, plant side [N]
    "peak_squeeze": "float64",  # largest |squeeze| along the beam [N]
    "peak_insertion": "float64",  # largest insertion-direction force of the force phases (controller) [N]
    "min_margin": "float64",  # smallest joint-limit margin over both arms [rad]
    "insert_peak_contact": "float64",  # largest total contact force beam / nodes during the force phases [N]
    "insert_peak_internal": "float64",  # largest |(f_1 - f_2) / 2| during the force phases [N]
    "contact_losses_a": "int64",  # contact-loss episodes at node A after first touch, force phases (chatter)
    "contact_losses_b": "int64",  # ... at node B
    "end_height_a": "float64",  # final height of end A's bottom above its seat [m]
    "end_height_b": "float64",
    "simulated_time": "float64",  # [s]
    "run_time": "float64",  # wall time of the phases [s]
    "build_time": "float64",  # wall time of the start-up (scene, models, renderers) [s]
    "wall_time": "float64",  # wall time of the whole run function on its worker [s]
    "force_mean": "float64",  # oscillation test on the last force phase's window (oscillation.py) [N]
    "force_rms": "float64",
    "force_band": "float64",
    "force_crossings": "int64",
    "force_frequency": "float64",  # [Hz]
    "oscillating": "bool",
    "force_common_rms": "float64",  # RMS of (f_1 + f_2) / 2 along the insertion direction in the window [N]
    "force_differential_rms": "float64",  # RMS of (f_1 - f_2) / 2: the arms pushing against each other [N]
    "loop_gain": "float64",  # K_F k dt of the last force phase along its direction (contact_stiffness runs)
    "bound_stable": "bool",  # check_force_gain's verdict (stable)
    "bound_monotone": "bool",  # ... and without ringing
    "servo_stiffness": "float64",  # the arms' servos in parallel along the force direction [N/m] (run.model_figures)
    "model_loop_gain": "float64",  # the loop model's common-loop gain with the servos in series with the spring
    "model_stable": "bool",  # its verdict against the loop model's stable bound
    "model_monotone": "bool",  # ... and its monotone bound
    "worker": "string",  # host:pid of the worker process
    "finished_at": "string",  # UTC, ISO 8601
}

#: Software versions of the worker (``version_<package>``).
VERSION_PACKAGES = ("python", "qprate", "numpy", "mujoco", "pinocchio", "dask", "distributed")
VERSION_COLUMNS: dict[str, str] = {f"version_{p}": "string" for p in VERSION_PACKAGES}


def duration_column(phase: str) -> str:
    """The column of phase ``phase``'s simulated duration [s] (null when it did not run)."""
    return f"duration_{phase}"


__all__ = ["PARAM_COLUMNS", "RESULT_COLUMNS", "VERSION_COLUMNS", "VERSION_PACKAGES", "duration_column"]
