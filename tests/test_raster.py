"""The Numba rasterizer against the NumPy reference, on small scenes and edge cases."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from extrinsplat import raster
from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.raster import api, composite
from extrinsplat.raster.intrinsics import float32_from_bits, prefetch
from extrinsplat.raster.settings import kernel_params
from extrinsplat.testing import naive as ref
from helpers import camera, random_gaussians

EXACT = raster.INRIA.with_(exact_exp=True)


def assert_close_allowing_flips(actual, desired, atol=1e-5, flip_atol=2e-2, max_flip_fraction=0.01):
    """Equal to atol, except at rare pixels where a float32 rounding difference put a Gaussian
    on the other side of the alpha >= 1/255 or T >= 1e-4 threshold (libm vs NumPy exp differ
    in the last bit): there the difference stays below flip_atol."""
    err = np.abs(np.asarray(actual, np.float64) - desired)
    if err.size == 0:
        return
    if err.ndim == 3:
        err = err.max(axis=2)
    assert err.max() <= flip_atol, f"max error {err.max():.3g}"
    flips = err > atol
    assert flips.mean() <= max_flip_fraction, f"{flips.sum()} of {flips.size} pixels differ by more than {atol}"


def assert_render_matches(g, cam, settings=EXACT, atol=1e-5, background=(0, 0, 0)):
    r = raster.render(g, cam, settings, background=background)
    rgb, alpha, depth = ref.render_reference(g, cam, settings, background=background)
    assert_close_allowing_flips(r.rgb, rgb, atol)
    assert_close_allowing_flips(r.alpha, alpha, atol)
    zmax = max(1.0, np.abs(depth).max())
    covered = alpha > 0.05  # below, the expected depth is a ratio of tiny numbers
    assert_close_allowing_flips(r.depth[covered] / zmax, depth[covered] / zmax, atol=1e-5)
    return r


# -- projection ------------------------------------------------------------------------------


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_projection_matches_reference(degree):
    g = random_gaussians(400, seed=degree, degree=degree)
    cam = camera(width=120, height=80)
    p = raster.project(g, cam)
    r = ref.project_reference(g, cam)
    vis = r["visible"]
    np.testing.assert_array_equal(p.visible, vis)
    np.testing.assert_allclose(p.depths, r["depths"], rtol=1e-6)
    np.testing.assert_allclose(p.means2d[vis], r["means2d"][vis], rtol=1e-5, atol=1e-4)
    # float32 storage: compare relative to each matrix's scale (off-diagonals may cancel)
    scale = r["cov2d"][vis][:, [0, 2]].max(axis=1, keepdims=True)
    assert (np.abs(p.cov2d[vis] - r["cov2d"][vis]) <= 1e-5 * scale).all()
    conic_scale = np.abs(r["conics"][vis]).max(axis=1, keepdims=True)
    assert (np.abs(p.conics[vis] - r["conics"][vis]) <= 1e-4 * conic_scale).all()
    np.testing.assert_array_equal(p.radii[vis, 0], r["radii"][vis])
    np.testing.assert_allclose(p.colors[vis], r["colors"][vis], atol=1e-5)
    # The binned rectangle is the reference's 3-sigma rectangle, tightened, never widened.
    rect = r["tile_rects"][vis]
    assert (p.tile_rects[vis, 0] >= rect[:, 0]).all() and (p.tile_rects[vis, 1] <= rect[:, 1]).all()
    assert (p.tile_rects[vis, 2] >= rect[:, 2]).all() and (p.tile_rects[vis, 3] <= rect[:, 3]).all()


def test_projection_culls_behind_camera_and_near_plane():
    cam = camera()
    centre = cam.center
    forward = cam.R[2]
    means = np.array([centre - forward, centre + 0.1 * forward, centre + 0.25 * forward, centre + 3 * forward])
    g = Gaussians(means, np.tile([1, 0, 0, 0], (4, 1)), np.full((4, 3), 0.01), np.full(4, 0.9), np.zeros((4, 1, 3)))
    p = raster.project(g, cam)
    np.testing.assert_array_equal(p.visible, [False, False, True, True])


# -- rendering -------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_render_matches_reference(seed):
    assert_render_matches(random_gaussians(300, seed=seed), camera())


def test_render_fast_exp_close_to_reference():
    g = random_gaussians(300, seed=5)
    cam = camera()
    r = raster.render(g, cam)
    rgb, alpha, _ = ref.render_reference(g, cam)
    err = np.abs(r.rgb - rgb).max(axis=2)
    # The polynomial exp is within 6e-7 relative; a threshold decision may flip in rare pixels.
    assert np.quantile(err, 0.999) < 5e-5
    assert err.max() < 2e-2
    assert np.abs(r.alpha - alpha).max() < 2e-2


@numba.njit(cache=True)
def _exp2_neg_all(t, lo):
    out = np.empty_like(t)
    for i in range(t.shape[0]):
        out[i] = composite.exp2_neg(t[i], lo)
    return out


def test_fast_exp_accuracy_and_endpoints():
    lo = kernel_params(raster.INRIA)[3]  # the clamp the kernels use, in natural-log units
    x = np.linspace(lo, 0.0, 400_001, dtype=np.float32)  # every exponent the kernels evaluate
    x = np.concatenate([x, -np.logspace(-12, 0, 1000).astype(np.float32), [np.float32(-0.0)]])
    t_lo = composite.LOG2E * lo
    got = _exp2_neg_all(composite.LOG2E * x, t_lo).astype(np.float64)
    rel = np.abs(got / np.exp(x.astype(np.float64)) - 1)
    assert rel.max() < 6e-7, rel.max()
    assert _exp2_neg_all(np.array([0.0, -0.0], np.float32), t_lo).tolist() == [1.0, 1.0]  # exp(0) exactly
    # both ends of the polynomial held: 2^-tiny is 1 (as libm's float32 exp), and 2^t never
    # steps down across an integer t (2^(n + 1-) = 2^(n+1) 2^0-)
    tiny = -np.logspace(-30, -8, 50).astype(np.float32)
    assert (_exp2_neg_all(tiny, t_lo) == 1.0).all()
    for n in (-1.0, -2.0, -5.0):
        around = np.array([np.nextafter(np.float32(n), np.float32(0)), np.float32(n)], np.float32)
        above, at = _exp2_neg_all(around, t_lo)
        assert above >= at == np.float32(2.0**n)
    # below the clamp: the value at the clamp, never a denormal or garbage from the exponent bits
    below = _exp2_neg_all(np.array([t_lo - 1, -200.0, -np.inf], np.float32), t_lo)
    np.testing.assert_array_equal(below, _exp2_neg_all(np.array([t_lo] * 3, np.float32), t_lo))


@numba.njit(cache=True)
def _prefetch_and_bits(a2, a1, bits):
    prefetch(a2, 3)
    prefetch(a2, (1, 2))
    prefetch(a1, 10**9)  # far outside: a hint only, it never faults
    out = np.empty(bits.shape[0], np.float32)
    for i in range(bits.shape[0]):
        out[i] = float32_from_bits(bits[i])
    return out


def test_intrinsics():
    bits = np.array([0, 0x3F800000, 0x40490FDB, 0x80000000, 0x7F800000], np.int64)
    got = _prefetch_and_bits(np.ones((5, 4), np.float32), np.ones(7), bits)
    np.testing.assert_array_equal(got.view(np.int32), bits.astype(np.int32))


def test_render_background_and_constant_colour_identity():
    g = random_gaussians(200, seed=3)
    sh = np.zeros_like(g.sh)
    colour = np.array([0.2, 0.5, 0.9])
    sh[:, 0] = (colour - 0.5) / ref.SH_C0
    flat = g.replace(sh=sh)
    cam = camera()
    r = raster.render(flat, cam, EXACT)
    np.testing.assert_allclose(r.rgb, r.alpha[..., None] * colour, atol=1e-5)
    bg = (0.1, 0.7, 0.3)
    rb = assert_render_matches(flat, cam, background=bg)
    np.testing.assert_allclose(rb.rgb, r.rgb + (1 - r.alpha[..., None]) * np.array(bg), atol=1e-5)


def one_gaussian(mean, scale, opacity=0.9, colour=(1.0, 1.0, 1.0)):
    sh = ((np.asarray(colour) - 0.5) / ref.SH_C0).reshape(1, 1, 3)
    return Gaussians(np.array([mean]), [[1, 0, 0, 0]], [[scale] * 3], [opacity], sh)


@pytest.mark.parametrize(
    "mean, scale, opacity",
    [
        ((0.0, 0.0, 0.0), 1e-5, 0.9),  # tiny: only the 0.3 px dilation remains
        ((0.0, 0.0, 0.0), 30.0, 0.9),  # huge: covers the image
        ((0.0, 0.0, 0.0), 1e9, 0.7),  # radius beyond int32 pixels (clamped, not wrapped)
        ((0.0, 0.0, 0.0), 0.05, 0.0),  # fully transparent
        ((0.0, 0.0, 0.0), 0.05, 0.002),  # below 1/255 everywhere
        ((0.0, 0.0, 0.0), 0.05, 1.0),  # alpha clamped at 0.99
        ((40.0, 0.0, 0.0), 0.3, 0.9),  # off-screen
        ((0.0, 8.0, 0.0), 0.3, 0.9),  # behind the camera
    ],
)
def test_render_single_gaussian_edge_cases(mean, scale, opacity):
    g = one_gaussian(mean, scale, opacity)
    r = assert_render_matches(g, camera())
    assert r.alpha.max() <= 0.99 + 1e-6


def test_opacity_exactly_at_the_alpha_threshold_is_kept_by_the_fast_exp():
    """A Gaussian of opacity 1/255 so wide that its exponent is 0 or a hair below it at every
    pixel: libm's exp gives 1 there and keeps it; so must the polynomial (it gave 1 - 2^-24)."""
    cam = Camera(np.eye(4), [[32, 0, 16], [0, 32, 16], [0, 0, 1]], 32, 32)
    g = Gaussians([[0.01, 0.0, 1.0]], [[1, 0, 0, 0]], [[1e4] * 3], [float(np.float32(1 / 255))], np.zeros((1, 1, 3)))
    fast = raster.render(g, cam).alpha
    exact = raster.render(g, cam, raster.INRIA.with_(exact_exp=True)).alpha
    _, expected, _ = ref.render_reference(g, cam)
    assert (fast > 0).all() and (exact > 0).all() and (expected > 0).all()
    np.testing.assert_array_equal(fast, exact)


