"""Edits of a selection that return new Gaussians: remove, keep, move, rotate, scale, recolour, tint.

Geometry. `translate`, `rotate` and `scale` act on the selected Gaussians as rigid motions (or a
uniform scaling) of the world about a centre: means move, quaternions compose with the rotation,
scales grow with the factor, and the view-dependent colour (SH degrees 1-3) is rotated with the
Gaussian, so that an object looks from every direction as it did, only moved. The default
centre is the opacity-weighted mean of the selected means (`selection_center`); faint floaters
barely move it, unlike the bounding-box centre (available as method="bbox").

Colour. `recolor` sets the SH DC term so that the view-independent colour is `rgb`
(DC = (rgb - 0.5) / C0) and drops the view-dependent terms unless asked to keep them. `tint`
blends the colour towards `rgb` in every direction: colour' = (1 - s) colour + s rgb.
"""

from __future__ import annotations

import numpy as np

from extrinsplat.edit.selection import _vector3, selection_center, selection_ids
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.raster.projection import SH_C0, SH_C1, SH_C2, SH_C3

__all__ = [
    "keep",
    "recolor",
    "remove",
    "rotate",
    "rotate_sh",
    "rotation_matrix",
    "scale",
    "sh_basis",
    "sh_rotation_matrix",
    "tint",
    "translate",
]


def remove(g: Gaussians, ids) -> Gaussians:
    """The scene without the selected Gaussians.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection: (n,) integer Gaussian ids in 0..N-1, or an (N,) boolean mask.

    Returns
    -------
    Gaussians
        The other Gaussians, in their order.

    Raises
    ------
    ValueError
        For an invalid selection (see `selection_ids`).
    """
    keep_mask = np.ones(len(g), bool)
    keep_mask[selection_ids(g, ids)] = False
    return g.subset(keep_mask)


def keep(g: Gaussians, ids) -> Gaussians:
    """The selected Gaussians alone.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection: (n,) integer Gaussian ids in 0..N-1, or an (N,) boolean mask.

    Returns
    -------
    Gaussians
        The selected Gaussians, in id order.

    Raises
    ------
    ValueError
        For an invalid selection (see `selection_ids`).
    """
    return g.subset(selection_ids(g, ids))


# -------------------------------------------------------------------------------- geometry


def translate(g: Gaussians, ids, offset) -> Gaussians:
    """The scene with the selected Gaussians moved.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection: (n,) integer Gaussian ids in 0..N-1, or an (N,) boolean mask.
    offset : array_like
        (3,) translation, in world units.

    Returns
    -------
    Gaussians
        A new scene; the input is unchanged.

    Raises
    ------
    ValueError
        For an invalid selection or an offset that is not 3 finite numbers.
    """
    ids = selection_ids(g, ids)
    offset = _vector3(offset, "offset")
    means = g.means.astype(np.float64)
    means[ids] += offset
    return g.replace(means=means.astype(np.float32))


def rotate(g: Gaussians, ids, rotation, center=None) -> Gaussians:
    """The scene with the selected Gaussians rotated about a centre.

    Means become R (x - c) + c, quaternions R q, and the SH coefficients of degrees 1-3 are
    rotated so that the colour seen along direction R d is the colour seen before along d.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection: (n,) integer Gaussian ids in 0..N-1, or an (N,) boolean mask.
    rotation : array_like
        A (3, 3) rotation matrix (orthonormal, determinant +1) acting on world coordinates, or a
        (4,) quaternion w, x, y, z (normalised here).
    center : array_like, optional
        (3,) centre c in world units; default `selection_center` of the selection.

    Returns
    -------
    Gaussians
        A new scene; the input is unchanged.

    Raises
    ------
    ValueError
        For an invalid selection, rotation or centre.
    """
    ids = selection_ids(g, ids)
    rot = rotation_matrix(rotation)
    given = None if center is None else _vector3(center, "center")  # checked even for no selection
    if ids.size == 0:
        return _copy(g)
    c = selection_center(g, ids) if given is None else given
    means = g.means.astype(np.float64)
    means[ids] = (means[ids] - c) @ rot.T + c
    quats = g.quats.copy()
    quats[ids] = _quat_multiply(_quat_from_matrix(rot), g.quats[ids].astype(np.float64)).astype(np.float32)
    sh = g.sh.copy()
    sh[ids] = rotate_sh(g.sh[ids], rot)
    return g.replace(means=means.astype(np.float32), quats=quats, sh=sh)


