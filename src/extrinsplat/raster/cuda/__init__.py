"""The GPU twin of the CPU rasterizer (numba.cuda). Imported only when a CUDA backend is asked for.

from extrinsplat.raster import cuda
cuda.is_available()
"""

from extrinsplat.raster.cuda.launch import (
    DeviceBuffers,
    DeviceView,
    contributions,
    device_gaussians,
    exclusive_scan,
    is_available,
    is_simulator,
    render,
    scene_bytes,
    unavailable_reason,
)

__all__ = [
    "DeviceBuffers", "DeviceView", "contributions", "device_gaussians", "exclusive_scan", "is_available",
    "is_simulator", "render", "scene_bytes", "unavailable_reason",
]  # fmt: skip