def test_depth_ties_in_float32_keep_index_order_in_the_reference_too():
    """Depths equal in float32 but not in float64 (5 + 2^-21 and 5): the kernels sort on the
    float32 depth with ties in index order, and the reference does the same."""
    view = np.eye(4)
    view[2, 3] = 4.0
    cam = Camera(view, [[16, 0, 8], [0, 16, 8], [0, 0, 1]], 16, 16)
    means = [[0, 0, np.nextafter(np.float32(1), np.float32(2))], [0, 0, 1.0]]  # the first a hair behind
    sh = (np.array([[[1, 0, 0]], [[0, 1, 0]]]) - 0.5) / ref.SH_C0
    g = Gaussians(means, [[1, 0, 0, 0]] * 2, [[0.2] * 3] * 2, [1.0, 1.0], sh)
    settings = raster.INRIA.with_(exact_exp=True)
    assert raster.project(g, cam, settings).depths.tolist() == [5.0, 5.0]
    rgb = raster.render(g, cam, settings).rgb
    np.testing.assert_allclose(rgb, ref.render_reference(g, cam, settings)[0], atol=1e-6)
    assert rgb[8, 8, 0] > rgb[8, 8, 1]  # the first (red) in front
    weights = ref.contributions_reference(g, cam, np.ones((16, 16), int))[0].sum(1)
    np.testing.assert_allclose(
        raster.contributions(g, cam, np.ones((16, 16), np.int32), settings).total, weights, rtol=1e-6
    )


