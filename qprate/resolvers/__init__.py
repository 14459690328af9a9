"""Resolvers turn a commanded MRF twist into joint rates: the paper's inverse and the QP.

Both run the compiled step by default (:mod:`qprate.qp.compiled`); see ``docs/qp.md``.
"""

from ..qp.result import Path, RateSolution
from ..qp.spec import TaskAnalysis, analyse
from .qp import QPResolver
from .reference import ReferenceResolver
from .scaled import ScaledResolver

__all__ = [
    "Path",
    "QPResolver",
    "RateSolution",
    "ReferenceResolver",
    "ScaledResolver",
    "TaskAnalysis",
    "analyse",
]
