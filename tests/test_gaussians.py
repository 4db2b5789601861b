"""INRIA 3DGS PLY reading and writing: real files, generated files, malformed files, round trips."""

from __future__ import annotations

import functools
import os
import warnings

import numpy as np
import plyfile
import pytest

from extrinsplat.io.gaussians import Gaussians, log_from_scale, logit_from_opacity, opacity_from_logit, scale_from_log
from extrinsplat.io.ply import PlyFileNotFoundError, PlyFormatError, load_ply, save_ply
from helpers import random_gaussians

FIELDS = ("means", "quats", "scales", "opacities", "sh")
FLOAT32_TINY = np.finfo(np.float32).tiny


# ------------------------------------------------------------------------------------ helpers


def assert_identical(a: Gaussians, b: Gaussians) -> None:
    """Bit-for-bit equality of every array (NaN-safe, -0.0 != +0.0)."""
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype == np.float32, name
        assert x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), f"{name} differs"


# random Gaussians (n, seed, degree=) over wide ranges, for round trips: scales from about e^-10 to
# e^2, unit quaternions (a file keeps them as written), SH of unit spread
wide_gaussians = functools.partial(
    random_gaussians, mean_scale=3.0, log_scale=-4.0, spread=2.0, sh_scale=1.0, unit_quats=True
)


def inria_columns(n: int, degree: int, normals: bool = True, seed: int = 0) -> dict[str, np.ndarray]:
    """Raw INRIA file columns (logits, log-scales, non-unit quaternions), in INRIA order."""
    rng = np.random.default_rng(seed)
    cols = {name: rng.normal(size=n).astype(np.float32) for name in ("x", "y", "z")}
    if normals:
        cols.update({name: np.zeros(n, np.float32) for name in ("nx", "ny", "nz")})
    for i in range(3):
        cols[f"f_dc_{i}"] = rng.normal(size=n).astype(np.float32)
    for i in range(3 * ((degree + 1) ** 2 - 1)):
        cols[f"f_rest_{i}"] = rng.normal(scale=0.1, size=n).astype(np.float32)
    cols["opacity"] = rng.normal(scale=3.0, size=n).astype(np.float32)
    for i in range(3):
        cols[f"scale_{i}"] = rng.normal(-4.0, 1.0, size=n).astype(np.float32)
    for i in range(4):
        cols[f"rot_{i}"] = rng.normal(size=n).astype(np.float32)
    return cols


def write_ply(path, cols: dict[str, np.ndarray], *, text=False, byte_order="<", extra_elements=()):
    """Write the columns as a 'vertex' element with plyfile (any dtypes, any order)."""
    dtype = [(name, col.dtype.str.lstrip("<>=|")) for name, col in cols.items()]
    n = len(next(iter(cols.values()))) if cols else 0
    data = np.empty(n, dtype=dtype)
    for name, col in cols.items():
        data[name] = col
    elements = [plyfile.PlyElement.describe(data, "vertex"), *extra_elements]
    plyfile.PlyData(elements, text=text, byte_order=byte_order).write(str(path))
    return path


def load_error(path) -> str:
    """The message of the PlyFormatError that load_ply raises for `path`; checks it names the file."""
    with pytest.raises(PlyFormatError) as info:
        load_ply(path)
    message = str(info.value)
    assert os.path.basename(str(path)) in message
    return message


# ----------------------------------------------------------------------------- real files

REAL_FILES = [
    # path parts, count, SH degree, has normals
    (("splats", "biker.ply"), 152_746, 0, False),
    (("splats", "guitar.ply"), 90_854, 0, False),
    (("splats", "inria_sh3_9k.ply"), 9_080, 3, True),
    (("snowmiku", "trained", "point_cloud.ply"), 105_308, 1, True),
]


@pytest.mark.realdata
def _file_id(value):
    return "/".join(value) if isinstance(value, tuple) else None