def test_alpha_clamp_and_transmittance_termination():
    # Large opaque layers: alpha is clamped to 0.99 where the front layer peaks. In float32,
    # 0.01 * (1 - 0.99) < 1e-4, so the second layer stops the pixel without being composited.
    n = 6
    means = np.stack([np.zeros(n), np.linspace(-1, 1, n), np.zeros(n)], 1)
    colours = np.linspace(0.2, 1, n)[:, None].repeat(3, 1)
    sh = ((colours - 0.5) / ref.SH_C0)[:, None, :]
    g = Gaussians(means, np.tile([1, 0, 0, 0], (n, 1)), np.full((n, 3), 3.0), np.ones(n), sh)
    cam = camera(width=48, height=40)
    r = assert_render_matches(g, cam)
    assert r.alpha.max() <= 1 - 1e-4 + 1e-6  # T never goes below t_min
    front = np.argmin(raster.project(g, cam).depths)
    clamped = np.isclose(r.alpha, 0.99, atol=1e-6)
    assert clamped.any()
    np.testing.assert_allclose(r.rgb[clamped], 0.99 * np.broadcast_to(colours[front], r.rgb[clamped].shape), atol=1e-5)


def test_tile_border_crossing_and_odd_image_size():
    g = random_gaussians(150, seed=7, log_scale=-1.8)
    assert_render_matches(g, camera(width=37, height=29))  # partial tiles on both edges


