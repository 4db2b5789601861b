"""Numba code generation: let LLVM use 512-bit vectors on CPUs with AVX-512.

LLVM prefers 256-bit vectors on most AVX-512 CPUs; the compositing loops are 1.35x faster with
512-bit ones (measured, see docs/performance.md). This only sets a tuning preference, before
Numba compiles anything, and only when the user has not chosen CPU features themselves
(NUMBA_CPU_FEATURES) or asked for 256-bit vectors (EXTRINSPLAT_VECTOR_WIDTH=256). Results do
not depend on it.
"""

from __future__ import annotations

import os


def prefer_wide_vectors() -> None:
    if os.environ.get("NUMBA_CPU_FEATURES") or os.environ.get("EXTRINSPLAT_VECTOR_WIDTH") == "256":
        return
    from numba.core import config
    from numba.core.codegen import get_host_cpu_features

    if config.CPU_FEATURES is not None:
        return
    features = get_host_cpu_features()
    if "+avx512f" in features.split(","):
        config.CPU_FEATURES = features + ",-prefer-256-bit"


prefer_wide_vectors()
