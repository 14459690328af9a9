"""Compiled per-step code: the rate-QP kernel (``_kernel``, built from ``kernel.c``) and DAQP.

``daqp/`` holds the C sources of DAQP 0.11.0 (Daniel Arnström, MIT licence, see
``daqp/LICENSE``), compiled into the kernel so that the box QP is solved by DAQP's dual
active-set method without a Python call per step.
"""
