"""Key views: the views of largest mask area, a green outline drawn where the mask's boundary
is, crops around small objects, downscaling, and the per-object images from ObjectGroups."""

from __future__ import annotations

import io

import cv2
import numpy as np
import pytest
import scipy.sparse as sp
from PIL import Image
from scipy import ndimage

from extrinsplat.grouping import ObjectGroups
from extrinsplat.semantics.keyviews import (
    GREEN,
    crop_box,
    fitted_size,
    is_small,
    key_view_images,
    largest_views,
    object_views,
    outline_thickness,
    outlined_view,
)


def green_pixels(image):
    return np.all(image == np.array(GREEN, np.uint8), axis=-1)


def grey(height, width, value=100):
    return np.full((height, width, 3), value, np.uint8)


def rectangle(height, width, y0, y1, x0, x1):
    mask = np.zeros((height, width), bool)
    mask[y0:y1, x0:x1] = True
    return mask


def distance_to_boundary(mask):
    """Per pixel, the distance (px) to the nearest pixel on the other side of the mask edge."""
    inside = ndimage.distance_transform_edt(mask)
    outside = ndimage.distance_transform_edt(~mask)
    return np.where(mask, inside, outside)


def test_largest_views():
    areas = np.array([0, 50, 10, 50, 0, 7])
    np.testing.assert_array_equal(largest_views(areas, 3), [1, 3, 2])  # ties: lower view first
    np.testing.assert_array_equal(largest_views(areas, 10), [1, 3, 2, 5])  # never a view of area 0
    assert largest_views(np.zeros(4), 3).size == 0
    with pytest.raises(ValueError, match=r"\(V,\)"):
        largest_views(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="n must be"):
        largest_views(areas, 0)


def test_sizes():
    assert outline_thickness(768, 1024) == 4
    assert outline_thickness(50, 60) == 2
    assert outline_thickness(3000, 4000) == 16
    assert fitted_size(1500, 2000, 1024) == (768, 1024)
    assert fitted_size(300, 200, 1024) == (300, 200)  # never enlarged
    assert fitted_size(5000, 10, 1000) == (1000, 2)
    assert fitted_size(300, 200, None) == (300, 200)


def test_outline_lies_just_outside_the_mask_and_nothing_else_changes():
    image = grey(120, 160)
    mask = rectangle(120, 160, 30, 80, 40, 110)
    out = outlined_view(image, mask, max_side=None)
    assert out.shape == image.shape and out.dtype == np.uint8
    green = green_pixels(out)
    t = outline_thickness(120, 160)
    d = distance_to_boundary(mask)
    assert green.any() and not (green & mask).any()  # never on the object
    assert d[green].max() <= t * 2**0.5  # only near the edge (t px out, diagonally at corners)
    assert green[~mask & (d <= t)].mean() > 0.95  # and all along it, t wide
    unchanged = ~green
    np.testing.assert_array_equal(out[unchanged], image[unchanged])
    np.testing.assert_array_equal(image, grey(120, 160))  # the input is not drawn on


def test_thickness_follows_the_argument():
    mask = rectangle(100, 100, 20, 80, 20, 80)
    thin = green_pixels(outlined_view(grey(100, 100), mask, max_side=None, thickness=1)).sum()
    thick = green_pixels(outlined_view(grey(100, 100), mask, max_side=None, thickness=7)).sum()
    assert 4 * 60 <= thin <= 62 * 62 - 60 * 60  # one pixel around the 60 x 60 square
    assert thick > 5 * thin


