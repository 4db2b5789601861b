"""Safe file writing (fileio) and the pictures helpers (viz)."""

from __future__ import annotations

import errno
import io
import os
import warnings
import zipfile

import numpy as np
import pytest
from PIL import Image

from extrinsplat.io import files as fileio
from extrinsplat.io.files import save_png, to_uint8, write_atomically
from extrinsplat.viz import label_colors, overlay_labels, side_by_side, stack_rows


class Boom(RuntimeError):
    pass


def listing(folder):
    return sorted(p.name for p in folder.iterdir())


# -- write_atomically ------------------------------------------------------------------------


def test_write_atomically_writes_and_leaves_no_temp_file(tmp_path):
    path = tmp_path / "a.bin"
    result = write_atomically(path, lambda f: f.write(b"hello"))
    assert result == path
    assert path.read_bytes() == b"hello"
    assert listing(tmp_path) == ["a.bin"]


def test_write_atomically_accepts_a_str_path(tmp_path):
    result = write_atomically(str(tmp_path / "s.bin"), lambda f: f.write(b"x"))
    assert result == tmp_path / "s.bin" and result.read_bytes() == b"x"


def half_then_raise(f):
    f.write(b"partial data " * 1000)
    f.flush()
    raise Boom("writer failed")


@pytest.mark.parametrize("overwrite", [False, True])
def test_writer_error_leaves_no_partial_or_temp_file(tmp_path, overwrite):
    path = tmp_path / "out.bin"
    with pytest.raises(Boom, match="writer failed"):
        write_atomically(path, half_then_raise, overwrite=overwrite)
    assert listing(tmp_path) == []


def test_writer_error_keeps_the_old_file(tmp_path):
    path = tmp_path / "out.bin"
    path.write_bytes(b"old")
    with pytest.raises(Boom):
        write_atomically(path, half_then_raise, overwrite=True)
    assert path.read_bytes() == b"old"
    assert listing(tmp_path) == ["out.bin"]


def test_refuses_an_existing_file_without_overwrite(tmp_path):
    path = tmp_path / "out.bin"
    path.write_bytes(b"old")
    called = []
    with pytest.raises(FileExistsError) as exc:
        write_atomically(path, lambda f: called.append(f.write(b"new")))
    assert str(path) in str(exc.value)
    assert not called  # refused before writing anything
    assert path.read_bytes() == b"old"
    assert listing(tmp_path) == ["out.bin"]


def test_overwrite_replaces(tmp_path):
    path = tmp_path / "out.bin"
    path.write_bytes(b"a much longer old content")
    write_atomically(path, lambda f: f.write(b"new"), overwrite=True)
    assert path.read_bytes() == b"new"
    assert listing(tmp_path) == ["out.bin"]


def test_file_appearing_meanwhile_is_not_clobbered(tmp_path):
    path = tmp_path / "out.bin"

    def racing_writer(f):
        f.write(b"mine")
        path.write_bytes(b"theirs")  # another process creates the file while we write

    with pytest.raises(FileExistsError, match="out.bin"):
        write_atomically(path, racing_writer)
    assert path.read_bytes() == b"theirs"
    assert listing(tmp_path) == ["out.bin"]


def no_hard_links(src, dst, *args, **kwargs):
    raise OSError(errno.EPERM, "Operation not permitted (no hard links here)")


def test_without_hard_links(tmp_path, monkeypatch):
    monkeypatch.setattr(fileio.os, "link", no_hard_links)
    path = tmp_path / "out.bin"
    write_atomically(path, lambda f: f.write(b"data"))
    assert path.read_bytes() == b"data"
    assert listing(tmp_path) == ["out.bin"]

    other = tmp_path / "other.bin"

    def racing_writer(f):
        f.write(b"mine")
        other.write_bytes(b"theirs")

    with pytest.raises(FileExistsError, match="other.bin"):
        write_atomically(other, racing_writer)
    assert other.read_bytes() == b"theirs"
    assert listing(tmp_path) == ["other.bin", "out.bin"]


