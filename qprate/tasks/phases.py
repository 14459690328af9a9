"""The phase machine of every task script: phases run in order, each by the handler of its kind.

A task (a single-arm task script, :mod:`qprate.tasks.single`, or a cell task such as the
dual-arm beam insertion, :mod:`qprate.tasks.cell`) is an ordered list of phases. The
:class:`PhaseMachine` runs them one after the other: for each phase it looks up the handler
of the phase's kind, runs it against the plant (the handler steps the closed loop until the
phase's end condition holds or its timeout passes) and collects the handler's result; a task
type whose phases can fail (a cell task) stops at the first failed phase and lists the
phases that did not run. The phase kinds are:

* single-arm task scripts: ``"sources"`` (switch the named input sources on, set gains,
  frames and targets, end on time, pose or force; :func:`qprate.tasks.single.run_task`);
* cell tasks: ``"position"`` (the shared MRF along a minimum-jerk path to a goal),
  ``"separate"`` (every arm to its own goal), ``"vision"``, ``"force"``, ``"release"`` and
  ``"grasp"`` (:mod:`qprate.tasks.cell_phases`).

:class:`Hold` is the end-condition counter both task types use: a condition must hold for a
number of consecutive control steps (or images) before the phase ends. See
``docs/architecture.md`` for where the phase machine sits in the control loop.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from ..errors import TaskScriptError

P = TypeVar("P")
R = TypeVar("R")

#: A phase kind's handler: ``(index of the phase, the phase) -> its result``.
PhaseHandler = Callable[[int, P], R]


class Hold:
    """Counts the consecutive samples a condition held; the phase ends once it held ``need``.

    Args:
        need: samples (control steps, or processed images) the condition must hold, >= 1.
    """

    def __init__(self, need: int) -> None:
        self.need = max(1, int(need))
        self.count = 0

    def update(self, ok: bool) -> bool:
        """Record one sample: whether the condition holds; returns whether it has held ``need`` in a row."""
        self.count = self.count + 1 if ok else 0
        return self.count >= self.need

    def reset(self) -> None:
        """Forget the samples seen so far."""
        self.count = 0


@dataclass
class PhaseSequence(Generic[R]):
    """What a run of the phase machine did.

    Attributes:
        results: the handlers' results of the phases that ran, in order.
        not_run: names of the phases that did not run (after a failed phase).
        failed: index of the phase that failed, or None.
    """

    results: list[R] = field(default_factory=list)
    not_run: list[str] = field(default_factory=list)
    failed: int | None = None

    @property
    def success(self) -> bool:
        """Every phase ran and none failed."""
        return self.failed is None


def _kind_attribute(phase: Any) -> str:
    return str(phase.kind)


def _name_attribute(phase: Any) -> str:
    return str(phase.name)


class PhaseMachine(Generic[P, R]):
    """Runs the phases of a task in order, each by the handler of its kind.

    Args:
        kinds: phase kind -> handler ``(k, phase) -> result``.
        kind_of: the kind of a phase (default its ``kind`` attribute).
        failed: whether a result is a failed phase (default: phases never fail); the machine
            stops after the first failed phase.
        name_of: the name of a phase (default its ``name`` attribute), for ``not_run``.
    """

    def __init__(self, kinds: Mapping[str, Callable[[int, P], R]], *,
                 kind_of: Callable[[P], str] = _kind_attribute,
                 failed: Callable[[R], bool] | None = None,
                 name_of: Callable[[P], str] = _name_attribute) -> None:
        self.kinds = dict(kinds)
        self.kind_of = kind_of
        self.failed = failed
        self.name_of = name_of

    def check(self, phases: Sequence[P]) -> None:
        """Raise :class:`TaskScriptError` (field ``phase[i].kind``) for a phase of a kind without a handler."""
        for k, phase in enumerate(phases):
            kind = self.kind_of(phase)
            if kind not in self.kinds:
                raise TaskScriptError(f"task script field 'phase[{k}].kind' names phase kind {kind!r}, which this "
                                      f"task type cannot run; kinds: {', '.join(self.kinds)}", f"phase[{k}].kind")

    def run(self, phases: Sequence[P], *, on_phase: Callable[[R], None] | None = None) -> PhaseSequence[R]:
        """Run ``phases`` in order (see the class doc).

        Args:
            phases: the task's phases.
            on_phase: called with each phase's result as it ends.

        Returns:
            The results, the phases not run and the failed phase's index.
        """
        self.check(phases)
        out: PhaseSequence[R] = PhaseSequence()
        for k, phase in enumerate(phases):
            result = self.kinds[self.kind_of(phase)](k, phase)
            out.results.append(result)
            if on_phase is not None:
                on_phase(result)
            if self.failed is not None and self.failed(result):
                out.failed = k
                out.not_run = [self.name_of(p) for p in phases[k + 1:]]
                break
        return out


__all__ = ["Hold", "PhaseHandler", "PhaseMachine", "PhaseSequence"]