def test_gsplat_preset_runs_and_differs_only_slightly():
    g = random_gaussians(300, seed=2)
    cam = camera()
    a = raster.render(g, cam).rgb
    b = raster.render(g, cam, raster.GSPLAT).rgb
    assert np.abs(a - b).mean() < 0.02


def test_arguments_are_checked_with_clear_errors():
    g, cam = random_gaussians(30), camera()
    for bad in ((2, -1, 0.5), (np.nan, 0, 0), (1, 1), "white", None):
        with pytest.raises(ValueError, match="background must be an RGB triple"):
            raster.render(g, cam, background=bad)
    with pytest.raises(TypeError, match="expected Camera, got str"):
        raster.project(g, "cam")
    with pytest.raises(TypeError, match="expected Gaussians, got NoneType"):
        raster.project(None, cam)
    with pytest.raises(TypeError, match="expected RasterSettings, got NoneType"):
        raster.render(g, cam, settings=None)
    labels = np.zeros((1, len(g)), np.int64)
    with pytest.raises(ValueError, match="no level"):
        raster.render_labels(g, cam, labels[:0])
    for bad in (2**32 + 7, -5):
        with pytest.raises(ValueError, match=r"0..2\^31-1"):
            raster.render_labels(g, cam, labels + bad)
    image = np.zeros((1, cam.height, cam.width), np.int64)
    image[0, 5, 5] = -(2**32) + 5  # would wrap to label 5 as int32
    with pytest.raises(ValueError, match=r"0..2\^31-1"):
        raster.contributions(g, cam, image)


@pytest.mark.parametrize(
    "changes",
    [
        dict(alpha_min=np.nan),
        dict(alpha_max=0.0),
        dict(alpha_min=0.995),
        dict(alpha_min=0.0, exact_exp=True),
        dict(t_min=2.0),
        dict(t_min=np.nan),
        dict(eps2d=-1.0),
        dict(extent_sigma=0.0),
        dict(exact_exp="no"),
        dict(t_stop_inclusive="no"),
    ],
)
def test_settings_are_checked(changes):
    with pytest.raises(ValueError):
        raster.INRIA.with_(**changes)


def test_settings_take_numpy_scalars():
    s = raster.INRIA.with_(alpha_min=np.float32(1 / 255), t_min=np.float64(1e-4), exact_exp=np.bool_(True))
    assert s.exact_exp is True and s.alpha_min == np.float32(1 / 255)


