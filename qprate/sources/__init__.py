"""Input sources of the summing junction: each turns its input into a commanded MRF twist.

Every source (:class:`~qprate.sources.base.RateSource`) has a name, a per-axis gain, an
on/off switch and ``contribution(arm, t) -> SourceOutput``: the MRF twist ``(v, w)``
relative to the CRF [m/s, rad/s] it contributes, in the coordinates it names. The
:class:`~qprate.sources.junction.SummingJunction` adds the contributions of the enabled
sources in one set of coordinates (docs/equations.md, "Summing junction"). Older sources
that only offer ``rate(arm)`` in CRF coordinates join through :func:`as_source`.

The vision names (:class:`VisionSource`, :class:`MarkerDetector`, :class:`MarkerPose`)
need OpenCV; they are imported on first use, so ``import qprate.sources`` does not load
``cv2``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .._lazy import lazy_attributes
from .base import CrfRateSource, RateSource, SourceOutput, WrappedSource, as_source
from .force import ForceSource
from .ground_truth import GroundTruthTargetPose
from .joystick import JoystickSource, TraceInput, apply_deadband, trace_from_segments
from .junction import JunctionLog, JunctionRecord, SummingJunction
from .position import PositionSource
from .reflection import ForceReflection, load_hand_controller
from .stiffness import ClosedChainStiffnessEstimator, StiffnessEstimator

if TYPE_CHECKING:
    from .beam_ends_vision import BeamEndsVisionSource, RigidEndsError
    from .marker import MarkerDetector, MarkerPose
    from .relative_vision import RelativeVisionSource
    from .vision import VisionSource

#: Names resolved on first access (:func:`__getattr__`), by the module that defines them.
_LAZY = {
    "BeamEndsVisionSource": ".beam_ends_vision",
    "MarkerDetector": ".marker",
    "MarkerPose": ".marker",
    "RelativeVisionSource": ".relative_vision",
    "RigidEndsError": ".beam_ends_vision",
    "VisionSource": ".vision",
}

#: What the closed-loop runner needs of a source: ``rate(arm) -> (6,)`` in CRF coordinates.
Source = CrfRateSource

__all__ = [
    "BeamEndsVisionSource",
    "ClosedChainStiffnessEstimator",
    "CrfRateSource",
    "ForceReflection",
    "ForceSource",
    "GroundTruthTargetPose",
    "JoystickSource",
    "JunctionLog",
    "JunctionRecord",
    "MarkerDetector",
    "MarkerPose",
    "PositionSource",
    "RateSource",
    "RelativeVisionSource",
    "RigidEndsError",
    "Source",
    "SourceOutput",
    "StiffnessEstimator",
    "SummingJunction",
    "TraceInput",
    "VisionSource",
    "WrappedSource",
    "apply_deadband",
    "as_source",
    "load_hand_controller",
    "trace_from_segments",
]


__getattr__, __dir__ = lazy_attributes(__name__, globals(), _LAZY, __all__)