def test_downscaled_view_keeps_the_outline_at_the_scaled_place_and_a_visible_width():
    height, width = 1500, 2000
    image = np.zeros((height, width, 3), np.uint8)
    image[:, :, 0] = np.linspace(0, 255, width, dtype=np.uint8)
    mask = rectangle(height, width, 300, 900, 500, 1500)
    out = outlined_view(image, mask, max_side=1024)
    assert out.shape == (768, 1024, 3)
    scaled = rectangle(768, 1024, 154, 461, 256, 768)  # 0.512 times the full-size box
    d = distance_to_boundary(scaled)
    green = green_pixels(out)
    covered = cv2.resize(mask.astype(np.float32), (1024, 768), interpolation=cv2.INTER_AREA) > 0
    assert not (green & covered).any() and (covered ^ scaled).sum() < 0.01 * scaled.sum()
    assert d[green].max() <= (outline_thickness(768, 1024) + 2) * 2**0.5
    assert green[~covered & (distance_to_boundary(covered) <= outline_thickness(768, 1024))].mean() > 0.95
    # the width is set at the output size, not shrunk by the resize
    row = green[300, :]
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, row.astype(int), 0])))[::2]
    t = outline_thickness(768, 1024)
    assert len(runs) == 2 and all(t <= r <= t + 1 for r in runs)  # cv2 draws an even width t as t + 1


def test_a_one_pixel_thin_object_is_not_lost_by_the_downscale():
    mask = np.zeros((2000, 2000), bool)
    mask[1000, 200:1800] = True  # a wire, one pixel wide
    out = outlined_view(grey(2000, 2000), mask, max_side=500)
    green = green_pixels(out)
    assert green[245:255, 60:440].any(axis=0).mean() > 0.95


