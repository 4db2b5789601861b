"""Projection of 3D Gaussians into one view (EWA splatting), and view-dependent SH colour.

For every Gaussian this computes, in one parallel pass: view depth, pixel centre, 2D covariance
(with the low-pass dilation), its inverse (the conic), the footprint radius, the rectangle of
16x16 tiles it is binned to, its colour in this view, and the pixel rows where its alpha can
reach the skip threshold (used to skip dead pixels exactly, see `alpha_ellipse`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from ..cameras import Camera
from ..gaussians import Gaussians
from .settings import INRIA, RasterSettings

# Real spherical-harmonics constants (degree 0..3), as in the INRIA code.
SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (
    -0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
    -0.4570457994644658, 1.445305721320277, -0.5900435899266435,
)  # fmt: skip


@dataclass
class Projection:
    """Per-Gaussian screen-space quantities for one view (N entries, in input order).

    depths      (N,)   float32  view-space z (scene units)
    means2d     (N, 2) float32  pixel coordinates (u, v), pixel centres at +0.5
    cov2d       (N, 3) float32  2D covariance (xx, xy, yy) in pixels^2, dilation included
    conics      (N, 3) float32  inverse covariance (a, b, c): power = -(a dx^2 + c dy^2)/2 - b dx dy
    radii       (N, 2) int32    footprint radius in pixels along x and y; 0 = culled
    tile_rects  (N, 4) int32    tiles [tx0, tx1) x [ty0, ty1) the Gaussian is binned to: the
                                footprint's tiles that its alpha >= alpha_min ellipse touches
    alpha_ellipse (N, 4) float32  alpha >= alpha_min only inside the ellipse d^T conic d <= r2,
                                r2 = 2 ln(o / alpha_min) slightly enlarged (-1: never); stored as
                                (r2, y_ext, x_top, 1 / c): its half-height, the dx of its top
                                point, and the inverse of conic c (y_ext = inf: degenerate)
    colors      (N, 3) float32  RGB in this view (SH + 0.5, clamped at 0)
    opacities   (N,)   float32
    """

    depths: np.ndarray
    means2d: np.ndarray
    cov2d: np.ndarray
    conics: np.ndarray
    radii: np.ndarray
    tile_rects: np.ndarray
    alpha_ellipse: np.ndarray
    colors: np.ndarray
    opacities: np.ndarray
    packed: np.ndarray | None = None  # (N, PACKED_WIDTH) float32 whose columns the arrays above view

    def packed_rows(self) -> np.ndarray:
        """(N, PACKED_WIDTH) float32 rows of means2d, conics, alpha_ellipse, colors and tile_rects
        (int32 bits), see PACKED_COLUMNS: `packed` itself when those arrays are still its views,
        else a fresh copy of them (a Projection built or changed by hand)."""
        views = packed_views(self.packed) if self.packed is not None else {}
        if views and all(_same_view(getattr(self, name), view) for name, view in views.items()):
            return self.packed
        packed = np.empty((self.depths.shape[0], PACKED_WIDTH), np.float32)
        for name, view in packed_views(packed).items():
            view[...] = getattr(self, name)
        return packed

    @property
    def visible(self) -> np.ndarray:
        """(N,) bool: not culled (in front of the near plane, footprint on the image)."""
        return self.radii[:, 0] > 0


@numba.njit(cache=True, inline="always")
def _sh_to_rgb(sh, g, degree, dx, dy, dz, out, c):
    """Colour channel c of Gaussian g for unit view direction (dx, dy, dz): SH + 0.5, >= 0."""
    v = SH_C0 * sh[g, 0, c]
    if degree > 0:
        v += -SH_C1 * dy * sh[g, 1, c] + SH_C1 * dz * sh[g, 2, c] - SH_C1 * dx * sh[g, 3, c]
    if degree > 1:
        xx, yy, zz = dx * dx, dy * dy, dz * dz
        v += (
            SH_C2[0] * dx * dy * sh[g, 4, c]
            + SH_C2[1] * dy * dz * sh[g, 5, c]
            + SH_C2[2] * (2.0 * zz - xx - yy) * sh[g, 6, c]
            + SH_C2[3] * dx * dz * sh[g, 7, c]
            + SH_C2[4] * (xx - yy) * sh[g, 8, c]
        )
        if degree > 2:
            v += (
                SH_C3[0] * dy * (3.0 * xx - yy) * sh[g, 9, c]
                + SH_C3[1] * dx * dy * dz * sh[g, 10, c]
                + SH_C3[2] * dy * (4.0 * zz - xx - yy) * sh[g, 11, c]
                + SH_C3[3] * dz * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[g, 12, c]
                + SH_C3[4] * dx * (4.0 * zz - xx - yy) * sh[g, 13, c]
                + SH_C3[5] * dz * (xx - yy) * sh[g, 14, c]
                + SH_C3[6] * dx * (xx - 3.0 * yy) * sh[g, 15, c]
            )
    out[g, c] = max(v + 0.5, 0.0)


@numba.njit(cache=True, inline="always")
def _cov3d(quats, scales, g):
    """World-space covariance R diag(s^2) R^T of Gaussian g, as its 6 unique entries."""
    w, x, y, z = quats[g, 0], quats[g, 1], quats[g, 2], quats[g, 3]
    inv_n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w * inv_n, x * inv_n, y * inv_n, z * inv_n
    r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    s0, s1, s2 = scales[g, 0] ** 2, scales[g, 1] ** 2, scales[g, 2] ** 2
    c00 = r00 * r00 * s0 + r01 * r01 * s1 + r02 * r02 * s2
    c01 = r00 * r10 * s0 + r01 * r11 * s1 + r02 * r12 * s2
    c02 = r00 * r20 * s0 + r01 * r21 * s1 + r02 * r22 * s2
    c11 = r10 * r10 * s0 + r11 * r11 * s1 + r12 * r12 * s2
    c12 = r10 * r20 * s0 + r11 * r21 * s1 + r12 * r22 * s2
    c22 = r20 * r20 * s0 + r21 * r21 * s1 + r22 * r22 * s2
    return c00, c01, c02, c11, c12, c22


@numba.njit(cache=True, inline="always")
def _rounding_margin(conics, g, sxx, syy):
    """Factor >= 1 for r2 that covers the kernels' float32 rounding of the power.

    The power -(a dx^2 + c dy^2) / 2 - b dx dy cancels for elongated Gaussians: its float32
    error is about 2^-24 (a + c) |d|^2, and on the ellipse |d|^2 <= r2 (sxx + syy), so the error
    relative to r2 is about 2^-24 (a + c)(sxx + syy), large when the footprint is a needle.
    A factor 16 on that, and 0.2 % for the exp polynomial and the comparisons."""
    a, c = np.float64(conics[g, 0]), np.float64(conics[g, 2])
    return 1.002 + 16.0 * 2.0**-24 * (abs(a) + abs(c)) * (sxx + syy)


@numba.njit(cache=True, inline="always")
def _ellipse_shape(conics, g, r2, ellipse):
    """ellipse[g] = (r2, half-height, dx of the top point, 1 / c) of the ellipse
    a dx^2 + 2 b dx dy + c dy^2 <= r2 of the float32 conic the kernels evaluate; returns its
    half-width and half-height in pixels (inf when rounding made it degenerate)."""
    a, b, c = np.float64(conics[g, 0]), np.float64(conics[g, 1]), np.float64(conics[g, 2])
    det = a * c - b * b
    ellipse[g, 0] = r2
    if det > 0.0 and a > 0.0 and c > 0.0:
        x_ext, y_ext = math.sqrt(r2 * c / det), math.sqrt(r2 * a / det)
        ellipse[g, 1], ellipse[g, 2], ellipse[g, 3] = y_ext, -b * y_ext / a, 1.0 / c
        return x_ext + 1e-3, y_ext + 1e-3
    ellipse[g, 1], ellipse[g, 2], ellipse[g, 3] = np.inf, 0.0, 0.0
    return np.inf, np.inf


@numba.njit(parallel=True, cache=True)
def _project_kernel(
    means, quats, scales, opacities, sh, degree, viewmat, campos, intr, width, height, consts,
    gsplat_rules, depths, means2d, cov2d, conics, radii, tile_rects, ellipse, colors,
):  # fmt: skip
    """Fill the Projection arrays. intr = (fx, fy, cx, cy); consts = (near, far, eps2d,
    extent_sigma, eig_floor, alpha_min); gsplat_rules switches the Jacobian clamp, the tile
    rectangle and off-image culling to gsplat's."""
    near, far, eps2d, extent_sigma, eig_floor, alpha_min = consts
    fx, fy, cx, cy = intr
    grid_x = (width + 15) // 16
    grid_y = (height + 15) // 16
    tan_x = 0.5 * width / fx
    tan_y = 0.5 * height / fy
    if gsplat_rules:
        lim_x_pos, lim_x_neg = (width - cx) / fx + 0.3 * tan_x, cx / fx + 0.3 * tan_x
        lim_y_pos, lim_y_neg = (height - cy) / fy + 0.3 * tan_y, cy / fy + 0.3 * tan_y
    else:
        lim_x_pos = lim_x_neg = 1.3 * tan_x
        lim_y_pos = lim_y_neg = 1.3 * tan_y
    for g in numba.prange(means.shape[0]):
        radii[g, 0] = 0
        radii[g, 1] = 0
        px, py, pz = means[g, 0], means[g, 1], means[g, 2]
        tx = viewmat[0, 0] * px + viewmat[0, 1] * py + viewmat[0, 2] * pz + viewmat[0, 3]
        ty = viewmat[1, 0] * px + viewmat[1, 1] * py + viewmat[1, 2] * pz + viewmat[1, 3]
        tz = viewmat[2, 0] * px + viewmat[2, 1] * py + viewmat[2, 2] * pz + viewmat[2, 3]
        depths[g] = tz
        if not (tz > near and tz < far):
            continue
        inv_z = 1.0 / tz
        u = fx * tx * inv_z + cx
        v = fy * ty * inv_z + cy
        means2d[g, 0] = u
        means2d[g, 1] = v
        # EWA: Jacobian of the perspective map at the (clamped) mean.
        jx = min(lim_x_pos, max(-lim_x_neg, tx * inv_z)) * tz
        jy = min(lim_y_pos, max(-lim_y_neg, ty * inv_z)) * tz
        j00, j02 = fx * inv_z, -fx * jx * inv_z * inv_z
        j11, j12 = fy * inv_z, -fy * jy * inv_z * inv_z
        # T = J W (2x3), W = world->camera rotation.
        t00 = j00 * viewmat[0, 0] + j02 * viewmat[2, 0]
        t01 = j00 * viewmat[0, 1] + j02 * viewmat[2, 1]
        t02 = j00 * viewmat[0, 2] + j02 * viewmat[2, 2]
        t10 = j11 * viewmat[1, 0] + j12 * viewmat[2, 0]
        t11 = j11 * viewmat[1, 1] + j12 * viewmat[2, 1]
        t12 = j11 * viewmat[1, 2] + j12 * viewmat[2, 2]
        c00, c01, c02, c11, c12, c22 = _cov3d(quats, scales, g)
        # (T Sigma) rows, then (T Sigma T^T).
        a0 = t00 * c00 + t01 * c01 + t02 * c02
        a1 = t00 * c01 + t01 * c11 + t02 * c12
        a2 = t00 * c02 + t01 * c12 + t02 * c22
        b0 = t10 * c00 + t11 * c01 + t12 * c02
        b1 = t10 * c01 + t11 * c11 + t12 * c12
        b2 = t10 * c02 + t11 * c12 + t12 * c22
        sxx = a0 * t00 + a1 * t01 + a2 * t02 + eps2d
        sxy = a0 * t10 + a1 * t11 + a2 * t12
        syy = b0 * t10 + b1 * t11 + b2 * t12 + eps2d
        det = sxx * syy - sxy * sxy
        if not det > 0.0:
            continue
        cov2d[g, 0], cov2d[g, 1], cov2d[g, 2] = sxx, sxy, syy
        inv_det = 1.0 / det
        conics[g, 0], conics[g, 1], conics[g, 2] = syy * inv_det, -sxy * inv_det, sxx * inv_det
        if gsplat_rules:  # per-axis radii from the diagonal, explicit off-image culling
            rx = math.ceil(extent_sigma * math.sqrt(sxx))
            ry = math.ceil(extent_sigma * math.sqrt(syy))
            if u + rx <= 0 or u - rx >= width or v + ry <= 0 or v - ry >= height:
                continue
            x0 = min(grid_x, max(0, int(math.floor((u - rx) / 16))))
            x1 = min(grid_x, max(0, int(math.ceil((u + rx) / 16))))
            y0 = min(grid_y, max(0, int(math.floor((v - ry) / 16))))
            y1 = min(grid_y, max(0, int(math.ceil((v + ry) / 16))))
        else:  # one radius from the largest eigenvalue, in pixel-index coordinates (u - 0.5)
            mid = 0.5 * (sxx + syy)
            lam = mid + math.sqrt(max(eig_floor, mid * mid - det))
            rx = ry = math.ceil(extent_sigma * math.sqrt(lam))
            x0 = min(grid_x, max(0, int((u - 0.5 - rx) / 16)))
            x1 = min(grid_x, max(0, int((u - 0.5 + rx + 15) / 16)))
            y0 = min(grid_y, max(0, int((v - 0.5 - ry) / 16)))
            y1 = min(grid_y, max(0, int((v - 0.5 + ry + 15) / 16)))
        if (x1 - x0) * (y1 - y0) == 0:
            continue
        radii[g, 0] = rx
        radii[g, 1] = ry
        tile_rects[g, 0], tile_rects[g, 1], tile_rects[g, 2], tile_rects[g, 3] = x0, x1, y0, y1
        # Where o exp(power) >= alpha_min: inside the ellipse d^T conic d <= r2, r2 = 2 ln(o /
        # alpha_min), taken with the float32 conic that the kernels evaluate and enlarged by
        # their float32 rounding, so that every bound below stays conservative.
        r2 = 2.0 * math.log(max(opacities[g], 1e-30) / alpha_min)
        if r2 <= 0.0:
            ellipse[g, 0] = -1.0  # alpha never reaches the threshold
            tile_rects[g, 1], tile_rects[g, 3] = x0, y0
        else:
            x_ext, y_ext = _ellipse_shape(conics, g, r2 * _rounding_margin(conics, g, sxx, syy) + 1e-3, ellipse)
            # Tighten the tile rectangle to the tiles the ellipse's box touches: the dropped
            # tiles would only have seen alpha < alpha_min, so nothing changes.
            c0 = int(math.floor((u - 0.5 - x_ext) * 0.0625))
            c1 = int(math.floor((u - 0.5 + x_ext) * 0.0625)) + 1
            q0 = int(math.floor((v - 0.5 - y_ext) * 0.0625))
            q1 = int(math.floor((v - 0.5 + y_ext) * 0.0625)) + 1
            lo_x, lo_y = min(x1, max(x0, c0)), min(y1, max(y0, q0))
            tile_rects[g, 0], tile_rects[g, 1] = lo_x, max(lo_x, min(x1, c1))
            tile_rects[g, 2], tile_rects[g, 3] = lo_y, max(lo_y, min(y1, q1))
        # View-dependent colour.
        dx, dy, dz = px - campos[0], py - campos[1], pz - campos[2]
        dn = math.sqrt(dx * dx + dy * dy + dz * dz)
        if dn > 0:
            dx, dy, dz = dx / dn, dy / dn, dz / dn
        for c in range(3):
            _sh_to_rgb(sh, g, degree, dx, dy, dz, colors, c)