def test_bin_tiles_refuses_another_image_size_and_bad_orders():
    g, cam = random_gaussians(200, log_scale=-1.5), camera(128, 96)
    proj = raster.project(g, cam)
    with pytest.raises(ValueError, match="beyond a 32x32 image"):
        raster.bin_tiles(proj, 32, 32)
    for order in (np.array([0, 10**8]), np.array([-(10**6)]), np.zeros((2, 2), np.int64), np.array([0.5])):
        with pytest.raises(ValueError, match="order"):
            raster.bin_tiles(proj, cam.width, cam.height, order=order)


def test_empty_scene_and_all_culled():
    cam = camera()
    empty = Gaussians(np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 1, 3)))
    r = raster.render(empty, cam, background=(0.5, 0.5, 0.5))
    assert (r.alpha == 0).all() and np.allclose(r.rgb, 0.5) and (r.depth == 0).all()
    c = raster.contributions(empty, cam, np.zeros((1, cam.height, cam.width), np.int32))
    assert c.weights.shape == (0, 1) and c.total.shape == (0,)


@settings(max_examples=15, deadline=None)
@given(
    n=st.integers(1, 60),
    seed=st.integers(0, 10_000),
    width=st.integers(1, 50),
    height=st.integers(1, 40),
    log_scale=st.floats(-5, 0),
)
def test_render_property(n, seed, width, height, log_scale):
    g = random_gaussians(n, seed=seed, log_scale=log_scale)
    assert_render_matches(g, camera(width=width, height=height))


# -- contributions ---------------------------------------------------------------------------


