"""Tile binning: the radix depth order, the exactness of the ellipse-strip binning (nothing a
Gaussian could contribute is left out of its tile lists), and the structure of the lists.

The exactness checks are independent of the Numba code: for every visible Gaussian, every pixel
of its untightened tile rectangle (INRIA: `reference.project_reference`; gsplat: floor/ceil of
u -+ r over 16, from the projection's per-axis radii) is evaluated in NumPy, from the float32
conic and mean the kernels use, in float64 and in float32 (plain, and with exact products as an
FMA stand-in; libm-style and the kernels' polynomial exp). A pixel where alpha >= alpha_min in
any of these evaluations must lie in a binned (tile, rows [r0, r1)) entry of that Gaussian.

The kernel's own arithmetic is checked too: rendering with the tight bins must be bit-identical
to rendering with every Gaussian binned to every row of its untightened rectangle, including
needle-like Gaussians far from their mean (the float32 rounding of the power and the float32
conic's own extent are what the binning's margins must cover).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from extrinsplat import raster
from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.raster import api, binning, composite
from extrinsplat.raster.binning import TileBins, bin_tiles, depth_order
from extrinsplat.raster.projection import Projection, packed_views
from extrinsplat.testing import naive as ref
from helpers import camera

F32 = np.float32


# -- scenes ----------------------------------------------------------------------------------


def varied_gaussians(n, seed):
    """Tiny, ordinary, huge and needle-like Gaussians; opacities over [0, 1] with exact 0, 1,
    alpha_min (float32) and values just above it; some close to the camera / near plane."""
    rng = np.random.default_rng(seed)
    means = rng.normal(size=(n, 3)) * rng.choice([0.3, 1.0, 2.5], size=(n, 1))
    kind = rng.integers(0, 4, n)
    log_s = rng.normal(-2.5, 0.7, (n, 3))
    log_s[kind == 0] = rng.uniform(-9, -5, (np.sum(kind == 0), 3))  # tiny: dilation only
    log_s[kind == 1] = rng.uniform(-1.0, 1.5, (np.sum(kind == 1), 3))  # huge
    needle = np.flatnonzero(kind == 2)  # one long axis, two thin ones
    log_s[needle] = rng.uniform(-8, -4, (len(needle), 3))
    log_s[needle, rng.integers(0, 3, len(needle))] = rng.uniform(-1.5, 0.5, len(needle))
    opac = rng.uniform(0, 1, n)
    special = rng.random(n) < 0.25
    amin = float(F32(raster.INRIA.alpha_min))
    choices = np.array([0.0, 1.0, amin, amin * 1.0001, amin * 1.01, 0.999, 0.5 * amin])
    opac[special] = rng.choice(choices, np.sum(special))
    # A few close to the camera (eye at about (0.3, -5, 1)): large footprints, near-plane depths.
    close = rng.random(n) < 0.1
    means[close] = np.array([0.3, -5.0, 1.0]) + np.array([0.0, 1.0, -0.2]) * rng.uniform(0.21, 1.0, (np.sum(close), 1))
    means[close] += rng.normal(0, 0.1, (np.sum(close), 3))
    return Gaussians(means, rng.normal(size=(n, 4)), np.exp(log_s), opac, rng.normal(size=(n, 1, 3)) * 0.3)


CAMERAS = [
    dict(width=53, height=37),
    dict(width=16, height=16),
    dict(width=1, height=1),
    dict(width=47, height=70, cx=0.15, cy=0.8),  # principal point far off centre
    dict(width=64, height=33, cx=1.3, cy=-0.2),  # principal point outside the image
    dict(width=40, height=29, eye=(2.0, -1.5, 0.4), fov_x_deg=100.0),
]


# -- float64 / float32 alpha evaluation ------------------------------------------------------


def _fast_exp2_32(t):
    """composite.exp2_neg, vectorised in NumPy float32 (same operations, same order)."""
    lo = composite.LOG2E * F32(math.log(raster.INRIA.alpha_min) - 0.05)
    t = np.maximum(t, lo)
    n = np.floor(t)
    f = t - n
    f2 = f * f
    P1, P2, P3, P4, P5 = composite.P1, composite.P2, composite.P3, composite.P4, composite.P5
    p = (F32(1) + P1 * f) + f2 * ((P2 + P3 * f) + f2 * (P4 + P5 * f))
    return p * np.ldexp(F32(1), n.astype(np.int32)).astype(F32)


def reaching(proj: Projection, gs: np.ndarray, xs: np.ndarray, ys: np.ndarray, alpha_min: float):
    """(len(gs), len(ys), len(xs)) bool: alpha >= alpha_min at pixel (x, y) for Gaussian g in
    any of the evaluations (power <= 0 required, as in the kernels: alpha = 0 elsewhere): in
    float64, and in float32 as the kernels do it, exact mode (libm exp of the INRIA power) and
    fast mode (base 2, composite._alpha_base2), each with plain float32 products and with
    exact ones (a stand-in for the FMAs the kernels may use)."""
    m = proj.means2d[gs].astype(np.float64)
    con = proj.conics[gs].astype(np.float64)
    o = proj.opacities[gs].astype(np.float64)
    sh = (-1, 1, 1)
    # float64, from the float32 mean and conic
    dx = (xs + 0.5)[None, None, :] - m[:, 0].reshape(sh)
    dy = (ys + 0.5)[None, :, None] - m[:, 1].reshape(sh)
    a, b, c = (con[:, k].reshape(sh) for k in range(3))
    p64 = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
    hit = (p64 <= 0) & (o.reshape(sh) * np.exp(np.minimum(p64, 0)) >= alpha_min)
    # float32 like the kernels: dx, dy rounded to float32
    dx32 = (xs.astype(F32) + F32(0.5))[None, None, :] - proj.means2d[gs, 0].reshape(sh)
    dy32 = (ys.astype(F32) + F32(0.5))[None, :, None] - proj.means2d[gs, 1].reshape(sh)
    a32, b32, c32 = (proj.conics[gs, k].reshape(sh) for k in range(3))
    o32 = proj.opacities[gs].reshape(sh)
    amin32 = F32(alpha_min)
    dxf, dyf = dx32.astype(np.float64), dy32.astype(np.float64)  # exact products: FMA stand-in
    with np.errstate(over="ignore", under="ignore"):
        # exact mode: the INRIA power, libm exp
        p32 = F32(-0.5) * (a32 * dx32 * dx32 + c32 * dy32 * dy32) - b32 * dx32 * dy32  # plain float32
        pfma = (-0.5 * (a * dxf * dxf + c * dyf * dyf) - b * dxf * dyf).astype(F32)
        for p in (p32, pfma):
            hit |= (p <= 0) & (o32 * np.exp(np.minimum(p, F32(0))) >= amin32)
        # fast mode: t = log2(e) power = dx (qa dx + qb dy) + qc dy^2, then 2^t
        qa, qb, qc = (F32(-0.5) * composite.LOG2E) * a32, (-composite.LOG2E) * b32, (F32(-0.5) * composite.LOG2E) * c32
        t32 = dx32 * (qa * dx32 + qb * dy32) + (qc * dy32) * dy32
        qa64, qb64, qc64 = (q.astype(np.float64) for q in (qa, qb, qc))
        tfma = (dxf * (qa64 * dxf + qb64 * dyf) + qc64 * dyf * dyf).astype(F32)
        for t in (t32, tfma):
            hit |= (t <= 0) & (o32 * _fast_exp2_32(np.minimum(t, F32(0))) >= amin32)
    return hit


# -- helpers on TileBins ---------------------------------------------------------------------


def entries(bins: TileBins):
    """(tile, gaussian, r0, r1) of every entry, as int64 arrays."""
    counts = np.diff(bins.tile_start)
    tiles = np.repeat(np.arange(len(counts)), counts)
    return tiles, bins.gaussian_ids.astype(np.int64), bins.rows[:, 0].astype(np.int64), bins.rows[:, 1].astype(np.int64)


def check_structure(proj: Projection, bins: TileBins, width: int, height: int):
    gx, gy = (width + 15) // 16, (height + 15) // 16
    assert bins.grid == (gx, gy)
    ts = bins.tile_start
    assert ts.shape == (gx * gy + 1,) and ts[0] == 0 and ts[-1] == bins.n_intersections
    assert (np.diff(ts) >= 0).all()
    assert bins.gaussian_ids.shape == (bins.n_intersections,)
    assert bins.rows.shape == (bins.n_intersections, 2) and bins.rows.dtype == np.uint8
    tiles, ids, r0, r1 = entries(bins)
    if len(ids):
        assert ids.min() >= 0 and ids.max() < len(proj.depths)
    assert proj.visible[ids].all(), "a culled Gaussian is binned"
    assert ((0 <= r0) & (r0 < r1) & (r1 <= 16)).all(), "rows must satisfy 0 <= r0 < r1 <= 16"
    # Each binned tile lies in the (tightened) tile rectangle of its Gaussian.
    tx, ty = tiles % gx, tiles // gx
    rect = proj.tile_rects[ids]
    assert ((rect[:, 0] <= tx) & (tx < rect[:, 1]) & (rect[:, 2] <= ty) & (ty < rect[:, 3])).all()
    depth = proj.depths
    for t in range(gx * gy):
        lst = bins.gaussian_ids[ts[t] : ts[t + 1]].astype(np.int64)
        assert len(np.unique(lst)) == len(lst), f"tile {t} lists a Gaussian twice"
        d = depth[lst]
        # front to back, ties by index
        ok = (d[1:] > d[:-1]) | ((d[1:] == d[:-1]) & (lst[1:] > lst[:-1]))
        assert ok.all(), f"tile {t} is not sorted front to back"


def covered_mask(bins: TileBins, gs: np.ndarray, n: int, hp: int, wp: int) -> np.ndarray:
    """(len(gs), hp, wp) bool: pixels in a binned (tile, rows) entry of each Gaussian of gs."""
    slot = np.full(n, -1)
    slot[gs] = np.arange(len(gs))
    cov = np.zeros((len(gs), hp, wp), bool)
    gx = bins.grid[0]
    for t, g, r0, r1 in zip(*entries(bins)):
        if slot[g] >= 0:
            x0, y0 = (t % gx) * 16, (t // gx) * 16
            cov[slot[g], y0 + r0 : y0 + r1, x0 : x0 + 16] = True
    return cov


def rect_mask(rects: np.ndarray, hp: int, wp: int) -> np.ndarray:
    """(M, hp, wp) bool: pixels of the tile rectangles [tx0, tx1) x [ty0, ty1)."""
    xs, ys = np.arange(wp) // 16, np.arange(hp) // 16
    inx = (xs[None, :] >= rects[:, 0, None]) & (xs[None, :] < rects[:, 1, None])
    iny = (ys[None, :] >= rects[:, 2, None]) & (ys[None, :] < rects[:, 3, None])
    return iny[:, :, None] & inx[:, None, :]


def gsplat_rects(proj: Projection, width: int, height: int) -> np.ndarray:
    """gsplat's rectangle from the per-axis radii: floor((u - r)/16) .. ceil((u + r)/16), clamped."""
    gx, gy = (width + 15) // 16, (height + 15) // 16
    u, v = proj.means2d[:, 0].astype(np.float64), proj.means2d[:, 1].astype(np.float64)
    rx, ry = proj.radii[:, 0].astype(np.float64), proj.radii[:, 1].astype(np.float64)
    rect = np.stack(
        [
            np.clip(np.floor((u - rx) / 16), 0, gx), np.clip(np.ceil((u + rx) / 16), 0, gx),
            np.clip(np.floor((v - ry) / 16), 0, gy), np.clip(np.ceil((v + ry) / 16), 0, gy),
        ],
        1,
    ).astype(np.int64)  # fmt: skip
    rect[~proj.visible] = 0
    return rect


