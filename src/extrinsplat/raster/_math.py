"""Scalar arithmetic shared by the CPU kernels (numba.njit) and their CUDA twins (numba.cuda).

Each function here is plain Python on scalars, written once and compiled for both targets by
the modules that call it: ``numba.njit(cache=True, inline="always")(f)`` in projection.py and
composite.py, ``cuda.jit(device=True, inline=True)(f)`` in cuda/kernels.py only (so that the
CPU path never imports numba.cuda). Both targets therefore run the same operations in the same
order, and the CUDA simulator runs them as the plain Python they are. Keep them leaves: a
function here that called another one would call the uncompiled Python function.

The float32 constants (LOG2E, P1..P5) keep the compositing arithmetic in float32; the
projection functions (sh_to_rgb, cov3d, cov2d, conic, footprint_radii, r2_margin) work in float64.
"""

from __future__ import annotations

import math

import numpy as np

from extrinsplat.io.gaussians import SH_C0

# Real spherical-harmonics constants (degree 0..3), as in the INRIA code.
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)

F32 = np.float32
HALF = np.float32(0.5)
ONE = np.float32(1.0)
ZERO = np.float32(0.0)
LOG2E = np.float32(1.0 / math.log(2.0))
# 2^f ~ 1 + P1 f + ... + P5 f^5 on [0, 1): a relative-error minimax fit with both ends held,
# 2^0 = 1 and 2^1 = 2 exactly (in float32 too), so that 2^t is continuous across integers and
# 2^-tiny is 1 as libm's is (a free fit gives 0.99999988 there, which would drop Gaussians of
# opacity exactly 1/255); evaluated in float32, relative error < 2.1e-7.
P1, P2, P3, P4, P5 = (
    np.float32(c)
    for c in (0.6931517124176025, 0.240159273147583, 0.05581867694854736, 0.008990994654595852, 0.001879318617284298)
)


# -- projection (float64) ---------------------------------------------------------------------


def sh_to_rgb(sh, g, degree, dx, dy, dz, c):
    """Colour channel c of Gaussian g for the unit view direction (dx, dy, dz): SH + 0.5, >= 0.

    sh (N, K, 3) holds the SH coefficients, K = (degree + 1)^2, degree 0..3 (real SH with the
    INRIA signs and constants SH_C0..SH_C3).
    """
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
    return max(v + 0.5, 0.0)


def cov3d(w, x, y, z, s0, s1, s2):
    """World-space 3D covariance of a Gaussian from its rotation and scales.

    World-space covariance R diag(s^2) R^T for the quaternion (w, x, y, z) (normalised here)
    and the scales s, as its 6 unique entries (c00, c01, c02, c11, c12, c22).
    """
    inv_n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w * inv_n, x * inv_n, y * inv_n, z * inv_n
    r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    s0, s1, s2 = s0 * s0, s1 * s1, s2 * s2
    c00 = r00 * r00 * s0 + r01 * r01 * s1 + r02 * r02 * s2
    c01 = r00 * r10 * s0 + r01 * r11 * s1 + r02 * r12 * s2
    c02 = r00 * r20 * s0 + r01 * r21 * s1 + r02 * r22 * s2
    c11 = r10 * r10 * s0 + r11 * r11 * s1 + r12 * r12 * s2
    c12 = r10 * r20 * s0 + r11 * r21 * s1 + r12 * r22 * s2
    c22 = r20 * r20 * s0 + r21 * r21 * s1 + r22 * r22 * s2
    return c00, c01, c02, c11, c12, c22