def scale(g: Gaussians, ids, factor: float, center=None) -> Gaussians:
    """The scene with the selected Gaussians scaled uniformly about a centre.

    Means become c + f (x - c) and scales f s. Colours are unchanged (a uniform scaling keeps
    every direction).

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection: (n,) integer Gaussian ids in 0..N-1, or an (N,) boolean mask.
    factor : float
        Scale factor f > 0.
    center : array_like, optional
        (3,) centre c in world units; default `selection_center` of the selection.

    Returns
    -------
    Gaussians
        A new scene; the input is unchanged.

    Raises
    ------
    ValueError
        For an invalid selection or centre, or a factor that is not one positive finite number.
    """
    ids = selection_ids(g, ids)
    try:
        factor = float(factor)
    except (TypeError, ValueError):
        raise ValueError(
            f"scale: factor must be one positive finite number (a uniform scale), got {factor!r}"
        ) from None
    if not (np.isfinite(factor) and factor > 0):
        raise ValueError(f"scale: factor must be a positive finite number, got {factor!r}")
    given = None if center is None else _vector3(center, "center")  # checked even for no selection
    if ids.size == 0:
        return _copy(g)
    c = selection_center(g, ids) if given is None else given
    means = g.means.astype(np.float64)
    means[ids] = c + factor * (means[ids] - c)
    scales = g.scales.astype(np.float64)
    scales[ids] *= factor
    return g.replace(means=means.astype(np.float32), scales=scales.astype(np.float32))


