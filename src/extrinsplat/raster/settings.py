"""Rasterization constants, gathered in one object so that a preset can be chosen.

INRIA (the default) follows the reference 3DGS CUDA rasterizer; GSPLAT follows gsplat 1.x.
`kernel_params` turns a RasterSettings into the float32 constants that the compositing
kernels of both backends (CPU and CUDA) read, so that the two use the very same values.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class RasterSettings:
    """All the constants of projection and compositing.

    Parameters
    ----------
    near, far : float
        View-depth range in scene units; Gaussians outside are culled.
    eps2d : float
        Low-pass dilation added to the 2D covariance diagonal (pixels^2).
    extent_sigma : float
        Footprint radius in standard deviations: of the largest 2D eigenvalue (INRIA, 3), or
        per axis of the 2D covariance diagonal (gsplat 1.5, 3.33).
    eig_floor : float
        Floor of (mid^2 - det) under the eigenvalue square root (INRIA rules), pixels^4.
    rules : {"inria", "gsplat"}
        The Jacobian clamp (INRIA clamps x/z to +-1.3 tan(fov/2), gsplat to the image edge plus
        0.3 tan(fov/2)), the radius (INRIA: one, from the largest eigenvalue; gsplat: per axis),
        the tile rectangle (INRIA truncates in pixel-index coordinates u - 0.5, gsplat
        floors/ceils u) and off-image culling (gsplat drops footprints that miss the image).
        See docs/gsplat_conventions.md.
    alpha_max : float
        Alpha clamp (INRIA 0.99, gsplat 0.999).
    alpha_min : float
        Alphas below this are skipped (1/255).
    t_min : float
        A pixel stops when T (1 - alpha) < t_min; that Gaussian is not composited.
    t_stop_inclusive : bool
        Stop when T (1 - alpha) <= t_min instead (gsplat).
    tile_size : int
        Square tile edge in pixels (16 only).
    exact_exp : bool
        Use libm exp in compositing (slow, scalar) instead of the vectorised polynomial
        (relative error < 2.1e-7), to compare with renderers that call exp. The exponent stays
        float32 with fused multiply-adds, as on a GPU, so for footprints like needles
        (thousands of pixels long, under one wide) it may round above 0 at single pixels,
        which are then skipped.

    Raises
    ------
    ValueError
        For constants out of range (checked on construction), or alpha_min below 1e-3 without
        exact_exp (the fast exp is accurate above it).
    """

    near: float = 0.2
    far: float = float("inf")
    eps2d: float = 0.3
    extent_sigma: float = 3.0
    eig_floor: float = 0.1
    rules: str = "inria"
    alpha_max: float = 0.99
    alpha_min: float = 1.0 / 255.0
    t_min: float = 1e-4
    t_stop_inclusive: bool = False
    tile_size: int = 16
    exact_exp: bool = False

    def __post_init__(self) -> None:
        for name in ("t_stop_inclusive", "exact_exp"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        for name in ("near", "far", "eps2d", "extent_sigma", "eig_floor", "alpha_max", "alpha_min", "t_min"):
            value = getattr(self, name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real) or math.isnan(value):
                raise ValueError(f"{name} must be a number, got {value!r}")
        if not (0 < self.alpha_min < self.alpha_max <= 1):
            raise ValueError(
                f"need 0 < alpha_min < alpha_max <= 1, got alpha_min={self.alpha_min}, alpha_max={self.alpha_max}"
            )
        if not 0 < self.t_min < 1:
            raise ValueError(f"t_min must lie in (0, 1), got {self.t_min}")
        if not (0 <= self.eps2d < math.inf and 0 < self.extent_sigma < math.inf and 0 <= self.eig_floor < math.inf):
            raise ValueError(
                "need eps2d >= 0, extent_sigma > 0 and eig_floor >= 0 (finite), "
                f"got {self.eps2d}, {self.extent_sigma}, {self.eig_floor}"
            )
        if self.rules not in ("inria", "gsplat"):
            raise ValueError(f"rules must be 'inria' or 'gsplat', got {self.rules!r}")
        if self.tile_size != 16:
            raise ValueError("only 16x16 tiles are supported")
        if not self.exact_exp and self.alpha_min < 1e-3:
            raise ValueError("alpha_min below 1e-3 needs exact_exp=True (the fast exp is accurate above it)")
        if not 0 < self.near < self.far:
            raise ValueError(f"need 0 < near < far, got near={self.near}, far={self.far}")

    def with_(self, **changes) -> RasterSettings:
        """A copy with some constants changed, e.g. INRIA.with_(exact_exp=True)."""
        return replace(self, **changes)


INRIA = RasterSettings()
GSPLAT = RasterSettings(
    near=0.01,
    far=1e10,
    extent_sigma=3.33,
    rules="gsplat",
    alpha_max=0.999,
    t_stop_inclusive=True,
)


def kernel_params(settings: RasterSettings) -> tuple[np.float32, np.float32, np.float32, np.float32]:
    """The compositing kernels' constants, as float32, for the CPU and the CUDA kernels alike.

    Parameters
    ----------
    settings : RasterSettings
        The rasterization constants.

    Returns
    -------
    alpha_max : numpy.float32
        The alpha clamp.
    alpha_min : numpy.float32
        Alphas below it are skipped.
    t_stop : numpy.float32
        A pixel stops where T (1 - alpha) < t_stop: t_min, or the next float32 above it when
        ``settings.t_stop_inclusive`` (T <= t_min  <=>  T < nextafter(t_min)).
    exp_lo : numpy.float32
        Lower clamp of the exponent (natural-log units), just below log(alpha_min): smaller
        exponents give alpha < alpha_min (opacity <= 1) and are skipped anyway.
    """
    f32 = np.float32
    t_stop = f32(settings.t_min)
    if settings.t_stop_inclusive:
        t_stop = np.nextafter(t_stop, f32(np.inf))
    exp_lo = f32(math.log(settings.alpha_min) - 0.05)
    return (f32(settings.alpha_max), f32(settings.alpha_min), t_stop, exp_lo)
