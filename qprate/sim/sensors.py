"""Six-axis force/torque sensing at each arm's sensor frame S.

Sign convention (the one used everywhere in qprate): a reading ``F_S = (f, m)`` [N, N m]
is **the wrench the environment exerts on the tool**, expressed in S coordinates, with the
moment taken about the origin of S. "Environment" is everything outboard of the sensor
except the arm itself: gravity acting on the tool, contacts, and (while accelerating) the
tool's d'Alembert inertial wrench. So:

* at rest and out of contact, ``F_S`` equals the tool's weight transformed into S:
  ``f = m S_R_World g``, ``m = c x f`` (``m`` the tool mass, ``c`` its centre of mass in S,
  ``g = (0, 0, -9.81)`` m/s^2 in World) -- see :meth:`ToolLoad.weight_wrench`;
* pressing the tool into a surface adds the contact force, which points **out of the
  surface** (along its outward normal, towards the tool): pushing the tool into a wall
  facing -x gives a compensated force along -x (World).

MuJoCo's ``force``/``torque`` sensors on the site ``{prefix}ft_sensor`` (the origin of the
body ``{prefix}tool``) report the interaction wrench that the parent body (the last link)
exerts on the child subtree (the tool), in the site frame, about the site origin: at rest
that supports the tool, i.e. it is minus its weight. The environment's wrench on the tool
is its negative, so :class:`ForceTorqueSensor` returns ``-(force, torque)`` of MuJoCo,
plus an optional constant bias and seeded Gaussian noise.

The tool's mass and centre of mass (:class:`ToolLoad`) are exposed so that the controller
can subtract the weight (docs/equations.md, Eq. 5): ``F_contact = F_S - weight_wrench(S_R_World)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from .._checks import float_array
from ..errors import PlantError
from .plant import Plant

#: Standard gravity in World [m/s^2].
GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class ToolLoad:
    """Mass properties of everything outboard of the F/T sensor (the tool).

    Attributes:
        mass: total mass of the tool subtree [kg].
        com: ``(3,)`` its centre of mass in S [m].
    """

    mass: float
    com: np.ndarray

    def weight_wrench(self, S_R_world: np.ndarray, gravity: np.ndarray = GRAVITY) -> np.ndarray:
        """The tool's weight as an S-frame wrench about the S origin.

        Args:
            S_R_world: ``(3, 3)`` rotation from World to S axes.
            gravity: ``(3,)`` gravity in World [m/s^2].

        Returns:
            ``(6,)`` ``(f_g, c x f_g)`` with ``f_g = mass * S_R_world @ gravity`` [N, N m].
        """
        f = self.mass * (np.asarray(S_R_world, dtype=float) @ np.asarray(gravity, dtype=float))
        return np.concatenate([f, np.cross(self.com, f)])

    def compensate(self, wrench: np.ndarray, S_R_world: np.ndarray, gravity: np.ndarray = GRAVITY) -> np.ndarray:
        """A reading with the tool's weight removed: the contact wrench in S [N, N m]."""
        return np.asarray(wrench, dtype=float) - self.weight_wrench(S_R_world, gravity)


