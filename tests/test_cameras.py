"""Camera readers: COLMAP (text and binary), 3DGS cameras.json, nerfstudio/NeRF transforms.json.

The real-data tests use the snowmiku capture in ../shared/data (skipped when absent). Its COLMAP
text model and its cameras.json were written independently from the same poses, so they check
each other; the binary reader is checked against the text one through a test-only writer.
"""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from extrinsplat.io.cameras import (
    COLMAP_MODELS,
    Camera,
    CameraFormatError,
    load_cameras,
    read_colmap_model,
    scale_cameras,
)

N_VIEWS = 97
GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


# -- helpers --------------------------------------------------------------------------------


@pytest.fixture
def snowmiku(shared_data) -> Path:
    return shared_data("snowmiku")


@pytest.fixture
def colmap_cams(snowmiku):
    return load_cameras(snowmiku / "sparse" / "0")


def _raises(match_file: str, *needles: str):
    """Context: CameraFormatError whose message names `match_file` and contains every needle."""

    class _Check:
        def __enter__(self):
            self.ctx = pytest.raises(CameraFormatError)
            self.info = self.ctx.__enter__()
            return self.info

        def __exit__(self, *exc):
            handled = self.ctx.__exit__(*exc)
            msg = str(self.info.value)
            assert match_file in msg, msg
            for needle in needles:
                assert needle.lower() in msg.lower(), msg
            return handled

    return _Check()


def _write_text_model(folder: Path, cameras_txt: str, images_txt: str, points_txt: str = "") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cameras.txt").write_text(cameras_txt)
    (folder / "images.txt").write_text(images_txt)
    (folder / "points3D.txt").write_text(points_txt)
    return folder


ONE_IMAGE = "1 1 0 0 0 0 0 2 1 a.jpg\n\n"


# -- test-only COLMAP binary writer ----------------------------------------------------------

_MODEL_IDS = {name: mid for mid, (name, _) in COLMAP_MODELS.items()}