STATS = {"binned_rows": 0, "useful_rows": 0, "entries": 0, "useful_entries": 0, "rect_tiles": 0}


def check_nothing_lost(g: Gaussians, cam: Camera, preset=raster.INRIA):
    """Bins are well formed, and no reaching pixel of the untightened rectangle is left out."""
    w, h = cam.width, cam.height
    proj = raster.project(g, cam, preset)
    bins = bin_tiles(proj, w, h)
    check_structure(proj, bins, w, h)
    if preset.rules == "inria":
        r = ref.project_reference(g, cam, preset)
        np.testing.assert_array_equal(proj.visible, r["visible"])
        rects = r["tile_rects"]
    else:
        rects = gsplat_rects(proj, w, h)
    gs = np.flatnonzero(proj.visible)
    if len(gs) == 0:
        assert bins.n_intersections == 0
        return proj, bins
    hp, wp = bins.grid[1] * 16, bins.grid[0] * 16
    xs, ys = np.arange(wp), np.arange(hp)
    reach = reaching(proj, gs, xs, ys, preset.alpha_min) & rect_mask(rects[gs], hp, wp)
    cov = covered_mask(bins, gs, len(g), hp, wp)
    inside = (ys[:, None] < h) & (xs[None, :] < w)
    lost = reach & ~cov & inside[None]
    if lost.any():
        k, y, x = np.argwhere(lost)[0]
        i = gs[k]
        raise AssertionError(
            f"{lost.sum()} reaching pixel(s) not binned, e.g. Gaussian {i} at pixel (x={x}, y={y}): "
            f"mean {proj.means2d[i]}, conic {proj.conics[i]}, opacity {proj.opacities[i]}, "
            f"ellipse {proj.alpha_ellipse[i]}, tile_rect {proj.tile_rects[i]}, rect {rects[i]}"
        )
    # Binned tiles lie in the untightened rectangle too (the tightening never widens).
    tiles, ids, r0, r1 = entries(bins)
    tx, ty = tiles % bins.grid[0], tiles // bins.grid[0]
    rr = rects[ids]
    assert ((rr[:, 0] <= tx) & (tx < rr[:, 1]) & (rr[:, 2] <= ty) & (ty < rr[:, 3])).all()
    # Tightness (reported): binned tile rows with a reaching pixel (over all 16 columns).
    slot = np.full(len(g), -1)
    slot[gs] = np.arange(len(gs))
    row_hit = reach.reshape(len(gs), hp, bins.grid[0], 16).any(axis=3)  # (M, hp, gx)
    for t, i, a, b in zip(tiles, ids, r0, r1):
        x_t, y0 = t % bins.grid[0], (t // bins.grid[0]) * 16
        hits = row_hit[slot[i], y0 + a : y0 + b, x_t]
        STATS["binned_rows"] += b - a
        STATS["useful_rows"] += int(hits.sum())
        STATS["entries"] += 1
        STATS["useful_entries"] += int(hits.any())
    STATS["rect_tiles"] += int(((rects[gs, 1] - rects[gs, 0]) * (rects[gs, 3] - rects[gs, 2])).sum())
    return proj, bins


# -- 1. depth order --------------------------------------------------------------------------


def fake_projection(depths, visible):
    """A Projection carrying only what depth_order reads (depths, radii)."""
    n = len(depths)
    radii = np.zeros((n, 2), np.int32)
    radii[np.asarray(visible, bool)] = 1
    z = np.zeros((n, 3), np.float32)
    return Projection(
        np.ascontiguousarray(depths, np.float32),
        z[:, :2].copy(),
        z.copy(),
        z.copy(),
        radii,
        np.zeros((n, 4), np.int32),
        np.zeros((n, 4), np.float32),
        z.copy(),
        np.zeros(n, np.float32),
    )


def expected_order(depths, visible):
    vis = np.flatnonzero(visible)
    return vis[np.argsort(np.asarray(depths, np.float32)[vis], kind="stable")]


def assert_depth_order(depths, visible):
    out = depth_order(fake_projection(depths, visible))
    assert out.dtype == np.int32
    np.testing.assert_array_equal(out, expected_order(depths, visible))


def test_depth_order_empty_and_all_culled():
    assert depth_order(fake_projection(np.zeros(0), np.zeros(0, bool))).shape == (0,)
    out = depth_order(fake_projection(np.linspace(1, 2, 7), np.zeros(7, bool)))
    assert out.shape == (0,) and out.dtype == np.int32


def test_depth_order_ties_near_plane_and_large_depths():
    rng = np.random.default_rng(0)
    near = F32(raster.INRIA.near)
    just_above = np.nextafter(near, F32(np.inf)) + np.arange(50, dtype=F32) * np.spacing(near)
    pool = np.concatenate(
        [just_above, [near, 0.2000001, 1.0, 1.0, 2.0, 1e3, 1e6, np.nextafter(F32(1e6), F32(0)), 3.4e38]]
    ).astype(F32)
    n = 100_000  # several chunks of the parallel sort (32768 Gaussians or more each)
    depths = rng.choice(pool, n)  # many exact ties
    # Culled entries may hold anything (behind the camera, NaN, ...): they must be ignored.
    visible = rng.random(n) < 0.8
    depths[~visible] = rng.choice([-1.0, 0.0, np.nan, -np.inf, 5.0], np.sum(~visible))
    assert_depth_order(depths, visible)
    # Keys differing in each 11-bit digit only.
    base = np.array([1.5], F32).view(np.uint32)[0]
    keys = base ^ np.array([0, 1, 1 << 10, 1 << 11, 1 << 21, 1 << 22, (1 << 11) - 1, 3 << 20], np.uint32)
    d = np.tile(keys.view(F32), 5)
    assert_depth_order(d, np.ones(len(d), bool))
    # All equal: stable order is index order.
    assert_depth_order(np.full(1000, 7.0, F32), np.ones(1000, bool))


@settings(max_examples=40, deadline=None)
@given(
    depths=st.lists(
        st.one_of(
            st.floats(float(F32(0.2)), 1e6, width=32),
            st.sampled_from([0.2, 0.20000002, 1.0, 1e6, 3.0e38]),
        ),
        min_size=0,
        max_size=300,
    ),
    seed=st.integers(0, 2**16),
)
def test_depth_order_property(depths, seed):
    d = np.array(depths, F32)
    visible = np.random.default_rng(seed).random(len(d)) < 0.7
    assert_depth_order(d, visible)


def test_depth_order_from_real_projection():
    g = varied_gaussians(500, seed=1)
    cam = camera(width=80, height=60)
    proj = raster.project(g, cam)
    np.testing.assert_array_equal(depth_order(proj), expected_order(proj.depths, proj.visible))


# -- 2./3. exactness and structure, INRIA ----------------------------------------------------


@pytest.mark.parametrize("cam_kw", CAMERAS, ids=lambda kw: "x".join(str(kw[k]) for k in ("width", "height")))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_binning_loses_nothing_inria(cam_kw, seed):
    check_nothing_lost(varied_gaussians(70, seed=seed * 31 + len(cam_kw)), camera(**cam_kw))


@pytest.mark.parametrize("preset", [raster.INRIA, raster.GSPLAT], ids=["inria", "gsplat"])
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(1, 40),
    seed=st.integers(0, 100_000),
    width=st.integers(1, 70),
    height=st.integers(1, 50),
    cx=st.floats(-0.5, 1.5),
    cy=st.floats(-0.5, 1.5),
)
def test_binning_loses_nothing_property(preset, n, seed, width, height, cx, cy):
    check_nothing_lost(varied_gaussians(n, seed), camera(width=width, height=height, cx=cx, cy=cy), preset)


