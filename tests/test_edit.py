"""Tests for extrinsplat.edit: selections, rigid edits (with SH rotation), colour edits, renders."""

from __future__ import annotations

import numpy as np
import pytest

import extrinsplat as xs
from extrinsplat import edit
from extrinsplat.testing.naive import sh_colors
from extrinsplat.testing.synthetic import make_scene


def _random_rotation(seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=4)
    return edit.rotation_matrix(q)


@pytest.fixture(scope="module")
def scene():
    """Two objects on a floor, SH degree 3 with random view-dependent terms, small views."""
    s = make_scene(n_objects=2, gaussians_per_object=600, n_views=6, width=80, height=60, seed=3, sh_degree=3)
    rng = np.random.default_rng(0)
    sh = s.gaussians.sh.copy()
    sh[:, 1:] = rng.normal(scale=0.15, size=sh[:, 1:].shape)
    s.gaussians = s.gaussians.replace(sh=sh)
    return s


def _moved_camera(cam: xs.Camera, world_from_old: np.ndarray) -> xs.Camera:
    """The camera that sees the world after the rigid motion world_from_old (4, 4) as `cam` saw
    it before: viewmat' = viewmat @ inverse(motion)."""
    return xs.Camera(cam.viewmat @ np.linalg.inv(world_from_old), cam.K, cam.width, cam.height, cam.name)


def _rigid(rot: np.ndarray, center: np.ndarray) -> np.ndarray:
    """4x4 matrix of x -> rot (x - center) + center."""
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = center - rot @ center
    return m


# ------------------------------------------------------------------------------ selections


def test_selection_ids_accepts_indices_and_masks(scene):
    g = scene.gaussians
    assert edit.selection_ids(g, [5, 2, 2, 9]).tolist() == [2, 5, 9]
    mask = np.zeros(len(g), bool)
    mask[[1, 7]] = True
    assert edit.selection_ids(g, mask).tolist() == [1, 7]
    assert edit.selection_ids(g, []).size == 0


@pytest.mark.parametrize(
    "bad, message",
    [
        ([-1], "must be in"),
        ([10**9], "must be in"),
        ([0.5], "integers"),
        (np.zeros(3, bool), "mask must have shape"),
        (np.zeros((1, 2), int), "1-D array"),
        (np.zeros((0, 2), int), "1-D array"),
    ],
)
def test_selection_ids_rejects_bad_input(scene, bad, message):
    with pytest.raises(ValueError, match=message):
        edit.selection_ids(scene.gaussians, bad)


def test_selection_center_methods(scene):
    g = scene.gaussians
    ids = scene.members(0, 1)
    means = g.means[ids].astype(np.float64)
    w = g.opacities[ids].astype(np.float64)
    np.testing.assert_allclose(edit.selection_center(g, ids), (w[:, None] * means).sum(0) / w.sum())
    np.testing.assert_allclose(edit.selection_center(g, ids, "bbox"), (means.min(0) + means.max(0)) / 2)
    with pytest.raises(ValueError, match="empty"):
        edit.selection_center(g, [])
    with pytest.raises(ValueError, match="method"):
        edit.selection_center(g, ids, "median")


def test_remove_removes_exactly_the_object(scene):
    g = scene.gaussians
    ids = scene.members(0, 1)
    out = edit.remove(g, ids)
    others = np.flatnonzero(scene.labels[0] != 1)
    assert len(out) == len(g) - len(ids)
    np.testing.assert_array_equal(out.means, g.means[others])
    np.testing.assert_array_equal(out.sh, g.sh[others])
    kept = edit.keep(g, ids)
    np.testing.assert_array_equal(kept.means, g.means[ids])
    assert len(edit.remove(g, [])) == len(g)


def test_edited_ply_loads_back(scene, tmp_path):
    g = scene.gaussians
    removed = edit.remove(g, scene.members(0, 1))
    edited = edit.recolor(edit.rotate(removed, np.arange(20), [0.9, 0.1, 0.3, 0.0]), np.arange(10), (1, 0, 0))
    path = tmp_path / "edited.ply"
    xs.save_ply(path, edited)
    back = xs.load_ply(path)
    assert len(back) == len(edited) and back.sh_degree == 3
    for name in ("means", "quats", "sh"):
        np.testing.assert_array_equal(getattr(back, name), getattr(edited, name))
    np.testing.assert_allclose(back.opacities, edited.opacities, rtol=1e-6)
    np.testing.assert_allclose(back.scales, edited.scales, rtol=1e-6)
    with pytest.raises(FileExistsError):
        xs.save_ply(path, edited)


