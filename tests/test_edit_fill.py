"""edit.fill_hole: a removed object's hole filled with new Gaussians on the surface behind it.

The synthetic scene is a textured wall with a sphere in front of it, "trained" as a capture is:
the patch of wall that no camera sees behind the sphere is missing, and a few dark Gaussians
(the smear) sit between the sphere and the wall there. Removing the sphere leaves a dark hole;
the fill must bring back the wall there, seen from a view none of the fill's cameras is.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from extrinsplat import edit
from extrinsplat.edit.fill import COLOR_FILLS, exemplar_fill
from extrinsplat.edit.fill_colour import fit_fill_colours
from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import SH_C0, Gaussians, concatenate
from extrinsplat.io.ply import load_ply
from extrinsplat.raster import render
from extrinsplat.raster.projection import SH_C1

WALL_Y, RADIUS, GAP = 2.0, 0.7, 0.35  # the wall plane y = 2, the sphere at the origin, the unseen patch


def _wall_colour(x, z):
    """A smooth texture on the wall: RGB in [0.2, 0.8], affine in x and z."""
    return np.stack([0.5 + 0.1 * x, 0.45 + 0.12 * z, 0.5 - 0.05 * x + 0.05 * z], axis=1)


def _splats(means, colours, scale, opacity=0.95) -> Gaussians:
    n = len(means)
    sh = ((np.asarray(colours) - 0.5) / SH_C0)[:, None, :]
    return Gaussians(means, np.tile([1.0, 0, 0, 0], (n, 1)), np.full((n, 3), scale), np.full(n, opacity), sh)


def _wall(gap: bool) -> Gaussians:
    x, z = np.meshgrid(np.arange(-3.0, 3.0, 0.04), np.arange(-2.0, 2.0, 0.04))
    x, z = x.ravel(), z.ravel()
    if gap:
        keep = np.hypot(x, z) > GAP
        x, z = x[keep], z[keep]
    means = np.stack([x, np.full_like(x, WALL_Y), z], axis=1)
    return _splats(means, _wall_colour(x, z), 0.03, 0.99)


def _scene():
    """(scene, sphere ids, smear ids, the complete wall): the wall with its unseen patch missing,
    the smear in that patch, the sphere in front."""
    rng = np.random.default_rng(0)
    d = rng.normal(size=(1500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    sphere = _splats(RADIUS * d, np.tile([0.9, 0.1, 0.1], (1500, 1)), 0.06)
    r, t = GAP * np.sqrt(rng.uniform(size=60)), rng.uniform(0, 2 * np.pi, 60)
    smear_means = np.stack([r * np.cos(t), np.full(60, WALL_Y - 0.3), r * np.sin(t)], axis=1)
    smear = _splats(smear_means, np.full((60, 3), 0.1), 0.05, 0.6)
    wall = _wall(gap=True)
    g = concatenate([wall, smear, sphere])
    smear_ids = np.arange(len(wall), len(wall) + 60)
    return g, np.arange(len(wall) + 60, len(g)), smear_ids, _wall(gap=False)


def _cams(width=64, height=48):
    eyes = [(x, -5.0, z) for x in (-1.2, 0.0, 1.2) for z in (-0.4, 0.4)]
    return [
        Camera.look_at(e, (0, WALL_Y, 0), width=width, height=height, fov_x_deg=50, name=f"c{i}")
        for i, e in enumerate(eyes)
    ]


NEW_VIEW = Camera.look_at((0.7, -4.6, 0.25), (0, WALL_Y, 0), width=64, height=48, fov_x_deg=50, name="new")


@pytest.fixture(scope="module")
def filled():
    g, sphere, smear, complete = _scene()
    return g, sphere, smear, complete, edit.fill_hole(g, sphere, _cams())


def test_the_hole_is_the_sphere_in_a_view():
    g, sphere, _, _ = _scene()
    hole = edit.hole_mask(g, sphere, NEW_VIEW, dilate=0)
    alone = render(g.subset(sphere), NEW_VIEW).alpha
    assert hole.dtype == bool and hole.shape == (48, 64)
    assert hole[alone > 0.9].all() and not hole[alone < 0.01].any()
    assert edit.hole_mask(g, sphere, NEW_VIEW, dilate=2).sum() > hole.sum()


@pytest.mark.parametrize("color, tolerance", [("exemplar", 0.08), ("telea", 0.08), ("harmonic", 0.02)])
def test_the_filled_wall_matches_the_complete_wall_from_a_new_view(filled, color, tolerance):
    g, sphere, smear, complete, fill = filled
    if color != "exemplar":  # the fixture's fill is the default's
        fill = edit.fill_hole(g, sphere, _cams(), color=color)
    hole = edit.hole_mask(g, sphere, NEW_VIEW, dilate=0)
    truth = render(complete, NEW_VIEW).rgb
    removed = render(edit.remove(g, sphere), NEW_VIEW).rgb
    out = render(fill.gaussians, NEW_VIEW).rgb
    gap = np.abs(removed - truth).mean(axis=2)
    patch = hole & (gap > 0.05)  # the unseen patch of wall: the removal alone shows dark smear and black there
    err = np.abs(out - truth).mean(axis=2)
    assert patch.sum() > 30 and gap[patch].mean() > 0.2
    assert err[patch].mean() < tolerance, err[patch].mean()
    assert err[hole].mean() < tolerance / 2, err[hole].mean()
    # outside the hole (and a 2 px margin) the scene without the sphere is unchanged
    margin = edit.hole_mask(g, sphere, NEW_VIEW, dilate=2)
    assert np.abs(out - removed)[~margin].max() < 2e-3


def _striped(h=96, w=128, seed=0):
    """An image of slanted stripes (period 6 px) with a little noise, and an elliptic hole in it."""
    y, x = np.mgrid[0:h, 0:w]
    phase = 2 * np.pi * (x + 0.3 * y) / 6
    image = np.stack([0.5 + 0.25 * np.sin(phase), 0.4 + 0.15 * np.sin(phase), 0.45 + 0.0 * x], axis=-1)
    image += np.random.default_rng(seed).normal(0, 0.02, image.shape)
    hole = ((x - w / 2) / (w / 5)) ** 2 + ((y - h / 2) / (h / 4)) ** 2 < 1
    return image, hole


def _high_pass_std(image, mask):
    """Standard deviation over the mask of the image (grey) minus its 3 x 3 box mean."""
    grey = image.mean(axis=2) if image.ndim == 3 else image
    padded = np.pad(grey, 1, mode="edge")
    mean = sum(
        padded[1 + a : 1 + a + grey.shape[0], 1 + b : 1 + b + grey.shape[1]] for a in (-1, 0, 1) for b in (-1, 0, 1)
    )
    return float((grey - mean / 9)[mask].std())


def test_the_exemplar_fill_carries_the_texture_into_the_hole():
    import cv2

    image, hole = _striped()
    out = exemplar_fill(image, hole)
    assert out.shape == image.shape and np.isfinite(out).all()
    np.testing.assert_array_equal(out[~hole], image[~hole])  # the known pixels stay
    np.testing.assert_array_equal(out, exemplar_fill(image, hole))  # deterministic
    inner = cv2.erode(hole.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    ring = cv2.dilate(hole.astype(np.uint8), np.ones((21, 21), np.uint8)).astype(bool) & ~hole
    wall = _high_pass_std(image, ring)
    assert 0.7 * wall < _high_pass_std(out, inner) < 1.3 * wall
    # the stripes continue: the error is that of the noise and a few misplaced patches,
    # where a smooth fill (Telea) loses the stripes' amplitude
    telea = cv2.inpaint((np.clip(image, 0, 1) * 255).astype(np.uint8), hole.astype(np.uint8), 3, cv2.INPAINT_TELEA)
    assert _high_pass_std(telea / 255.0, inner) < 0.4 * wall
    assert np.abs(out - image)[inner].mean() < 0.6 * np.abs(telea / 255.0 - image)[inner].mean()
    # a grey image and a source mask: patches come only from the source
    grey = exemplar_fill(image[:, :, 0], hole)
    assert grey.shape == hole.shape and np.isfinite(grey).all()
    left = np.zeros_like(hole)
    left[:, :40] = True
    only_left = exemplar_fill(np.where(left[..., None], image, 0.0), hole, source=left)
    assert np.isfinite(only_left).all() and only_left[hole].min() >= image[left].min() - 1e-12
    # no whole source patch: the hole stays NaN
    assert np.isnan(exemplar_fill(image, hole, source=np.zeros_like(hole))[hole]).all()


def test_the_exemplar_fill_follows_its_guide():
    image, hole = _striped()
    flipped = image.copy()
    flipped[:, :, 0] = 1.0 - image[:, :, 0]  # a guide that wants the red stripes' phase reversed
    free = exemplar_fill(image, hole)
    guided = exemplar_fill(image, hole, guide=image, guide_weight=4.0)
    err_free, err_guided = (np.abs(a - image)[hole].mean() for a in (free, guided))
    assert err_guided < err_free
    with pytest.raises(ValueError, match="guide"):
        exemplar_fill(image, hole, guide=image[:10])
    with pytest.raises(ValueError, match="guide_weight"):
        exemplar_fill(image, hole, guide=flipped, guide_weight=-1.0)
    with pytest.raises(ValueError, match="patch"):
        exemplar_fill(image, hole, patch=0)
    with pytest.raises(ValueError, match="shape|\\(H, W"):
        exemplar_fill(image, hole[:10])


def _striped_wall_scene():
    """The test scene with a wall of vertical stripes (period 0.4) behind the sphere."""
    g, sphere, smear, complete = _scene()

    def striped(w):
        x = w.means[:, 0]
        rgb = np.stack([0.5 + 0.3 * np.sin(2 * np.pi * x / 0.4)] * 2 + [np.full_like(x, 0.5)], axis=1)
        return w.replace(sh=((rgb - 0.5) / SH_C0)[:, None, :].astype(np.float32))

    n_wall = sphere[0] - 60
    wall = striped(g.subset(np.arange(n_wall)))
    return concatenate([wall, g.subset(np.arange(n_wall, len(g)))]), sphere, striped(complete)


def test_the_exemplar_fill_keeps_a_striped_wall_striped_in_a_new_view():
    g, sphere, complete = _striped_wall_scene()
    cams = _cams(128, 96)
    view = NEW_VIEW.scaled(128, 96)
    hole = edit.hole_mask(g, sphere, view, dilate=0)
    truth = render(complete, view).rgb
    removed = render(edit.remove(g, sphere), view).rgb
    patch = hole & (np.abs(removed - truth).mean(axis=2) > 0.05)  # the wall no camera saw
    energy, error = {}, {}
    for color in COLOR_FILLS:
        out = render(edit.fill_hole(g, sphere, cams, color=color).gaussians, view).rgb
        energy[color] = _high_pass_std(out, patch) / _high_pass_std(truth, patch)
        error[color] = float(np.abs(out - truth)[patch].mean())
    assert patch.sum() > 100, patch.sum()
    # the stripes' high-pass energy is kept, and in phase: the error is well below a smooth fill's
    # (the stripes' period is 8 px here, so Telea's colours below 2 px take a part of their amplitude)
    assert 0.6 < energy["exemplar"] < 1.4, energy
    assert energy["telea"] < 0.3 and energy["harmonic"] < 0.3, energy
    assert error["exemplar"] < 0.7 * min(error["telea"], error["harmonic"]), error


def _shiny_scene():
    """`_scene` with SH of degree 1: the wall's red rises by 0.5 per unit of the view direction's x
    (0.15 darker or lighter from the side cameras), the rest of the scene without view dependence."""
    g, sphere, smear, complete = _scene()

    def shiny(s: Gaussians, wall: np.ndarray) -> Gaussians:
        sh = np.zeros((len(s), 4, 3), np.float32)
        sh[:, 0] = s.sh[:, 0]
        sh[wall, 3, 0] = -0.5 / SH_C1  # the INRIA basis' x term is -SH_C1 * dx
        return s.replace(sh=sh)

    on_wall = np.abs(g.means[:, 1] - WALL_Y) < 1e-9
    return shiny(g, on_wall), sphere, smear, shiny(complete, np.ones(len(complete), bool))


def test_the_colour_fit_changes_only_the_new_gaussians_colours():
    """On a scene with view-dependent colour the fit gives the new Gaussians SH of degree 1 and
    leaves everything else as it was: positions, the old Gaussians, the render outside the hole."""
    g, sphere, _, _ = _shiny_scene()
    fitted = edit.fill_hole(g, sphere, _cams())
    flat = edit.fill_hole(g, sphere, _cams(), refit_every=None)
    np.testing.assert_array_equal(fitted.gaussians.means, flat.gaussians.means)
    n = len(fitted.gaussians) - fitted.n_added
    np.testing.assert_array_equal(fitted.gaussians.sh[:n], flat.gaussians.sh[:n])
    assert np.abs(fitted.gaussians.sh[n:, 1:]).max() > 0.01 and (flat.gaussians.sh[n:, 1:] == 0).all()
    assert np.abs(fitted.gaussians.sh[n:, 0] - flat.gaussians.sh[n:, 0]).max() > 0.01
    margin = edit.hole_mask(g, sphere, NEW_VIEW, dilate=2)
    removed = render(edit.remove(g, sphere), NEW_VIEW).rgb
    assert np.abs(render(fitted.gaussians, NEW_VIEW).rgb - removed)[~margin].max() < 2e-3


def test_the_colour_fit_takes_the_colour_of_each_views_surroundings():
    """New Gaussians given a wrong colour (dark red) take back the wall's colour from the views'
    own surroundings of the hole: from a view not fitted, the patch matches the complete wall."""
    g, sphere, _, complete = _scene()
    fill = edit.fill_hole(g, sphere, _cams(), refit_every=None)
    n = len(fill.gaussians) - fill.n_added
    scene = fill.gaussians.subset(np.arange(n))
    new = fill.gaussians.subset(np.arange(n, len(fill.gaussians)))
    wrong = new.replace(sh=np.tile(((np.array([0.5, 0.1, 0.1]) - 0.5) / SH_C0)[None, None], (len(new), 1, 1)))
    holes = [edit.hole_mask(g, sphere, c) for c in _cams()]
    hole = edit.hole_mask(g, sphere, NEW_VIEW, dilate=0)
    truth = render(complete, NEW_VIEW).rgb

    def error(added):
        return float(np.abs(render(concatenate([scene, added]), NEW_VIEW).rgb - truth)[hole].mean())

    before = error(wrong)
    after = error(fit_fill_colours(scene, wrong, _cams(), holes, degree=0, ridge=0.1))
    loose = error(fit_fill_colours(scene, wrong, _cams(), holes, degree=0, ridge=10.0))
    assert before > 0.15 and after < 0.25 * before, (before, after)
    assert after < loose < before, (after, loose, before)  # a stronger pull keeps more of the old colour


def test_the_colour_fit_refuses_bad_input():
    g, sphere, _, _ = _scene()
    cams = _cams()
    holes = [edit.hole_mask(g, sphere, c) for c in cams]
    scene, new = edit.remove(g, sphere), g.subset(sphere)
    for kw, match in ((dict(degree=1), "degree"), (dict(degree=-1), "degree"), (dict(degree=0, ridge=0.0), "ridge")):
        with pytest.raises(ValueError, match=match):
            fit_fill_colours(scene, new, cams, holes, **kw)
    with pytest.raises(ValueError, match="one \\(H, W\\) mask per camera"):
        fit_fill_colours(scene, new, cams, holes[:-1], degree=0)
    # degree 0 on a scene of SH DC only: the colours move, nothing else does
    out = fit_fill_colours(scene, new, cams, holes, degree=0)
    np.testing.assert_array_equal(out.means, new.means)
    assert out.sh.shape == new.sh.shape and np.isfinite(out.sh).all()


def test_what_was_added_and_dropped(filled):
    g, sphere, smear, _, fill = filled
    assert fill.n_added > 0 and len(fill.views) >= 1 and (fill.filled_pixels > 0).all()
    assert set(smear) <= set(fill.dropped.tolist())  # seen only where the sphere stood
    assert not set(fill.dropped.tolist()) & set(sphere.tolist())
    assert len(fill.gaussians) == len(g) - len(sphere) - len(fill.dropped) + fill.n_added
    kept = np.setdiff1d(np.arange(len(g)), np.union1d(sphere, fill.dropped))
    np.testing.assert_array_equal(fill.gaussians.means[: len(kept)], g.means[kept])  # in the original order
    new = fill.gaussians.subset(np.arange(len(kept), len(fill.gaussians)))
    assert (new.sh[:, 1:] == 0).all() and np.allclose(new.opacities, 0.95)
    assert new.means[:, 1].min() > WALL_Y - 0.05  # on the wall or behind it, never in front


def test_a_plane_behind_is_continued_exactly():
    # inverse depth of a plane is affine in the pixel coordinates, so the harmonic fill is exact
    g, sphere, _, _ = _scene()
    fill = edit.fill_hole(g, sphere, _cams(), views=[2], carve_margin=None, smear_ratio=None)
    new = fill.gaussians.means[len(fill.gaussians) - fill.n_added :]
    assert fill.n_added == fill.filled_pixels[0] > 50
    # one plane, parallel to the wall (the ring's expected depth is pulled a little towards the smear kept here)
    centred = new - new.mean(axis=0)
    normal = np.linalg.svd(centred)[2][2]
    assert np.abs(centred @ normal).max() < 2e-4 and abs(normal[1]) > 1 - 1e-6
    np.testing.assert_allclose(new[:, 1], WALL_Y, atol=0.01)


def test_later_views_fill_only_what_is_not_covered():
    g, sphere, _, _ = _scene()
    one = edit.fill_hole(g, sphere, _cams(), views=[2])
    two = edit.fill_hole(g, sphere, _cams(), views=[2, 3])
    assert two.filled_pixels[0] == one.filled_pixels[0]
    assert two.filled_pixels[1] < 0.5 * two.filled_pixels[0]
    blocks = edit.fill_hole(g, sphere, _cams(), views=[2], block=2, size=1.5)
    assert blocks.n_added < 0.4 * one.n_added


def test_reference_views_see_the_object_whole():
    g, sphere, _, _ = _scene()
    cams = _cams()
    # a close camera sees the sphere cut by the border: never a reference view
    close = Camera.look_at((0, -1.2, 0), (0, WALL_Y, 0), width=64, height=48, fov_x_deg=50, name="close")
    assert edit.hole_mask(g, sphere, close)[0].any()
    fill = edit.fill_hole(g, sphere, [close, *cams], n_views=3)
    assert 0 not in fill.views.tolist() and len(fill.views) == 3
    with pytest.raises(ValueError, match="no camera sees the object whole"):
        edit.fill_hole(g, sphere, [close])


def test_bad_input_is_refused():
    g, sphere, _, _ = _scene()
    cams = _cams()
    away = Camera.look_at((0, 5.0, 0), (0, 10.0, 0), width=32, height=24, name="away")
    cases = [
        (dict(ids=[len(g)]), ValueError, "range|0\\.\\."),
        (dict(ids=[]), ValueError, "empty"),
        (dict(cams=[]), ValueError, "at least one camera"),
        (dict(cams=[away]), ValueError, "no camera sees the object whole"),
        (dict(views=[len(cams)]), ValueError, "camera indices"),
        (dict(views=[0.5]), ValueError, "camera indices"),
        (dict(n_views=0), ValueError, "n_views"),
        (dict(block=0), ValueError, "block"),
        (dict(size=-1.0), ValueError, "size"),
        (dict(thickness=0.0), ValueError, "thickness"),
        (dict(opacity=1.5), ValueError, "opacity"),
        (dict(color="mean"), ValueError, "color"),
        (dict(smear_ratio=-0.1), ValueError, "smear_ratio"),
        (dict(carve_margin=float("nan")), ValueError, "carve_margin"),
        (dict(share=0.0), ValueError, "share"),
        (dict(refit_every=0), ValueError, "refit_every"),
        (dict(refit_every=1.5), ValueError, "refit_every"),
        (dict(refit_ridge=0.0), ValueError, "refit_ridge"),
        (dict(cams=["c0"]), TypeError, "Camera"),
    ]
    for change, error, match in cases:
        kw = dict(ids=sphere, cams=cams)
        kw.update(change)
        with pytest.raises(error, match=match):
            edit.fill_hole(g, kw.pop("ids"), kw.pop("cams"), **kw)
    with pytest.raises(ValueError, match="holds no pixel"):
        edit.fill_hole(g, sphere, [*cams, away], views=[len(cams)])


@pytest.mark.realdata
def test_the_doll_of_the_real_scene_leaves_a_fainter_ghost(shared_data):
    """The Snow Miku doll, selected from its box in the prompt photo alone, removed and filled
    from every 4th training photo: in the held-out front view the colour jump across the
    hand-checked mask's contour falls, and outside the mask the scene stays as it was."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
    import snowmiku_doll as sd

    from extrinsplat.evaluation.views import load_view_masks
    from extrinsplat.masks.prompted import select_by_prompt

    data = shared_data("snowmiku")
    shared_data("snowmiku", "trained", "point_cloud.ply")
    g, cams = sd.load_scene(data)
    names = [c.name for c in cams]
    training = [v for v in range(len(cams)) if v % sd.HOLDOUT_EVERY]
    prompt = names.index(sd.PROMPT_VIEW)
    sel = select_by_prompt(g, cams, None, prompt, box=sd.PROMPT_BOX, views=[prompt], rounds=0)
    fill = edit.fill_hole(g, sel.gaussians, [cams[v] for v in training[::4]])
    assert fill.n_added > 5_000 and not set(fill.views.tolist()) - set(range(len(training[::4])))
    ((mask, _),) = load_view_masks(sd.MASKS, "doll", ["20240212_003919"]).values()
    cam = cams[names.index("20240212_003919")]
    removed = np.clip(render(edit.remove(g, sel.gaussians), cam).rgb, 0, 1)
    out = np.clip(render(fill.gaussians, cam).rgb, 0, 1)
    before, after = sd.ghost_scores(removed, removed, mask), sd.ghost_scores(out, removed, mask)
    assert after["contour_jump"] < 0.7 * before["contour_jump"], (before, after)
    assert after["hole_contrast"] < 0.7 * before["hole_contrast"], (before, after)
    assert after["outside_mean"] < 0.01, after


def test_the_command_line_fills_after_removing(tmp_path, capsys):
    from helpers import run_cli

    out = tmp_path / "demo"
    assert run_cli("demo", "--views", "4", "--gaussians-per-object", "200", "--size", "64x48", "--out", out) == 0
    capsys.readouterr()
    assert run_cli("edit", out, "mug", "--remove", "--out", tmp_path / "removed.ply") == 0
    assert run_cli("edit", out, "mug", "--remove", "--fill", "--out", tmp_path / "filled.ply") == 0
    printed = capsys.readouterr().out
    assert "the hole filled from" in printed and "Gaussians added" in printed
    removed, filled = load_ply(tmp_path / "removed.ply"), load_ply(tmp_path / "filled.ply")
    assert len(filled) != len(removed)
    assert run_cli("edit", out, "mug", "--tint", "0,0,1", "--fill", "--out", tmp_path / "x.ply") == 2
    assert "--fill goes with --remove" in capsys.readouterr().err
    assert not (tmp_path / "x.ply").exists()