def one(mean, scales, opacity, quat=(1, 0, 0, 0)):
    return Gaussians(np.array([mean], float), [quat], [scales], [opacity], np.zeros((1, 1, 3)))


@pytest.mark.parametrize(
    "mean, scales, opacity",
    [
        ((0.0, 0.0, 0.0), (1e-6, 1e-6, 1e-6), 1.0),  # dilation only, exactly at threshold size
        ((0.0, 0.0, 0.0), (1e-6, 1e-6, 1e-6), float(F32(1 / 255))),  # alpha_min exactly
        ((0.0, 0.0, 0.0), (0.3, 1e-6, 1e-6), 0.9),  # horizontal needle
        ((0.0, 0.0, 0.0), (1e-6, 1e-6, 0.3), 0.9),  # vertical needle
        ((0.01, 0.0, 0.02), (40.0, 40.0, 40.0), 0.9),  # huge: every tile
        ((0.0, 0.0, 0.0), (0.2, 0.2, 0.2), 0.0),  # transparent: no entry
        ((0.0, 0.0, 0.0), (0.2, 0.2, 0.2), 0.5 / 255),  # below alpha_min: no entry
    ],
)
@pytest.mark.parametrize("quat", [(1, 0, 0, 0), (0.9, 0.3, -0.2, 0.4)])
def test_binning_single_gaussians(mean, scales, opacity, quat):
    for cam in (camera(width=61, height=45), camera(width=61, height=45, cx=0.37, cy=0.61)):
        proj, bins = check_nothing_lost(one(mean, scales, opacity, quat), cam)
        if opacity < 1 / 255:
            assert bins.n_intersections == 0