# -------------------------------------------------------------------------------- geometry


def test_sh_basis_is_the_renderers(scene):
    g = scene.gaussians.subset(np.arange(50))
    campos = np.array([0.3, -2.0, 1.1])
    d = g.means.astype(np.float64) - campos
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ours = np.einsum("nk,nkc->nc", edit.sh_basis(d, 3), g.sh.astype(np.float64)) + 0.5
    np.testing.assert_allclose(np.maximum(ours, 0), sh_colors(g, campos), atol=1e-12)


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_rotate_sh_colour_along_rotated_directions(degree):
    rng = np.random.default_rng(degree)
    k = (degree + 1) ** 2
    sh = rng.normal(scale=0.4, size=(7, k, 3)).astype(np.float32)
    rot = _random_rotation(10 + degree)
    rotated = edit.rotate_sh(sh, rot)
    dirs = rng.normal(size=(40, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    before = np.einsum("mk,nkc->nmc", edit.sh_basis(dirs, degree), sh)
    after = np.einsum("mk,nkc->nmc", edit.sh_basis(dirs @ rot.T, degree), rotated)  # along R d
    np.testing.assert_allclose(after, before, atol=2e-6)
    np.testing.assert_array_equal(rotated[:, 0], sh[:, 0])
    # The identity leaves the coefficients as they are; a rotation is not the identity on them.
    np.testing.assert_allclose(edit.rotate_sh(sh, np.eye(3)), sh, atol=1e-6)
    assert np.abs(rotated - sh).max() > 0.05


def test_rotate_everything_with_the_camera_renders_the_same(scene):
    g, cam = scene.gaussians, scene.cameras[1]
    rot, center = _random_rotation(7), np.array([0.2, -0.1, 0.3])
    moved = edit.rotate(g, np.arange(len(g)), rot, center=center)
    before = xs.render(g, cam)
    after = xs.render(moved, _moved_camera(cam, _rigid(rot, center)))
    np.testing.assert_allclose(after.alpha, before.alpha, atol=2e-3)
    np.testing.assert_allclose(after.rgb, before.rgb, atol=2e-3)
    # Without rotating the SH the colours would differ: the test can see it.
    wrong = moved.replace(sh=g.sh)
    assert np.abs(xs.render(wrong, _moved_camera(cam, _rigid(rot, center))).rgb - before.rgb).max() > 0.05


def test_rotate_quaternion_equals_matrix(scene):
    g, ids = scene.gaussians, scene.members(0, 2)
    q = np.array([0.9, 0.1, -0.3, 0.2])
    a = edit.rotate(g, ids, q)
    b = edit.rotate(g, ids, edit.rotation_matrix(q))
    np.testing.assert_allclose(a.means, b.means, atol=1e-6)
    np.testing.assert_allclose(a.sh, b.sh, atol=1e-6)
    # About the selection's opacity-weighted centre by default: it stays where it was.
    np.testing.assert_allclose(edit.selection_center(a, ids), edit.selection_center(g, ids), atol=1e-5)
    untouched = np.setdiff1d(np.arange(len(g)), ids)
    np.testing.assert_array_equal(a.means[untouched], g.means[untouched])


@pytest.mark.parametrize(
    "rotation, message",
    [
        (np.diag([1.0, 1.0, -1.0]), "reflection"),
        (np.ones((3, 3)), "orthonormal"),
        (np.zeros(4), "non-zero"),
        (np.eye(2), "shape"),
    ],
)
def test_rotation_errors(scene, rotation, message):
    with pytest.raises(ValueError, match=message):
        edit.rotate(scene.gaussians, [0], rotation)


def test_scale_everything_with_the_camera_renders_the_same(scene):
    g, cam = scene.gaussians, scene.cameras[2]
    f, c = 1.7, np.array([0.1, 0.2, 0.0])
    scaled = edit.scale(g, np.arange(len(g)), f, center=c)
    # Same orientation, camera centre scaled about c: every camera-space vector scales by f.
    centre = c + f * (cam.center - c)
    viewmat = cam.viewmat.copy()
    viewmat[:3, 3] = -cam.R @ centre
    after = xs.render(scaled, xs.Camera(viewmat, cam.K, cam.width, cam.height))
    before = xs.render(g, cam)
    np.testing.assert_allclose(after.alpha, before.alpha, atol=2e-3)
    np.testing.assert_allclose(after.rgb, before.rgb, atol=2e-3)
    np.testing.assert_allclose(after.depth, f * before.depth, rtol=1e-3, atol=1e-3)
    with pytest.raises(ValueError, match="positive"):
        edit.scale(g, [0], 0.0)


def test_translate_moves_the_rendered_object_by_the_projected_offset(scene):
    g, cam = scene.gaussians, scene.cameras[0]
    ids = scene.members(0, 1)
    centre = edit.selection_center(g, ids)
    depth = (cam.R @ centre + cam.t)[2]
    # An offset along the camera's x axis at the object's depth, projecting to 6 pixels.
    offset = cam.R.T @ np.array([6.0 * depth / cam.K[0, 0], 0.0, 0.0])
    before = xs.render(edit.keep(g, ids), cam).alpha
    after = xs.render(edit.keep(edit.translate(g, ids, offset), ids), cam).alpha
    cols = np.arange(cam.width) + 0.5
    shift = (after.sum(0) @ cols) / after.sum() - (before.sum(0) @ cols) / before.sum()
    assert abs(shift - 6.0) < 0.5
    # Exactly: the whole scene moved with the camera renders the same image.
    moved = edit.translate(g, np.arange(len(g)), offset)
    m = np.eye(4)
    m[:3, 3] = offset
    np.testing.assert_allclose(xs.render(moved, _moved_camera(cam, m)).rgb, xs.render(g, cam).rgb, atol=2e-3)


def test_empty_selection_edits_change_nothing(scene):
    g = scene.gaussians
    for out in (
        edit.rotate(g, [], np.eye(3)),
        edit.scale(g, [], 2.0),
        edit.translate(g, [], (1, 0, 0)),
        edit.tint(g, [], (1, 0, 0), 0.5),
    ):
        np.testing.assert_array_equal(out.means, g.means)
        np.testing.assert_array_equal(out.sh, g.sh)
    # arguments are checked whether or not anything is selected
    for call in (
        lambda: edit.rotate(g, [], np.eye(3), center=[np.nan, 0, 0]),
        lambda: edit.scale(g, [], 2.0, center=[1, 2]),
    ):
        with pytest.raises(ValueError, match="center must be 3 finite numbers"):
            call()


def test_argument_errors_name_the_argument(scene):
    g, cam = scene.gaussians, scene.cameras[0]
    with pytest.raises(ValueError, match="dim must be in"):
        edit.highlight_render(g, cam, [0], dim=2.0)
    with pytest.raises(ValueError, match="factor must be one positive finite number"):
        edit.scale(g, [0], [1, 2, 3])


# ---------------------------------------------------------------------------------- colour


def test_recolor_renders_the_colour(scene):
    g, cam = scene.gaussians, scene.cameras[0]
    ids = scene.members(0, 2)
    red = (0.9, 0.1, 0.2)
    out = edit.recolor(g, ids, red)
    np.testing.assert_allclose(
        out.sh[ids, 0] * 0.28209479177387814 + 0.5, np.broadcast_to(red, (len(ids), 3)), atol=1e-6
    )
    assert not out.sh[ids, 1:].any()
    r = xs.render(edit.keep(out, ids), cam)
    covered = r.alpha > 0.5
    np.testing.assert_allclose(
        r.rgb[covered] / r.alpha[covered, None], np.broadcast_to(red, (covered.sum(), 3)), atol=1e-4
    )
    kept = edit.recolor(g, ids, red, keep_view_dependent=True)
    np.testing.assert_array_equal(kept.sh[ids, 1:], g.sh[ids, 1:])
    with pytest.raises(ValueError, match="rgb"):
        edit.recolor(g, ids, (1, 0))


def test_tint_blends_the_colour_in_every_direction(scene):
    g = scene.gaussians
    ids = scene.members(0, 1)[:40]
    rgb, s = np.array([0.0, 0.3, 1.0]), 0.4
    out = edit.tint(g, ids, rgb, s)
    rng = np.random.default_rng(1)
    for campos in rng.normal(scale=3.0, size=(3, 3)):
        d = g.means[ids].astype(np.float64) - campos
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        basis = edit.sh_basis(d, 3)
        old = np.einsum("nk,nkc->nc", basis, g.sh[ids].astype(np.float64)) + 0.5
        new = np.einsum("nk,nkc->nc", basis, out.sh[ids].astype(np.float64)) + 0.5
        np.testing.assert_allclose(new, (1 - s) * old + s * rgb, atol=1e-5)
    np.testing.assert_allclose(edit.tint(g, ids, rgb, 1.0).sh, edit.recolor(g, ids, rgb).sh, atol=1e-6)
    np.testing.assert_array_equal(edit.tint(g, ids, rgb, 0.0).sh, g.sh)
    with pytest.raises(ValueError, match="strength"):
        edit.tint(g, ids, rgb, 1.5)


def test_highlight_render(scene):
    g, cam = scene.gaussians, scene.cameras[0]
    ids = scene.members(0, 1)
    h = edit.highlight_render(g, cam, ids, dim=0.3, strength=0.0)
    full = xs.render(g, cam)
    alone = xs.render(edit.keep(g, ids), cam, background=(1, 1, 1))
    np.testing.assert_array_equal(h.alpha, alone.alpha)
    np.testing.assert_array_equal(h.alone, alone.rgb)
    away = h.alpha == 0  # no selected Gaussian reaches these pixels: the scene, dimmed
    assert away.sum() > 100 and (~away).sum() > 100
    np.testing.assert_allclose(h.highlight[away], 0.3 * full.rgb[away], atol=1e-5)
    # Where the selection is seen unoccluded, it keeps (nearly) its own colour.
    seen = h.alpha > 0.99
    assert np.abs(h.highlight[seen] - full.rgb[seen]).mean() < 0.1
    empty = edit.highlight_render(g, cam, [], dim=0.5, strength=0.0)
    np.testing.assert_allclose(empty.highlight, 0.5 * full.rgb, atol=1e-5)
    assert not empty.alpha.any()


def test_selection_cleanup_grow_shrink_outliers_components_crop():
    rng = np.random.default_rng(0)
    means = np.concatenate([rng.normal(0, 0.1, (200, 3)), rng.normal(0, 0.1, (30, 3)) + [3, 0, 0], [[9.0, 9, 9]]])
    n = len(means)
    g = xs.Gaussians(
        means=means.astype(np.float32),
        quats=np.tile([1, 0, 0, 0], (n, 1)).astype(np.float32),
        scales=np.full((n, 3), 0.05, np.float32),
        opacities=np.full(n, 0.9, np.float32),
        sh=np.zeros((n, 1, 3), np.float32),
    )
    core = np.arange(100)
    grown = edit.grow(g, core, 0.5)
    assert set(core) <= set(grown) and set(grown) <= set(range(200))
    assert np.array_equal(edit.grow(g, core, 0.0), core)
    shrunk = edit.shrink(g, core, 0.1)  # the members next to the rest of their blob go
    assert 0 < len(shrunk) < 100 and set(shrunk) <= set(core)
    assert np.array_equal(edit.shrink(g, np.arange(200), 0.5), np.arange(200))  # nothing unselected near
    assert 230 not in edit.drop_outliers(g, np.arange(n))
    assert np.array_equal(edit.largest_component(g, np.arange(n), radius=0.5), np.arange(200))
    assert np.array_equal(edit.crop_box(g, np.arange(n), (2, -1, -1), (4, 1, 1)), np.arange(200, 230))
    with pytest.raises(ValueError, match="lo <= hi"):
        edit.crop_box(g, core, (1, 1, 1), (0, 0, 0))
    with pytest.raises(ValueError, match="radius"):
        edit.grow(g, core, -1)


def test_before_after_render_shows_where_the_edit_is(scene):
    g, cam = scene.gaussians, scene.cameras[0]
    ids = scene.members(0, 1)
    ba = edit.before_after_render(g, edit.remove(g, ids), cam)
    np.testing.assert_array_equal(ba.before, xs.render(g, cam).rgb)
    np.testing.assert_array_equal(ba.after, xs.render(edit.remove(g, ids), cam).rgb)
    alone = xs.render(edit.keep(g, ids), cam).alpha
    assert ba.change.shape == alone.shape and ba.change.dtype == np.float32
    assert ba.change[alone < 1e-4].max() < 1e-4  # nothing changes where the object never reaches
    assert ba.change[alone > 0.9].mean() > 0.01


def test_edit_package_keeps_every_name():
    from extrinsplat.edit import fill, render, selection, transforms

    rooms = (selection, transforms, render, fill)
    for name in edit.__all__:
        assert any(getattr(edit, name) is getattr(room, name, None) for room in rooms), name
    for old in (
        "selection_ids",
        "grow",
        "shrink",
        "drop_outliers",
        "largest_component",
        "crop_box",
        "remove",
        "keep",
        "translate",
        "rotate",
        "scale",
        "recolor",
        "tint",
        "highlight_render",
        "HighlightRender",
        "rotation_matrix",
        "sh_basis",
        "sh_rotation_matrix",
        "rotate_sh",
        "selection_center",
    ):
        assert old in edit.__all__ and callable(getattr(edit, old))