@pytest.mark.parametrize("side, max_side", [(990, None), (2000, 1024)])
@pytest.mark.parametrize("bar", [1, 3, 6, 12])
def test_thin_objects_are_never_painted_over(side, max_side, bar):
    mask = np.zeros((side * 3 // 4, side), bool)
    mask[100 : 100 + bar, 200:700] = True
    image = grey(*mask.shape, value=200)
    out = outlined_view(image, mask, max_side=max_side)
    covered = cv2.resize(mask.astype(np.float32), out.shape[1::-1], interpolation=cv2.INTER_AREA) > 0
    assert not green_pixels(out)[covered].any()
    np.testing.assert_array_equal(
        out[covered], cv2.resize(image, out.shape[1::-1], interpolation=cv2.INTER_AREA)[covered]
    )
    assert green_pixels(out).sum() > 2 * 500 * out.shape[1] / side  # above and below the bar


def test_a_mask_over_the_whole_image_keeps_an_outline_on_its_edge():
    green = green_pixels(outlined_view(grey(60, 80), np.ones((60, 80), bool), max_side=None))
    t = outline_thickness(60, 80)
    assert green[:t].all() and green[:, -t:].all() and not green[t + 1 : -t - 1, t + 1 : -t - 1].any()


def test_float_images_and_bad_inputs():
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="thickness"):
            outlined_view(grey(20, 30), rectangle(20, 30, 5, 15, 5, 25), thickness=bad)
    mask = rectangle(20, 30, 5, 15, 5, 25)
    out = outlined_view(np.full((20, 30, 3), 0.5, np.float32), mask, max_side=None)
    assert out.dtype == np.uint8 and out[0, 0].tolist() == [128, 128, 128]
    with pytest.raises(ValueError, match="empty"):
        outlined_view(grey(20, 30), np.zeros((20, 30), bool))
    with pytest.raises(ValueError, match=r"mask shape \(20, 31\) does not match image shape \(20, 30\)"):
        outlined_view(grey(20, 30), np.ones((20, 31), bool))
    with pytest.raises(ValueError, match=r"\(H,W,3\)"):
        outlined_view(np.zeros((20, 30), np.uint8), mask)


def test_crop_box():
    mask = rectangle(400, 600, 100, 120, 200, 240)  # 20 x 40 box
    assert crop_box(mask, margin=0.5, min_side=0) == (90, 130, 180, 260)
    y0, y1, x0, x1 = crop_box(mask, margin=0.5, min_side=128)
    assert (y1 - y0, x1 - x0) == (128, 128) and y0 <= 100 and y1 >= 120 and x0 <= 200 and x1 >= 240
    corner = rectangle(400, 600, 0, 10, 590, 600)
    y0, y1, x0, x1 = crop_box(corner, margin=0.5, min_side=128)
    assert (y0, y1, x0, x1) == (0, 128, 472, 600)  # shifted inside, size kept
    assert crop_box(rectangle(50, 60, 0, 50, 0, 60), min_side=128) == (0, 50, 0, 60)
    with pytest.raises(ValueError, match="empty"):
        crop_box(np.zeros((5, 5), bool))


def test_small_objects_get_an_outlined_crop():
    small = rectangle(300, 400, 140, 160, 190, 220)
    large = rectangle(300, 400, 20, 280, 20, 380)
    assert is_small(small, 0.2) and not is_small(large, 0.2)
    assert len(object_views(grey(300, 400), large, crop_below=0.2)) == 1
    assert len(object_views(grey(300, 400), small)) == 1  # crops are off by default
    full, crop = object_views(grey(300, 400), small, crop_below=0.2, min_crop_side=64)
    assert full.shape == (300, 400, 3) and crop.shape == (64, 64, 3)
    assert green_pixels(crop).sum() > green_pixels(full).sum() * 0.5
    assert not green_pixels(crop)[0].any()  # the object sits inside the crop, with a margin


def make_groups_and_views():
    """3 views, 2 levels: object L0_1 (a box that grows from view to view), L0_2 (a small
    square, absent from view 1), L1_1 (a part inside L0_1). Groups built like group_objects
    does it, from the label images' areas."""
    from extrinsplat.grouping import mask_areas

    height, width = 90, 120
    labels = np.zeros((3, 2, height, width), np.int32)
    for v, half in enumerate([10, 30, 20]):
        labels[v, 0, 45 - half : 45 + half, 60 - half : 60 + half] = 1
        labels[v, 1, 45 - half // 2 : 45 + half // 2, 60 - half // 2 : 60 + half // 2] = 1
    labels[0, 0, 5:15, 5:15] = 2
    labels[2, 0, 70:88, 95:118] = 2
    keys, rows, cols, data = {}, [], [], []
    for v in range(3):
        k, a = mask_areas(labels[v])
        for key, area in zip(k.tolist(), a.tolist()):
            rows.append(keys.setdefault(key, len(keys)))
            cols.append(v)
            data.append(area)
    order = sorted(keys, key=lambda key: keys[key])
    remap = {keys[key]: i for i, key in enumerate(order)}
    o = len(order)
    groups = ObjectGroups(
        members=sp.csr_matrix((o, 10), dtype=bool),
        levels=np.array([key >> 32 for key in order], np.int32),
        labels=np.array([key & 0xFFFFFFFF for key in order], np.int32),
        view_areas=sp.csr_matrix((data, ([remap[r] for r in rows], cols)), shape=(o, 3), dtype=np.int64),
        view_names=("a", "b", "c"),
        n_gaussians=10,
    )
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 200, (height, width, 3), dtype=np.uint8) for _ in range(3)]
    return groups, images, labels


def test_key_view_images_of_every_object_load_each_view_once():
    groups, images, labels = make_groups_and_views()
    assert set(groups.object_ids) == {"L0_1", "L0_2", "L1_1"}
    loads = []

    def image_of(v):
        loads.append(v)
        return images[v]

    views = key_view_images(groups, image_of, labels, n=2, encode=None)
    assert sorted(loads) == [0, 1, 2]
    assert len(views["L0_1"]) == 2 and len(views["L1_1"]) == 2 and len(views["L0_2"]) == 2
    # L0_1: largest in view 1 then view 2; each image is that view with the outline of its mask
    for image, v in zip(views["L0_1"], [1, 2]):
        expected = outlined_view(images[v], labels[v, 0] == 1, 1024)
        np.testing.assert_array_equal(image, expected)
    # L0_2: view 2 (18 x 23) before view 0 (10 x 10)
    np.testing.assert_array_equal(views["L0_2"][0], outlined_view(images[2], labels[2, 0] == 2))
    np.testing.assert_array_equal(views["L1_1"][1], outlined_view(images[2], labels[2, 1] == 1))


