"""Shared fixtures: the shipped arm models and a seeded random generator.

``arm_spec`` names one arm as ``"model"`` or ``"model:prefix"``; ``arm`` is a fresh
:class:`qprate.Arm` of it for each test. ``arm_loader`` builds more arms of any spec
(session-scoped, so it is usable in ``hypothesis`` tests). ``rng`` is seeded.

The repository root is put on ``sys.path`` so that the tests import the measurement rigs
of the studies (``studies.robust.harness``) without installing them.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import qprate
import qprate.sim

#: The repository root (holds ``qprate/``, ``tests/`` and ``studies/``).
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: The arms every model-parametrized test runs on.
ARM_SPECS: tuple[str, ...] = ("puma560", "panda", "dual_panda:left_", "dual_panda:right_")
SEED = 20240611


def load_spec(spec: str) -> qprate.Arm:
    """A new arm from a spec ``"model"`` or ``"model:prefix"`` (e.g. ``"dual_panda:left_"``)."""
    name, _, prefix = spec.partition(":")
    return qprate.load_arm(name, prefix)


@pytest.fixture(params=ARM_SPECS, scope="session")
def arm_spec(request: pytest.FixtureRequest) -> str:
    """One arm spec of :data:`ARM_SPECS`."""
    return str(request.param)


@pytest.fixture(scope="session")
def arm_loader() -> Callable[[str], qprate.Arm]:
    """Function building a new arm from a spec (see :func:`load_spec`)."""
    return load_spec


@pytest.fixture
def arm(arm_spec: str) -> qprate.Arm:
    """A fresh arm (identity MRF and CRF, not yet updated) of ``arm_spec``."""
    return load_spec(arm_spec)


@pytest.fixture
def rng() -> np.random.Generator:
    """A random generator with a fixed seed."""
    return np.random.default_rng(SEED)
