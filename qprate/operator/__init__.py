"""The browser operator station for shared control (``qprate operator``; ``docs/operator.md``).

A human operator drives the MRF from a web page beside the autonomous sources, as in the
paper's shared control: the page's sticks, keys, gamepad and 3-D gizmo feed the operator's
joystick sources, whose contributions the summing junction adds to the autonomous ones.

Modules, one concept each:

* :mod:`.handover`: who holds control (one station drives, the others watch);
* :mod:`.controls`: validation of every value a browser sends;
* :mod:`.rigs`: one arm of a scenario or task script with the operator's sources;
* :mod:`.cell_rig`: the dual-arm beam cell of a cell task script, run phase by phase in real time;
* :mod:`.session`: the real-time stepping, the operator input and the published state;
* :mod:`.records`: the session's records of every operator sample and control step;
* :mod:`.relay`: the page's keyboard and gamepad relay script;
* :mod:`.scene`, :mod:`.panel`, :mod:`.page`: the viser page (imported on use; they need viser);
* :mod:`.cli`: ``qprate operator``.

Importing this package imports neither viser nor MuJoCo.
"""

from .controls import parse_relay, pose_deflection
from .handover import ControlArbiter, HandOver

__all__ = ["ControlArbiter", "HandOver", "parse_relay", "pose_deflection"]
