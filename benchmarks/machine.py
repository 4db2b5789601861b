"""What the benchmarks ran on, and their peak memory: shared by the benchmark scripts.

The same code runs at quite different speeds on the CPUs a VM may be given (the compositing
loops use 16-lane vectors where AVX-512 is there and 8 lanes with AVX2), so every benchmark
prints the CPU it ran on, and writes it into its JSON, beside its figures.
"""

from __future__ import annotations

import os
import platform
import resource

import numba


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MB (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _cpuinfo() -> dict[str, str]:
    """The first processor's fields of /proc/cpuinfo (empty where there is none)."""
    fields: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if not line.strip():
                    break  # the end of the first processor's block
                key, _, value = line.partition(":")
                fields[key.strip()] = value.strip()
    except OSError:
        pass
    return fields


def vector_extension(flags: set[str]) -> str:
    """The widest x86 vector extension among the CPU flags ('' if none is known)."""
    for flag, name in (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("avx", "AVX"), ("sse2", "SSE2")):
        if flag in flags:
            return name
    return ""


def describe_machine() -> dict:
    """CPU model (vendor family and model numbers where known), its widest vector extension,
    CPUs, and the numba version and the size of its thread pool (each benchmark row says how
    many of those it used)."""
    info = _cpuinfo()
    model = info.get("model name") or platform.processor() or platform.machine()
    if "cpu family" in info and "model" in info:
        model += f" (family {info['cpu family']}, model {info['model']})"
    return dict(
        cpu=model,
        vectors=vector_extension(set(info.get("flags", "").split())) or platform.machine(),
        cpus=os.cpu_count(),
        numba=numba.__version__,
        numba_pool_threads=numba.config.NUMBA_NUM_THREADS,
    )


def machine_line(machine: dict | None = None) -> str:
    """One line for the start of a benchmark's output."""
    m = machine or describe_machine()
    return (
        f"{m['cpu']}, {m['vectors']}, {m['cpus']} CPUs; numba {m['numba']}, a pool of {m['numba_pool_threads']} threads"
    )
