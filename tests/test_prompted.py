"""Prompted selection (extrinsplat.masks.prompted): GrabCut, the rendered selection, and the
whole loop on a synthetic scene (with an oracle segmenter) and on the real Snow Miku photos.

Run this file as a script to redraw docs/images/prompted_snowmiku.png.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import numpy as np
import pytest

import extrinsplat as xs
from extrinsplat.masks.prompted import (
    PromptedSelection,
    grabcut_segment,
    load_view_image,
    sam_segmenter,
    select_by_prompt,
    selection_alpha,
)
from extrinsplat.testing import synthetic as sy
from helpers import oracle_prompt, oracle_segmenter


def _disk_image(h=96, w=128, centre=(60, 50), r=22, seed=0):
    """A red disk on a noisy grey-green background: (image (H, W, 3) uint8, true mask)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:h, :w]
    inside = (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= r * r
    img = np.where(inside[..., None], [200, 40, 40], [90, 120, 90]) + rng.normal(0, 12, (h, w, 3))
    return np.clip(img, 0, 255).astype(np.uint8), inside


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_grabcut_from_box_points_and_mask():
    img, truth = _disk_image()
    assert _iou(grabcut_segment(img, box=(30, 20, 90, 80)), truth) > 0.9
    assert _iou(grabcut_segment(img, points=[(60, 50)]), truth) > 0.9
    shifted = np.roll(truth, (6, -5), axis=(0, 1))  # a silhouette rendered a little off
    assert _iou(grabcut_segment(img, init_mask=shifted.astype(np.float32)), truth) > 0.9
    assert _iou(grabcut_segment(img.astype(np.float32) / 255, box=(30, 20, 90, 80)), truth) > 0.9
    assert not grabcut_segment(img, init_mask=np.zeros(truth.shape)).any()


def test_grabcut_bad_input():
    img, truth = _disk_image()
    with pytest.raises(ValueError, match="needs a box"):
        grabcut_segment(img)
    with pytest.raises(ValueError, match="holds no pixel"):
        grabcut_segment(img, box=(200, 200, 300, 300))
    with pytest.raises(ValueError, match="four numbers"):
        grabcut_segment(img, box=(1, 2, 3))
    with pytest.raises(ValueError, match="inside the"):
        grabcut_segment(img, points=[(500, 1)])
    with pytest.raises(ValueError, match="init_mask"):
        grabcut_segment(img, init_mask=np.ones((5, 5)))
    with pytest.raises(ValueError, match="RGB"):
        grabcut_segment(img[..., 0], box=(30, 20, 90, 80))
    # photos of other types would all read as white: refused
    with pytest.raises(ValueError, match="uint8, or float in"):
        grabcut_segment(img.astype(np.uint16) * 257, box=(30, 20, 90, 80))
    with pytest.raises(ValueError, match=r"values in \[0, 1\]"):
        grabcut_segment(img.astype(np.float32), box=(30, 20, 90, 80))


@functools.lru_cache(maxsize=1)
def _scene():
    return sy.make_scene(n_objects=4, gaussians_per_object=1500, n_views=12, width=128, height=96, seed=1)


def test_selection_alpha_is_the_selection_share():
    scene = _scene()
    g, cam = scene.gaussians, scene.cameras[0]
    everything = selection_alpha(g, cam, np.arange(len(g)))
    np.testing.assert_allclose(everything, xs.render(g, cam).alpha, atol=1e-5)
    assert selection_alpha(g, cam, np.zeros(0, np.int64)).max() < 1e-6  # float32 rounding of the colours
    # the labels' render: where an object's share is > 0.5 it wins the pixel
    ids = scene.members(0, 2)
    share = selection_alpha(g, cam, ids)
    winner = xs.render_labels(g, cam, (scene.labels[0] == 2).astype(np.int64)).labels[0] == 1
    assert np.all(winner[share > 0.5])


def test_select_by_prompt_with_an_oracle_segmenter():
    scene = _scene()
    cams = scene.cameras
    k, box, images, seg = oracle_prompt(scene)
    sel = select_by_prompt(scene.gaussians, cams, images, 0, box=box, segmenter=seg, rounds=3)
    assert isinstance(sel, PromptedSelection) and sel.view == 0 and sel.views[0] == 0
    true = set(scene.members(0, k)) - set(np.flatnonzero(scene.boundary))
    got = set(sel.gaussians.tolist())
    assert len(true & got) / len(true | got) > 0.85  # measured 0.93
    assert sel.history[0].round == 0 and np.isnan(sel.history[0].jaccard)
    assert len(sel.history) >= 2 and 0 < sel.history[-1].jaccard <= 1
    assert sel.history[-1].n_gaussians == len(sel.gaussians)
    # the label images are masks like any other
    assert len(sel.label_images) == len(cams) and sel.label_images[5].shape == (1, 96, 128)
    groups = xs.group_objects(scene.gaussians, cams, sel.label_images)
    assert len(groups) == 1
    np.testing.assert_array_equal(np.sort(groups.gaussians(0)), sel.gaussians)


def test_sam_segmenter_passes_box_and_points_to_the_model():
    scene = _scene()
    cams = scene.cameras
    images = [np.zeros((c.height, c.width, 3), np.uint8) for c in cams]
    oracle = oracle_segmenter(scene, {id(im): c for im, c in zip(images, cams)})
    calls = []

    class FakeSam:  # the interface of extrinsplat.masks.sam.SamOnnx.segment
        def segment(self, image, *, box=None, points=None, point_labels=None):
            calls.append((box, points, point_labels))
            mask, _ = oracle(image, box=box, points=points)
            return np.stack([~mask, mask]), np.array([0.1, 0.9], np.float32)  # best: the second

    truth0 = sy.render_label_images(scene, cams[0])[0]
    rows, cols = np.nonzero(truth0 == 3)
    box = (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    sel = select_by_prompt(scene.gaussians, cams, images, 0, box=box, segmenter=sam_segmenter(FakeSam()), rounds=1)
    assert calls[0][0] == tuple(int(b) for b in box) and calls[0][1] is None
    assert all(c[1] is not None and len(c[1]) >= 1 and np.all(c[2] == 1) for c in calls[1:])  # interior points
    true = set(scene.members(0, 3)) - set(np.flatnonzero(scene.boundary))
    got = set(sel.gaussians.tolist())
    assert len(true & got) / len(true | got) > 0.8


def test_select_by_prompt_bad_input():
    scene = _scene()
    cams = scene.cameras
    images = [np.zeros((c.height, c.width, 3), np.uint8) for c in cams]
    with pytest.raises(ValueError, match="box and/or points"):
        select_by_prompt(scene.gaussians, cams, images, 0)
    with pytest.raises(ValueError, match="no camera named"):
        select_by_prompt(scene.gaussians, cams, images, "nope", box=(0, 0, 10, 10))
    with pytest.raises(ValueError, match="entries"):
        select_by_prompt(scene.gaussians, cams, images[:3], 0, box=(0, 0, 10, 10))
    with pytest.raises(ValueError, match="no image_path"):
        select_by_prompt(scene.gaussians, cams, None, 0, box=(0, 0, 10, 10))
    with pytest.raises(ValueError, match="aspect ratio"):
        load_view_image(cams[0], np.zeros((50, 50, 3), np.uint8))
    with pytest.raises(ValueError, match="empty mask"):
        select_by_prompt(
            scene.gaussians,
            cams,
            images,
            0,
            box=(0, 0, 10, 10),
            segmenter=lambda im, **kw: np.zeros(im.shape[:2], bool),
        )
    for bad_view, message in (
        (99, "out of range for 12 cameras"),
        (3.7, "camera index or name"),
        (cams[0], "camera index or name"),
    ):
        with pytest.raises(ValueError, match=message):
            select_by_prompt(scene.gaussians, cams, images, bad_view, box=(0, 0, 10, 10))
    turned = [xs.Camera(np.diag([-1.0, 1.0, -1.0, 1.0]) @ c.viewmat, c.K, c.width, c.height, c.name) for c in cams]
    with pytest.raises(ValueError, match="holds no Gaussian of the scene"):  # a camera looking away from it
        select_by_prompt(
            scene.gaussians,
            turned,
            images,
            0,
            box=(0, 0, 60, 60),
            rounds=0,
            segmenter=lambda im, **kw: np.ones(im.shape[:2], bool),
        )

    # a segmenter's NaN score ranks last, not first
    def two(im, **kw):
        return np.stack([np.zeros(im.shape[:2], bool), np.ones(im.shape[:2], bool)]), np.array([np.nan, 0.5])

    assert (
        select_by_prompt(scene.gaussians, cams, images, 0, box=(0, 0, 10, 10), rounds=0, segmenter=two).gaussians.size
        > 0
    )


# -- real data ----------------------------------------------------------------------------

SIZE = (248, 186)  # the training resolution
PROMPT = ("20240212_003920", (56, 18, 190, 162))  # a training photo and a box around the doll
CHECK = {  # held-out photos (never used by the selection) and boxes around the doll, by eye
    "20240212_003927": (84, 0, 180, 170),
    "20240212_004053": (96, 8, 232, 166),
    "20240212_004121": (80, 15, 178, 175),
}
PROPAGATE = range(4, 97, 8)  # 12 training views, in file-name order


def _snowmiku(root: Path):
    g = xs.load_ply(root / "trained" / "point_cloud.ply")
    cams = xs.scale_cameras(sorted(xs.load_cameras(root / "sparse" / "0"), key=lambda c: c.name), SIZE)
    return g, cams


def _box_scores(alpha, box):
    """(share of the rendered selection inside the box, share of the box it covers at >= 0.5)."""
    x0, y0, x1, y1 = box
    inside = np.zeros(alpha.shape, bool)
    inside[y0:y1, x0:x1] = True
    return float(alpha[inside].sum() / alpha.sum()), float((alpha[inside] >= 0.5).mean())


@pytest.mark.realdata
def test_box_around_the_doll_selects_the_doll(shared_data):
    root = shared_data("snowmiku")
    shared_data("snowmiku", "trained", "point_cloud.ply")
    g, cams = _snowmiku(root)
    names = [c.name for c in cams]
    sel = select_by_prompt(g, cams, None, PROMPT[0], box=PROMPT[1], views=list(PROPAGATE), rounds=3)
    assert not set(sel.views.tolist()) & {names.index(n) for n in CHECK}
    # measured: inside 0.892, 0.949, 0.778; covers 0.685, 0.700, 0.502; 40,104 Gaussians;
    # Jaccard between rounds 0.899, 0.992
    inside, cover = zip(
        *(_box_scores(selection_alpha(g, cams[names.index(n)], sel.gaussians), b) for n, b in CHECK.items())
    )
    assert min(inside) > 0.7 and np.mean(inside) > 0.8, inside
    assert min(cover) > 0.4 and np.mean(cover) > 0.55, cover
    assert sel.history[-1].jaccard > 0.95
    # GrabCut's k-means draws from OpenCV's global generator: reseeded, the same photo and box
    # give the same mask every time (on this photo it differed in about 50 pixels a call)
    photo = load_view_image(cams[names.index(PROMPT[0])])
    first = grabcut_segment(photo, box=PROMPT[1])
    assert all(np.array_equal(grabcut_segment(photo, box=PROMPT[1]), first) for _ in range(3))


def draw_figure(root: Path, out: Path) -> Path:
    """Photos (prompt view first, then the held-out ones) with the selection's share in red and
    the boxes in yellow, next to the selection rendered alone."""
    from PIL import Image, ImageDraw

    from extrinsplat.io.files import save_png

    g, cams = _snowmiku(root)
    names = [c.name for c in cams]
    sel = select_by_prompt(g, cams, None, PROMPT[0], box=PROMPT[1], views=list(PROPAGATE), rounds=3)
    rows = []
    for name, box in [PROMPT, *CHECK.items()]:
        cam = cams[names.index(name)]
        photo = load_view_image(cam).astype(np.float32) / 255
        share = selection_alpha(g, cam, sel.gaussians)[..., None]
        tinted = photo * (1 - 0.6 * share) + np.array([1.0, 0.0, 0.3]) * 0.6 * share
        alone = np.clip(xs.render(g.subset(sel.gaussians), cam).rgb, 0, 1)
        row = Image.fromarray((np.concatenate([photo, tinted, alone], axis=1) * 255).astype(np.uint8))
        draw = ImageDraw.Draw(row)
        for k in range(2):
            draw.rectangle([box[0] + k * SIZE[0], box[1], box[2] + k * SIZE[0] - 1, box[3] - 1], outline=(255, 230, 0))
        rows.append(np.asarray(row))
    return save_png(out, np.concatenate(rows, axis=0), overwrite=True)


if __name__ == "__main__":
    data = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[2] / "shared" / "data"
    print(
        draw_figure(
            data / "snowmiku", Path(__file__).resolve().parents[1] / "docs" / "images" / "prompted_snowmiku.png"
        )
    )


def test_select_by_prompt_visibility_and_margin_rules_keep_the_object():
    scene = _scene()
    cams = scene.cameras
    k, box, images, seg = oracle_prompt(scene)
    true = set(scene.members(0, k)) - set(np.flatnonzero(scene.boundary))
    paper = select_by_prompt(scene.gaussians, cams, images, 0, box=box, segmenter=seg, rounds=2)
    ruled = select_by_prompt(
        scene.gaussians, cams, images, 0, box=box, segmenter=seg, rounds=2, visibility_tol=0.1, margin=0.2
    )
    assert set(ruled.gaussians.tolist()) <= set(paper.gaussians.tolist()) | true
    got = set(ruled.gaussians.tolist())
    assert len(true & got) / len(true | got) > 0.85
    clean = select_by_prompt(scene.gaussians, cams, images, 0, box=box, segmenter=seg, rounds=2, rule="clean")
    got = set(clean.gaussians.tolist())
    assert len(true & got) / len(true | got) > 0.85
    with pytest.raises(ValueError, match="rule must be one of"):
        select_by_prompt(scene.gaussians, cams, images, 0, box=box, segmenter=seg, rule="best")
    with pytest.raises(ValueError, match="band must be"):
        select_by_prompt(scene.gaussians, cams, images, 0, box=box, segmenter=seg, band=0.0)


def test_fill_small_holes_and_depth_clip():
    from extrinsplat.masks.prompted import depth_clip, fill_small_holes

    ring = np.zeros((40, 40), bool)
    ring[5:35, 5:35] = True
    ring[10:12, 10:12] = False  # an eye: 4 px
    ring[15:30, 15:30] = False  # a large hole: 225 px
    filled = fill_small_holes(ring, 0.05)
    assert filled[10:12, 10:12].all() and not filled[15:30, 15:30].any()
    assert (filled & ~ring).sum() == 4
    assert fill_small_holes(ring, 1.0)[15:30, 15:30].all()
    assert np.array_equal(fill_small_holes(ring, 0.0), ring)
    depth = np.full((40, 40), 2.0, np.float32)
    depth[:, 30:] = 5.0  # a wall behind
    depth[:, :3] = 0.0  # nothing drawn: kept
    m = np.ones((40, 40), bool)
    clipped = depth_clip(m, depth, 1.8, 2.2, 0.1)
    assert clipped[:, :30].all() and not clipped[:, 30:].any()
    assert not depth_clip(m, depth, 3.0, 6.0, 0.1)[:, 3:30].any()


def test_band_region_is_the_disk_dilation():
    from scipy import ndimage

    from extrinsplat.masks.prompted import band_region

    rng = np.random.default_rng(3)
    mask = ndimage.binary_opening(rng.random((60, 80)) > 0.93)
    mask[30, 40] = True
    for r in (0, 1, 2.5, 7, 15):
        k = int(np.floor(r))
        y, x = np.ogrid[-k : k + 1, -k : k + 1]
        disk = x * x + y * y <= r * r
        np.testing.assert_array_equal(band_region(mask, r), ndimage.binary_dilation(mask, disk), err_msg=f"r={r}")
    assert not band_region(np.zeros((5, 5), bool), 3).any()


def test_grabcut_band_lets_an_object_grow_past_its_silhouette():
    from extrinsplat.masks.prompted import band_region

    img, truth = _disk_image()
    half = truth.copy()
    half[:, 60:] = False  # the rendered silhouette shows the disk's left half only
    rows, cols = np.nonzero(half)
    box = (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    boxed = grabcut_segment(img, box=box, init_mask=half.astype(np.float32))  # the paper's route
    assert not boxed[:, box[2] :].any() and _iou(boxed, truth) < 0.6
    grown = grabcut_segment(img, init_mask=half.astype(np.float32), band_px=30)
    assert _iou(grown, truth) > 0.9
    assert not (grown & ~band_region(half, 30)).any()  # never past the band


def test_clean_rule_grows_with_its_band(monkeypatch):
    import extrinsplat.masks.prompted as prompted
    from extrinsplat.masks.prompted import RULES

    scene = _scene()
    cams = scene.cameras
    images = [np.clip(xs.render(scene.gaussians, c).rgb, 0, 1) for c in cams]
    truth0 = sy.render_label_images(scene, cams[0])[0]
    rows, cols = np.nonzero(truth0 == 3)
    box = (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    calls = []
    real = prompted.grabcut_segment

    def spy(image, box=None, points=None, labels=None, init_mask=None, **kw):
        if init_mask is not None:
            calls.append((kw.get("band_px"), int((np.asarray(init_mask) >= 0.5).sum())))
        return real(image, box=box, points=points, labels=labels, init_mask=init_mask, **kw)

    monkeypatch.setattr(prompted, "grabcut_segment", spy)
    assert RULES["clean"]["band"] == 1.0 and "band" not in RULES["paper"]
    select_by_prompt(scene.gaussians, cams, images, 0, box=box, rounds=1, rule="paper")
    assert calls and all(b is None for b, _ in calls)
    for rule, band, factor in (("clean", None, 1.0), ("clean", 0.3, 0.3)):
        calls.clear()
        select_by_prompt(scene.gaussians, cams, images, 0, box=box, rounds=1, rule=rule, band=band)
        assert calls and all(b == max(2, int(round(factor * np.sqrt(a)))) for b, a in calls)


def test_disagreeing_views_is_relative_to_the_median():
    from extrinsplat.masks.prompted import disagreeing_views, silhouette_ious

    m = np.zeros((10, 10), bool)
    m[2:8, 2:8] = True  # 36 px
    spill = m.copy()
    spill[2:8, 8:10] = True  # 12 px more: IoU 0.75
    ious = silhouette_ious({1: m, 2: m, 3: spill, 4: np.zeros_like(m)}, {1: m, 2: m, 3: m, 4: np.zeros_like(m)})
    assert ious == {1: 1.0, 2: 1.0, 3: 0.75, 4: 1.0}
    assert disagreeing_views(ious, 0.8) == [3]
    assert disagreeing_views(ious, 0.7) == []
    # all rough alike: none out
    assert disagreeing_views({1: 0.5, 2: 0.45, 3: 0.55}, 0.8) == []
    assert disagreeing_views({}, 0.8) == []


def test_mask_check_leaves_out_one_corrupted_propagated_mask():
    scene = _scene()
    cams = scene.cameras
    k, box, images, oracle = oracle_prompt(scene)
    # the propagated view where another object shows largest against the object: its mask spills
    # onto that object (20 times the object's own area in view 3)
    truths = [sy.render_label_images(scene, c)[0] for c in cams]
    ratio = {
        (v, j): (truths[v] == j).sum() / (truths[v] == k).sum()
        for v in range(1, len(cams))
        for j in range(1, 5)
        if j != k and (truths[v] == k).any()
    }
    bad, other = max(ratio, key=ratio.get)

    def seg(image, **kw):
        mask, score = oracle(image, **kw)
        return (mask | (truths[bad] == other) if image is images[bad] else mask), score

    plain = select_by_prompt(scene.gaussians, cams, images, 0, box=box, segmenter=seg, rounds=2)
    checked = select_by_prompt(scene.gaussians, cams, images, 0, box=box, segmenter=seg, rounds=2, mask_check=0.8)
    assert bad in plain.masks and bad not in checked.masks and bad not in checked.views
    assert len(checked.masks) >= len(cams) - 2  # the good views kept (one neighbour of the spill may go)
    true = set(scene.members(0, k)) - set(np.flatnonzero(scene.boundary))

    def jaccard(sel):
        got = set(sel.gaussians.tolist())
        return len(true & got) / len(true | got)

    assert jaccard(checked) > 0.9 and jaccard(checked) > jaccard(plain) + 0.05  # measured 0.919, 0.842
    with pytest.raises(ValueError, match="mask_check must be"):
        select_by_prompt(scene.gaussians, cams, images, 0, box=box, segmenter=seg, mask_check=0.0)


def test_min_visible_skips_the_views_that_hide_the_object():
    from extrinsplat.masks.propagation import visible_centres

    scene = _scene()
    cams, g = scene.cameras, scene.gaussians
    k, box, images, seg = oracle_prompt(scene)
    first = select_by_prompt(g, cams, images, 0, box=box, segmenter=seg, rounds=0)
    seen = np.array([visible_centres(g, c, first.gaussians, xs.render(g, c).depth) for c in cams])
    assert seen[0] > 0 and seen.min() < seen.max()
    # a centre behind the rendered surface is not seen: the same count against a depth map 10x nearer
    assert visible_centres(g, cams[0], first.gaussians, xs.render(g, cams[0]).depth / 10) < seen[0]
    plain = select_by_prompt(g, cams, images, 0, box=box, segmenter=seg, rounds=1)
    f = float(np.median(seen[1:]) / seen[0])
    gated = select_by_prompt(g, cams, images, 0, box=box, segmenter=seg, rounds=1, min_visible=f)
    kept = {v for v in plain.masks if v != 0 and seen[v] >= f * seen[0]}
    assert set(gated.masks) - {0} == kept
    assert 0 < len(kept) < len(plain.masks) - 1  # some views left out, some kept
    with pytest.raises(ValueError, match="min_visible must be"):
        select_by_prompt(g, cams, images, 0, box=box, segmenter=seg, min_visible=0.0)


def test_behind_votes_count_the_members_the_object_hides():
    from extrinsplat.masks.propagation import behind_votes

    scene = _scene()
    cams, g = scene.cameras, scene.gaussians
    k, box, images, seg = oracle_prompt(scene)
    sel = select_by_prompt(g, cams, images, 0, box=box, segmenter=seg, rounds=1)
    ids = sel.gaussians
    depths = {v: xs.render(g, cams[v]).depth for v in sel.masks}
    inside, behind = behind_votes(g, cams, sel.masks, ids, depths, 0.1)
    assert inside.shape == behind.shape == (len(ids),) and (behind <= inside).all()
    assert (inside > 0).mean() > 0.9 and (2 * behind < inside).mean() > 0.9  # the object itself stays
    # copies of the members pushed along view 0's rays to 3x their distance: behind the object there
    viewmat = np.asarray(cams[0].viewmat, np.float64)
    eye = -viewmat[:3, :3].T @ viewmat[:3, 3]
    both = g.subset(np.concatenate([np.arange(len(g)), ids]))
    means = np.asarray(both.means, np.float64)
    means[len(g) :] = eye + 3.0 * (means[len(g) :] - eye)
    both = both.replace(means=means.astype(both.means.dtype))
    copies = np.arange(len(g), len(both))
    inside2, behind2 = behind_votes(both, cams, {0: sel.masks[0]}, np.concatenate([ids, copies]), {0: depths[0]}, 0.1)
    held = inside2[len(ids) :] > 0
    assert held.mean() > 0.9 and (behind2[len(ids) :][held] == 1).all()
    voted = select_by_prompt(g, cams, images, 0, box=box, segmenter=seg, rounds=1, behind_tol=0.1)
    assert set(voted.gaussians) <= set(ids) and len(voted.gaussians) > 0.9 * len(ids)
    with pytest.raises(ValueError, match="behind_tol must be"):
        select_by_prompt(g, cams, images, 0, box=box, segmenter=seg, behind_tol=-1.0)
