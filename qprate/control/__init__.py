"""Controllers and their protocols: :class:`RateController` for one arm, the cell-controller and rate-filter roles.

See :mod:`.protocols` and ``docs/architecture.md``; the cell controllers live in
:mod:`qprate.multiarm`, the rate filters of the safety layer in :mod:`qprate.safety`.
"""

from ..qp.step import RatePlan, StepResult
from .controller import PhaseError, RateController, checked_configuration, checked_coords, checked_twist
from .protocols import CellController, Controller, RateFilter

__all__ = [
    "CellController",
    "Controller",
    "PhaseError",
    "RateController",
    "RateFilter",
    "RatePlan",
    "StepResult",
    "checked_configuration",
    "checked_coords",
    "checked_twist",
]