def test_mean_on_pixel_centre_with_opacity_alpha_min():
    """power = 0 exactly at the mean's pixel: alpha = o = alpha_min (float32) is composited, so
    that pixel must be binned although r2 = 2 ln(o / alpha_min) is only ~1e-7."""
    cam = camera(width=48, height=32)
    g = one((0.0, 0.0, 0.0), (1e-3, 1e-3, 1e-3), float(F32(1 / 255)))
    proj = raster.project(g, cam)
    u, v = proj.means2d[0]
    assert u == 24.0 and v == 16.0  # principal point: on a pixel corner, not a centre
    K = cam.K.copy()
    K[0, 2], K[1, 2] = 24.5, 16.5  # mean on the centre of pixel (24, 16)
    cam2 = Camera(cam.viewmat, K, 48, 32)
    proj, bins = check_nothing_lost(g, cam2)
    assert proj.means2d[0, 0] == 24.5 and proj.means2d[0, 1] == 16.5
    tiles, ids, r0, r1 = entries(bins)
    t = 1 * bins.grid[0] + 1  # tile (1, 1) holds pixel (24, 16), its row 0
    assert any((tiles == t) & (r0 <= 0) & (r1 > 0)), "the pixel at the mean is not binned"


def test_structure_many_chunks_matches_groups():
    """> 4096 visible Gaussians: the parallel fill runs over several chunks of the depth order.
    Its entries equal the union of those of groups of < 4096 Gaussians (one chunk each)."""
    g = varied_gaussians(12_000, seed=5)
    cam = camera(width=96, height=80)
    proj = raster.project(g, cam)
    assert proj.visible.sum() > 2 * 4096
    bins = bin_tiles(proj, cam.width, cam.height)
    check_structure(proj, bins, cam.width, cam.height)
    got = np.stack(entries(bins), 1)
    parts = []
    group = np.arange(len(g)) % 4
    for k in range(4):
        sub = Projection(**{f: getattr(proj, f) for f in proj.__dataclass_fields__})
        sub.radii = np.where((group == k)[:, None], proj.radii, 0).astype(np.int32)
        assert sub.visible.sum() < 4096
        parts.append(np.stack(entries(bin_tiles(sub, cam.width, cam.height)), 1))
    want = np.concatenate(parts)
    key = lambda e: e[np.lexsort(e.T[::-1])]  # noqa: E731
    np.testing.assert_array_equal(key(got), key(want))
    # order argument: the same bins when the caller passes the depth order
    again = bin_tiles(proj, cam.width, cam.height, order=depth_order(proj))
    np.testing.assert_array_equal(again.tile_start, bins.tile_start)
    np.testing.assert_array_equal(again.gaussian_ids, bins.gaussian_ids)
    np.testing.assert_array_equal(again.rows, bins.rows)


