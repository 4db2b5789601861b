"""Label image folders: Gaussian Grouping's object_mask/, level folders, 8/16-bit PNG, palette,
.npy; matching to cameras by name, size checks, missing/extra files, saving and previews."""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest
from PIL import Image

from extrinsplat.io.cameras import Camera
from extrinsplat.io.labels import (
    LabelFormatError,
    LabelSource,
    load_label_folders,
    preview_image,
    read_label_image,
    save_label_image,
    save_label_images,
)


def cams(names, w=12, h=8):
    K = np.array([[10.0, 0, w / 2], [0, 10.0, h / 2], [0, 0, 1]])
    return [Camera(np.eye(4), K, w, h, name=n) for n in names]


def ids(seed, h=8, w=12, top=5):
    return np.random.default_rng(seed).integers(0, top + 1, (h, w)).astype(np.int32)


def write_png(path, array):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), array)


def test_gaussian_grouping_object_mask_folder(tmp_path):
    scene = tmp_path / "scene"
    truth = {n: ids(k) for k, n in enumerate(["frame_002", "frame_001", "frame_010"])}
    for n, a in truth.items():
        write_png(scene / "object_mask" / f"{n}.png", a.astype(np.uint8))
    (scene / "images").mkdir()
    cameras = cams(["frame_001", "frame_002", "frame_010"])
    source = load_label_folders(scene, cameras)  # finds object_mask/ inside the scene folder
    assert isinstance(source, LabelSource) and len(source) == 3 and source.n_levels == 1
    for v, cam in enumerate(cameras):
        got = source[v]
        assert got.shape == (1, 8, 12) and got.dtype == np.int32
        np.testing.assert_array_equal(got[0], truth[cam.name])
    np.testing.assert_array_equal(source[-1][0], truth["frame_010"])
    assert [s[0, 0, 0] for s in source] == [truth[c.name][0, 0] for c in cameras]  # iterable
    with pytest.raises(IndexError):
        source[3]