def random_labels(levels, height, width, n_labels, seed=0, blocky=True):
    rng = np.random.default_rng(seed)
    if blocky:  # regions, so that tiles hold few labels, like real masks
        small = rng.integers(0, n_labels, (levels, height // 8 + 1, width // 8 + 1))
        return np.ascontiguousarray(small.repeat(8, 1).repeat(8, 2)[:, :height, :width]).astype(np.int32)
    return rng.integers(0, n_labels, (levels, height, width)).astype(np.int32)


@pytest.mark.parametrize("levels, blocky", [(1, True), (3, True), (3, False)])
def test_contributions_match_reference(levels, blocky):
    g = random_gaussians(300, seed=11)
    cam = camera()
    labels = random_labels(levels, cam.height, cam.width, 5, seed=levels, blocky=blocky)
    c = raster.contributions(g, cam, labels, EXACT)
    dense = ref.contributions_reference(g, cam, labels)
    assert c.n_levels == levels
    for level in range(levels):
        np.testing.assert_allclose(c.level(level).toarray(), dense[level], rtol=1e-5, atol=1e-5)
    # Identity: each level's row sums are the Gaussian's total weight.
    for level in range(levels):
        np.testing.assert_allclose(np.asarray(c.level(level).sum(axis=1)).ravel(), c.total, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(c.visible, c.total > 0)


def test_contributions_largest_slot_by_difference_keeps_exact_zeros():
    """In a tile with several labels, the largest label's sum is taken as the total minus the
    others' (where that is not small): the values still match per-pixel sums, and a Gaussian
    that does not reach a label's pixels gets no entry for it, not a rounding residue."""
    g = random_gaussians(400, seed=21, log_scale=-4.0)
    cam = camera()
    labels = np.ones((2, cam.height, cam.width), np.int32)
    labels[0, :, np.arange(cam.width) % 16 >= 10] = 2  # 6 columns of label 2 in every tile, 10 of label 1
    labels[0, 3::16, :] = 3
    labels[1, :, :7] = 0  # level 1: labels 0 and 1 side by side, 0 the smaller where both are
    c = raster.contributions(g, cam, labels, EXACT)
    dense = ref.contributions_reference(g, cam, labels)
    for level in range(2):
        got = c.level(level).toarray()
        np.testing.assert_allclose(got, dense[level], rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(got > 0, dense[level] > 0)
    assert ((dense[0][:, 1] > 0) & (dense[0][:, 2] > 0)).sum() > 20  # Gaussians across label borders
    assert ((dense[0][:, 1] == 0) & (dense[0][:, 2] > 0)).sum() > 5  # ... and some only on the small one


@pytest.mark.parametrize("reserve_fraction", [10.0, 0.0])
def test_contributions_tiles_with_many_labels_run_again(monkeypatch, reserve_fraction):
    """A tile whose records pass the room first given to it (RECORDS_PER_LEVEL per entry and
    level) is run again with exact room: in the reserve after the other tiles' records, or in
    grown arrays where the reserve is too small. Only those tiles run again, and the weights
    are those of the reference."""
    g = random_gaussians(300, seed=11)
    cam = camera()
    labels = np.ones((3, cam.height, cam.width), np.int32)
    labels[:, 40:, 50:] = 2
    labels[:, :20, :40] = np.random.default_rng(5).integers(0, 40, (3, 20, 40))  # many labels a tile
    tiles_run_again = []

    def count_tile_slots(labels_, grid_x, tiles):
        tiles_run_again.extend(tiles.tolist())
        return composite._count_tile_slots(labels_, grid_x, tiles)

    monkeypatch.setattr(api, "RESERVE_FRACTION", reserve_fraction)
    monkeypatch.setattr(api, "_count_tile_slots", count_tile_slots)
    c = raster.contributions(g, cam, labels, EXACT)
    assert 0 < len(tiles_run_again) <= 6  # of the 30 tiles, those of the noisy corner
    dense = ref.contributions_reference(g, cam, labels)
    for level in range(3):
        np.testing.assert_allclose(c.level(level).toarray(), dense[level], rtol=1e-5, atol=1e-5)
    tiles_run_again.clear()
    uniform = raster.contributions(g, cam, np.ones_like(labels), EXACT)
    assert not tiles_run_again
    np.testing.assert_allclose(uniform.level(2).toarray()[:, 1], dense[0].sum(axis=1), rtol=1e-5, atol=1e-5)


def test_contributions_total_equals_alpha_sum():
    g = random_gaussians(250, seed=4)
    cam = camera()
    c = raster.contributions(g, cam, np.zeros((cam.height, cam.width), np.int32))
    r = raster.render(g, cam)
    assert np.isclose(c.total.sum(), r.alpha.sum(), rtol=1e-5)


def test_contributions_empty_labels_and_sparsity():
    g = random_gaussians(200, seed=9)
    cam = camera()
    labels = np.zeros((3, cam.height, cam.width), np.int32)  # no object anywhere
    c = raster.contributions(g, cam, labels)
    assert c.weights.shape == (len(g), 3)
    assert c.weights.nnz <= 3 * c.visible.sum()
    assert (c.centre_labels[:, ~c.visible] == -1).all()
    assert (c.centre_labels[:, c.visible] >= -1).all()


def test_contributions_large_label_ids_stay_sparse():
    g = random_gaussians(100, seed=1)
    cam = camera(width=40, height=30)
    labels = np.full((1, 30, 40), 60000, np.int32)
    labels[0, :, :20] = 7
    c = raster.contributions(g, cam, labels)
    assert c.weights.shape == (100, 60001)
    assert set(np.unique(c.weights.indices)) <= {7, 60000}


def test_centre_labels():
    cam = camera(width=64, height=48)
    g = one_gaussian((0.0, 0.0, 0.0), 0.2)
    labels = np.zeros((2, 48, 64), np.int32)
    u, v = raster.project(g, cam).means2d[0]
    labels[0, int(v), int(u)] = 4
    labels[1] = 9
    c = raster.contributions(g, cam, labels)
    assert c.visible[0]
    np.testing.assert_array_equal(c.centre_labels[:, 0], [4, 9])


def test_contributions_huge_label_ids_match_small_ones():
    """Beyond DENSE_COLUMNS columns the label ids that occur are numbered small first: the
    weights must be those of the same labels numbered small."""
    g = random_gaussians(300, seed=11)
    cam = camera()
    small = random_labels(2, cam.height, cam.width, 5, seed=3)
    huge = np.where(small > 0, small + 2_000_000_000, 0).astype(np.int32)
    huge[1] = np.where(small[1] > 0, small[1] * 1000, 0)  # level 1 stays below the limit
    a, b = raster.contributions(g, cam, small), raster.contributions(g, cam, huge)
    assert b.weights.shape[1] > api.DENSE_COLUMNS
    for level in range(2):
        ka, kb = a.level(level).tocoo(), b.level(level).tocoo()
        expect = ka.col if level == 0 else ka.col * 1000
        expect = np.where(ka.col > 0, expect + (2_000_000_000 if level == 0 else 0), 0)
        np.testing.assert_array_equal(ka.row, kb.row)
        np.testing.assert_array_equal(expect, kb.col)
        np.testing.assert_array_equal(ka.data, kb.data)
    np.testing.assert_array_equal(a.total, b.total)
    np.testing.assert_array_equal(a.centre_labels[0] > 0, b.centre_labels[0] > 0)


def test_contributions_columns_beyond_int32():
    """Two levels of ids near 2^31: the columns pass 2^31 - 1 and are stored as int64, exactly."""
    g = random_gaussians(300, seed=12)
    cam = camera()
    small = random_labels(2, cam.height, cam.width, 5, seed=4)
    base = 2_100_000_000
    huge = np.where(small > 0, small + base, 0).astype(np.int32)
    a, b = raster.contributions(g, cam, small), raster.contributions(g, cam, huge)
    assert b.weights.shape == (300, sum(base + int(level.max()) + 1 for level in small))
    assert b.weights.indices.dtype == np.int64
    assert b.weights.has_sorted_indices
    for level in range(2):
        ka, kb = a.level(level).tocoo(), b.level(level).tocoo()
        np.testing.assert_array_equal(ka.row, kb.row)
        np.testing.assert_array_equal(np.where(ka.col > 0, ka.col + base, 0), kb.col)
        np.testing.assert_array_equal(ka.data, kb.data)
    np.testing.assert_array_equal(a.total, b.total)
    np.testing.assert_array_equal(
        np.where(a.centre_labels > 0, a.centre_labels + base, a.centre_labels), b.centre_labels
    )


def test_contributions_rejects_bad_labels():
    g = random_gaussians(10)
    cam = camera()
    with pytest.raises(ValueError, match="shape"):
        raster.contributions(g, cam, np.zeros((2, 5, 5), np.int32))
    with pytest.raises(ValueError, match="integers"):
        raster.contributions(g, cam, np.zeros((cam.height, cam.width), np.float32))
    with pytest.raises(ValueError, match="0 = no object"):
        raster.contributions(g, cam, -np.ones((cam.height, cam.width), np.int32))


# -- label renders ---------------------------------------------------------------------------


def test_render_labels_matches_reference():
    g = random_gaussians(250, seed=13)
    cam = camera()
    gl = np.random.default_rng(0).integers(0, 5, (2, len(g)))
    out = raster.render_labels(g, cam, gl, EXACT)
    labels, weights = ref.render_labels_reference(g, cam, gl)
    np.testing.assert_allclose(out.weights, weights, atol=1e-5)
    decided = weights > 1e-4  # ties only where nothing was composited
    np.testing.assert_array_equal(out.labels[decided], labels[decided])


def test_projection_log_matches_numpy():
    """The vectorised log of the projection (alpha >= alpha_min ellipse radii) against libm."""
    from extrinsplat.raster.projection import _log_opacities

    rng = np.random.default_rng(0)
    special = [1.0, 0.5, 2.0, 1e-30, 0.0, 1e-45, 1.0 / 255, np.nextafter(np.float32(1), np.float32(0)), 1e-8, 3.0e38]
    o = np.concatenate([rng.random(20_000), special]).astype(np.float32)
    out = np.empty(len(o))
    _log_opacities(o, out)
    np.testing.assert_allclose(out, np.log(np.maximum(o.astype(np.float64), 1e-30)), rtol=0, atol=1e-13)


def test_contributions_can_leave_out_label_zero_of_the_finer_levels():
    """zero_from=1 (what group_objects asks for) drops exactly the label-0 columns of levels
    1.., with every other weight, the totals and the centre labels unchanged."""
    from extrinsplat.raster.api import contributions_prepared, prepare_labels
    from extrinsplat.testing import synthetic

    scene = synthetic.make_scene(
        n_objects=4, gaussians_per_object=300, n_views=2, width=64, height=48, seed=5, levels=3
    )
    cam = scene.cameras[0]
    labels = synthetic.render_label_images(scene, cam)
    prepared, level_offsets, _ = prepare_labels(labels, cam)
    full = contributions_prepared(scene.gaussians, cam, prepared, level_offsets)
    lean = contributions_prepared(scene.gaussians, cam, prepared, level_offsets, zero_from=1)
    expected = full.weights.tolil()
    for level in range(1, full.n_levels):
        expected[:, int(level_offsets[level])] = 0
    expected = expected.tocsr()
    expected.eliminate_zeros()
    assert full.n_levels >= 2 and lean.weights.nnz < full.weights.nnz
    assert (lean.weights != expected).nnz == 0
    np.testing.assert_array_equal(lean.total, full.total)
    np.testing.assert_array_equal(lean.centre_labels, full.centre_labels)


def test_contributions_unsorted_columns_hold_the_same_weights():
    """sort_columns=False (what group_objects asks for) leaves each row's columns unsorted but
    holds the same (column, weight) pairs, and the CSR says which it is."""
    from extrinsplat.raster.api import contributions_prepared, prepare_labels
    from extrinsplat.testing import synthetic

    scene = synthetic.make_scene(
        n_objects=6, gaussians_per_object=300, n_views=1, width=96, height=64, seed=3, levels=3
    )
    cam = scene.cameras[0]
    prepared, level_offsets, _ = prepare_labels(synthetic.render_label_images(scene, cam), cam)
    ordered = contributions_prepared(scene.gaussians, cam, prepared, level_offsets)
    loose = contributions_prepared(scene.gaussians, cam, prepared, level_offsets, sort_columns=False)
    w = ordered.weights
    rows_in_order = [np.all(np.diff(w.indices[a:b]) > 0) for a, b in zip(w.indptr[:-1], w.indptr[1:])]
    assert all(rows_in_order) and w.has_sorted_indices
    assert not loose.weights.has_sorted_indices  # as set, not as checked: scipy sorts when it must
    np.testing.assert_array_equal(loose.weights.indptr, w.indptr)
    by_row = loose.weights.copy()
    by_row.sort_indices()
    np.testing.assert_array_equal(by_row.indices, w.indices)
    np.testing.assert_array_equal(by_row.data, w.data)
    np.testing.assert_array_equal(loose.total, ordered.total)
    # the test means something only if some row had its columns out of order
    assert any(np.any(np.diff(loose.weights.indices[a:b]) < 0) for a, b in zip(w.indptr[:-1], w.indptr[1:]))


def test_projection_without_colours_changes_nothing_else():
    """project(colours=False), what contributions and label renders use, skips only the SH
    evaluation: every other column is the same, colours are 0 without a workspace."""
    from extrinsplat.testing import synthetic

    scene = synthetic.make_scene(
        n_objects=3, gaussians_per_object=200, n_views=1, width=64, height=48, seed=2, sh_degree=3
    )
    cam = scene.cameras[0]
    with_colours = raster.project(scene.gaussians, cam)
    without = raster.project(scene.gaussians, cam, colours=False)
    for name in ("depths", "means2d", "cov2d", "conics", "radii", "tile_rects", "alpha_ellipse", "opacities"):
        np.testing.assert_array_equal(getattr(without, name), getattr(with_colours, name), err_msg=name)
    assert with_colours.visible.any() and with_colours.colors[with_colours.visible].any()
    assert not without.colors.any()
