"""Names of a package imported on first access (PEP 562), so that a light import stays light.

``import qprate`` (which loads only the exceptions), ``import qprate.multiarm``,
``import qprate.sources`` and ``import qprate.sim`` load none of MuJoCo, OpenCV and matplotlib:
the names that need them are listed with their module and resolved here when first used
(``docs/architecture.md``, "Import rules").
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any


def lazy_attributes(package: str, namespace: dict[str, Any], lazy: Mapping[str, str],
                    public: Sequence[str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """A package's ``__getattr__`` and ``__dir__`` resolving ``lazy`` names on first access.

    Args:
        package: the package's ``__name__`` (relative module names resolve against it).
        namespace: the package's ``globals()``; a resolved name is cached there.
        lazy: name -> module defining it (e.g. ``".beam_scene"``).
        public: the package's ``__all__``.
    """

    def __getattr__(name: str) -> Any:
        module = lazy.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module, package), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(public))

    return __getattr__, __dir__