def write_binary_model(model, folder: Path) -> None:
    """Write a ColmapModel as cameras.bin / images.bin / points3D.bin (little-endian)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "cameras.bin", "wb") as f:
        f.write(struct.pack("<Q", len(model.cameras)))
        for cam in model.cameras.values():
            f.write(struct.pack("<iiQQ", cam.camera_id, _MODEL_IDS[cam.model], cam.width, cam.height))
            f.write(np.asarray(cam.params, "<f8").tobytes())
    with open(folder / "images.bin", "wb") as f:
        f.write(struct.pack("<Q", len(model.images)))
        for im in model.images.values():
            f.write(struct.pack("<i7di", im.image_id, *im.qvec, *im.tvec, im.camera_id))
            f.write(im.name.encode() + b"\x00")
            f.write(struct.pack("<Q", len(im.point3D_ids)))
            for (x, y), pid in zip(im.xys, im.point3D_ids):
                f.write(struct.pack("<ddq", x, y, pid))
    pts = model.points
    with open(folder / "points3D.bin", "wb") as f:
        f.write(struct.pack("<Q", len(pts.ids)))
        for pid, xyz, rgb, err in zip(pts.ids, pts.xyz, pts.rgb, pts.error):
            track = [(1, 0), (2, 5)]  # arbitrary, exercises the track skipping
            f.write(struct.pack("<Q3d3BdQ", pid, *xyz, *rgb, err, len(track)))
            f.write(np.asarray(track, "<i4").tobytes())


def _snowmiku_with_observations(snowmiku: Path, tmp: Path, every: int = 50) -> Path:
    """A copy of sparse/0 whose POINTS2D lines hold every `every`-th SfM point, projected with
    the independent cameras.json poses (the shipped model has empty tracks)."""
    gs = {c.name: c for c in load_cameras(snowmiku / "cameras.json")}
    pts = read_colmap_model(snowmiku / "sparse" / "0").points
    sel = np.arange(0, len(pts.ids), every)
    lines = []
    for line in (snowmiku / "sparse" / "0" / "images.txt").read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        cam = gs[Path(line.split()[9]).stem]
        uv, z = cam.project(pts.xyz[sel])
        ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        ids = np.where(ok, pts.ids[sel], -1)
        lines += [line, " ".join(f"{float(u)!r} {float(v)!r} {i}" for (u, v), i in zip(uv, ids) if np.isfinite(u))]
    out = tmp / "sparse" / "0"
    out.mkdir(parents=True)
    shutil.copy(snowmiku / "sparse" / "0" / "cameras.txt", out)
    shutil.copy(snowmiku / "sparse" / "0" / "points3D.txt", out)
    (out / "images.txt").write_text("# with observations\n" + "\n".join(lines) + "\n")
    return out


# -- real data: COLMAP text vs cameras.json ------------------------------------------------------


@pytest.mark.realdata
def test_colmap_text_and_cameras_json_agree(snowmiku, colmap_cams):
    gs = load_cameras(snowmiku / "cameras.json")
    assert len(colmap_cams) == len(gs) == N_VIEWS
    assert [c.name for c in colmap_cams] == [c.name for c in gs] == sorted(c.name for c in gs)
    model = read_colmap_model(snowmiku / "sparse" / "0", points=False)
    (pinhole,) = model.cameras.values()
    assert pinhole.model == "PINHOLE"
    fx, fy, cx, cy = pinhole.params
    for a, b in zip(colmap_cams, gs):
        np.testing.assert_allclose(a.viewmat, b.viewmat, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.K, a.K, rtol=0, atol=1e-9)  # cx, cy = w/2, h/2 in cameras.json
        assert (a.width, a.height) == (b.width, b.height) == (990, 742)
        np.testing.assert_allclose(a.R @ a.R.T, np.eye(3), atol=1e-12)
        assert a.image_path == b.image_path == str(snowmiku / "images" / f"{a.name}.jpg")


@pytest.mark.realdata
def test_folder_forms_dispatch_to_the_same_cameras(snowmiku, colmap_cams):
    for path in (snowmiku, snowmiku / "sparse", snowmiku / "sparse" / "0" / "cameras.txt"):
        cams = load_cameras(path)
        assert [c.name for c in cams] == [c.name for c in colmap_cams]
        assert all(np.array_equal(a.viewmat, b.viewmat) for a, b in zip(cams, colmap_cams))


@pytest.mark.realdata
def test_sfm_points_project_into_the_views(snowmiku, colmap_cams):
    """The shipped model has no tracks (empty POINTS2D), so check visibility and colours instead:
    every view sees many SfM points, and the points' colours agree with the photo under them
    (occlusions are ignored, hence a modest correlation), far better than with another view's photo."""
    pts = read_colmap_model(snowmiku / "sparse" / "0").points
    assert len(pts.ids) == 25784
    seen = np.zeros(len(pts.ids), bool)
    for cam in colmap_cams:
        uv, z = cam.project(pts.xyz)
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        assert inside.mean() > 0.2, cam.name
        seen |= inside
    assert seen.mean() > 0.99

    def colour_agreement(cam, photo_of) -> float:
        """Correlation of the points' grey levels with the photo's grey levels under them."""
        uv, z = cam.project(pts.xyz)
        ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        img = np.asarray(Image.open(photo_of.image_path).convert("L"), dtype=np.float64)
        sampled = img[uv[ok, 1].astype(int), uv[ok, 0].astype(int)]
        return np.corrcoef(sampled, pts.rgb[ok].mean(axis=1))[0, 1]

    right, wrong = [], []
    for i, cam in enumerate(colmap_cams):
        right.append(colour_agreement(cam, cam))
        wrong.append(colour_agreement(cam, colmap_cams[(i + N_VIEWS // 2) % N_VIEWS]))
    right, wrong = np.array(right), np.array(wrong)
    assert (right > wrong).all(), [c.name for c, ok in zip(colmap_cams, right > wrong) if not ok]
    assert np.median(right) > 0.2 and abs(np.median(wrong)) < 0.1, (np.median(right), np.median(wrong))


@pytest.mark.realdata
def test_points2d_reproject_onto_keypoints(snowmiku, tmp_path):
    """POINTS2D keypoints (written from cameras.json poses) reproject through the COLMAP reader's
    cameras within a tiny error, and lie inside the images."""
    model_dir = _snowmiku_with_observations(snowmiku, tmp_path)
    model = read_colmap_model(model_dir)
    cams = {c.name: c for c in load_cameras(model_dir)}
    xyz_of = dict(zip(model.points.ids.tolist(), model.points.xyz))
    n_obs = 0
    for im in model.images.values():
        cam = cams[Path(im.name).stem]
        valid = im.point3D_ids >= 0
        uv, z = cam.project(np.array([xyz_of[i] for i in im.point3D_ids[valid]]).reshape(-1, 3))
        err = np.linalg.norm(uv - im.xys[valid], axis=1)
        assert np.median(err) < 1e-6 and err.max() < 1e-5
        assert (z > 0).all() and (uv >= 0).all() and (uv[:, 0] < cam.width).all() and (uv[:, 1] < cam.height).all()
        n_obs += valid.sum()
    assert n_obs > 1000


# -- binary format -------------------------------------------------------------------------------


@pytest.mark.realdata
def test_binary_model_reads_like_the_text_model(snowmiku, tmp_path):
    text_dir = _snowmiku_with_observations(snowmiku, tmp_path / "text", every=200)
    text = read_colmap_model(text_dir)
    bin_dir = tmp_path / "bin" / "sparse" / "0"
    write_binary_model(text, bin_dir)
    binary = read_colmap_model(bin_dir)
    assert binary.cameras.keys() == text.cameras.keys()
    for cid, cam in text.cameras.items():
        b = binary.cameras[cid]
        assert (b.model, b.width, b.height) == (cam.model, cam.width, cam.height)
        np.testing.assert_array_equal(b.params, cam.params)
    assert binary.images.keys() == text.images.keys()
    for iid, im in text.images.items():
        b = binary.images[iid]
        assert (b.name, b.camera_id) == (im.name, im.camera_id)
        for field in ("qvec", "tvec", "xys", "point3D_ids"):
            np.testing.assert_array_equal(getattr(b, field), getattr(im, field))
    for field in ("ids", "xyz", "rgb", "error"):
        np.testing.assert_array_equal(getattr(binary.points, field), getattr(text.points, field))

    a, b = load_cameras(text_dir), load_cameras(tmp_path / "bin", images_dir=snowmiku / "images")
    assert [c.name for c in a] == [c.name for c in b]
    for ca, cb in zip(a, b):
        assert np.array_equal(ca.viewmat, cb.viewmat) and np.array_equal(ca.K, cb.K)
        assert (ca.width, ca.height) == (cb.width, cb.height)
        assert cb.image_path == str(snowmiku / "images" / f"{cb.name}.jpg")


def _tiny_binary_model(folder: Path, model: str = "PINHOLE", params=(100.0, 100.0, 32.0, 24.0)) -> Path:
    _write_text_model(
        folder,
        f"1 {model} 64 48 {' '.join(map(str, params))}\n",
        "1 1 0 0 0 0 0 2 1 a.jpg\n1.5 2.5 -1 3 4 7\n",
        "7 0 0 2 10 20 30 0.5 1 1\n",
    )
    write_binary_model(read_colmap_model(folder), folder / "bin")
    return folder / "bin"


def test_truncated_binary_names_the_file(tmp_path):
    bin_dir = _tiny_binary_model(tmp_path)
    assert len(load_cameras(bin_dir)) == 1
    for name in ("cameras.bin", "images.bin", "points3D.bin"):
        data = (bin_dir / name).read_bytes()
        for cut in (3, len(data) // 2, len(data) - 1):
            (bin_dir / name).write_bytes(data[:cut])
            with _raises(name, "truncated"):
                read_colmap_model(bin_dir)
        (bin_dir / name).write_bytes(data + b"\x00\x01")
        with _raises(name, "unexpected"):
            read_colmap_model(bin_dir)
        (bin_dir / name).write_bytes(data)


def test_binary_distorted_model_is_refused(tmp_path):
    bin_dir = _tiny_binary_model(tmp_path, "SIMPLE_RADIAL", (100.0, 32.0, 24.0, 0.03))
    with _raises("cameras.bin", "undistort", "camera 1", "SIMPLE_RADIAL"):
        load_cameras(bin_dir)


def test_binary_huge_count_is_truncation_not_memory_error(tmp_path):
    (tmp_path / "cameras.bin").write_bytes(struct.pack("<Q", 1) + struct.pack("<iiQQ", 1, 1, 64, 48) + b"\0" * 32)
    (tmp_path / "images.bin").write_bytes(
        struct.pack("<Q", 1) + struct.pack("<i7di", 1, 1, 0, 0, 0, 0, 0, 0, 1) + b"a.jpg\0" + struct.pack("<Q", 2**60)
    )
    with _raises("images.bin", "truncated"):
        load_cameras(tmp_path)


# -- COLMAP text errors and details ----------------------------------------------------------------


def test_opencv_colmap_model_says_undistort(tmp_path):
    _write_text_model(tmp_path, "# c\n1 OPENCV 64 48 100 100 32 24 0.1 0.01 0 0\n", ONE_IMAGE)
    with _raises("cameras.txt", "undistort", "camera 1", "OPENCV"):
        load_cameras(tmp_path)


def test_zero_distortion_models_are_pinholes(tmp_path):
    _write_text_model(
        tmp_path,
        "1 OPENCV 64 48 100 101 32 24 0 0 0 0\n2 SIMPLE_PINHOLE 64 48 90 30 20\n",
        ONE_IMAGE + "2 1 0 0 0 0 0 2 2 b.png\n\n",
    )
    a, b = load_cameras(tmp_path)
    np.testing.assert_array_equal(a.K, [[100, 0, 32], [0, 101, 24], [0, 0, 1]])
    np.testing.assert_array_equal(b.K, [[90, 0, 30], [0, 90, 20], [0, 0, 1]])
    np.testing.assert_array_equal(a.viewmat, [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 2], [0, 0, 0, 1]])
    assert (a.name, a.image_path) == ("a", None)


@pytest.mark.parametrize(
    "cameras_txt, images_txt, bad_file, needle",
    [
        ("1 PINHOLE 64 48 100 100 32\n", ONE_IMAGE, "cameras.txt", "takes 4 parameters"),
        ("1 PINHOLE 64 48 100 abc 32 24\n", ONE_IMAGE, "cameras.txt", "line 1"),
        ("1 PINHOLE 64\n", ONE_IMAGE, "cameras.txt", "CAMERA_ID MODEL"),
        ("1 FANCY 64 48 1 2 3\n", ONE_IMAGE, "cameras.txt", "unknown camera model"),
        ("1 PINHOLE 64 48 -5 100 32 24\n", ONE_IMAGE, "images.txt", "focal"),
        ("1 PINHOLE 64 48 100 100 32 24\n", "1 1 0 0 0 0 0 2 1\n\n", "images.txt", "IMAGE_ID QW"),
        ("1 PINHOLE 64 48 100 100 32 24\n", "1 1 0 0 0 0 0 2 1 a.jpg\n1 2\n", "images.txt", "triples"),
        ("1 PINHOLE 64 48 100 100 32 24\n", "1 1 0 0 0 0 0 2 9 a.jpg\n\n", "images.txt", "camera 9"),
        ("1 PINHOLE 64 48 100 100 32 24\n", "1 2 0 0 0 0 0 2 1 a.jpg\n\n", "images.txt", "unit quaternion"),
        ("1 PINHOLE 64 48 100 100 32 24\n", "1 nan 0 0 0 0 0 2 1 a.jpg\n\n", "images.txt", "unit quaternion"),
    ],
)
def test_malformed_colmap_text(tmp_path, cameras_txt, images_txt, bad_file, needle):
    _write_text_model(tmp_path, cameras_txt, images_txt)
    with _raises(bad_file, needle):
        load_cameras(tmp_path)


def test_malformed_points3d_text(tmp_path):
    _write_text_model(tmp_path, "1 PINHOLE 64 48 100 100 32 24\n", ONE_IMAGE, "1 0 0 x 1 2 3 0\n")
    with _raises("points3D.txt", "line 1"):
        read_colmap_model(tmp_path)
    assert len(load_cameras(tmp_path)) == 1  # cameras do not need the points


def test_bad_number_error_is_chained(tmp_path):
    _write_text_model(tmp_path, "1 PINHOLE 64 48 100 abc 32 24\n", ONE_IMAGE)
    with pytest.raises(CameraFormatError) as info:
        load_cameras(tmp_path)
    assert isinstance(info.value.__cause__, ValueError)
    assert isinstance(info.value, ValueError)


# -- cameras.json -------------------------------------------------------------------------------


def _gs_entry(name="v0", **overrides):
    entry = dict(
        id=0,
        img_name=name,
        width=64,
        height=48,
        position=[1.0, 2.0, 3.0],
        rotation=np.eye(3).tolist(),
        fx=50.0,
        fy=51.0,
    )
    entry.update(overrides)
    return entry


def test_cameras_json_conversion_and_sorting(tmp_path):
    c = np.cos(0.3)
    s = np.sin(0.3)
    R_cw = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    path = tmp_path / "cameras.json"
    path.write_text(json.dumps([_gs_entry("b", rotation=R_cw), _gs_entry("a")]))
    (tmp_path / "images").mkdir()
    Image.new("RGB", (64, 48)).save(tmp_path / "images" / "b.png")
    a, b = load_cameras(tmp_path)
    assert (a.name, b.name) == ("a", "b")
    np.testing.assert_allclose(b.R, np.array(R_cw).T, atol=1e-15)
    np.testing.assert_allclose(b.center, [1, 2, 3], atol=1e-14)
    np.testing.assert_array_equal(b.K, [[50, 0, 32], [0, 51, 24], [0, 0, 1]])
    assert (a.image_path, b.image_path) == (None, str(tmp_path / "images" / "b.png"))


@pytest.mark.parametrize(
    "entry, needle",
    [
        (_gs_entry(rotation=[[1, 0, 0], [0, 2, 0], [0, 0, 1]]), "orthonormal"),
        (_gs_entry(rotation=np.diag([1, 1, -1]).tolist()), "det"),
        (_gs_entry(rotation=[[1, 0], [0, 1]]), "3, 3"),
        (_gs_entry(position=[1, 2]), "position"),
        (_gs_entry(fx="fifty"), "'fx'"),
        (_gs_entry(fx=-1.0), "focal"),
        (_gs_entry(width=64.5), "integers"),
        (_gs_entry(img_name=None), "img_name"),
        (_gs_entry(width=1e300), "1..65536"),
        (_gs_entry(height=10**7), "1..65536"),
        (_gs_entry(position=["1", "2", "3"]), "array of numbers"),
        (_gs_entry(rotation=[[True, 0, 0], [0, 1, 0], [0, 0, 1]]), "array of numbers"),
    ],
)
def test_malformed_cameras_json(tmp_path, entry, needle):
    path = tmp_path / "cameras.json"
    path.write_text(json.dumps([_gs_entry("ok"), entry]))
    with _raises("cameras.json", needle):
        load_cameras(path)


# -- transforms.json ------------------------------------------------------------------------------


def _to_transforms(cams, per_frame_every: int = 0) -> dict:
    """A nerfstudio transforms.json for OpenCV cameras (camera->world in OpenGL axes)."""
    c0 = cams[0]
    frames = []
    for i, cam in enumerate(cams):
        c2w_gl = np.linalg.inv(cam.viewmat) @ GL_TO_CV
        frame = {"file_path": f"images/{cam.name}.jpg", "transform_matrix": c2w_gl.tolist()}
        if per_frame_every and i % per_frame_every == 0:
            frame.update(fl_x=cam.fx * 1.5, fl_y=cam.fy * 1.5, cx=cam.cx + 1, cy=cam.cy - 1)
        frames.append(frame)
    return {
        "camera_model": "OPENCV",
        "fl_x": c0.fx,
        "fl_y": c0.fy,
        "cx": c0.cx,
        "cy": c0.cy,
        "w": c0.width,
        "h": c0.height,
        "k1": 0.0,
        "k2": 0.0,
        "p1": 0.0,
        "p2": 0.0,
        "frames": frames[::-1],
    }


@pytest.mark.realdata
def test_transforms_json_round_trip(snowmiku, colmap_cams, tmp_path):
    path = tmp_path / "transforms.json"
    path.write_text(json.dumps(_to_transforms(colmap_cams, per_frame_every=10)))
    cams = load_cameras(tmp_path, images_dir=snowmiku / "images")
    assert [c.name for c in cams] == [c.name for c in colmap_cams]
    for i, (a, b) in enumerate(zip(cams, colmap_cams)):
        np.testing.assert_allclose(a.viewmat, b.viewmat, rtol=0, atol=1e-9)
        K = b.K.copy()
        if i % 10 == 0:
            K[:2, :2] *= 1.5
            K[0, 2] += 1
            K[1, 2] -= 1
        np.testing.assert_allclose(a.K, K, rtol=0, atol=1e-9)
        assert a.image_path == b.image_path


def test_transforms_json_opengl_axes(tmp_path):
    # camera at z = +4 looking down -z in OpenGL (identity rotation): OpenCV z points to -z world.
    c2w = np.eye(4)
    c2w[2, 3] = 4.0
    path = tmp_path / "transforms.json"
    path.write_text(
        json.dumps(
            {"fl_x": 10, "w": 20, "h": 10, "frames": [{"file_path": "x.png", "transform_matrix": c2w[:3].tolist()}]}
        )
    )
    (cam,) = load_cameras(path)
    uv, z = cam.project(np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]]))
    np.testing.assert_allclose(z, [4, 4])
    np.testing.assert_allclose(uv, [[10, 5], [12.5, 2.5]])  # world +y is up: smaller v
    np.testing.assert_array_equal(cam.K, [[10, 0, 10], [0, 10, 5], [0, 0, 1]])


def test_nerf_synthetic_camera_angle_x(tmp_path):
    (tmp_path / "train").mkdir()
    angle = 0.6911112070083618
    frames = []
    for i in range(3):
        Image.new("RGBA", (40, 30)).save(tmp_path / "train" / f"r_{i}.png")
        c2w = np.eye(4)
        c2w[:3, 3] = [0, -i, 4]
        frames.append({"file_path": f"./train/r_{i}", "rotation": 0.0126, "transform_matrix": c2w.tolist()})
    path = tmp_path / "transforms_train.json"
    path.write_text(json.dumps({"camera_angle_x": angle, "frames": frames}))
    cams = load_cameras(path)
    f = 0.5 * 40 / np.tan(angle / 2)
    assert [c.name for c in cams] == ["r_0", "r_1", "r_2"]
    for c in cams:
        assert (c.width, c.height) == (40, 30)
        np.testing.assert_allclose(c.K, [[f, 0, 20], [0, f, 15], [0, 0, 1]])
        assert c.image_path == str(tmp_path / "train" / f"{c.name}.png")
    np.testing.assert_allclose(cams[2].center, [0, -2, 4])

    (tmp_path / "train" / "r_1.png").unlink()
    with _raises("transforms_train.json", "r_1", "size unknown"):
        load_cameras(path)


@pytest.mark.parametrize(
    "extra, needle",
    [
        ({"camera_model": "OPENCV", "k1": 0.1}, "undistort"),
        ({"camera_model": "OPENCV", "p2": -0.002}, "undistort"),
        ({"camera_model": "OPENCV_FISHEYE"}, "undistort"),
        ({"camera_model": "EQUIRECTANGULAR"}, "not a pinhole"),
    ],
)
def test_transforms_json_distorted_models_are_refused(tmp_path, extra, needle):
    data = {"fl_x": 10, "w": 20, "h": 10, "frames": [{"file_path": "x.png", "transform_matrix": np.eye(4).tolist()}]}
    path = tmp_path / "transforms.json"
    path.write_text(json.dumps({**data, **extra}))
    with _raises("transforms.json", needle, "frame 0"):
        load_cameras(path)
    # the same distortion given per frame is refused too
    data["frames"][0].update(extra)
    path.write_text(json.dumps(data))
    with _raises("transforms.json", needle):
        load_cameras(path)


@pytest.mark.parametrize(
    "frame, needle",
    [
        ({"file_path": "x.png", "transform_matrix": [[1, 0], [0, 1]]}, "transform_matrix"),
        ({"file_path": "x.png", "transform_matrix": np.diag([2.0, 1, 1, 1]).tolist()}, "orthonormal"),
        ({"file_path": "x.png", "transform_matrix": [[1, 0, 0, 0]] * 4}, "last row"),
        ({"transform_matrix": np.eye(4).tolist()}, "file_path"),
    ],
)
def test_malformed_transforms_json(tmp_path, frame, needle):
    path = tmp_path / "transforms.json"
    path.write_text(json.dumps({"fl_x": 10, "w": 20, "h": 10, "frames": [frame]}))
    with _raises("transforms.json", needle):
        load_cameras(path)


@pytest.mark.parametrize("angle", [0, 1e-300, np.pi, 4.0, -0.5])
def test_transforms_json_angles_outside_a_field_of_view(tmp_path, angle):
    path = tmp_path / "transforms.json"
    frames = [{"file_path": "x", "transform_matrix": np.eye(4).tolist()}]
    for key in ("camera_angle_x", "camera_angle_y"):
        path.write_text(json.dumps({"w": 20, "h": 10, "camera_angle_x": 0.7, key: angle, "frames": frames}))
        with _raises("transforms.json", key, "between 0 and pi"):
            load_cameras(path)


def test_json_damage_that_the_parser_lets_through(tmp_path):
    path = tmp_path / "cameras.json"
    path.write_text('[{"id": 0, "img_name": "a", "fx": 1, "fx": 2}]')
    with _raises("cameras.json", "'fx' appears twice"):
        load_cameras(path)
    path.write_text("[" * 100000 + "]" * 100000)
    with _raises("cameras.json", "nested too deeply"):
        load_cameras(path)
    frames = [{"file_path": "x", "transform_matrix": np.eye(4).tolist()}]
    (tmp_path / "transforms.json").write_text(json.dumps({"fl_x": 10, "w": 10**15, "h": 10, "frames": frames}))
    with _raises("transforms.json", "1..65536"):
        load_cameras(tmp_path / "transforms.json")


def test_colmap_image_size_beyond_any_photo(tmp_path):
    _write_text_model(tmp_path, "1 PINHOLE 99999999999999999999 48 100 100 32 24\n", "1 1 0 0 0 0 0 2 1 a.jpg\n\n")
    with _raises("cameras.txt", "1..65536"):
        load_cameras(tmp_path)


def test_camera_size_must_be_whole_pixels_within_bounds():
    with pytest.raises(ValueError, match="whole pixels"):
        Camera(np.eye(4), np.eye(3), 3.7, 4)
    with pytest.raises(ValueError, match="1..65536"):
        Camera(np.eye(4), np.eye(3), 1 << 17, 4)
    with pytest.raises(ValueError, match="more than 268,435,456 pixels"):
        Camera(np.eye(4), np.eye(3), 60000, 50000)  # what --scale 20 made of a 3000 x 2500 photo


def test_transforms_json_without_focal(tmp_path):
    path = tmp_path / "transforms.json"
    path.write_text(
        json.dumps({"w": 20, "h": 10, "frames": [{"file_path": "x", "transform_matrix": np.eye(4).tolist()}]})
    )
    with _raises("transforms.json", "focal"):
        load_cameras(path)


# -- general errors -------------------------------------------------------------------------------


def test_missing_paths(tmp_path):
    with _raises("nope.json", "no such file"):
        load_cameras(tmp_path / "nope.json")
    with _raises(tmp_path.name, "no cameras found"):
        load_cameras(tmp_path)
    _write_text_model(tmp_path / "m", "1 PINHOLE 64 48 100 100 32 24\n", ONE_IMAGE)
    (tmp_path / "m" / "images.txt").unlink()
    with _raises("m", "no cameras found"):
        load_cameras(tmp_path / "m")


def test_garbage_and_unknown_formats(tmp_path):
    garbage = tmp_path / "cameras.json"
    garbage.write_text("{not json")
    with _raises("cameras.json", "not valid JSON"):
        load_cameras(garbage)
    binary = tmp_path / "transforms.json"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with _raises("transforms.json", "UTF-8"):
        load_cameras(binary)
    other = tmp_path / "other.json"
    other.write_text('{"cameras": []}')
    with _raises("other.json", "unknown JSON camera format"):
        load_cameras(other)
    scalar = tmp_path / "scalar.json"
    scalar.write_text("3")
    with _raises("scalar.json", "unknown JSON"):
        load_cameras(scalar)
    weird = tmp_path / "poses.npy"
    weird.write_bytes(b"x")
    with _raises("poses.npy", "unknown camera format"):
        load_cameras(weird)


# -- scaling --------------------------------------------------------------------------------------


def test_scale_cameras():
    cam = Camera(np.eye(4), [[819.6428892994618, 0, 495], [0, 819.2289282442601, 371], [0, 0, 1]], 990, 742, "v")
    (small,) = scale_cameras([cam], 0.25)  # the trained snowmiku splat's resolution
    assert (small.width, small.height) == (248, 186)
    np.testing.assert_allclose([small.fx, small.fy, small.cx, small.cy], [205.33, 205.36, 124, 93], atol=0.01)
    (sized,) = scale_cameras([cam], (495, 371))
    np.testing.assert_allclose(sized.K[:2], cam.K[:2] / 2)
    with pytest.raises(ValueError):
        scale_cameras([cam], 0)


def test_empty_sources_are_errors(tmp_path):
    (tmp_path / "cameras.json").write_text("[]")
    with _raises("cameras.json", "no cameras"):
        load_cameras(tmp_path / "cameras.json")
    _write_text_model(tmp_path / "m", "1 PINHOLE 64 48 100 100 32 24\n", "# nothing\n")
    with _raises("images.txt", "no cameras"):
        load_cameras(tmp_path / "m")


def test_names_with_dots_and_subfolders(tmp_path):
    _write_text_model(
        tmp_path / "sparse" / "0",
        "1 PINHOLE 64 48 100 100 32 24\n",
        "1 1 0 0 0 0 0 2 1 left/frame.0001.jpg\n\n2 1 0 0 0 0 0 2 1 b.jpg\n\n",
    )
    (tmp_path / "images" / "left").mkdir(parents=True)
    Image.new("RGB", (64, 48)).save(tmp_path / "images" / "left" / "frame.0001.jpg")
    Image.new("RGB", (64, 48)).save(tmp_path / "images" / "b.png")  # converted to png: found by stem
    a, b = load_cameras(tmp_path)
    assert (a.name, b.name) == ("b", "frame.0001")
    assert a.image_path == str(tmp_path / "images" / "b.png")
    assert b.image_path == str(tmp_path / "images" / "left" / "frame.0001.jpg")
