"""FMA of a two-arm cell split into a common (payload) loop and a differential (closed-chain) loop.

In joint mode every arm ``i`` of the cell runs FMA on its own sensor (:mod:`qprate.sources.force`):
its correction, in its MRF axes about the shared MRF origin, is ``c_i = K_F * E_i`` with
``E_i = F_DES,i - F_MRF,i``. The corrections of the arms split into two parts that act on two
different loops (``docs/stability.md``):

* the **common part** ``c = (1/n) sum_i c_i`` moves the payload as a whole: it is the loop
  that yields to (or presses on) the environment, closed through the contact stiffness;
* the **differential part** ``d_i = c_i - c`` sums to zero over the arms: it moves the arms
  relative to one another, i.e. it strains the payload, and is closed through the stiffness
  of the closed chain (both arms' servos in series through the rigid payload). It is what
  removes an internal force left by calibration errors or servo differences.

Arm ``i`` is commanded ``c + beta * d_i`` (per MRF axis, ``beta`` in ``[0, 1]``): ``beta = 1``
is plain per-arm FMA (each arm yields to what it alone senses), ``beta = 0`` is the mean of
the corrections. Choosing ``beta`` below one lowers the differential loop's gain without
touching the contact loop's: the two loops are stable for different gains (the closed chain is
usually the stiffer one). The common part can also be capped in speed, ``|v| <= max_linear``
[m/s] and ``|w| <= max_angular`` [rad/s] (norms of its halves, scaled down as a whole, so its
direction is kept): a guarded move, in which the force loop drives the payload towards the
contact at a bounded speed and the impact stays small.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._checks import nonnegative_vector
from ..errors import InvalidParameterError


@dataclass(frozen=True)
class FmaSplit:
    """How the arms' FMA corrections combine in joint mode (module doc).

    Attributes:
        differential: ``(6,)`` factor ``beta`` of the differential part per MRF axis, in ``[0, 1]``
            (read-only).
        max_linear: cap of the common part's linear speed [m/s], > 0 (inf: none).
        max_angular: cap of the common part's angular speed [rad/s], > 0 (inf: none).
    """

    differential: np.ndarray
    max_linear: float = math.inf
    max_angular: float = math.inf

    def __post_init__(self) -> None:
        beta = nonnegative_vector(self.differential, 6, "differential (FMA differential factor beta)")
        if np.any(beta > 1.0):
            raise InvalidParameterError(f"differential factors beta must be in [0, 1]; got {beta.tolist()}")
        beta.flags.writeable = False
        object.__setattr__(self, "differential", beta)
        for name in ("max_linear", "max_angular"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or math.isnan(v) \
                    or v <= 0:
                raise InvalidParameterError(f"{name} must be a number > 0 (inf for no cap); got {v!r}")
            object.__setattr__(self, name, float(v))
        object.__setattr__(self, "_common", np.zeros(6))  # the per-call buffer of combine
        object.__setattr__(self, "_capped", not (math.isinf(self.max_linear) and math.isinf(self.max_angular)))
        object.__setattr__(self, "_constants", (beta, self.max_linear, self.max_angular, self._capped))  # type: ignore[attr-defined]

    @property
    def constants(self) -> tuple[np.ndarray, float, float, bool]:
        """``(differential, max_linear, max_angular, capped)``: what a compiled :meth:`combine` needs.

        ``capped`` is whether either cap is finite. The compiled step of
        :class:`~qprate.multiarm.plant_loop.BeamCellLoop` (``cell_fma_step``) applies exactly
        :meth:`combine` with these.
        """
        return self._constants  # type: ignore[attr-defined]

    @classmethod
    def per_arm(cls) -> FmaSplit:
        """Plain per-arm FMA: ``beta = 1`` on every axis, no speed cap."""
        return cls(np.ones(6))

    @property
    def is_per_arm(self) -> bool:
        """Whether this is plain per-arm FMA (every ``beta`` 1, no cap)."""
        return bool(np.all(self.differential == 1.0)) and math.isinf(self.max_linear) \
            and math.isinf(self.max_angular)

    def common_scale(self, common: np.ndarray) -> float:
        """The factor in ``(0, 1]`` that brings the common part ``(6,)`` within the caps."""
        vx, vy, vz, wx, wy, wz = common.tolist()
        v = math.sqrt(vx * vx + vy * vy + vz * vz)
        w = math.sqrt(wx * wx + wy * wy + wz * wz)
        s = self.max_linear / v if v > self.max_linear else 1.0
        return min(s, self.max_angular / w) if w > self.max_angular else s

    def combine(self, corrections: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Arm ``i``'s correction ``s c + beta * (c_i - c)`` for every arm, written into ``out``.

        Args:
            corrections: ``(n, 6)`` the arms' FMA corrections ``c_i``, each in its arm's MRF axes
                [m/s, rad/s] (with a shared MRF these are the same axes up to calibration error).
            out: ``(n, 6)`` float64 array for the result (may be ``corrections`` itself).

        Returns:
            ``out``, in the arms' MRF axes.
        """
        common: np.ndarray = self._common  # type: ignore[attr-defined]
        if corrections.shape[0] == 2:
            np.add(corrections[0], corrections[1], out=common)
            common *= 0.5
        else:
            np.mean(corrections, axis=0, out=common)
        np.subtract(corrections, common, out=out)
        out *= self.differential
        if self._capped:  # type: ignore[attr-defined]
            common *= self.common_scale(common)
        out += common
        return out
