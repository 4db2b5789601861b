"""Slow, obviously-correct NumPy references of the fast kernels, in one place.

Rasterization: projection, compositing and contributions.

It follows the INRIA rules literally: every Gaussian composites into every pixel of every tile
of its (untightened) 3-sigma tile rectangle, front to back, with libm exp. Tests compare the
Numba kernels against it on small scenes. Only the INRIA rules are implemented here.
"""

from __future__ import annotations

import numpy as np

from extrinsplat.grouping import binary_entropy, neutral_mask
from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.io.views import mask_getter, resolve_views, view_labels
from extrinsplat.raster.projection import SH_C0, SH_C1, SH_C2, SH_C3
from extrinsplat.raster.settings import INRIA, RasterSettings


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """(N,4) w,x,y,z quaternions -> (N,3,3) rotation matrices."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def sh_colors(g: Gaussians, campos: np.ndarray) -> np.ndarray:
    """(N,3) view-dependent colour: SH . basis(dir) + 0.5, clamped at 0."""
    d = g.means.astype(np.float64) - campos
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    x, y, z = d[:, 0:1], d[:, 1:2], d[:, 2:3]
    sh = g.sh.astype(np.float64)
    basis = [np.full_like(x, SH_C0)]
    if g.sh_degree > 0:
        basis += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if g.sh_degree > 1:
        xx, yy, zz = x * x, y * y, z * z
        basis += [
            SH_C2[0] * x * y, SH_C2[1] * y * z, SH_C2[2] * (2 * zz - xx - yy),
            SH_C2[3] * x * z, SH_C2[4] * (xx - yy),
        ]  # fmt: skip
    if g.sh_degree > 2:
        basis += [
            SH_C3[0] * y * (3 * xx - yy), SH_C3[1] * x * y * z, SH_C3[2] * y * (4 * zz - xx - yy),
            SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy), SH_C3[4] * x * (4 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy), SH_C3[6] * x * (xx - 3 * yy),
        ]  # fmt: skip
    colour = sum(b * sh[:, k] for k, b in enumerate(basis))
    return np.maximum(colour + 0.5, 0.0)


def project_reference(g: Gaussians, cam: Camera, settings: RasterSettings = INRIA) -> dict:
    """Per-Gaussian projection, float64: depth, means2d, cov2d, conic, radius, INRIA tile rect, visible."""
    R, t = cam.R, cam.t
    p_cam = g.means.astype(np.float64) @ R.T + t
    x, y, z = p_cam.T
    rot = quat_to_rotmat(g.quats.astype(np.float64))
    sigma3d = rot @ (np.square(g.scales.astype(np.float64))[:, :, None] * rot.transpose(0, 2, 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = cam.fx * x / z + cam.cx, cam.fy * y / z + cam.cy
        lim_x, lim_y = 1.3 * 0.5 * cam.width / cam.fx, 1.3 * 0.5 * cam.height / cam.fy
        jx, jy = np.clip(x / z, -lim_x, lim_x) * z, np.clip(y / z, -lim_y, lim_y) * z
        J = np.zeros((len(g), 2, 3))
        J[:, 0, 0], J[:, 0, 2] = cam.fx / z, -cam.fx * jx / z**2
        J[:, 1, 1], J[:, 1, 2] = cam.fy / z, -cam.fy * jy / z**2
        T = J @ R
        cov = T @ sigma3d @ T.transpose(0, 2, 1) + settings.eps2d * np.eye(2)
        det = cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] ** 2
        conic = np.stack([cov[:, 1, 1], -cov[:, 0, 1], cov[:, 0, 0]], 1) / det[:, None]
        mid = 0.5 * (cov[:, 0, 0] + cov[:, 1, 1])
        lam = mid + np.sqrt(np.maximum(settings.eig_floor, mid * mid - det))
        radius = np.ceil(settings.extent_sigma * np.sqrt(lam))
    gx, gy = (cam.width + 15) // 16, (cam.height + 15) // 16
    ok = (z > settings.near) & (z < settings.far) & (det > 0)
    rect = np.zeros((len(g), 4), np.int64)
    with np.errstate(invalid="ignore"):
        for axis, (c, grid) in enumerate([(u, gx), (v, gy)]):
            lo, hi = np.trunc((c - 0.5 - radius) / 16), np.trunc((c - 0.5 + radius + 15) / 16)
            rect[ok, 2 * axis] = np.clip(lo[ok], 0, grid)
            rect[ok, 2 * axis + 1] = np.clip(hi[ok], 0, grid)
    ok &= (rect[:, 1] > rect[:, 0]) & (rect[:, 3] > rect[:, 2])
    return dict(
        depths=z,
        means2d=np.stack([u, v], 1),
        cov2d=np.stack([cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]], 1),
        conics=conic,
        radii=np.where(ok, radius, 0).astype(np.int64),
        tile_rects=rect,
        visible=ok,
        colors=sh_colors(g, cam.center),
    )


def forward_weights(g: Gaussians, cam: Camera, settings: RasterSettings = INRIA):
    """The literal front-to-back loop, vectorised over pixels only.

    Returns (entries, T): entries is a list, front to back, of (gaussian index, pixel slice,
    weight T * alpha on that slice); T (H, W) is the final transmittance. Each Gaussian updates
    every pixel of its tiles; arithmetic in float32 like the kernels.
    """
    pr = project_reference(g, cam, settings)
    h, w = cam.height, cam.width
    T = np.ones((h, w), np.float32)
    live = np.ones((h, w), bool)
    cols, rows = np.meshgrid(np.arange(w, dtype=np.float32) + 0.5, np.arange(h, dtype=np.float32) + 0.5)
    order = np.flatnonzero(pr["visible"])
    # front to back by the depth the kernels sort on, float32 (ties in index order, as theirs):
    # depths equal in float32 but not in float64 would otherwise swap places
    order = order[np.argsort(pr["depths"][order].astype(np.float32), kind="stable")]
    t_min = np.float32(settings.t_min)
    entries = []
    for i in order:
        x0, x1, y0, y1 = pr["tile_rects"][i] * 16
        sl = np.s_[y0 : min(y1, h), x0 : min(x1, w)]
        mx, my = pr["means2d"][i].astype(np.float32)
        a, b, c = pr["conics"][i].astype(np.float32)
        dx, dy = cols[sl] - mx, rows[sl] - my
        power = np.float32(-0.5) * (a * dx * dx + c * dy * dy) - b * dx * dy
        alpha = np.minimum(np.float32(settings.alpha_max), g.opacities[i] * np.exp(power))
        ok = (power <= 0) & (alpha >= np.float32(settings.alpha_min)) & live[sl]
        t_next = T[sl] * (np.float32(1) - alpha)
        stop = ok & ((t_next <= t_min) if settings.t_stop_inclusive else (t_next < t_min))
        use = ok & ~stop
        entries.append((i, sl, np.where(use, alpha * T[sl], np.float32(0))))
        T[sl] = np.where(use, t_next, T[sl])
        live[sl] &= ~stop
    return entries, T


def render_reference(g: Gaussians, cam: Camera, settings: RasterSettings = INRIA, background=(0, 0, 0)):
    """(rgb (H,W,3), alpha (H,W), depth (H,W)) by the literal front-to-back loop."""
    pr = project_reference(g, cam, settings)
    rgb = np.zeros((cam.height, cam.width, 3))
    acc_depth = np.zeros((cam.height, cam.width))
    entries, T = forward_weights(g, cam, settings)
    for i, sl, weight in entries:
        rgb[sl] += weight[..., None] * pr["colors"][i]
        acc_depth[sl] += weight * pr["depths"][i]
    alpha = 1.0 - T
    rgb += T[..., None] * np.asarray(background, np.float64)
    depth = np.where(alpha > 0, acc_depth / np.where(alpha > 0, alpha, 1), 0)
    return rgb, alpha, depth


def contributions_reference(g: Gaussians, cam: Camera, labels: np.ndarray, settings: RasterSettings = INRIA):
    """Dense reference of `contributions`: list over levels of (N, max_label + 1) weight sums."""
    labels = np.asarray(labels).reshape(-1, cam.height, cam.width)
    dense = [np.zeros((len(g), int(lab.max()) + 1)) for lab in labels]
    for i, sl, weight in forward_weights(g, cam, settings)[0]:
        for level, lab in enumerate(labels):
            dense[level][i] += np.bincount(lab[sl].ravel(), weights=weight.ravel(), minlength=dense[level].shape[1])
    return dense


def render_labels_reference(g: Gaussians, cam: Camera, gaussian_labels: np.ndarray, settings: RasterSettings = INRIA):
    """(labels (L,H,W), weights (L,H,W)): per pixel the label with the largest summed weight."""
    gaussian_labels = np.asarray(gaussian_labels).reshape(-1, len(g))
    n_levels = gaussian_labels.shape[0]
    acc = np.zeros((n_levels, int(gaussian_labels.max()) + 1, cam.height, cam.width))
    for i, sl, weight in forward_weights(g, cam, settings)[0]:
        for level in range(n_levels):
            acc[level, gaussian_labels[level, i]][sl] += weight
    return acc.argmax(axis=1), acc.max(axis=1)


# ---------------------------------------------------------------------------------------------
# Grouping: what the paper literally does
#
# The naive reference of `group_objects`: what the paper literally does.
#
# For each object, for each view where its mask is non-empty, the view is rasterized by the NumPy
# reference loop and every Gaussian's weight T*alpha is summed inside (W1) and outside (W0) that
# object's binary mask; the centre test reads the binary mask under the projected centre. (The
# front-to-back loop does not depend on the mask, so its output is computed once per view and
# reused for every object; nothing else is shared.) Slow: for tests on small scenes only.
#


def _view_pass(g, cam, settings):
    """(entries, centre pixel (N, 2) int or -1, visible (N,)) of one view by the reference loop."""
    entries, _ = forward_weights(g, cam, settings)
    total = np.zeros(len(g))
    for i, _sl, weight in entries:
        total[i] += weight.sum(dtype=np.float64)
    xy = np.floor(project_reference(g, cam, settings)["means2d"].astype(np.float32)).astype(np.int64)
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < cam.width) & (xy[:, 1] >= 0) & (xy[:, 1] < cam.height)
    return entries, np.where((inside & (total > 0))[:, None], xy, -1), total > 0


def object_statistics_reference(g, cams, masks, views=None, settings=INRIA):
    """[(level, label, W1 (N,), W0 (N,), entropy (N,))] for every object, sorted by (level, label)."""
    cams = list(cams)
    get_masks = mask_getter(masks, cams)
    used = resolve_views(views, len(cams))
    labels = {int(v): view_labels(get_masks, int(v), cams[v], None) for v in used}
    passes = {v: _view_pass(g, cams[v], settings) for v in labels}
    objects = sorted(
        {(lv, int(k)) for lab in labels.values() for lv in range(lab.shape[0]) for k in np.unique(lab[lv]) if k > 0}
    )
    out = []
    for level, label in objects:
        w1, w0 = np.zeros(len(g)), np.zeros(len(g))
        inside, valid = np.zeros(len(g)), np.zeros(len(g))
        for v, lab in labels.items():
            mask = lab[level] == label
            if not mask.any():
                continue  # only the views where the object's mask is non-empty
            entries, centre, _ = passes[v]
            for i, sl, weight in entries:
                w1[i] += weight[mask[sl]].sum(dtype=np.float64)
                w0[i] += weight[~mask[sl]].sum(dtype=np.float64)
            has = centre[:, 0] >= 0
            valid += has
            inside[has] += mask[centre[has, 1], centre[has, 0]]
        entropy = binary_entropy(np.where(valid > 0, inside / np.maximum(valid, 1), 0.0))
        out.append((level, label, w1, w0, entropy))
    return out


def groups_from_statistics(statistics, opacities, tau_h=0.9, tau_alpha=0.1, neutral="both"):
    """[(level, label, sorted ids of G_o = F_o minus C_o)] from object_statistics_reference."""
    return [
        (level, label, np.flatnonzero((w1 > w0) & ~neutral_mask(h, opacities, tau_h, tau_alpha, neutral)))
        for level, label, w1, w0, h in statistics
    ]


def group_objects_reference(g, cams, masks, tau_h=0.9, tau_alpha=0.1, neutral="both", views=None, settings=INRIA):
    """[(level, label, sorted Gaussian ids of G_o)] for every object, sorted by (level, label)."""
    stats = object_statistics_reference(g, cams, masks, views, settings)
    return groups_from_statistics(stats, g.opacities, tau_h, tau_alpha, neutral)