class ForceTorqueSensor:
    """The six-axis F/T sensor of one arm of a :class:`~qprate.sim.plant.Plant`.

    Args:
        plant: the plant whose model has force/torque sensors ``{prefix}ft_force`` and
            ``{prefix}ft_torque`` on the site ``{prefix}ft_sensor``.
        prefix: the arm's name prefix.
        bias: ``(6,)`` constant offset added to every reading [N, N m] (default zero).
        noise_std: standard deviation of the Gaussian noise, scalar or ``(6,)`` [N, N m].
        seed: seed of the noise generator.

    Raises:
        PlantError: missing sensors, sensors not on the S site, malformed bias or noise.
    """

    def __init__(
        self,
        plant: Plant,
        prefix: str = "",
        *,
        bias: np.ndarray | None = None,
        noise_std: float | np.ndarray = 0.0,
        seed: int | None = None,
    ) -> None:
        m = plant.model
        self.plant = plant
        self.prefix = prefix
        self.site_name = f"{prefix}ft_sensor"
        self.site_id = plant.site_id(self.site_name)
        self._adr = []
        for kind, expected in (("force", mujoco.mjtSensor.mjSENS_FORCE), ("torque", mujoco.mjtSensor.mjSENS_TORQUE)):
            name = f"{prefix}ft_{kind}"
            sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)
            if sid < 0:
                raise PlantError(f"the model has no {kind} sensor {name!r} for arm prefix {prefix!r}")
            if int(m.sensor_type[sid]) != int(expected) or int(m.sensor_objid[sid]) != self.site_id:
                raise PlantError(f"sensor {name!r} must be a {kind} sensor on site {self.site_name!r}")
            self._adr.append(int(m.sensor_adr[sid]))
        self._params = np.zeros(12)  # bias, then noise_std: rewritten in place by their setters
        self._make_view()
        self.bias = np.zeros(6) if bias is None else bias
        self.noise_std = noise_std
        self._rng = np.random.default_rng(seed)
        self._std_seen: np.ndarray | None = None
        self._noisy = False
        self.tool = self._tool_load(prefix)

    def _tool_load(self, prefix: str) -> ToolLoad:
        m, d = self.plant.model, self.plant.data
        body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{prefix}tool")
        if body < 0 or m.site_bodyid[self.site_id] != body:
            raise PlantError(f"site {self.site_name!r} must be on the body '{prefix}tool'")
        mass = float(m.body_subtreemass[body])
        rot = d.site_xmat[self.site_id].reshape(3, 3)
        com = rot.T @ (d.subtree_com[body] - d.site_xpos[self.site_id])
        com.flags.writeable = False
        return ToolLoad(mass, com)

    def read(self, out: np.ndarray | None = None) -> np.ndarray:
        """The wrench the environment exerts on the tool, in S, about the S origin [N, N m].

        Args:
            out: optional ``(6,)`` float64 array to write the reading into.

        Returns:
            ``out``, or a new ``(6,)`` array: ``(f, m)`` including bias and noise (see the module doc).
        """
        sd = self.plant.data.sensordata
        fa, ta = self._adr
        if out is None:
            out = np.empty(6)
        if ta == fa + 3:  # the usual layout: force then torque, one bias - reading
            np.subtract(self.bias, sd[fa : fa + 6], out=out)
        else:
            out[:3] = sd[fa : fa + 3]
            out[3:] = sd[ta : ta + 3]
            np.subtract(self.bias, out, out=out)
        std = self.noise_std
        if std is not self._std_seen:  # noise_std replaced: is it zero?
            self._std_seen, self._noisy = std, bool(np.any(std))
        if self._noisy:
            out += std * self._rng.standard_normal(6)
        return out

    @property
    def bias(self) -> np.ndarray:
        """``(6,)`` read-only constant offset of every reading [N, N m] (assignment is validated)."""
        return self._bias

    @bias.setter
    def bias(self, value: np.ndarray) -> None:
        self._bias = _six(value, "bias")
        self._params[:6] = self._bias

    @property
    def noise_std(self) -> np.ndarray:
        """``(6,)`` read-only standard deviation of the noise [N, N m] (assign a scalar or 6 values >= 0)."""
        return self._noise_std

    @noise_std.setter
    def noise_std(self, value: float | np.ndarray) -> None:
        try:
            std = np.full(6, float(value)) if np.ndim(value) == 0 else np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise PlantError(f"noise_std must be a number or 6 numbers; got {value!r}") from exc
        std = _six(std, "noise_std")
        if np.any(std < 0.0):
            raise PlantError(f"noise_std must be >= 0; got {std.tolist()}")
        self._noise_std = std
        self._params[6:] = std

    def _make_view(self) -> None:
        self._params_view = self._params.view()
        self._params_view.flags.writeable = False

    def __getstate__(self) -> dict[str, Any]:
        """The state without the view (a copy or a pickle makes its own, of its own array)."""
        state = self.__dict__.copy()
        state.pop("_params_view", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._make_view()

    @property
    def parameters(self) -> np.ndarray:
        """``(12,)`` read-only: :attr:`bias` then :attr:`noise_std` [N, N m], the same array for the sensor's life.

        Its values follow every assignment of the two (for compiled readers that keep views of it).
        """
        return self._params_view

    @property
    def addresses(self) -> tuple[int, int]:
        """Where the force and the torque readings start in MuJoCo's ``sensordata`` (three values each)."""
        return self._adr[0], self._adr[1]

    @property
    def noisy(self) -> bool:
        """Whether :meth:`read` adds noise (some ``noise_std`` is not zero); else a reading is ``bias - MuJoCo's``."""
        std = self.noise_std
        if std is not self._std_seen:  # noise_std replaced: is it zero?
            self._std_seen, self._noisy = std, bool(np.any(std))
        return self._noisy

    def world_R_sensor(self) -> np.ndarray:
        """Plant-side ``World_R_S`` (for tests and plots; controllers use their own kinematics)."""
        return self.plant.data.site_xmat[self.site_id].reshape(3, 3).copy()


def _six(value: np.ndarray, name: str) -> np.ndarray:
    try:
        arr = float_array(value)
    except (TypeError, ValueError) as exc:
        raise PlantError(f"{name} must be 6 numbers") from exc
    if arr.shape != (6,) or not np.all(np.isfinite(arr)):
        raise PlantError(f"{name} must be 6 finite numbers; got {value!r}")
    arr.flags.writeable = False
    return arr
