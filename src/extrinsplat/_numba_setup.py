"""Numba code generation: let LLVM use 512-bit vectors on CPUs with AVX-512.

LLVM prefers 256-bit vectors on most AVX-512 CPUs; the compositing loops run faster with
512-bit ones (see docs/performance.md). This only sets a tuning preference, before
Numba compiles anything, and only when the user has not chosen CPU features themselves
(NUMBA_CPU_FEATURES) or asked for 256-bit vectors (EXTRINSPLAT_VECTOR_WIDTH=256). Results do
not depend on it.
"""

from __future__ import annotations

import os

from numba.core import config
from numba.core.codegen import get_host_cpu_features


def prefer_wide_vectors() -> None:
    """Let LLVM prefer 512-bit vectors on a CPU with AVX-512, unless the user chose otherwise.

    Does nothing when NUMBA_CPU_FEATURES is set, when EXTRINSPLAT_VECTOR_WIDTH is 256, or when
    Numba's CPU features are already set; otherwise appends ``-prefer-256-bit`` to the host's
    features in ``numba.core.config.CPU_FEATURES``. Must run before Numba compiles anything.
    """
    if os.environ.get("NUMBA_CPU_FEATURES") or os.environ.get("EXTRINSPLAT_VECTOR_WIDTH") == "256":
        return
    if config.CPU_FEATURES is not None:
        return
    features = get_host_cpu_features()
    if "+avx512f" in features.split(","):
        config.CPU_FEATURES = features + ",-prefer-256-bit"


prefer_wide_vectors()