def test_key_view_images_encoded_subset_crops_and_errors():
    groups, images, labels = make_groups_and_views()
    arrays = key_view_images(
        groups, images, list(labels), n=3, objects=["L0_2"], encode=None, crop_below=0.3, min_crop_side=32
    )
    encoded = key_view_images(
        groups, images, lambda v: labels[v], n=3, objects=["L0_2"], crop_below=0.3, min_crop_side=32, encode="png"
    )
    jpeg = key_view_images(groups, images, labels, n=1, objects=["L0_2"])["L0_2"]  # the default
    assert len(jpeg) == 1 and jpeg[0].startswith(b"\xff\xd8\xff")
    decoded = np.asarray(Image.open(io.BytesIO(jpeg[0])).convert("RGB")).astype(int)
    outline = green_pixels(arrays["L0_2"][0])
    assert outline.sum() > 50
    g, rb = decoded[outline][:, 1], decoded[outline][:, [0, 2]]
    assert np.median(g) > 230 and np.median(rb) < 30  # the outline is still bright green over noise
    assert list(encoded) == ["L0_2"]
    assert len(arrays["L0_2"]) == 4  # two views, then a crop of each (the square is small)
    assert arrays["L0_2"][2].shape[:2] == (
        36,
        47,
    )  # view 2: 18 x 23 box grown by half per side, rounded out, shifted in
    assert arrays["L0_2"][3].shape[:2] == (32, 32)  # view 0's 10 x 10 box: min_crop_side wins
    for data, array in zip(encoded["L0_2"], arrays["L0_2"]):
        assert data.startswith(b"\x89PNG")
        np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(data))), array)
    with pytest.raises(ValueError, match="unknown object ids: L7_7"):
        key_view_images(groups, images, labels, objects=["L7_7"])
    one_level = labels[:, 0]
    with pytest.raises(ValueError, match=r"view \d \([abc]\): label image of shape \(1, 90, 120\) has no level 1"):
        key_view_images(groups, images, one_level)
    wrong = labels.copy()
    wrong[1, 0][wrong[1, 0] == 1] = 0
    with pytest.raises(ValueError, match=r"object L0_1, view 1 \(b\): the object's mask is empty"):
        key_view_images(groups, images, wrong, objects=["L0_1"])
    with pytest.raises(ValueError, match=r"no image for view 2 \(c\)"):
        key_view_images(groups, images[:2], labels, objects=["L0_2"])


def test_contact_sheet_file_names_stay_in_their_folder(tmp_path):
    from extrinsplat.build.contact_sheet import SheetObject, write_contact_sheet

    Image.fromarray(grey(20, 30)).save(tmp_path / "view.png")
    ids = ["L0_1", "../../escaped", "a b", "/abs", ".hidden"]
    objects = [SheetObject(oid, 0, 10, ("cup",), (tmp_path / "view.png",), ("view_000",)) for oid in ids]
    page = write_contact_sheet(tmp_path / "out", objects)
    written = sorted(p.name for p in (tmp_path / "out" / "contact_sheet").iterdir())
    assert written == ["L0_1.png", "object+00001.png", "object+00002.png", "object+00003.png", "object+00004.png"]
    assert not (tmp_path / "escaped.png").exists()
    assert "object%2B00001.png" in page.read_text()


def test_whole_views_prefer_objects_off_the_border():
    from extrinsplat.semantics.keyviews import whole_views

    cut = np.zeros((20, 20), bool)
    cut[:, :15] = True  # largest, but cut off by the border
    whole = np.zeros((20, 20), bool)
    whole[3:15, 3:15] = True
    tiny = np.zeros((20, 20), bool)
    tiny[8:10, 8:10] = True  # whole but too small to read
    masks = {0: cut, 1: tiny, 2: whole, 3: np.zeros((20, 20), bool)}
    assert whole_views(masks, 3).tolist() == [2, 0, 1]
    assert whole_views(masks, 1).tolist() == [2]
    with pytest.raises(ValueError):
        whole_views(masks, 0)
