"""The per-step rate QP: one specification (:mod:`.spec`) and one compiled implementation (:mod:`.compiled`).

* :mod:`.spec`: the QP, the reference rates and the coupled cell's equalities in NumPy; the
  oracle of the tests and the problem the named backends solve (``docs/qp.md``).
* :mod:`.compiled`: the compiled step every controller runs by default.
* :mod:`.engine`: the phases (update, solve, commit) over preallocated buffers.
* :mod:`.step`, :mod:`.result`: what a step returns.
"""

from .result import Path, RateSolution
from .spec import TaskAnalysis, analyse
from .step import RatePlan, StepResult

__all__ = ["Path", "RatePlan", "RateSolution", "StepResult", "TaskAnalysis", "analyse"]