def test_new_file_mode_follows_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        path = write_atomically(tmp_path / "m.bin", lambda f: f.write(b"x"))
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644  # like open(), not mkstemp's 0o600


def test_overwrite_keeps_the_permissions_of_the_file_it_replaces(tmp_path):
    path = tmp_path / "private.bin"
    path.write_bytes(b"old")
    path.chmod(0o600)
    write_atomically(path, lambda f: f.write(b"new"), overwrite=True)
    assert path.read_bytes() == b"new" and path.stat().st_mode & 0o777 == 0o600


def test_a_folder_is_never_a_target(tmp_path):
    (tmp_path / "adir").mkdir()
    for overwrite in (False, True):
        with pytest.raises(IsADirectoryError, match="adir: is a folder, not a file"):
            write_atomically(tmp_path / "adir", lambda f: f.write(b"x"), overwrite=overwrite)
    assert (tmp_path / "adir").is_dir() and listing(tmp_path) == ["adir"]


def test_missing_folder_names_the_target(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"out\.bin: cannot write: the folder .*nowhere does not exist"):
        write_atomically(tmp_path / "nowhere" / "out.bin", lambda f: f.write(b"x"))


# -- read_npz --------------------------------------------------------------------------------


def test_read_npz_round_trip(tmp_path):
    arrays = {"a": np.arange(5, dtype=np.int16), "b": np.array("text"), "c": np.zeros((2, 3), np.float32)}
    np.savez(tmp_path / "x.npz", **arrays)
    np.savez_compressed(tmp_path / "z.npz", **arrays)
    for name in ("x.npz", "z.npz"):
        back = fileio.read_npz(tmp_path / name)
        assert sorted(back) == ["a", "b", "c"]
        for key, value in arrays.items():
            assert back[key].dtype == value.dtype and np.array_equal(back[key], value)


def test_read_npz_refuses_objects_and_sizes_it_does_not_hold(tmp_path):
    np.savez(tmp_path / "obj.npz", a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(fileio.DamagedNpzError, match="member 'a': holds Python objects"):
        fileio.read_npz(tmp_path / "obj.npz")
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (10**12,)})
    with zipfile.ZipFile(tmp_path / "huge.npz", "w") as z:
        z.writestr("a.npy", header.getvalue() + b"\0" * 64)
    with pytest.raises(fileio.DamagedNpzError, match=r"member 'a': declares shape \(1000000000000,\) float64"):
        fileio.read_npz(tmp_path / "huge.npz")
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(fileio.NotNpzError):
        fileio.read_npz(tmp_path / "text.npz")


def test_read_npz_damaged_zip_directory(tmp_path):
    np.savez(tmp_path / "ok.npz", a=np.arange(3))
    data = bytearray((tmp_path / "ok.npz").read_bytes())
    entry = data.find(b"PK\x01\x02")  # the central directory entry of member a
    data[entry + 6 : entry + 8] = (109).to_bytes(2, "little")  # "version needed to extract" 10.9
    (tmp_path / "bad.npz").write_bytes(bytes(data))
    with pytest.raises(fileio.DamagedNpzError, match="damaged zip directory .NotImplementedError"):
        fileio.read_npz(tmp_path / "bad.npz")


# -- to_uint8 and save_png -------------------------------------------------------------------


def test_to_uint8_clamps_and_rounds():
    x = np.array([-0.5, 0.0, 0.001, 0.002, 0.5, 0.998, 1.0, 1.7, np.inf, -np.inf])
    assert to_uint8(x).dtype == np.uint8
    assert to_uint8(x).tolist() == [0, 0, 0, 1, 128, 254, 255, 255, 255, 0]


def test_to_uint8_is_exact_on_the_255_levels():
    levels = np.arange(256)
    for dtype in (np.float32, np.float64):
        assert (to_uint8((levels / 255).astype(dtype)) == levels).all()