def cov2d(t00, t01, t02, t10, t11, t12, c00, c01, c02, c11, c12, c22, eps2d):
    """EWA screen-space covariance T Sigma T^T + eps2d I and its determinant.

    T = J W (2 x 3, rows t0., t1.) is the perspective Jacobian times the world-to-camera
    rotation, Sigma the 3D covariance (6 unique entries, see cov3d), eps2d the low-pass dilation
    (pixels^2). Returns (sxx, sxy, syy, det) in pixels^2 (det in pixels^4).
    """
    a0 = t00 * c00 + t01 * c01 + t02 * c02  # the rows of T Sigma
    a1 = t00 * c01 + t01 * c11 + t02 * c12
    a2 = t00 * c02 + t01 * c12 + t02 * c22
    b0 = t10 * c00 + t11 * c01 + t12 * c02
    b1 = t10 * c01 + t11 * c11 + t12 * c12
    b2 = t10 * c02 + t11 * c12 + t12 * c22
    sxx = a0 * t00 + a1 * t01 + a2 * t02 + eps2d
    sxy = a0 * t10 + a1 * t11 + a2 * t12
    syy = b0 * t10 + b1 * t11 + b2 * t12 + eps2d
    return sxx, sxy, syy, sxx * syy - sxy * sxy


def conic(sxx, sxy, syy, det):
    """Inverse of a 2D covariance: the conic the kernels evaluate.

    The conic (a, b, c) = inverse of the 2D covariance (sxx, sxy; sxy, syy) of determinant
    det, in float64 (1 / pixels^2): the power at offset d is -(a dx^2 + c dy^2) / 2 - b dx dy.
    """
    inv_det = 1.0 / det
    return syy * inv_det, -sxy * inv_det, sxx * inv_det


def footprint_radii(sxx, syy, det, extent_sigma, eig_floor, gsplat_rules):
    """Footprint radii (rx, ry) in whole pixels of the 2D covariance (sxx, sxy, syy), det.

    gsplat rules: extent_sigma standard deviations per axis, from the diagonal; INRIA rules: one
    radius, extent_sigma times the square root of the largest eigenvalue, whose discriminant
    mid^2 - det is floored at eig_floor.
    """
    if gsplat_rules:
        return math.ceil(extent_sigma * math.sqrt(sxx)), math.ceil(extent_sigma * math.sqrt(syy))
    mid = 0.5 * (sxx + syy)
    r = math.ceil(extent_sigma * math.sqrt(mid + math.sqrt(max(eig_floor, mid * mid - det))))
    return r, r


def r2_margin(ca, cc, sxx, syy):
    """Rounding margin of the alpha >= alpha_min ellipse.

    A factor >= 1 for r2 = 2 ln(o / alpha_min) that covers the kernels' float32 rounding of
    the power -(a dx^2 + c dy^2) / 2 - b dx dy, for the float32 conic (ca, cb, cc) of the 2D
    covariance (sxx, ., syy).

    The rounding cancels for elongated Gaussians: its error is about 2^-24 (a + c) |d|^2, and on
    the ellipse |d|^2 <= r2 (sxx + syy), so the error relative to r2 is about
    2^-24 (a + c)(sxx + syy), large when the footprint is a needle. A factor 16 on that, and
    0.2 % for the exp polynomial and the comparisons.
    """
    return 1.002 + 16.0 * 2.0**-24 * (abs(ca) + abs(cc)) * (sxx + syy)


# -- compositing (float32) --------------------------------------------------------------------


def exp2_fraction(f):
    """The polynomial 2^f on [0, 1) of the fast exp.

    2^f for 0 <= f < 1 by the polynomial P1..P5, float32, in Estrin's scheme (a shorter chain
    of dependent instructions than Horner's; the compositing loops are bound by that chain).
    """
    f2 = f * f
    return (ONE + P1 * f) + f2 * ((P2 + P3 * f) + f2 * (P4 + P5 * f))


def alpha_exact(dx, dy, ca, cb, cc, opacity, alpha_max):
    """The alpha of one Gaussian at one pixel, by libm's exp (the exact mode).

    Alpha = min(alpha_max, o exp(power)) at offset (dx, dy) (pixels) from the mean, by libm's
    exp, float32; 0 where power > 0 (INRIA skips those, and alpha = 0 is always skipped).

    ExtrinSplat (CVPR 2026), Sec. 2.1, Eq. (1): the alpha_i of the compositing sum, the 2D
    Gaussian of conic (ca, cb, cc) times its opacity.
    """
    power = -HALF * (ca * dx * dx + cc * dy * dy) - cb * dx * dy
    return min(alpha_max, opacity * F32(math.exp(power))) if power <= ZERO else ZERO
