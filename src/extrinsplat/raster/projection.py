"""Projection of 3D Gaussians into one view (EWA splatting), and view-dependent SH colour.

For every Gaussian this computes, in one parallel pass: view depth, pixel centre, 2D covariance
(with the low-pass dilation), its inverse (the conic), the footprint radius, the rectangle of
16x16 tiles it is binned to, its colour in this view, and the pixel rows where its alpha can
reach the skip threshold (used to skip dead pixels exactly, see `alpha_ellipse`).

The pass runs over blocks of BLOCK Gaussians: the arithmetic of a whole block first, written
without branches so that LLVM vectorises it (_screen_shapes, _footprints, _log_opacities), then
the culling decisions and the writes, one Gaussian at a time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.raster import _math
from extrinsplat.raster._math import SH_C0, SH_C1, SH_C2, SH_C3  # noqa: F401  (public here: the SH constants)
from extrinsplat.raster.settings import INRIA, RasterSettings

# The scalar arithmetic shared with the CUDA kernels (raster/_math.py), compiled for the CPU.
_sh_to_rgb = numba.njit(cache=True, inline="always")(_math.sh_to_rgb)
_cov3d = numba.njit(cache=True, inline="always")(_math.cov3d)
_cov2d = numba.njit(cache=True, inline="always")(_math.cov2d)
_conic = numba.njit(cache=True, inline="always")(_math.conic)
_footprint_radii = numba.njit(cache=True, inline="always")(_math.footprint_radii)
_r2_margin = numba.njit(cache=True, inline="always")(_math.r2_margin)

# The binning gathers each visible Gaussian's kernel inputs in depth order. Kept side by side in
# one row per Gaussian, they are one or two cache lines to fetch instead of one per array, a
# much faster gather. The Projection's arrays are views of these columns; tile_rects are int32
# columns of the same rows.
PACKED_COLUMNS = {
    "means2d": (0, 2),
    "conics": (2, 5),
    "alpha_ellipse": (5, 9),
    "colors": (9, 12),
    "tile_rects": (12, 16),
}
PACKED_WIDTH = 16  # 64 bytes
# Single columns, and the first columns of the ellipse and of the rectangle.
MEAN_U, MEAN_V, CONIC_A, CONIC_B, CONIC_C, RED, GREEN, BLUE = 0, 1, 2, 3, 4, 9, 10, 11
ELLIPSE, RECT = 5, 12


def packed_views(packed: np.ndarray) -> dict[str, np.ndarray]:
    """The named column views of a (N, PACKED_WIDTH) float32 array (tile_rects as int32)."""
    ints = packed.view(np.int32)
    return {name: (ints if name == "tile_rects" else packed)[:, lo:hi] for name, (lo, hi) in PACKED_COLUMNS.items()}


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
        """The kernels' packed per-Gaussian rows.

        (N, PACKED_WIDTH) float32 rows of means2d, conics, alpha_ellipse, colors and tile_rects
        (int32 bits), see PACKED_COLUMNS: `packed` itself when those arrays are still its views,
        else a fresh copy of them (a Projection built or changed by hand).
        """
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


BLOCK = 256  # Gaussians per block of the projection kernel
RADIUS_MAX = 2**31 - 1  # radii are stored as int32; a footprint this wide covers any image anyway
# Rows of the per-block arrays of _screen_shapes: inputs (SoA copies of the block's rows) and outputs.
IN_ROWS = 10  # mean xyz, quaternion wxyz, scale xyz
OUT_ROWS = 25


@numba.njit(cache=True, inline="always")
def _block_inputs(means, quats, scales, g0, g1, inp):
    """The inputs of a block of Gaussians as float64 columns.

    inp[:, i] = (mean, quaternion, scale) of Gaussian g0 + i, as float64 columns, so that
    _screen_shapes reads unit-stride rows (strided rows kept LLVM from vectorising it).
    """
    for i in range(g1 - g0):
        g = g0 + i
        inp[0, i], inp[1, i], inp[2, i] = means[g, 0], means[g, 1], means[g, 2]
        inp[3, i], inp[4, i], inp[5, i], inp[6, i] = quats[g, 0], quats[g, 1], quats[g, 2], quats[g, 3]
        inp[7, i], inp[8, i], inp[9, i] = scales[g, 0], scales[g, 1], scales[g, 2]


@numba.njit(cache=True, inline="always")
def _screen_shapes(n, inp, viewmat, intr, consts, lims, gsplat_rules, out):
    """The branch-free arithmetic of the projection for the n Gaussians of a block.

    The inputs are the columns of inp (see _block_inputs). Per Gaussian i, out[:, i] holds:

      0 view depth z          1, 2 pixel centre u, v     3, 4, 5 2D covariance xx, xy, yy
      6 its determinant       7, 8 radii rx, ry (pixels, integral values)
      9, 10, 11 the conic a, b, c rounded to float32 (what the kernels evaluate)
      12 c / det, 13 a / det of that conic (-1 in row 12 when its det <= 0: degenerate)
      14 -b / a               15 the rounding margin of r2 (see _math.r2_margin)

    Written without branches so that LLVM vectorises it; the culling decisions are taken
    afterwards from these values (culled Gaussians may hold inf or NaN here).
    """
    near, far, eps2d, extent_sigma, eig_floor, alpha_min = consts
    fx, fy, cx, cy = intr
    lim_x_pos, lim_x_neg, lim_y_pos, lim_y_neg = lims
    v00, v01, v02, v03 = viewmat[0, 0], viewmat[0, 1], viewmat[0, 2], viewmat[0, 3]
    v10, v11, v12, v13 = viewmat[1, 0], viewmat[1, 1], viewmat[1, 2], viewmat[1, 3]
    v20, v21, v22, v23 = viewmat[2, 0], viewmat[2, 1], viewmat[2, 2], viewmat[2, 3]
    mx, my, mz, qw, qx, qy, qz = inp[0], inp[1], inp[2], inp[3], inp[4], inp[5], inp[6]
    sx, sy, sz = inp[7], inp[8], inp[9]
    for i in range(n):
        px, py, pz = mx[i], my[i], mz[i]
        tx = v00 * px + v01 * py + v02 * pz + v03
        ty = v10 * px + v11 * py + v12 * pz + v13
        tz = v20 * px + v21 * py + v22 * pz + v23
        inv_z = 1.0 / tz
        # EWA: Jacobian of the perspective map at the (clamped) mean.
        jx = min(lim_x_pos, max(-lim_x_neg, tx * inv_z)) * tz
        jy = min(lim_y_pos, max(-lim_y_neg, ty * inv_z)) * tz
        j00, j02 = fx * inv_z, -fx * jx * inv_z * inv_z
        j11, j12 = fy * inv_z, -fy * jy * inv_z * inv_z
        # T = J W (2x3), W = world->camera rotation.
        t00, t01, t02 = j00 * v00 + j02 * v20, j00 * v01 + j02 * v21, j00 * v02 + j02 * v22
        t10, t11, t12 = j11 * v10 + j12 * v20, j11 * v11 + j12 * v21, j11 * v12 + j12 * v22
        c00, c01, c02, c11, c12, c22 = _cov3d(qw[i], qx[i], qy[i], qz[i], sx[i], sy[i], sz[i])
        sxx, sxy, syy, det = _cov2d(t00, t01, t02, t10, t11, t12, c00, c01, c02, c11, c12, c22, eps2d)
        out[0, i], out[1, i], out[2, i] = tz, fx * tx * inv_z + cx, fy * ty * inv_z + cy
        out[3, i], out[4, i], out[5, i], out[6, i] = sxx, sxy, syy, det
        out[7, i], out[8, i] = _footprint_radii(sxx, syy, det, extent_sigma, eig_floor, gsplat_rules)
        a, b, c = _conic(sxx, sxy, syy, det)
        ca, cb, cc = np.float64(np.float32(a)), np.float64(np.float32(b)), np.float64(np.float32(c))
        det_c = ca * cc - cb * cb
        out[9, i], out[10, i], out[11, i] = ca, cb, cc
        out[12, i], out[13, i], out[14, i] = cc / det_c if det_c > 0.0 else -1.0, ca / det_c, -cb / ca
        out[15, i] = _r2_margin(ca, cc, sxx, syy)


LN2 = 0.6931471805599453
SQRT2 = 1.4142135623730951
# 2 atanh(t) = ln((1 + t) / (1 - t)) = 2 (t + t^3/3 + t^5/5 + ...); for |t| <= 0.172 the terms
# up to t^17 leave an error below 1e-14.
ATANH_COEFFS = tuple(1.0 / (2 * k + 1) for k in range(9))


@numba.njit(cache=True, inline="always")
def _log_opacities(opacities, out):
    """Vectorised natural logarithm of a block's opacities.

    out[i] = ln(max(opacities[i], 1e-30)) for a block, in float64 to about 1e-14, vectorised
    (libm's log is one scalar call per value): ln(2^e m) = e ln 2 + 2 atanh((m - 1) / (m + 1))
    with the mantissa m in [sqrt(1/2), sqrt(2)).
    """
    n = opacities.shape[0]
    values = np.empty(n)
    for i in range(n):
        values[i] = max(np.float64(opacities[i]), 1e-30)
    bits = values.view(np.int64)
    exponent, mantissa_bits = np.empty(n), np.empty(n, np.int64)
    for i in range(n):
        exponent[i] = np.float64((bits[i] >> 52) - 1023)
        mantissa_bits[i] = (bits[i] & 0x000FFFFFFFFFFFFF) | 0x3FF0000000000000  # m in [1, 2)
    mantissa = mantissa_bits.view(np.float64)
    c0, c1, c2, c3, c4, c5, c6, c7, c8 = ATANH_COEFFS
    for i in range(n):
        m, e = mantissa[i], exponent[i]
        big = m > SQRT2
        m, e = (0.5 * m if big else m), (e + 1.0 if big else e)
        t = (m - 1.0) / (m + 1.0)
        t2 = t * t
        p = c0 + t2 * (c1 + t2 * (c2 + t2 * (c3 + t2 * (c4 + t2 * (c5 + t2 * (c6 + t2 * (c7 + t2 * c8)))))))
        out[i] = e * LN2 + 2.0 * t * p


@numba.njit(cache=True, inline="always")
def _footprints(n, log_ratio, width, height, consts, gsplat_rules, out):
    """The branch-free culling and footprint arithmetic of a block.

    The branch-free rest of the projection for the n Gaussians of a block, from the rows
    _screen_shapes filled and log_ratio[i] = 2 ln(o / alpha_min). Per Gaussian i, out[:, i]:

      16 kept: 1.0 when the Gaussian is in the depth range, has a 2D covariance and a
         non-empty tile rectangle (and, with gsplat rules, is not off the image), else 0.0
      17-20 its tile rectangle [tx0, tx1) x [ty0, ty1): the footprint's tiles that its
         alpha >= alpha_min ellipse's box touches (the dropped tiles would only have seen
         alpha < alpha_min, so nothing changes)
      21-24 Projection.alpha_ellipse: where o exp(power) >= alpha_min, inside the ellipse
         d^T conic d <= r2 with the float32 conic that the kernels evaluate and r2 enlarged by
         their rounding, so that every bound stays conservative: (r2, half-height, dx of the
         top point, 1 / c); r2 = -1 when alpha never reaches alpha_min; (r2, inf, 0, 0) when
         rounding made the conic degenerate (then the rectangle is not tightened)

    Values are integral floats; they are only meaningful where kept.
    """
    near, far = consts[0], consts[1]
    grid_x, grid_y = float((width + 15) // 16), float((height + 15) // 16)
    for i in range(n):
        tz, u, v, det, rx, ry = out[0, i], out[1, i], out[2, i], out[6, i], out[7, i], out[8, i]
        if gsplat_rules:  # explicit off-image culling, the rectangle in pixel-centre coordinates
            on_image = (u + rx > 0.0) & (u - rx < width) & (v + ry > 0.0) & (v - ry < height)
            x0, x1 = min(grid_x, max(0.0, math.floor((u - rx) / 16))), min(grid_x, max(0.0, math.ceil((u + rx) / 16)))
            y0, y1 = min(grid_y, max(0.0, math.floor((v - ry) / 16))), min(grid_y, max(0.0, math.ceil((v + ry) / 16)))
        else:  # pixel-index coordinates (u - 0.5); floor = truncation once clamped at 0
            on_image = True
            x0, x1 = (
                min(grid_x, max(0.0, math.floor((u - 0.5 - rx) / 16))),
                min(grid_x, max(0.0, math.floor((u - 0.5 + rx + 15) / 16))),
            )
            y0, y1 = (
                min(grid_y, max(0.0, math.floor((v - 0.5 - ry) / 16))),
                min(grid_y, max(0.0, math.floor((v - 0.5 + ry + 15) / 16))),
            )
        kept = (tz > near) & (tz < far) & (det > 0.0) & on_image & ((x1 - x0) * (y1 - y0) != 0.0)
        # The alpha >= alpha_min ellipse (rows 9-15: conic, c / det, a / det, -b / a, margin).
        reaches = log_ratio[i] > 0.0
        r2 = log_ratio[i] * out[15, i] + 1e-3
        regular = (out[12, i] > 0.0) & (out[9, i] > 0.0) & (out[11, i] > 0.0)
        x_ext = math.sqrt(max(0.0, r2 * out[12, i]))
        y_ext = math.sqrt(max(0.0, r2 * out[13, i]))
        out[21, i] = r2 if reaches else -1.0
        out[22, i] = y_ext if regular else np.inf
        out[23, i] = out[14, i] * y_ext if regular else 0.0
        out[24, i] = 1.0 / out[11, i] if regular else 0.0
        xe, ye = x_ext + 1e-3, y_ext + 1e-3
        c0, c1 = math.floor((u - 0.5 - xe) * 0.0625), math.floor((u - 0.5 + xe) * 0.0625) + 1.0
        q0, q1 = math.floor((v - 0.5 - ye) * 0.0625), math.floor((v - 0.5 + ye) * 0.0625) + 1.0
        lo_x, lo_y = min(x1, max(x0, c0)), min(y1, max(y0, q0))
        tight = reaches & regular
        out[16, i] = 1.0 if kept else 0.0
        out[17, i] = lo_x if tight else x0
        out[18, i] = max(lo_x, min(x1, c1)) if tight else (x1 if reaches else x0)
        out[19, i] = lo_y if tight else y0
        out[20, i] = max(lo_y, min(y1, q1)) if tight else (y1 if reaches else y0)


@numba.njit(parallel=True, cache=True)
def _project_kernel(
    means, quats, scales, opacities, sh, degree, viewmat, campos, intr, width, height, consts,
    gsplat_rules, depths, cov2d, radii, packed, packed_ints,
):  # fmt: skip
    """Fill the Projection arrays, in parallel over blocks of Gaussians.

    Fill the Projection arrays: depths, cov2d, radii and the packed rows (packed_ints: their
    int32 view, for the tile rectangles). intr = (fx, fy, cx, cy); consts = (near, far, eps2d,
    extent_sigma, eig_floor, alpha_min); gsplat_rules switches the Jacobian clamp, the tile
    rectangle and off-image culling to gsplat's. Blocks of BLOCK Gaussians in parallel: the
    arithmetic for the whole block first (vectorised), then the culling and the rest.
    """
    alpha_min = consts[5]
    fx, fy, cx, cy = intr
    tan_x = 0.5 * width / fx
    tan_y = 0.5 * height / fy
    if gsplat_rules:
        lims = (
            (width - cx) / fx + 0.3 * tan_x,
            cx / fx + 0.3 * tan_x,
            (height - cy) / fy + 0.3 * tan_y,
            cy / fy + 0.3 * tan_y,
        )
    else:
        lims = (1.3 * tan_x, 1.3 * tan_x, 1.3 * tan_y, 1.3 * tan_y)
    n = means.shape[0]
    for block in numba.prange((n + BLOCK - 1) // BLOCK):
        g0, g1 = block * BLOCK, min(n, (block + 1) * BLOCK)
        inp, shape, log_ratio = np.empty((IN_ROWS, BLOCK)), np.empty((OUT_ROWS, BLOCK)), np.empty(BLOCK)
        _block_inputs(means, quats, scales, g0, g1, inp)
        _log_opacities(opacities[g0:g1], log_ratio)
        log_min = math.log(alpha_min)
        for i in range(g1 - g0):
            log_ratio[i] = 2.0 * (log_ratio[i] - log_min)
        _screen_shapes(g1 - g0, inp, viewmat, intr, consts, lims, gsplat_rules, shape)
        _footprints(g1 - g0, log_ratio, width, height, consts, gsplat_rules, shape)
        for i in range(g1 - g0):
            g = g0 + i
            depths[g] = shape[0, i]
            radii[g, 0] = 0
            radii[g, 1] = 0
            if shape[16, i] == 0.0:
                continue
            cov2d[g, 0], cov2d[g, 1], cov2d[g, 2] = shape[3, i], shape[4, i], shape[5, i]
            radii[g, 0], radii[g, 1] = int(min(shape[7, i], RADIUS_MAX)), int(min(shape[8, i], RADIUS_MAX))
            packed[g, MEAN_U], packed[g, MEAN_V] = shape[1, i], shape[2, i]
            packed[g, CONIC_A], packed[g, CONIC_B], packed[g, CONIC_C] = shape[9, i], shape[10, i], shape[11, i]
            for k in range(4):
                packed[g, ELLIPSE + k] = shape[21 + k, i]
                packed_ints[g, RECT + k] = int(shape[17 + k, i])
            if degree >= 0:  # -1: no colours wanted
                _view_colour(g, means, campos, sh, degree, packed)


@numba.njit(cache=True, inline="always")
def _view_colour(g, means, campos, sh, degree, packed):
    """packed[g, RED:BLUE + 1] = RGB of Gaussian g seen from campos."""
    dx = dy = dz = 0.0  # degree 0 does not depend on the direction
    if degree > 0:
        dx, dy, dz = means[g, 0] - campos[0], means[g, 1] - campos[1], means[g, 2] - campos[2]
        dn = math.sqrt(dx * dx + dy * dy + dz * dz)
        if dn > 0:
            dx, dy, dz = dx / dn, dy / dn, dz / dn
    for c in range(3):
        packed[g, RED + c] = _sh_to_rgb(sh, g, degree, dx, dy, dz, c)


def _same_view(a: np.ndarray, b: np.ndarray) -> bool:
    """A and b are the same view of the same memory."""
    return (
        a.__array_interface__["data"][0] == b.__array_interface__["data"][0]
        and a.shape == b.shape
        and a.strides == b.strides
        and a.dtype == b.dtype
    )


def check_inputs(g: Gaussians, cam: Camera, settings: RasterSettings) -> None:
    """TypeError naming what is not a Gaussians, a Camera or a RasterSettings."""
    for value, kind, what in (
        (g, Gaussians, "Gaussians"),
        (cam, Camera, "Camera"),
        (settings, RasterSettings, "RasterSettings"),
    ):
        if not isinstance(value, kind):
            raise TypeError(f"expected {what}, got {type(value).__name__}")


def project(
    g: Gaussians, cam: Camera, settings: RasterSettings = INRIA, workspace=None, colours: bool = True
) -> Projection:
    """Project every Gaussian of `g` into `cam` (EWA splatting) and colour it for this view.

    Parameters
    ----------
    g : Gaussians
        The scene (N Gaussians, SH degree 0-3).
    cam : Camera
        The view (pinhole intrinsics in pixels, W x H image).
    settings : RasterSettings
        Depth range, dilation, footprint and culling rules.
    workspace : raster.workspace.Workspace, optional
        Where given, the arrays are its reused buffers (valid until its next use), and only
        depths and radii are defined for culled Gaussians; without one they are fresh and zeroed.
    colours : bool
        False leaves the colours out (undefined with a workspace, else 0): the kernels that only
        weigh Gaussians (contributions, label renders) skip the SH evaluation.

    Returns
    -------
    Projection
        Per Gaussian: depths (N,) float32 in scene units, means2d (N, 2) float32 pixels, cov2d
        and conics (N, 3) float32, radii (N, 2) int32 pixels (0 = culled), tile_rects (N, 4)
        int32, alpha_ellipse (N, 4) float32, colors (N, 3) float32 and the opacities (see
        Projection).

    Raises
    ------
    TypeError
        When g, cam or settings are not a Gaussians, a Camera and a RasterSettings.
    """
    check_inputs(g, cam, settings)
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
        float(settings.near),
        float(settings.far),
        float(settings.eps2d),
        float(settings.extent_sigma),
        float(settings.eig_floor),
        float(settings.alpha_min),
    )
    intr = (cam.fx, cam.fy, cam.cx, cam.cy)
    _project_kernel(
        g.means, g.quats, g.scales, g.opacities, g.sh, g.sh_degree if colours else -1, cam.viewmat, cam.center, intr,
        cam.width, cam.height, consts, settings.rules == "gsplat",
        depths, cov2d, radii, packed, packed.view(np.int32),
    )  # fmt: skip
    return Projection(depths, means2d, cov2d, conics, radii, tile_rects, alpha_ellipse, colors, g.opacities, packed)