def test_to_uint8_keeps_the_shape():
    assert to_uint8(np.zeros((5, 4, 3), np.float32)).shape == (5, 4, 3)
    assert to_uint8(np.zeros((5, 4))).shape == (5, 4)


def test_to_uint8_nan_is_black_without_warning():
    image = np.array([[np.nan, 0.5], [1.0, np.nan]], np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = to_uint8(image)
    assert out.tolist() == [[0, 128], [255, 0]]


def read_png(path):
    with Image.open(path) as im:
        assert im.format == "PNG"
        return im.mode, np.asarray(im)


def test_save_png_float_rgb_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    image = rng.uniform(-0.3, 1.3, (7, 9, 3)).astype(np.float32)
    path = save_png(tmp_path / "f.png", image)
    assert path == tmp_path / "f.png"
    mode, pixels = read_png(path)
    assert mode == "RGB"
    expected = np.floor(np.clip(image.astype(np.float64), 0, 1) * 255 + 0.5).astype(np.uint8)
    assert (pixels == expected).all()
    assert listing(tmp_path) == ["f.png"]


def test_save_png_float_gray(tmp_path):
    image = np.array([[0.0, 0.25], [0.75, 2.0]])
    mode, pixels = read_png(save_png(tmp_path / "g.png", image))
    assert mode == "L" and pixels.tolist() == [[0, 64], [191, 255]]


def test_save_png_uint8_is_exact(tmp_path):
    image = np.random.default_rng(1).integers(0, 256, (6, 5, 3), dtype=np.uint8)
    mode, pixels = read_png(save_png(tmp_path / "u.png", image))
    assert mode == "RGB" and pixels.dtype == np.uint8 and (pixels == image).all()


def test_save_png_refuses_and_overwrites(tmp_path):
    path = tmp_path / "p.png"
    save_png(path, np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(FileExistsError, match="p.png"):
        save_png(path, np.full((2, 2, 3), 255, np.uint8))
    assert (read_png(path)[1] == 0).all()
    save_png(path, np.full((2, 2, 3), 255, np.uint8), overwrite=True)
    assert (read_png(path)[1] == 255).all()
    assert listing(tmp_path) == ["p.png"]


# -- viz: label colours and overlays -----------------------------------------------------------


def test_label_colors_zero_is_black():
    colours = label_colors(np.zeros((3, 4), np.int32))
    assert colours.shape == (3, 4, 3) and colours.dtype == np.float32
    assert (colours == 0).all()


def test_label_colors_are_bright_and_in_range():
    colours = label_colors(np.arange(1, 200).reshape(1, -1))
    assert (colours >= 0).all() and (colours <= 1).all()
    assert (colours.max(axis=2) >= 0.74).all()  # no id is (near) black


def test_same_id_same_colour_in_every_image():
    alone = label_colors(np.array([[5]]))[0, 0]
    crowded = label_colors(np.array([[0, 1, 2], [5, 9, 1000]]))
    other = label_colors(np.array([[5, 5], [3, 0]], np.uint8))
    assert (crowded[1, 0] == alone).all() and (other[0, 0] == alone).all() and (other[0, 1] == alone).all()
    assert (label_colors(np.array([[5]]))[0, 0] == alone).all()  # and in every call


def test_small_ids_get_distinct_colours():
    for n, min_dist in ((16, 0.1), (64, 0.05)):
        colours = label_colors(np.arange(n + 1).reshape(1, -1))[0, 1:]
        d = np.linalg.norm(colours[:, None] - colours[None], axis=2)
        np.fill_diagonal(d, np.inf)
        assert d.min() > min_dist, f"ids 1..{n}: two colours only {d.min():.3f} apart"


def test_overlay_leaves_label_zero_pixels_unchanged():
    rng = np.random.default_rng(2)
    rgb = rng.uniform(0, 1, (6, 8, 3)).astype(np.float32)
    labels = rng.integers(0, 4, (6, 8))
    labels[0, 0], labels[0, 1] = 0, 2
    out = overlay_labels(rgb, labels)
    assert out.shape == rgb.shape
    background = labels == 0
    assert (out[background] == rgb[background]).all()
    assert (out[~background] != rgb[~background]).any(axis=1).all()
    assert (out >= 0).all() and (out <= 1).all()


def test_overlay_opacity_extremes():
    rgb = np.full((2, 3, 3), 0.4, np.float32)
    labels = np.array([[0, 1, 2], [3, 0, 1]])
    assert np.array_equal(overlay_labels(rgb, labels, opacity=0.0), rgb)
    full = overlay_labels(rgb, labels, opacity=1.0)
    colours = label_colors(labels)
    assert np.allclose(full[labels > 0], colours[labels > 0])
    assert np.allclose(full[labels == 0], 0.4)


# -- viz: contact sheets -----------------------------------------------------------------------


def panel(h, w, value):
    return np.full((h, w, 3), value, np.float32)


def test_side_by_side_shape_and_gaps():
    a, b, c = panel(5, 3, 0.1), panel(5, 4, 0.2), panel(5, 2, 0.3)
    sheet = side_by_side([a, b, c])
    assert sheet.shape == (5, 3 + 4 + 2 + 2 * 4, 3)
    assert (sheet[:, :3] == 0.1).all() and (sheet[:, 7:11] == 0.2).all() and (sheet[:, 15:] == 0.3).all()
    assert (sheet[:, 3:7] == 1).all() and (sheet[:, 11:15] == 1).all()  # white gaps
    assert side_by_side([a, b], gap=0).shape == (5, 7, 3)
    assert np.array_equal(side_by_side([a]), a)


def test_side_by_side_needs_one_height():
    with pytest.raises(ValueError, match="height"):
        side_by_side([panel(5, 3, 0), panel(6, 3, 0)])


def test_stack_rows_shape_and_gaps():
    top, bottom = panel(2, 6, 0.1), panel(3, 6, 0.2)
    sheet = stack_rows([top, bottom], gap=1)
    assert sheet.shape == (2 + 1 + 3, 6, 3)
    assert (sheet[:2] == 0.1).all() and (sheet[2] == 1).all() and (sheet[3:] == 0.2).all()
    assert stack_rows([top, bottom]).shape == (2 + 4 + 3, 6, 3)


def test_stack_rows_needs_one_width():
    with pytest.raises(ValueError):
        stack_rows([panel(2, 6, 0), panel(2, 5, 0)])


def test_sheet_of_sheets():
    """The demo's layout: rows of (render | objects | parts) stacked."""
    rows = [side_by_side([panel(4, 5, v)] * 3) for v in (0.1, 0.5)]
    assert stack_rows(rows).shape == (2 * 4 + 4, 3 * 5 + 2 * 4, 3)


def test_save_png_refuses_label_images_and_odd_shapes(tmp_path):
    labels = np.array([[0, 1], [2, 3]], np.uint16)
    with pytest.raises(ValueError, match="labels.png: a PNG is written from floats in .0, 1. or uint8, got uint16"):
        save_png(tmp_path / "labels.png", labels)
    for shape in ((4, 4, 1), (4, 4, 2), (4,)):
        with pytest.raises(ValueError, match=r"an \(H, W\), \(H, W, 3\) or \(H, W, 4\) image"):
            save_png(tmp_path / "odd.png", np.zeros(shape, np.float32))
    assert not list(tmp_path.iterdir())
    save_png(tmp_path / "mask.png", np.eye(3, dtype=bool))  # masks and RGBA images are images
    save_png(tmp_path / "rgba.png", np.zeros((2, 2, 4), np.uint8))
    assert (
        Image.open(tmp_path / "mask.png").getpixel((1, 1)) == 255 and Image.open(tmp_path / "rgba.png").mode == "RGBA"
    )
