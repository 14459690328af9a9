"""Build of the compiled per-step kernel; all other metadata is in pyproject.toml."""

from pathlib import Path

import numpy
from setuptools import Extension, setup

_NATIVE = Path("qprate") / "_native"
_DAQP = _NATIVE / "daqp"

setup(
    ext_modules=[
        Extension(
            "qprate._native._kernel",
            sources=[*sorted(str(p) for p in _NATIVE.glob("*.c")),
                     *sorted(str(p) for p in (_DAQP / "src").glob("*.c"))],
            include_dirs=[str(_NATIVE), str(_DAQP / "include"), numpy.get_include()],
            extra_compile_args=["-O2", "-std=c11", "-Wno-unused-function"],
        )
    ]
)