def test_16bit_png_and_level_subfolders(tmp_path):
    big = ids(1, top=40000).astype(np.uint16)
    for k in range(3):
        write_png(tmp_path / "masks" / f"level{k}" / "a.png", (big // (k + 1)).astype(np.uint16))
    source = load_label_folders(tmp_path / "masks", cams(["a"]))
    got = source[0]
    assert got.shape == (3, 8, 12)
    for k in range(3):
        np.testing.assert_array_equal(got[k], big // (k + 1))
    assert got.max() > 255


def test_explicit_level_list_and_npy(tmp_path):
    a0, a1 = ids(2), ids(3)
    (tmp_path / "l0").mkdir(), (tmp_path / "l1").mkdir()
    np.save(tmp_path / "l0" / "v.npy", a0.astype(np.int64))
    write_png(tmp_path / "l1" / "v.png", a1.astype(np.uint8))
    got = load_label_folders([tmp_path / "l0", tmp_path / "l1"], cams(["v"]))[0]
    np.testing.assert_array_equal(got, np.stack([a0, a1]))


def test_multi_level_npy_in_one_folder(tmp_path):
    stack = np.stack([ids(4), ids(5), ids(6)])
    np.save(tmp_path / "v.npy", stack)
    source = load_label_folders(tmp_path, cams(["v"]))
    assert source.n_levels == 3
    np.testing.assert_array_equal(source[0], stack)


def test_palette_png_gives_indices_and_colour_png_is_refused(tmp_path):
    a = ids(7).astype(np.uint8)
    img = Image.fromarray(a, mode="P")
    img.putpalette([c for i in range(256) for c in ((i * 37) % 256, (i * 91) % 256, (i * 13) % 256)])
    img.save(tmp_path / "pal.png")
    np.testing.assert_array_equal(read_label_image(tmp_path / "pal.png"), a)
    grey_rgb = np.repeat(a[..., None], 3, 2)
    write_png(tmp_path / "grey_rgb.png", grey_rgb)
    np.testing.assert_array_equal(read_label_image(tmp_path / "grey_rgb.png"), a)
    colour = grey_rgb.copy()
    colour[0, 0] = (10, 20, 30)
    write_png(tmp_path / "colour.png", colour)
    with pytest.raises(LabelFormatError, match=r"colour\.png: a colour .*one id per pixel"):
        read_label_image(tmp_path / "colour.png")


def test_bad_npy_files(tmp_path):
    np.save(tmp_path / "f.npy", np.zeros((8, 12), np.float32))
    with pytest.raises(LabelFormatError, match=r"f\.npy: label ids must be integers"):
        read_label_image(tmp_path / "f.npy")
    np.save(tmp_path / "neg.npy", -np.ones((8, 12), np.int16))
    with pytest.raises(LabelFormatError, match=r"neg\.npy: label ids must be >= 0"):
        read_label_image(tmp_path / "neg.npy")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(LabelFormatError, match=r"obj\.npy: not a readable \.npy array without pickles"):
        read_label_image(tmp_path / "obj.npy")
    (tmp_path / "trunc.png").write_bytes(b"\x89PNG\r\n\x1a\nxx")
    with pytest.raises(LabelFormatError, match=r"trunc\.png"):
        read_label_image(tmp_path / "trunc.png")


def test_wrong_size_names_the_file(tmp_path):
    write_png(tmp_path / "a.png", ids(8).astype(np.uint8))
    write_png(tmp_path / "b.png", np.zeros((8, 11), np.uint8))
    with pytest.raises(LabelFormatError, match=r"b\.png: label image is 11x8 .*camera 'b' is 12x8"):
        load_label_folders(tmp_path, cams(["a", "b"]))


def test_missing_and_extra_files_are_reported(tmp_path):
    write_png(tmp_path / "a.png", ids(9).astype(np.uint8))
    write_png(tmp_path / "stray.png", ids(10).astype(np.uint8))
    with pytest.raises(LabelFormatError, match=r"no label file for 2 of 3 cameras: b, c"):
        load_label_folders(tmp_path, cams(["a", "b", "c"]))
    with pytest.warns(UserWarning, match="1 label files match no camera.*stray"):
        source = load_label_folders(tmp_path, cams(["a", "b", "c"]), allow_missing=True)
    assert source.missing == ("b", "c") and source.extra == ("stray",)
    assert (source[1] == 0).all() and source[1].shape == (1, 8, 12)
    np.testing.assert_array_equal(source[0][0], ids(9))


def test_repeated_stem_and_empty_folder(tmp_path):
    write_png(tmp_path / "a.png", ids(1).astype(np.uint8))
    np.save(tmp_path / "a.npy", ids(1))
    with pytest.raises(LabelFormatError, match="two label files for view 'a'"):
        load_label_folders(tmp_path, cams(["a"]))
    (tmp_path / "empty").mkdir()
    with pytest.raises(LabelFormatError, match="no .png/.npy label files"):
        load_label_folders(tmp_path / "empty", cams(["a"]))


def test_file_changed_after_loading_is_caught_at_access(tmp_path):
    write_png(tmp_path / "a.png", ids(1).astype(np.uint8))
    source = load_label_folders(tmp_path, cams(["a"]))
    write_png(tmp_path / "a.png", np.zeros((4, 4), np.uint8))
    with pytest.raises(LabelFormatError, match=r"a\.png: labels of shape \(4, 4\)"):
        source[0]


def test_save_round_trip_8_and_16_bit_with_previews(tmp_path):
    cameras = cams(["v0", "v1"])
    labels = [np.stack([ids(11), ids(12, top=300), ids(13)]), np.stack([ids(14), ids(15), ids(16, top=70000 // 2)])]
    out = tmp_path / "out"
    written = save_label_images(out, labels, cameras, photos=[np.full((8, 12, 3), 0.5)] * 2)
    assert len(written) == 2 * 3 + 2
    assert cv2.imread(str(out / "level0" / "v0.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint8
    assert cv2.imread(str(out / "level1" / "v0.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16  # ids > 255
    back = load_label_folders(out, cameras)  # the preview/ folder is not a level
    assert back.n_levels == 3
    for v in range(2):
        np.testing.assert_array_equal(back[v], labels[v])
    preview = np.asarray(Image.open(out / "preview" / "v0.png"))
    assert preview.shape == (8, 3 * 12 + 2 * 4, 3)
    # label 0 shows the photo (grey 0.5), labelled pixels are tinted
    zero = labels[0][0] == 0
    assert np.all(np.abs(preview[:, :12][zero].astype(int) - 128) <= 1)
    assert np.any(np.abs(preview[:, :12][~zero].astype(int) - 128) > 20)


def test_save_refuses_to_overwrite_anything(tmp_path):
    cameras = cams(["v0", "v1"])
    labels = [ids(1), ids(2)]  # one level: files straight in the folder
    save_label_images(tmp_path, labels, cameras, preview=False)
    before = (tmp_path / "v1.png").read_bytes()
    (tmp_path / "v0.png").unlink()
    with pytest.raises(FileExistsError, match="v1.png: file exists"):
        save_label_images(tmp_path, [ids(3), ids(4)], cameras, preview=False)
    assert not (tmp_path / "v0.png").exists() and (tmp_path / "v1.png").read_bytes() == before  # nothing written
    save_label_images(tmp_path, [ids(3), ids(4)], cameras, preview=False, overwrite=True)
    np.testing.assert_array_equal(load_label_folders(tmp_path, cameras)[1][0], ids(4))


def test_save_npy_and_large_ids(tmp_path):
    huge = ids(5) * 20000
    with pytest.raises(LabelFormatError, match="16-bit PNG; save as .npy"):
        save_label_image(tmp_path / "x.png", huge)
    save_label_images(tmp_path, [huge], cams(["x"]), fmt="npy", preview=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(load_label_folders(tmp_path, cams(["x"]))[0][0], huge)


def test_save_checks_shapes(tmp_path):
    with pytest.raises(LabelFormatError, match="labels of view 'v0': shape"):
        save_label_images(tmp_path, [np.zeros((1, 5, 5), np.int32)], cams(["v0"]))


@pytest.mark.parametrize(
    "labels, problem",
    [
        (np.full((2, 2), 2**40), "does not fit in int32"),
        (np.full((2, 2), 3.7), "integer array"),
        (np.full((2, 2), -1), ">= 0"),
    ],
)
def test_npy_ids_are_checked_like_png_ones(tmp_path, labels, problem):
    with pytest.raises(LabelFormatError, match=problem):
        save_label_image(tmp_path / "x.npy", labels)
    assert not (tmp_path / "x.npy").exists()


def test_a_failing_view_removes_what_the_call_wrote(tmp_path):
    cameras = cams(["a", "b", "c"])
    with pytest.raises(LabelFormatError, match="labels of view 'b'"):
        save_label_images(tmp_path, [ids(1), np.zeros((3, 3), np.int32), ids(3)], cameras)
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == []
    written = save_label_images(tmp_path, [ids(1), ids(2), ids(3)], cameras)  # the retry is not blocked
    assert len(written) == 6


def test_lossy_file_named_png_is_refused(tmp_path):
    labels = np.zeros((8, 12), np.uint8)
    labels[2:6, 3:9] = 7
    (tmp_path / "v.png").write_bytes(cv2.imencode(".jpg", labels)[1].tobytes())
    with pytest.raises(LabelFormatError, match="v.png: a JPEG file, not a PNG"):
        load_label_folders(tmp_path, cams(["v"]))
    with pytest.raises(LabelFormatError, match="v.png: a JPEG file, not a PNG"):
        read_label_image(tmp_path / "v.png")


def test_single_level_npy_among_multi_level_ones(tmp_path):
    np.save(tmp_path / "a.npy", np.stack([ids(1), ids(2)]))
    np.save(tmp_path / "b.npy", ids(3))
    with pytest.raises(
        LabelFormatError, match=r"b.npy: shape \(8, 12\), but other .npy files of the folder hold \(L, H, W\)"
    ):
        load_label_folders(tmp_path, cams(["a", "b"]))


def test_preview_without_photo_is_colours_on_black():
    labels = np.zeros((1, 4, 4), np.int32)
    labels[0, :2] = 3
    pic = preview_image(labels)
    assert pic.shape == (4, 4, 3)
    assert (pic[2:] == 0).all() and (pic[:2].max(-1) > 0.3).all()


def test_scene_folder_with_levels_inside_object_mask(tmp_path):
    """data/kitchen/object_mask/level0, level1 given as data/kitchen (the quickstart's layout)."""
    for level, seed in ((0, 1), (1, 2)):
        write_png(tmp_path / "object_mask" / f"level{level}" / "v.png", ids(seed).astype(np.uint8))
    source = load_label_folders(tmp_path, cams(["v"]))
    assert source.n_levels == 2
    np.testing.assert_array_equal(source[0][1], ids(2))
