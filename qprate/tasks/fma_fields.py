"""The FMA fields of a beam cell task script: ``[fma]`` and a force phase's gains and differential factor.

Read by :func:`~qprate.tasks.cell_script.parse_beam_task` (format: ``problems/README.md``,
"Beam insertion task"; the models behind ``margin``, ``"model"`` and ``"contact"``:
``docs/stability.md``):

* ``[fma]``: the arms' FMA gains ``gains`` (6 numbers [m/(N s) x3, 1/(N m s) x3]) or a
  ``margin`` (the fraction of the contact loop's monotone bound the gains are chosen at, in
  ``(0, 1]``), not both; the differential factor ``differential`` (6 numbers in ``[0, 1]``, a
  scalar for all axes) or ``"model"`` (from the free closed chain's loop model at
  ``differential_margin``, default ``margin``);
* a force phase: ``gains`` or ``margin`` (one of the two); ``differential`` as numbers, or
  ``"contact"`` (from the loop model of the closed chain **in contact**, at
  ``differential_margin`` of its stable bound, default :data:`CONTACT_MARGIN`), or left out
  (the task's ``[fma]`` factor).

Every error is a :class:`~qprate.errors.TaskScriptError` naming the field, raised while parsing
(before anything is built).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..sim.scenario import _Table
from ..toml_loader import field_error

#: ``[fma] gains`` when the table names neither gains nor a margin [m/(N s) x3, 1/(N m s) x3].
DEFAULT_FMA_GAINS: tuple[float, ...] = (0.002, 0.002, 0.002, 0.01, 0.01, 0.01)
#: The value of ``[fma] differential`` that takes ``beta`` from the free closed chain's loop model.
MODEL = "model"
#: The value of a force phase's ``differential`` that takes ``beta`` from the in-contact loop model.
CONTACT = "contact"
#: A force phase's ``differential_margin`` with ``differential = "contact"`` when it names none: the
#: fraction of the in-contact differential loop's stable bound (``docs/stability.md``).
CONTACT_MARGIN = 0.5


def _tuple(values: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(values, dtype=float).reshape(-1))


def differential_field(t: _Table, default: tuple[float, ...] | None = (1.0,) * 6) -> tuple[float, ...] | None:
    """``differential`` as 6 numbers in ``[0, 1]`` (a scalar for all axes), or ``default`` when absent."""
    if "differential" not in t.data:
        t.seen.add("differential")
        return default
    beta = _tuple(t.vector("differential", 6, scalar_ok=True))
    if any(not 0.0 <= b <= 1.0 for b in beta):
        raise field_error(t._name("differential"), f"must be in [0, 1] on every axis; got {list(beta)}")
    return beta


def fma_table(t: _Table) -> tuple[tuple[float, ...], float | None, tuple[float, ...] | None, float | None]:
    """``[fma]``: ``(gains or (), margin or None, differential or None for the model, differential_margin)``."""
    if "gains" in t.data and "margin" in t.data:
        raise field_error("fma.margin", "and fma.gains are exclusive: give either gains (K_F, 6 numbers) or margin "
                                        "(the fraction of the contact loop's monotone bound the gains are chosen at, "
                                        "in (0, 1]; docs/stability.md), not both")
    margin = t.optional_number("margin", positive=True, maximum=1.0)
    gains: tuple[float, ...] = ()
    if margin is None:
        gains = _tuple(t.vector("gains", 6, DEFAULT_FMA_GAINS, scalar_ok=True))
        if min(gains) < 0.0:
            raise field_error("fma.gains", f"must be >= 0 on every axis; got {list(gains)}")
    else:
        t.seen.add("gains")
    raw = t.data.get("differential")
    model = isinstance(raw, str)
    if model and raw != MODEL:
        raise field_error("fma.differential", f"= {raw!r}: must be {MODEL!r} (beta from the closed-chain loop "
                                              "model) or 6 numbers in [0, 1] (a scalar for all axes)")
    if model:
        t.seen.add("differential")
    differential = None if model else differential_field(t)
    d_margin = t.optional_number("differential_margin", positive=True, maximum=1.0)
    if d_margin is not None and not model:
        raise field_error("fma.differential_margin", f"is for differential = {MODEL!r} only; with numbers for "
                                                     "differential leave it out")
    if model and margin is None and d_margin is None:
        raise field_error("fma.differential", f"= {MODEL!r} needs a margin: give [fma] margin or [fma] "
                                              "differential_margin (in (0, 1])")
    return gains, margin, differential, d_margin


def fma_gains_field(t: _Table) -> tuple[float, ...] | None:
    """A phase's own ``fma_gains`` (6 numbers >= 0), or None for the task's."""
    if "fma_gains" not in t.data:
        t.seen.add("fma_gains")
        return None
    gains = _tuple(t.vector("fma_gains", 6, scalar_ok=True))
    if min(gains) < 0.0:
        raise field_error(t._name("fma_gains"), f"must be >= 0 on every axis; got {list(gains)}")
    return gains


def force_gains_field(t: _Table, where: str) -> tuple[float, ...]:
    """A force phase's ``gains``, or none when it names a ``margin`` (one of the two is required)."""
    has_gains, has_margin = "gains" in t.data, "margin" in t.data
    if has_gains == has_margin:
        raise field_error(where + (".margin" if has_margin else ".gains"),
                          "a force phase needs either gains (K_F, 6 numbers) or margin (the fraction of the "
                          "force loop's monotone bound its gains are chosen at, in (0, 1]; docs/stability.md), "
                          "not both" if has_margin else "is required unless the phase names a margin")
    if has_margin:
        t.seen.add("gains")
        return ()
    return _tuple(t.vector("gains", 6, scalar_ok=True))


def force_differential_fields(t: _Table, where: str) -> dict[str, Any]:
    """A force phase's ``differential`` and ``differential_margin``: the :class:`PhaseSpec` fields they set.

    Returns:
        ``{"differential": 6 numbers or None, "contact_margin": float or None}``: numbers (the
        script's factor), ``"contact"`` (``contact_margin`` set, default :data:`CONTACT_MARGIN`), or
        neither (the task's ``[fma]`` factor).
    """
    raw = t.data.get("differential")
    contact = isinstance(raw, str)
    if contact and raw != CONTACT:
        raise field_error(where + ".differential", f"= {raw!r}: must be {CONTACT!r} (beta from the in-contact "
                                                   "closed-chain loop model, docs/stability.md) or 6 numbers in "
                                                   "[0, 1] (a scalar for all axes)")
    if contact:
        t.seen.add("differential")
    d_margin = t.optional_number("differential_margin", positive=True, maximum=1.0)
    if d_margin is not None and not contact:
        raise field_error(where + ".differential_margin", f"is for differential = {CONTACT!r} only (the fraction "
                                                          "of the in-contact loop's stable bound)")
    if contact:
        return {"differential": None, "contact_margin": CONTACT_MARGIN if d_margin is None else d_margin}
    return {"differential": differential_field(t, None), "contact_margin": None}


__all__ = ["CONTACT", "CONTACT_MARGIN", "DEFAULT_FMA_GAINS", "MODEL", "differential_field", "fma_gains_field",
           "fma_table", "force_differential_fields", "force_gains_field"]