def test_empty_scene_bins():
    g = Gaussians(np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 1, 3)))
    cam = camera(width=33, height=17)
    proj = raster.project(g, cam)
    bins = bin_tiles(proj, 33, 17)
    assert bins.grid == (3, 2) and bins.n_intersections == 0
    np.testing.assert_array_equal(bins.tile_start, np.zeros(7))


# -- 4. GSPLAT preset ------------------------------------------------------------------------


@pytest.mark.parametrize("cam_kw", CAMERAS, ids=lambda kw: "x".join(str(kw[k]) for k in ("width", "height")))
@pytest.mark.parametrize("seed", [0, 1])
def test_binning_loses_nothing_gsplat(cam_kw, seed):
    check_nothing_lost(varied_gaussians(70, seed=seed * 17 + 3 + len(cam_kw)), camera(**cam_kw), raster.GSPLAT)


# -- tightness (reported) --------------------------------------------------------------------


def test_binning_is_reasonably_tight(capsys):
    """Most binned tile rows hold a pixel where alpha reaches alpha_min (a row can be reached
    by the continuous ellipse between pixel centres, and r2 is enlarged by 0.2 %)."""
    for k in STATS:
        STATS[k] = 0
    for seed in range(4):
        for cam_kw in CAMERAS[:1] + CAMERAS[3:]:
            check_nothing_lost(varied_gaussians(80, seed=100 + seed), camera(**cam_kw))
    row_frac = STATS["useful_rows"] / STATS["binned_rows"]
    entry_frac = STATS["useful_entries"] / STATS["entries"]
    with capsys.disabled():
        print(
            f"\n[binning tightness] {STATS['binned_rows']} binned tile rows, {row_frac:.4f} with a reaching pixel; "
            f"{STATS['entries']} entries ({entry_frac:.4f} with a reaching pixel) "
            f"out of {STATS['rect_tiles']} tiles of the INRIA rectangles"
        )
    assert row_frac >= 0.8
    assert entry_frac >= 0.8
    assert STATS["entries"] < STATS["rect_tiles"]