def rotation_matrix(rotation) -> np.ndarray:
    """A checked rotation matrix from a rotation matrix or a quaternion.

    Parameters
    ----------
    rotation : array_like
        A (3, 3) rotation matrix or a (4,) quaternion w, x, y, z (any non-zero norm).

    Returns
    -------
    numpy.ndarray
        (3, 3) float64 rotation matrix.

    Raises
    ------
    ValueError
        For another shape, a zero or non-finite quaternion, a non-orthonormal matrix (to 1e-5)
        or a reflection.
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape == (4,):
        norm = np.linalg.norm(r)
        if not (np.isfinite(norm) and norm > 0):
            raise ValueError(f"rotation quaternion must be finite and non-zero, got {r}")
        w, x, y, z = r / norm
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
    if r.shape != (3, 3):
        raise ValueError(f"rotation must be a (3, 3) matrix or a (4,) quaternion w, x, y, z, got shape {r.shape}")
    if not np.isfinite(r).all() or not np.allclose(r @ r.T, np.eye(3), atol=1e-5):
        raise ValueError("rotation matrix must be orthonormal (R R^T = I to 1e-5)")
    if np.linalg.det(r) < 0:
        raise ValueError("rotation matrix has determinant -1 (a reflection), not a rotation")
    return r


def _copy(g: Gaussians) -> Gaussians:
    return g.replace(**{name: getattr(g, name).copy() for name in ("means", "quats", "scales", "opacities", "sh")})


def _quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion w, x, y, z of a rotation matrix.

    Shepperd's method: the largest of the four squared components is taken first, so there is
    no division by a small number.
    """
    t = np.trace(r)
    candidates = np.array([t, r[0, 0], r[1, 1], r[2, 2]])
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2 * np.sqrt(1 + t)
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif k == 1:
        s = 2 * np.sqrt(1 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif k == 2:
        s = 2 * np.sqrt(1 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2 * np.sqrt(1 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def _quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of w, x, y, z quaternions; a (4,), b (N, 4) -> (N, 4) unit."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b.T
    q = np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )
    return q / np.linalg.norm(q, axis=1, keepdims=True)


# ---------------------------------------------------------------------- SH and its rotation


def sh_basis(dirs: np.ndarray, degree: int) -> np.ndarray:
    """The real spherical-harmonics basis of the renderer at unit directions.

    Signs and order are the renderer's: colour = sum_k sh[k] * basis[k] + 0.5.

    Parameters
    ----------
    dirs : numpy.ndarray
        (M, 3) unit directions.
    degree : int
        SH degree, 0 to 3.

    Returns
    -------
    numpy.ndarray
        (M, (degree + 1)^2) float64 basis values.
    """
    d = np.asarray(dirs, dtype=np.float64)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    out = [np.full_like(x, SH_C0)]
    if degree > 0:
        out += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree > 1:
        xx, yy, zz = x * x, y * y, z * z
        out += [
            SH_C2[0] * x * y,
            SH_C2[1] * y * z,
            SH_C2[2] * (2 * zz - xx - yy),
            SH_C2[3] * x * z,
            SH_C2[4] * (xx - yy),
        ]
    if degree > 2:
        out += [
            SH_C3[0] * y * (3 * xx - yy),
            SH_C3[1] * x * y * z,
            SH_C3[2] * y * (4 * zz - xx - yy),
            SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
            SH_C3[4] * x * (4 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy),
            SH_C3[6] * x * (xx - 3 * yy),
        ]
    return np.stack(out, axis=1)


def _fibonacci_directions(n: int) -> np.ndarray:
    """(n, 3) unit directions spread evenly over the sphere."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (3 - np.sqrt(5)) * i
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def sh_rotation_matrix(rotation, degree: int) -> np.ndarray:
    """The matrix that rotates SH coefficients.

    T satisfies basis(R^T d) = basis(d) @ T for every unit d: for f(d) = basis(d) . c, the
    coefficients T c describe f'(d) = f(R^T d), the function rotated by R. Each degree spans a
    rotation-invariant space, so T is block diagonal; it is found exactly (to rounding) by least
    squares over 64 directions, with the renderer's own basis, so that sign and order
    conventions cannot disagree.

    Parameters
    ----------
    rotation : array_like
        A (3, 3) rotation matrix or a (4,) quaternion w, x, y, z.
    degree : int
        SH degree, 0 to 3.

    Returns
    -------
    numpy.ndarray
        (K, K) float64 matrix T, K = (degree + 1)^2.

    Raises
    ------
    ValueError
        For an invalid rotation (see `rotation_matrix`).
    """
    rot = rotation_matrix(rotation)
    dirs = _fibonacci_directions(64)
    a = sh_basis(dirs, degree)
    b = sh_basis(dirs @ rot, degree)  # rows R^T d
    t, *_ = np.linalg.lstsq(a, b, rcond=None)
    return t


def rotate_sh(sh: np.ndarray, rotation) -> np.ndarray:
    """Rotate view-dependent colours: the new colour along R d equals the old one along d.

    Parameters
    ----------
    sh : numpy.ndarray
        (N, K, 3) SH coefficients, K in {1, 4, 9, 16}.
    rotation : array_like
        A (3, 3) rotation matrix or a (4,) quaternion w, x, y, z.

    Returns
    -------
    numpy.ndarray
        (N, K, 3) float32 rotated coefficients; the DC term is unchanged.

    Raises
    ------
    ValueError
        For an invalid rotation (see `rotation_matrix`).
    KeyError
        For a K that is not a full SH degree.
    """
    sh = np.asarray(sh, dtype=np.float32)
    k = sh.shape[1]
    if k == 1:
        return sh.copy()
    degree = {4: 1, 9: 2, 16: 3}[k]
    t = sh_rotation_matrix(rotation, degree)
    out = t @ sh.astype(np.float64)  # out[n] = T sh[n], one batched matmul (faster than np.einsum here)
    out[:, 0] = sh[:, 0]
    return out.astype(np.float32)


# ---------------------------------------------------------------------------------- colour


def recolor(g: Gaussians, ids, rgb, keep_view_dependent: bool = False) -> Gaussians:
    """The scene with the selected Gaussians' view-independent colour set to `rgb`.

    The DC term becomes (rgb - 0.5) / C0.

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection: (n,) integer Gaussian ids in 0..N-1, or an (N,) boolean mask.
    rgb : array_like
        (3,) colour in [0, 1].
    keep_view_dependent : bool, optional
        False: zero the SH terms of degree >= 1 (a flat colour); True: keep them, so the
        highlights stay on top of the new colour.

    Returns
    -------
    Gaussians
        A new scene; the input is unchanged.

    Raises
    ------
    ValueError
        For an invalid selection or an rgb that is not 3 numbers in [0, 1].
    """
    ids = selection_ids(g, ids)
    rgb = _rgb(rgb, "rgb")
    sh = g.sh.copy()
    sh[ids, 0] = ((rgb - 0.5) / SH_C0).astype(np.float32)
    if not keep_view_dependent:
        sh[ids, 1:] = 0.0
    return g.replace(sh=sh)


def tint(g: Gaussians, ids, rgb, strength: float) -> Gaussians:
    """The scene with the selected Gaussians' colour blended towards `rgb`.

    colour' = (1 - strength) colour + strength rgb along every view direction (before the
    renderer's clamp at 0).

    Parameters
    ----------
    g : Gaussians
        The scene, N Gaussians.
    ids : array_like
        The selection: (n,) integer Gaussian ids in 0..N-1, or an (N,) boolean mask.
    rgb : array_like
        (3,) colour in [0, 1].
    strength : float
        Blend weight in [0, 1]: 0 leaves the colours as they are, 1 is `recolor`.

    Returns
    -------
    Gaussians
        A new scene; the input is unchanged.

    Raises
    ------
    ValueError
        For an invalid selection, rgb or strength.
    """
    ids = selection_ids(g, ids)
    sh = _tinted_sh(g.sh[ids], _rgb(rgb, "rgb"), _strength(strength))
    out = g.sh.copy()
    out[ids] = sh
    return g.replace(sh=out)


def _tinted_sh(sh: np.ndarray, rgb: np.ndarray, s: float) -> np.ndarray:
    """(n, K, 3) coefficients of (1 - s) colour + s rgb.

    Every term is scaled by 1 - s, and the DC term shifted so that the constant part becomes
    (1 - s) 0.5 + s rgb + C0 (1 - s) dc.
    """
    out = sh.astype(np.float64) * (1 - s)
    out[:, 0] += s * (rgb - 0.5) / SH_C0
    return out.astype(np.float32)


def _rgb(rgb, name: str) -> np.ndarray:
    rgb = np.asarray(rgb, dtype=np.float64)
    if rgb.shape != (3,) or not ((rgb >= 0.0) & (rgb <= 1.0)).all():  # NaN fails too
        raise ValueError(f"{name} must be 3 numbers in [0, 1] (RGB), got {rgb.tolist()!r}")
    return rgb


def _strength(s, name: str = "strength") -> float:
    s = float(s)
    if not 0.0 <= s <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {s!r}")
    return s