# The binning gathers each visible Gaussian's kernel inputs in depth order. Kept side by side in
# one row per Gaussian, they are one or two cache lines to fetch instead of one per array
# (measured on the 1M room: 12 ms instead of 56 ms for the gather, 1 thread). The Projection's
# arrays are views of these columns; tile_rects are int32 columns of the same rows.
PACKED_COLUMNS = {"means2d": (0, 2), "conics": (2, 5), "alpha_ellipse": (5, 9), "colors": (9, 12), "tile_rects": (12, 16)}
PACKED_WIDTH = 16  # 64 bytes


def packed_views(packed: np.ndarray) -> dict[str, np.ndarray]:
    """The named column views of a (N, PACKED_WIDTH) float32 array (tile_rects as int32)."""
    ints = packed.view(np.int32)
    return {
        name: (ints if name == "tile_rects" else packed)[:, lo:hi] for name, (lo, hi) in PACKED_COLUMNS.items()
    }


def _same_view(a: np.ndarray, b: np.ndarray) -> bool:
    """a and b are the same view of the same memory."""
    return (
        a.__array_interface__["data"][0] == b.__array_interface__["data"][0]
        and a.shape == b.shape and a.strides == b.strides and a.dtype == b.dtype
    )  # fmt: skip


def project(g: Gaussians, cam: Camera, settings: RasterSettings = INRIA, workspace=None) -> Projection:
    """Project every Gaussian of `g` into `cam`. Culled Gaussians have radii == 0.

    With a `workspace` (raster.workspace.Workspace) the arrays are its reused buffers, and only
    depths and radii are defined for culled Gaussians; without one they are fresh and zeroed."""
    n = len(g)

    def array(name, shape, dtype):
        return np.zeros(shape, dtype) if workspace is None else workspace.array("project." + name, shape, dtype)

    depths = array("depths", n, np.float32)
    cov2d = array("cov2d", (n, 3), np.float32)
    radii = array("radii", (n, 2), np.int32)
    packed = array("packed", (n, PACKED_WIDTH), np.float32)
    views = packed_views(packed)
    means2d, conics, alpha_ellipse = views["means2d"], views["conics"], views["alpha_ellipse"]
    colors, tile_rects = views["colors"], views["tile_rects"]
    consts = (
        float(settings.near), float(settings.far), float(settings.eps2d),
        float(settings.extent_sigma), float(settings.eig_floor), float(settings.alpha_min),
    )  # fmt: skip
    intr = (cam.fx, cam.fy, cam.cx, cam.cy)
    _project_kernel(
        g.means, g.quats, g.scales, g.opacities, g.sh, g.sh_degree, cam.viewmat, cam.center, intr,
        cam.width, cam.height, consts, settings.rules == "gsplat",
        depths, means2d, cov2d, conics, radii, tile_rects, alpha_ellipse, colors,
    )  # fmt: skip
    return Projection(depths, means2d, cov2d, conics, radii, tile_rects, alpha_ellipse, colors, g.opacities, packed)