# -- the compositing kernel itself: tight bins against untightened bins -------------------------


def untightened_render(g: Gaussians, cam: Camera, preset, monkeypatch):
    """raster.render with every visible Gaussian binned to every row of every tile of its
    untightened rectangle (INRIA: the reference's, gsplat: floor/ceil of u -+ r): what the
    compositing kernel gives when nothing is skipped by the binning."""
    real = api.project

    def project_untightened(g_, cam_, settings_, **kwargs):
        p = real(g_, cam_, settings_, **kwargs)
        if settings_.rules == "inria":
            rects = ref.project_reference(g_, cam_, settings_)["tile_rects"]
        else:
            rects = gsplat_rects(p, cam_.width, cam_.height)
        p.tile_rects = np.where(p.visible[:, None], rects, 0).astype(np.int32)
        ellipse = np.zeros_like(p.alpha_ellipse)
        ellipse[:, 0], ellipse[:, 1] = 1.0, np.inf  # "degenerate": every row of the rectangle
        p.alpha_ellipse = ellipse
        return p

    with monkeypatch.context() as m:
        m.setattr(api, "project", project_untightened)
        return raster.render(g, cam, preset)


PRESETS = {"inria": raster.INRIA, "gsplat": raster.GSPLAT, "inria-exact": raster.INRIA.with_(exact_exp=True)}