@pytest.mark.parametrize("parts, count, degree, normals", REAL_FILES, ids=_file_id)
def test_real_file_contents(shared_data, parts, count, degree, normals):
    path = shared_data(*parts)
    g = load_ply(path)
    raw = plyfile.PlyData.read(str(path))["vertex"]
    names = [p.name for p in raw.properties]
    assert ("nx" in names) == normals

    assert len(g) == count and g.sh_degree == degree
    assert g.sh.shape == (count, (degree + 1) ** 2, 3)
    assert np.all(np.isfinite(g.means)) and np.all(np.isfinite(g.sh))
    assert np.all((g.opacities >= 0) & (g.opacities <= 1))
    assert np.all(g.scales > 0) and np.all(np.isfinite(g.scales))
    np.testing.assert_allclose(np.linalg.norm(g.quats.astype(np.float64), axis=1), 1.0, rtol=0, atol=2.4e-7)

    # Against the raw file values.
    np.testing.assert_array_equal(g.means[:, 1], raw["y"])
    for c in range(3):
        np.testing.assert_array_equal(g.sh[:, 0, c], raw[f"f_dc_{c}"])
        for j in range((degree + 1) ** 2 - 1):
            np.testing.assert_array_equal(g.sh[:, j + 1, c], raw[f"f_rest_{c * ((degree + 1) ** 2 - 1) + j}"])
    logits = raw["opacity"].astype(np.float64)
    np.testing.assert_allclose(g.opacities, 1 / (1 + np.exp(-logits)), rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(g.scales[:, 2], np.exp(raw["scale_2"].astype(np.float64)), rtol=1e-6)
    q = np.stack([raw[f"rot_{i}"] for i in range(4)], axis=1).astype(np.float64)
    np.testing.assert_allclose(g.quats, q / np.linalg.norm(q, axis=1, keepdims=True), atol=3e-7)


@pytest.mark.realdata
def test_biker_clamped_logits_give_opacity_one(shared_data):
    g = load_ply(shared_data("splats", "biker.ply"))
    raw = plyfile.PlyData.read(str(shared_data("splats", "biker.ply")))["vertex"]["opacity"]
    assert raw.max() == 20.0
    assert np.all(g.opacities[raw == 20.0] == 1.0)
    assert g.opacities.max() == 1.0


@pytest.mark.realdata
@pytest.mark.parametrize("parts", [f[0] for f in REAL_FILES], ids=lambda p: "/".join(p))
def test_real_file_round_trip(shared_data, tmp_path, parts):
    """file -> load -> save -> load is bit-identical, and a second save writes the same bytes."""
    g = load_ply(shared_data(*parts))
    save_ply(tmp_path / "a.ply", g)
    h = load_ply(tmp_path / "a.ply")
    assert_identical(g, h)
    save_ply(tmp_path / "b.ply", h)
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()


# ------------------------------------------------------------------------- generated files


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
@pytest.mark.parametrize("normals", [True, False])
def test_generated_file_each_degree(tmp_path, degree, normals):
    cols = inria_columns(50, degree, normals=normals, seed=degree)
    g = load_ply(write_ply(tmp_path / "in.ply", cols))
    k = (degree + 1) ** 2
    assert len(g) == 50 and g.sh_degree == degree and g.sh.shape == (50, k, 3)
    np.testing.assert_array_equal(g.means, np.stack([cols["x"], cols["y"], cols["z"]], axis=1))
    np.testing.assert_array_equal(g.opacities, opacity_from_logit(cols["opacity"]))
    np.testing.assert_array_equal(g.scales[:, 0], scale_from_log(cols["scale_0"]))
    for c in range(3):
        np.testing.assert_array_equal(g.sh[:, 0, c], cols[f"f_dc_{c}"])
        for j in range(k - 1):
            np.testing.assert_array_equal(g.sh[:, j + 1, c], cols[f"f_rest_{c * (k - 1) + j}"])
    # Round trip of a loaded file.
    save_ply(tmp_path / "out.ply", g)
    assert_identical(load_ply(tmp_path / "out.ply"), g)


def test_f_rest_is_channel_major(tmp_path):
    cols = inria_columns(2, 2)
    for i in range(24):
        cols[f"f_rest_{i}"] = np.full(2, i, np.float32)
    g = load_ply(write_ply(tmp_path / "rest.ply", cols))
    expected = np.arange(24, dtype=np.float32).reshape(3, 8).T  # [j, c] = c * 8 + j
    np.testing.assert_array_equal(g.sh[0, 1:, :], expected)


def test_extra_properties_other_order_and_other_elements_are_ignored(tmp_path):
    cols = inria_columns(20, 1)
    plain = load_ply(write_ply(tmp_path / "plain.ply", cols))
    shuffled = dict(reversed(list(cols.items())))
    shuffled["red"] = np.arange(20, dtype=np.uint8)
    shuffled["confidence"] = np.linspace(0, 1, 20)  # float64
    faces = np.array([([0, 1, 2],)], dtype=[("vertex_indices", "i4", (3,))])
    face = plyfile.PlyElement.describe(faces, "face")
    extra = load_ply(write_ply(tmp_path / "extra.ply", shuffled, extra_elements=[face]))
    assert_identical(plain, extra)


@pytest.mark.parametrize("encoding", ["ascii", "big_endian"])
def test_ascii_and_big_endian(tmp_path, encoding):
    cols = inria_columns(30, 3)
    little = load_ply(write_ply(tmp_path / "little.ply", cols))
    if encoding == "ascii":
        path = write_ply(tmp_path / "ascii.ply", cols, text=True)
        assert path.read_bytes().startswith(b"ply\nformat ascii 1.0")
    else:
        path = write_ply(tmp_path / "big.ply", cols, byte_order=">")
        assert b"binary_big_endian" in path.read_bytes()[:40]
    assert_identical(load_ply(path), little)


def test_double_properties_are_read_as_float32(tmp_path):
    cols = {name: col.astype(np.float64) for name, col in inria_columns(10, 0).items()}
    g = load_ply(write_ply(tmp_path / "double.ply", cols))
    np.testing.assert_array_equal(g.means[:, 0], cols["x"].astype(np.float32))


def test_empty_vertex_element(tmp_path):
    g = load_ply(write_ply(tmp_path / "empty.ply", inria_columns(0, 2)))
    assert len(g) == 0 and g.sh.shape == (0, 9, 3)
    save_ply(tmp_path / "out.ply", g)
    assert_identical(load_ply(tmp_path / "out.ply"), g)


def test_quaternions_are_normalised(tmp_path):
    cols = inria_columns(3, 0)
    q = np.array([[2, 0, 0, 0], [0, 0, 0, -0.5], [1, 1e-4, 0, 0]], np.float32)
    for i in range(4):
        cols[f"rot_{i}"] = q[:, i]
    g = load_ply(write_ply(tmp_path / "q.ply", cols))
    np.testing.assert_array_equal(g.quats[:2], [[1, 0, 0, 0], [0, 0, 0, -1]])
    # |q| - 1 = 5e-9 is within float32 precision of unit: kept as it is.
    np.testing.assert_array_equal(g.quats[2], q[2])


# --------------------------------------------------------------------------- conversions


def test_opacity_conversion_is_stable_and_bounded():
    logits = np.array([0, 20, -20, 88, -88, 1e30, -1e30, 3e38, -3e38], np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        o = opacity_from_logit(logits)
        s = scale_from_log(np.array([-200, 0, 88.7], np.float32))
    assert o.dtype == np.float32 and np.all((o >= 0) & (o <= 1))
    assert o[0] == 0.5 and o[1] == 1.0 and o[5] == 1.0 and o[6] == 0.0
    assert 0 < o[2] < 1e-8
    assert s[0] == 0.0 and s[1] == 1.0 and np.isfinite(s[2])


def test_extreme_values_give_finite_file_values():
    logits = logit_from_opacity(np.array([0.0, 1.0, 0.5], np.float32))
    assert np.all(np.isfinite(logits))
    np.testing.assert_array_equal(opacity_from_logit(logits), [0.0, 1.0, 0.5])
    top = np.finfo(np.float32).max
    logs = log_from_scale(np.array([0.0, 1.0, top], np.float32))
    assert np.all(np.isfinite(logs))
    back = scale_from_log(logs)
    np.testing.assert_array_equal(back[:2], [0.0, 1.0])
    # No finite float32 log maps to the largest float32: the largest scale a file can hold.
    assert np.isfinite(back[2]) and abs(back[2] / np.float64(top) - 1) < 1e-5


def _random_float32(rng, lo: float, hi: float, n: int) -> np.ndarray:
    """n float32 numbers drawn uniformly by bit pattern (so every exponent is well covered)."""
    bits = rng.integers(0, 2**32, size=8 * n, dtype=np.uint64).astype(np.uint32)
    x = bits.view(np.float32)
    x = x[np.isfinite(x) & (x >= lo) & (x <= hi)]
    return np.concatenate([x[:n], np.float32([lo, hi, 0.0, -0.0])])


@pytest.mark.parametrize(
    "forward, inverse, lo, hi",
    [(opacity_from_logit, logit_from_opacity, -120, 120), (scale_from_log, log_from_scale, -120, 88.72)],
)
def test_file_values_round_trip_exactly(forward, inverse, lo, hi):
    """forward(inverse(forward(x))) == forward(x) for sampled float32 file values x."""
    x = _random_float32(np.random.default_rng(1), lo, hi, 100_000)
    v = forward(x)
    assert np.all(np.isfinite(v))
    w = forward(inverse(v))
    assert w.tobytes() == v.tobytes()
    # The inverse depends only on the value: idempotent in the file too.
    assert inverse(w).tobytes() == inverse(v).tobytes()


@pytest.mark.parametrize(
    "forward, inverse, hi, exact_range",
    [
        (opacity_from_logit, logit_from_opacity, 1.0, (0.25, 1.0)),
        (scale_from_log, log_from_scale, 1e30, (np.exp(-1.0), np.exp(1.0))),
    ],
)
def test_arbitrary_values_come_back_nearest(forward, inverse, hi, exact_range):
    """Any float32 value: exact inside exact_range, else relative error < (1 + |ln x|) 2^-24."""
    rng = np.random.default_rng(2)
    everywhere = _random_float32(rng, 0.0, hi, 50_000)
    x = np.concatenate([everywhere, rng.uniform(*exact_range, 50_000).astype(np.float32)])
    back = forward(inverse(x)).astype(np.float64)
    inside = (x >= exact_range[0]) & (x <= exact_range[1])
    np.testing.assert_array_equal(back[inside], x[inside])
    normal = x >= FLOAT32_TINY
    x64 = x[normal].astype(np.float64)
    assert np.all(np.abs(back[normal] - x64) <= (1 + np.abs(np.log(x64))) * 2.0**-24 * x64)
    assert np.all(np.abs(back - x) <= 64 * np.spacing(x))


# ---------------------------------------------------------------------------------- saving


def test_saved_file_layout(tmp_path):
    g = wide_gaussians(7, degree=2)
    save_ply(tmp_path / "g.ply", g)
    ply = plyfile.PlyData.read(str(tmp_path / "g.ply"))
    assert not ply.text and ply.byte_order == "<"
    assert [e.name for e in ply.elements] == ["vertex"]
    vertex = ply["vertex"]
    expected = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    expected += [f"f_rest_{i}" for i in range(24)]
    expected += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    assert [p.name for p in vertex.properties] == expected
    assert all(p.val_dtype in ("f4", "float32", "float") for p in vertex.properties)
    assert vertex.data.dtype == np.dtype([(n, "<f4") for n in expected])
    for name in ("nx", "ny", "nz"):
        assert np.all(vertex[name] == 0)
    np.testing.assert_array_equal(vertex["f_rest_9"], g.sh[:, 2, 1])  # channel 1, coefficient 2
    logits = np.log(g.opacities / (1 - g.opacities))
    np.testing.assert_allclose(vertex["opacity"], logits, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(vertex["scale_1"], np.log(g.scales[:, 1]), rtol=1e-6)


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_save_load_arbitrary_gaussians(tmp_path, degree):
    g = wide_gaussians(200, seed=degree, degree=degree)
    save_ply(tmp_path / "a.ply", g)
    h = load_ply(tmp_path / "a.ply")
    for name in ("means", "quats", "sh"):
        assert getattr(h, name).tobytes() == getattr(g, name).tobytes()
    np.testing.assert_allclose(h.opacities, g.opacities, rtol=1e-5, atol=0)
    np.testing.assert_allclose(h.scales, g.scales, rtol=1e-5, atol=0)
    # From then on everything is exact, bytes included.
    save_ply(tmp_path / "b.ply", h)
    assert_identical(load_ply(tmp_path / "b.ply"), h)
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()


def test_opacities_zero_and_one_round_trip(tmp_path):
    g = wide_gaussians(4, degree=0).replace(opacities=np.array([0.0, 1.0, 0.5, 1e-30], np.float32))
    save_ply(tmp_path / "g.ply", g)
    np.testing.assert_array_equal(load_ply(tmp_path / "g.ply").opacities, g.opacities)


def test_overwrite_protection(tmp_path):
    path = tmp_path / "scene.ply"
    first, second = wide_gaussians(5, seed=1, degree=0), wide_gaussians(8, seed=2, degree=1)
    save_ply(path, first)
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="scene.ply.*overwrite=True"):
        save_ply(path, second)
    assert path.read_bytes() == before
    save_ply(path, second, overwrite=True)
    assert len(load_ply(path)) == 8
    assert sorted(os.listdir(tmp_path)) == ["scene.ply"]  # no temporary files left behind


@pytest.mark.parametrize(
    "change, problem",
    [
        ({"opacities": np.array([0.5, 1.5, 0.5])}, r"opacities must be in \[0, 1\]"),
        ({"opacities": np.array([0.5, np.nan, 0.5])}, "opacities has 1 NaN"),
        ({"scales": -np.ones((3, 3))}, "scales must be >= 0"),
        ({"means": np.full((3, 3), np.inf)}, "means has 9 NaN/inf"),
        ({"quats": np.zeros((3, 4))}, "zero quaternions"),
    ],
)
def test_unrepresentable_values_are_refused(tmp_path, change, problem):
    with pytest.raises(ValueError, match=problem):
        wide_gaussians(3, degree=0).replace(**change)
    # the arrays of Gaussians are read-only; values changed through the caller's own array
    # (shared when it already was contiguous float32) are caught when saving
    g = wide_gaussians(3, degree=0)
    name, value = next(iter(change.items()))
    with pytest.raises(ValueError, match="read-only"):
        getattr(g, name)[...] = value
    source = {f: np.array(getattr(g, f)) for f in ("means", "quats", "scales", "opacities", "sh")}
    shared = Gaussians(**source)
    source[name][...] = value
    with pytest.raises(ValueError, match=problem):
        save_ply(tmp_path / "bad.ply", shared)
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------------------- malformed files


def test_missing_file(tmp_path):
    path = tmp_path / "nothere.ply"
    with pytest.raises(FileNotFoundError):
        load_ply(path)
    assert "no such file" in load_error(path)
    with pytest.raises(PlyFileNotFoundError):
        load_ply(path)


def test_directory_is_not_a_ply(tmp_path):
    (tmp_path / "folder.ply").mkdir()
    assert "not a regular file" in load_error(tmp_path / "folder.ply")


def test_empty_file(tmp_path):
    (tmp_path / "empty.ply").write_bytes(b"")
    assert "not a valid PLY" in load_error(tmp_path / "empty.ply")


def test_not_a_ply(tmp_path):
    (tmp_path / "notes.ply").write_text("hello, this is not a point cloud\n")
    assert "not a valid PLY" in load_error(tmp_path / "notes.ply")


def test_garbage_after_ply_magic(tmp_path):
    (tmp_path / "garbage.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex x\n")
    load_error(tmp_path / "garbage.ply")


def test_no_vertex_element(tmp_path):
    points = np.zeros(3, dtype=[("x", "f4")])
    plyfile.PlyData([plyfile.PlyElement.describe(points, "points")]).write(str(tmp_path / "novertex.ply"))
    message = load_error(tmp_path / "novertex.ply")
    assert "no 'vertex' element" in message and "points" in message


def test_missing_properties_are_listed(tmp_path):
    cols = inria_columns(5, 1)
    del cols["scale_1"], cols["rot_3"]
    message = load_error(write_ply(tmp_path / "missing.ply", cols))
    assert "lacks properties: scale_1, rot_3" in message
    cols = inria_columns(5, 0)
    del cols["opacity"]
    message = load_error(write_ply(tmp_path / "noopacity.ply", cols))
    assert "lacks properties: opacity" in message


@pytest.mark.parametrize("count", [3, 8, 10, 48])
def test_bad_f_rest_count(tmp_path, count):
    cols = inria_columns(5, 0)
    cols.update({f"f_rest_{i}": np.zeros(5, np.float32) for i in range(count)})
    message = load_error(write_ply(tmp_path / f"rest{count}.ply", cols))
    assert f"{count} f_rest_* properties" in message


def test_f_rest_with_a_gap(tmp_path):
    cols = inria_columns(5, 1)
    cols["f_rest_9"] = cols.pop("f_rest_8")
    assert "f_rest_8" in load_error(write_ply(tmp_path / "gap.ply", cols))


@pytest.mark.parametrize("name, value", [("opacity", np.nan), ("x", np.inf), ("f_rest_3", -np.inf), ("rot_0", np.nan)])
def test_nan_and_inf_are_reported(tmp_path, name, value):
    cols = inria_columns(10, 1)
    cols[name][[2, 7]] = value
    message = load_error(write_ply(tmp_path / "nonfinite.ply", cols))
    assert f"'{name}'" in message and "2 of 10 rows" in message and "row 2" in message


def test_double_beyond_float32_range(tmp_path):
    cols = {name: col.astype(np.float64) for name, col in inria_columns(4, 0).items()}
    cols["y"][1] = 1e300
    assert "'y'" in load_error(write_ply(tmp_path / "huge.ply", cols))


def test_list_property_is_rejected(tmp_path):
    cols = inria_columns(2, 0)
    del cols["opacity"]
    data = np.empty(2, dtype=[(n, "f4") for n in cols] + [("opacity", "O")])
    for name, col in cols.items():
        data[name] = col
    data["opacity"] = [np.array([0.0], "f4"), np.array([1.0], "f4")]
    plyfile.PlyData([plyfile.PlyElement.describe(data, "vertex")]).write(str(tmp_path / "list.ply"))
    assert "not lists: opacity" in load_error(tmp_path / "list.ply")


def test_log_scale_overflow(tmp_path):
    cols = inria_columns(4, 0)
    cols["scale_2"][3] = 100.0
    assert "overflows" in load_error(write_ply(tmp_path / "bigscale.ply", cols))


def test_zero_quaternion(tmp_path):
    cols = inria_columns(6, 0)
    for i in range(4):
        cols[f"rot_{i}"][4] = 0.0
    message = load_error(write_ply(tmp_path / "zeroquat.ply", cols))
    assert "zero" in message and "1 of 6 rows" in message and "row 4" in message


@pytest.mark.parametrize("cut", [1, 4, 61, 1000])
def test_truncated_binary(tmp_path, cut):
    path = write_ply(tmp_path / "full.ply", inria_columns(20, 0))
    data = path.read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[:-cut])
    message = load_error(tmp_path / "cut.ply")
    assert "truncated" in message or "not a valid PLY" in message


def test_truncated_ascii(tmp_path):
    path = write_ply(tmp_path / "full.ply", inria_columns(5, 0), text=True)
    text = path.read_text()
    (tmp_path / "cut.ply").write_text(text[: len(text) - len(text.splitlines()[-1]) - 1])
    assert "truncated" in load_error(tmp_path / "cut.ply")


@pytest.mark.parametrize("text", [False, True])
def test_rows_beyond_the_declared_count(tmp_path, text):
    path = write_ply(tmp_path / "full.ply", inria_columns(5, 0), text=text)
    data = path.read_bytes()
    (tmp_path / "short.ply").write_bytes(data.replace(b"element vertex 5", b"element vertex 4", 1))
    message = load_error(tmp_path / "short.ply")
    assert "after the last element" in message and ("1 lines" in message if text else "bytes" in message)


def test_property_type_that_does_not_match_the_data(tmp_path):
    """A float property declared as uchar: the rows misalign, which only leftover bytes show."""
    path = write_ply(tmp_path / "full.ply", inria_columns(3, 0))
    data = path.read_bytes()
    (tmp_path / "typed.ply").write_bytes(data.replace(b"property float rot_3", b"property uchar rot_3", 1))
    assert "property types do not match" in load_error(tmp_path / "typed.ply")


def test_unreadable_file(tmp_path, monkeypatch):
    path = write_ply(tmp_path / "locked.ply", inria_columns(3, 0))

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr("plyfile.PlyData.read", refuse)
    assert "cannot read file (Permission denied)" in load_error(path)


def test_errors_are_chained_not_raw(tmp_path):
    (tmp_path / "notes.ply").write_text("not a ply\n")
    with pytest.raises(PlyFormatError) as info:
        load_ply(tmp_path / "notes.ply")
    assert isinstance(info.value.__cause__, plyfile.PlyParseError)
