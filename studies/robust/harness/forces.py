"""Point 7: force control (FMA) of the Panda pressing on a sprung plate in MuJoCo (:func:`force_contact`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from qprate import RateController, load_arm
from qprate.resolvers import QPResolver
from qprate.sources import ForceSource, SummingJunction

from .common import Q0


@dataclass(frozen=True)
class ForceRun:
    """The Panda pressing on a sprung plate under force control (point 7).

    Attributes:
        stiffness: the plate's spring stiffness [N/m].
        gain: ``K_F`` along the MRF z axis [m/(N s)].
        loop_gain: ``K_F k dt``.
        f_des: commanded pressing force [N].
        nan_samples: F/T samples replaced by NaN (and dropped by the force source).
        flagged: the force source's count of bad samples.
        peak: largest plant-side normal contact force [N].
        overshoot: ``(peak - f_des) / f_des``.
        final_mean: mean contact force over the last second [N].
        final_std: its standard deviation about its linear trend [N].
        spectral_peak: largest single-sided amplitude of the contact force over the last
            second, linear trend removed, above 1 Hz [N].
        spectral_freq: its frequency [Hz].
        nonfinite_commands: steps with a non-finite commanded angle.
        regulated_mean: mean over the last second of the regulated quantity, the tool's force
            on the plate along the MRF z axis from the compensated F/T readings [N] (its target
            is ``F_DES_z``).
        regulated_target: ``F_DES_z`` [N].
    """

    stiffness: float
    gain: float
    loop_gain: float
    f_des: float
    nan_samples: int
    flagged: int
    peak: float
    overshoot: float
    final_mean: float
    final_std: float
    spectral_peak: float
    spectral_freq: float
    nonfinite_commands: int
    regulated_mean: float = float("nan")
    regulated_target: float = float("nan")


def force_contact(stiffness: float, gain: float, *, f_des: float = 10.0, noise: float = 0.2, nan_rate: float = 0.1,
                  duration: float = 2.0, seed: int = 0, gap: float = 5e-4) -> ForceRun:
    """Press the Panda's tool tip on a plate on a vertical spring of ``stiffness`` [N/m].

    Scene: a 0.2 kg plate (gravity compensated) on a vertical slide whose joint stiffness is
    ``stiffness`` and damping ``0.1 * 2 sqrt(k m)``; its top face starts ``gap`` [m] below
    the tool tip; the tool/plate contact is stiff (``solref = (0.001, 1)``), so the spring
    sets the contact stiffness. Control: a :class:`~qprate.sources.ForceSource` with gain
    ``gain`` on the MRF z axis only (hybrid: the other axes hold), ``F_DES`` = ``f_des`` [N]
    pressing along World -z; the F/T sensor has Gaussian noise ``noise`` [N, N m] and a
    fraction ``nan_rate`` of its samples is replaced by NaN before reaching the source.
    """
    import mujoco

    from qprate.models import model_path
    from qprate.sim import ForceTorqueSensor, Plant
    from qprate.sim.scene import compose_spec

    rng = np.random.default_rng(seed)
    q0 = Q0["panda"]
    arm = load_arm("panda")
    arm.set_mrf("tool_tip")
    arm.update(q0)
    tip = arm.world_T_mrf.translation
    spec = compose_spec(model_path("panda", "mjcf"))
    mass = 0.2
    inertia = mass * (0.1**2 + 0.01**2) / 12.0
    body = spec.worldbody.add_body(name="plate", pos=[tip[0], tip[1], tip[2] - gap], gravcomp=1.0, mass=mass,
                                   inertia=[inertia, inertia, mass * 0.1**2 / 6.0], ipos=[0.0, 0.0, -0.005])
    body.add_joint(name="plate_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0.0, 0.0, 1.0],
                   stiffness=float(stiffness), damping=0.2 * math.sqrt(stiffness * mass), range=[-0.1, 0.1])
    body.add_geom(name="plate", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.005], pos=[0.0, 0.0, -0.005],
                  contype=3, conaffinity=3, solref=[0.001, 1.0], friction=[0.2, 0.005, 0.0001])
    plant = Plant(spec.compile(), model_name="panda")
    sensor = ForceTorqueSensor(plant, noise_std=noise, seed=seed)
    gains = np.array([0.0, 0.0, gain, 0.0, 0.0, 0.0])
    force = ForceSource.from_tool_load(sensor.tool, gains, sensor="ft_sensor", timeout=None)
    force.set_desired(np.concatenate([arm.world_T_mrf.rotation.T @ np.array([0.0, 0.0, -f_des]), np.zeros(3)]))
    ctrl = RateController(arm, QPResolver(), plant.control_period, q0)
    junction = SummingJunction([force])
    from qprate.sim.loop import StepLoop

    loop = StepLoop(plant, ctrl, junction, sensor=None)
    loop.start(q0)
    dt = plant.control_period
    n = round(duration / dt)
    contact = np.zeros(n)
    regulated = np.zeros(n)
    nan_count, nonfinite = 0, 0
    buf = np.zeros(6)
    for k in range(n):
        t = plant.time
        reading = sensor.read()
        if rng.random() < nan_rate:
            reading = reading.copy()
            reading[int(rng.integers(6))] = np.nan
            nan_count += 1
        q = plant.read_joints(arm)
        arm.update(q)
        force.set_wrench(reading, t)
        regulated[k] = force.applied_wrench(arm)[2]  # from the last good reading
        rec = junction.step(arm, t)
        res = ctrl.step(rec.total, rec.coords, q_measured=q)  # type: ignore[arg-type]
        if not np.all(np.isfinite(res.q_cmd)):
            nonfinite += 1
            break
        plant.command(res.q_cmd, arm)
        plant.step()
        d = plant.data
        for i in range(d.ncon):
            mujoco.mj_contactForce(plant.model, d, i, buf)
            contact[k] += buf[0]
    from scipy.signal import detrend

    last = contact[-round(1.0 / dt):]
    det = detrend(last)  # remove mean and linear drift: what is left is oscillation and noise
    amp = 2.0 * np.abs(np.fft.rfft(det)) / det.size
    freq = np.fft.rfftfreq(det.size, dt)
    band = freq >= 1.0
    i = int(np.argmax(amp[band]))
    peak = float(contact.max())
    return ForceRun(float(stiffness), float(gain), float(gain * stiffness * dt), f_des, nan_count, force.bad_samples,
                    peak, (peak - f_des) / f_des, float(last.mean()), float(det.std()), float(amp[band][i]),
                    float(freq[band][i]), nonfinite, float(regulated[-round(1.0 / dt):].mean()),
                    float(force.desired[2]))