@pytest.mark.parametrize("preset", PRESETS.values(), ids=PRESETS.keys())
@pytest.mark.parametrize("seed", [0, 1])
def test_tight_bins_render_identical_to_untightened(preset, seed, monkeypatch):
    """The commit's claim 'same result': bit-identical rgb, alpha and depth."""
    for cam_kw in CAMERAS:
        g, cam = varied_gaussians(150, seed=seed), camera(**cam_kw)
        a, b = raster.render(g, cam, preset), untightened_render(g, cam, preset, monkeypatch)
        for field in ("rgb", "alpha", "depth"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=f"{field}, {cam_kw}")


def far_needle(s, theta, o, cx, cy, size):
    """A needle (scales (s, 1e-7, 1e-7), long axis at angle theta in the image) at depth 2 on the
    optical axis of a camera with viewmat = I, f = 100, principal point (cx, cy): its mean is
    (cx, cy) in pixels, far off the size x size image, which holds the far part of the needle."""
    K = np.array([[100.0, 0, cx], [0, 100.0, cy], [0, 0, 1]])
    cam = Camera(np.eye(4), K, size, size)
    quat = [math.cos(theta / 2), 0, 0, math.sin(theta / 2)]
    return Gaussians(np.array([[0.0, 0, 2]]), [quat], [[s, 1e-7, 1e-7]], [o], np.zeros((1, 1, 3))), cam


def lost_by_binning(g, cam, monkeypatch, preset=raster.INRIA):
    a = raster.render(g, cam, preset).alpha
    b = untightened_render(g, cam, preset, monkeypatch).alpha
    return np.abs(a - b)


# (s, theta, o, cx, cy, size); 2D sigma along the needle = 50 s px, across ~0.55 px (dilation)
FLOAT32_EVAL_CASES = [
    (3.6923989050836212, 2.329473749895035, 0.9313565672248414, 434.5862267313724, -425.5758664150161, 32),
    (16.99288306932385, 0.5248122538230452, 0.42577940944963216, -2207.734581196202, -1268.1059763097405, 48),
    (55.00163767666748, 0.8342894211801072, 0.6774712957994573, -5568.328234311326, -6143.751906045379, 48),
]
BOX_CASES = [
    (46.149624433179525, 1.0085781450694216, 0.8507344920687513, -4042.2181135054166, -6429.8645765277615, 48),
]


def test_far_needles_within_float32_power_margin(monkeypatch):
    worst = [lost_by_binning(*far_needle(*case), monkeypatch).max() for case in FLOAT32_EVAL_CASES]
    assert max(worst) == 0, f"alpha the kernel composites without the binning's skip, per case: {worst}"


def test_far_needle_box_from_float32_conic(monkeypatch):
    for case in BOX_CASES:
        g, cam = far_needle(*case)
        p = raster.project(g, cam)
        assert p.visible[0]
        lost = lost_by_binning(g, cam, monkeypatch)
        assert lost.max() == 0, (
            f"{np.sum(lost > 0)} pixels lose up to alpha {lost.max():.3f}; tile_rect {p.tile_rects[0]}"
        )


@numba.njit(cache=True)
def _scalar_strips(means2d, conics, ellipse, tile_rects, strip_start):
    out = np.empty((strip_start[-1], 2), np.int64)
    for g in range(tile_rects.shape[0]):
        for tx in range(tile_rects[g, 0], tile_rects[g, 1]):
            k = strip_start[g] + tx - tile_rects[g, 0]
            out[k, 0], out[k, 1] = binning._strip_rows(g, tx * 16, means2d, conics, ellipse)
    return out


def _strips_both_ways(g, cam):
    bins = bin_tiles(raster.project(g, cam), cam.width, cam.height)
    views = packed_views(bins.sorted.packed)
    args = views["means2d"], views["conics"], views["alpha_ellipse"], views["tile_rects"]
    strip_start = np.empty(len(bins.order) + 1, np.int64)
    assert binning._strip_starts(args[3], *bins.grid, strip_start) == 0
    fast = np.empty((2, strip_start[-1]), np.int32)
    binning._all_strip_rows(*args, strip_start, fast)
    return fast.T, _scalar_strips(*args, strip_start)


@pytest.mark.parametrize("cam_kw", CAMERAS, ids=lambda kw: "x".join(str(kw[k]) for k in ("width", "height")))
def test_vectorised_strip_rows_match_scalar(cam_kw):
    """_all_strip_rows (branch-free, per block) gives _strip_rows' rows for every strip: tiny,
    huge, needle-like, transparent and near-plane Gaussians, and far needles."""
    n_strips = 0
    for seed in range(3):
        fast, slow = _strips_both_ways(varied_gaussians(400, seed=seed), camera(**cam_kw))
        np.testing.assert_array_equal(fast, slow)
        n_strips += len(fast)
    assert n_strips > 0
    for case in FLOAT32_EVAL_CASES + BOX_CASES:
        fast, slow = _strips_both_ways(*far_needle(*case))
        np.testing.assert_array_equal(fast, slow)


def test_strip_rows_of_degenerate_and_unreachable_ellipses():
    """Degenerate (every row), never reaching alpha_min (no row) and a mix in one block."""
    means2d = np.array([[8.0, 8.0], [20.0, 5.0], [3.0, 40.0]], np.float32)
    conics = np.array([[0.1, 0.0, 0.1], [0.2, 0.05, 0.3], [0.5, 0.0, 0.5]], np.float32)
    ellipse = np.array([[1.0, np.inf, 0.0, 0.0], [-1.0, 2.0, 0.0, 3.3], [9.0, 4.2, 0.0, 2.0]], np.float32)
    rects = np.array([[0, 2, 0, 2], [1, 2, 0, 1], [0, 1, 2, 3]], np.int32)
    strip_start = np.empty(4, np.int64)
    assert binning._strip_starts(rects, 2, 3, strip_start) == 0
    fast = np.empty((2, strip_start[-1]), np.int32)
    binning._all_strip_rows(means2d, conics, ellipse, rects, strip_start, fast)
    counts = binning._count_per_chunk(rects, strip_start, fast, 2, 6, 2)
    fast = fast.T
    big = binning.DEGENERATE_ROWS
    assert fast[:2].tolist() == [[-big, big], [-big, big]]  # degenerate: every row, both columns
    assert fast[2].tolist() == [0, -1]  # r2 < 0: alpha never reaches alpha_min
    np.testing.assert_array_equal(fast, _scalar_strips(means2d, conics, ellipse, rects, strip_start))
    # tiles (grid 2 x 3): the degenerate one in all 4 of its tiles, the third in tile (0, 2)
    np.testing.assert_array_equal(counts.sum(axis=0), [1, 1, 1, 1, 1, 0])
