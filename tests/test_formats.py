"""Splat file formats: compressed PLY, SPZ (v2, v3, v4) and .splat, read and written.

Against the real files (skipped without the shared data): every decoded value within the
format's quantisation step of the PLY that is the decoded truth, and renders within a measured
PSNR of the PLY's. Round trips on synthetic Gaussians are exact to the quantisation; damaged
files are refused with a SplatFormatError naming the file and the problem.
"""

from __future__ import annotations

import gzip
import math
import struct

import numpy as np
import pytest

import extrinsplat as xs
from extrinsplat.io import SplatFormatError, load_splat, save_splat
from extrinsplat.io.compressed_ply import encode_compressed_ply, load_compressed_ply
from extrinsplat.io.formats import splat_format
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.io.packed import SH_C0
from extrinsplat.io.splat import encode_dotsplat, load_dotsplat
from extrinsplat.io.spz import COLOR_SCALE, encode_spz, load_spz

F32 = float(np.finfo(np.float32).eps)


def quat_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Largest 1 - |<a, b>| over rows: 0 for the same rotation (q and -q alike)."""
    return float(np.max(1.0 - np.abs(np.sum(a.astype(np.float64) * b, axis=1))))


def random_gaussians(n: int = 700, degree: int = 3, seed: int = 0) -> Gaussians:
    """Gaussians with every value inside what all the lossy formats can hold."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    k = (degree + 1) ** 2
    sh = np.concatenate([rng.uniform(-1.7, 1.7, (n, 1, 3)), rng.uniform(-0.9, 0.9, (n, k - 1, 3))], axis=1)
    return Gaussians(
        means=rng.uniform(-3, 3, (n, 3)),
        quats=q / np.linalg.norm(q, axis=1, keepdims=True),
        scales=np.exp(rng.uniform(-6, 1, (n, 3))),
        opacities=rng.uniform(0, 1, n),
        sh=sh,
    )


# ----------------------------------------------------------------------------------- real files


def test_compressed_ply_files_decode_to_their_ply(shared_data):
    # The PLYs were decoded from these files by splat-transform: the values agree to float32 rounding.
    for name in ("guitar", "biker"):
        truth = xs.load_ply(shared_data("splats", f"{name}.ply"))
        g = load_splat(shared_data("splats", f"{name}.compressed.ply"))
        assert splat_format(shared_data("splats", f"{name}.compressed.ply")) == "compressed_ply"
        assert len(g) == len(truth) and g.sh_degree == 0
        np.testing.assert_array_equal(g.means, truth.means)
        np.testing.assert_allclose(g.scales, truth.scales, rtol=2 * F32)
        np.testing.assert_allclose(g.opacities, truth.opacities, atol=3e-8)  # the PLY's logits were clamped to +-20
        np.testing.assert_allclose(g.sh, truth.sh, atol=4 * F32)
        assert quat_gap(g.quats, truth.quats) < 1e-6


def test_spz_file_decodes_within_its_quantisation(shared_data):
    truth = xs.load_ply(shared_data("splats", "biker.ply"))
    path = shared_data("splats", "biker.spz")
    assert splat_format(path) == "spz"
    with open(path, "rb") as f:
        version, n, degree, bits = struct.unpack("<4xIIBB", f.read(14))
    assert (version, n, degree) == (4, len(truth), 0)
    g = load_spz(path)
    # position: step 2^-12 (fractionalBits 12); half a step plus float32 rounding
    assert np.abs(g.means - truth.means).max() <= 0.5 * 2.0**-bits + 4 * F32 * np.abs(truth.means).max()
    # opacity: step 1/255
    assert np.abs(g.opacities - truth.opacities).max() <= 0.5 / 255 + 1e-6
    # colour: step 1/(255 * 0.15) in SH DC units
    assert np.abs(g.sh - truth.sh).max() <= 0.5 / (255 * COLOR_SCALE) + 1e-5
    # log scale: step 1/16 over [-10, 5.94]; below that range SPZ clamps
    log_truth = np.log(truth.scales.astype(np.float64))
    inside = (log_truth >= -10) & (log_truth <= 255 / 16 - 10)
    assert inside.mean() > 0.999
    assert np.abs(np.log(g.scales.astype(np.float64)) - log_truth)[inside].max() <= 0.5 / 16 + 1e-5
    # rotation: smallest three, step 1/(511 sqrt 2) per component
    assert quat_gap(g.quats, truth.quats) <= 2e-6


def _object_camera(g: Gaussians) -> xs.Camera:
    """A 160x120 camera in front of the object (the scenes are y-down)."""
    centre = np.median(g.means, axis=0)
    lo, hi = np.percentile(g.means, [5, 95], axis=0)
    eye = centre + np.array([0.0, 0.0, 1.6 * np.max(hi - lo)])
    return xs.Camera.look_at(eye, centre, up=(0, -1, 0), width=160, height=120, fov_x_deg=50)


def _psnr(a, b) -> float:
    """PSNR in dB of two renders over the pixels either covers (alpha > 0.01), colours clamped to [0, 1]."""
    covered = (a.alpha > 0.01) | (b.alpha > 0.01)
    err = (np.clip(a.rgb, 0, 1) - np.clip(b.rgb, 0, 1))[covered]
    return float(10 * np.log10(1.0 / max(np.mean(err**2), 1e-30)))


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, bounds",
    [
        # measured (dB): compressed file 153.2, written compressed 150.8, SPZ file 53.4, SPZ v2 53.4,
        # v3 53.4, .splat 65.6
        ("biker", {"file": 140, "compressed.ply": 140, "spz_file": 52, "v2.spz": 52, "spz": 52, "splat": 64}),
        # measured (dB): compressed file 155.6, written compressed 120.1, SPZ v2 51.2, v3 51.4, .splat 46.8
        ("guitar", {"file": 140, "compressed.ply": 110, "v2.spz": 50, "spz": 50, "splat": 45}),
    ],
)
def test_renders_match_the_ply(shared_data, tmp_path, name, bounds):
    truth = xs.load_ply(shared_data("splats", f"{name}.ply"))
    cam = _object_camera(truth)
    reference = xs.render(truth, cam)
    assert reference.alpha.mean() > 0.05  # the object is in view
    decoded = {"file": load_splat(shared_data("splats", f"{name}.compressed.ply"))}
    if "spz_file" in bounds:
        decoded["spz_file"] = load_splat(shared_data("splats", f"{name}.spz"))
    for suffix in ("compressed.ply", "spz", "splat"):
        save_splat(tmp_path / f"{name}.{suffix}", truth)
        decoded[suffix] = load_splat(tmp_path / f"{name}.{suffix}")
    (tmp_path / f"{name}.v2.spz").write_bytes(encode_spz(truth, version=2))
    decoded["v2.spz"] = load_splat(tmp_path / f"{name}.v2.spz")
    for key, bound in bounds.items():
        assert _psnr(reference, xs.render(decoded[key], cam)) > bound, key


# ----------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_compressed_ply_round_trip(tmp_path, degree):
    g = random_gaussians(degree=degree)
    save_splat(tmp_path / "g.compressed.ply", g)
    r = load_splat(tmp_path / "g.compressed.ply")
    chunks = [slice(i, i + 256) for i in range(0, len(g), 256)]
    for s in chunks:  # position step: chunk range / 2047 (x, z) or / 1023 (y)
        span = g.means[s].max(axis=0) - g.means[s].min(axis=0)
        step = span / np.array([2047, 1023, 2047])
        assert np.all(np.abs(r.means[s] - g.means[s]) <= 0.5 * step + 1e-6)
        log_g = np.log(g.scales[s].astype(np.float64))
        step = (log_g.max(axis=0) - log_g.min(axis=0)) / np.array([2047, 1023, 2047])
        assert np.all(np.abs(np.log(r.scales[s].astype(np.float64)) - log_g) <= 0.5 * step + 1e-5)
        c = g.sh[s, 0].astype(np.float64) * SH_C0 + 0.5
        step = (c.max(axis=0) - c.min(axis=0)) / 255 / SH_C0
        assert np.all(np.abs(r.sh[s, 0] - g.sh[s, 0]) <= 0.5 * step + 1e-5)
    assert np.abs(r.opacities - g.opacities).max() <= 0.5 / 255 + 1e-7
    assert np.abs(r.sh[:, 1:] - g.sh[:, 1:]).max(initial=0) <= 1 / 32 + 1e-6  # SH: truncated to 1/32 steps
    assert quat_gap(r.quats, g.quats) < 4e-6  # three 10-bit components, step sqrt(2)/1023
    # Writing what was read changes nothing: the second generation decodes to the same values.
    save_splat(tmp_path / "again.compressed.ply", r)
    r2 = load_splat(tmp_path / "again.compressed.ply")
    for name in ("means", "scales", "opacities", "sh"):
        np.testing.assert_allclose(getattr(r2, name), getattr(r, name), atol=1e-6, err_msg=name)
    assert quat_gap(r2.quats, r.quats) < 1e-6


@pytest.mark.parametrize("version", [2, 3, 4])
@pytest.mark.parametrize("degree", [0, 2, 3])
def test_spz_round_trip(tmp_path, version, degree):
    g = random_gaussians(degree=degree, seed=version)
    (tmp_path / "g.spz").write_bytes(encode_spz(g, version=version))
    r = load_splat(tmp_path / "g.spz")
    assert np.abs(r.means - g.means).max() <= 0.5 * 2.0**-12 + 1e-6
    assert np.abs(r.opacities - g.opacities).max() <= 0.5 / 255 + 1e-7
    assert np.abs(r.sh[:, 0] - g.sh[:, 0]).max() <= 0.5 / (255 * COLOR_SCALE) + 1e-6
    assert np.abs(r.sh[:, 1:] - g.sh[:, 1:]).max(initial=0) <= 0.5 / 128 + 1e-6
    assert np.abs(np.log(r.scales.astype(np.float64)) - np.log(g.scales.astype(np.float64))).max() <= 0.5 / 16 + 1e-5
    # v2: x, y, z bytes of step 1/127.5 and w = sqrt(1 - |xyz|^2), badly conditioned near w = 0
    # (an error of half a step in |xyz| = 1 moves w by up to sqrt(2 / 255): a gap up to ~4e-3);
    # v3+: smallest three of step 1/(511 sqrt 2)
    assert quat_gap(r.quats, g.quats) < (1e-2 if version == 2 else 2e-6)
    # Reading what was written, once more, reproduces the bytes (the quantised values are fixed points).
    assert encode_spz(load_spz(tmp_path / "g.spz"), version=version) == encode_spz(r, version=version)


def test_spz_fractional_bits_shrink_for_large_scenes(tmp_path):
    g = random_gaussians(degree=0)
    far = g.replace(means=g.means * 2000)  # beyond +-2048: 12 fractional bits do not fit
    (tmp_path / "far.spz").write_bytes(encode_spz(far))
    r = load_spz(tmp_path / "far.spz")
    assert np.abs(r.means - far.means).max() <= 0.5 * 2.0**-9 + 1e-3
    with pytest.raises(ValueError, match="24-bit"):
        encode_spz(far, fractional_bits=12)


def test_spz_sh_axes_convert_with_the_positions(tmp_path):
    # A Gaussian whose degree-1 SH makes it brighter towards +y (RDF): SPZ stores it towards -y
    # (RUB); reading converts back. Degree-1 coefficients are in y, z, x order.
    sh = np.zeros((1, 4, 3), np.float32)
    sh[0, 1] = 0.5  # y coefficient
    g = random_gaussians(n=1, degree=1).replace(sh=sh)
    data = encode_spz(g, version=3)
    sh_bytes = np.frombuffer(gzip.decompress(data)[-9:], np.uint8).reshape(3, 3)
    assert np.all(sh_bytes[0] == 64)  # -0.5 stored: (64 - 128) / 128
    (tmp_path / "g.spz").write_bytes(data)
    np.testing.assert_allclose(load_spz(tmp_path / "g.spz").sh[:, 1:], sh[:, 1:], atol=1 / 256)


def test_dotsplat_round_trip(tmp_path):
    g = random_gaussians(degree=2)
    save_splat(tmp_path / "g.splat", g)
    r = load_splat(tmp_path / "g.splat")
    assert (tmp_path / "g.splat").stat().st_size == 32 * len(g)
    np.testing.assert_array_equal(r.means, g.means)  # float32: exact
    np.testing.assert_array_equal(r.scales, g.scales)
    assert r.sh_degree == 0  # .splat has DC only
    assert np.abs(r.sh[:, 0] - g.sh[:, 0]).max() <= 0.5 / (255 * SH_C0) + 1e-6
    assert np.abs(r.opacities - g.opacities).max() <= 0.5 / 255 + 1e-7
    assert quat_gap(r.quats, g.quats) < 1e-4  # 1/128 steps per component


def test_save_splat_formats_by_suffix_and_never_overwrites(tmp_path):
    g = random_gaussians(n=10, degree=1)
    for name, kind in [
        ("a.ply", "ply"),
        ("a.compressed.ply", "compressed_ply"),
        ("a.SPZ", "spz"),
        ("a.splat", "splat"),
    ]:
        save_splat(tmp_path / name, g)
        assert splat_format(tmp_path / name) == kind
        with pytest.raises(FileExistsError, match="overwrite=True"):
            save_splat(tmp_path / name, g)
        save_splat(tmp_path / name, g, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["a.ply", "a.compressed.ply", "a.SPZ", "a.splat"]
    )  # atomic writes leave no temporary files
    with pytest.raises(ValueError, match="unknown splat suffix"):
        save_splat(tmp_path / "a.obj", g)


# ----------------------------------------------------------------------------------- bad files


def _refused(path, *words):
    with pytest.raises(SplatFormatError) as info:
        load_splat(path)
    message = str(info.value)
    assert str(path) in message
    for word in words:
        assert word in message, message


def test_bad_compressed_ply_files(tmp_path):
    good = encode_compressed_ply(random_gaussians(n=300, degree=1))
    header = good.index(b"end_header\n") + len(b"end_header\n")
    path = tmp_path / "bad.compressed.ply"
    path.write_bytes(good[:-7])
    _refused(path, "truncated")
    path.write_bytes(good + b"\0" * 4)
    _refused(path, "after the last element")
    path.write_bytes(good.replace(b"element vertex 300", b"element vertex 3000"))
    _refused(path, "chunks for 3,000 splats")
    huge = good.replace(b"element chunk 2", b"element chunk 8984375")
    huge = huge.replace(b"element vertex 300", b"element vertex 2300000000")
    path.write_bytes(huge.replace(b"element sh 300", b"element sh 2300000000"))
    _refused(path, "truncated", "need 58,146,875,000 data bytes")  # refused before anything is allocated
    nan = bytearray(good)
    nan[header : header + 4] = struct.pack("<f", math.nan)  # min_x of chunk 0
    path.write_bytes(bytes(nan))
    _refused(path, "min_x", "NaN")
    path.write_bytes(good.replace(b"property uint packed_scale", b"property float packed_scale"))
    _refused(path, "must be u4", "packed_scale")
    path.write_bytes(good.replace(b"binary_little_endian", b"binary_big_endian"))
    _refused(path, "binary_little_endian")
    path.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n")
    _refused(path, "end_header")


def test_bad_spz_files(tmp_path):
    g = random_gaussians(n=200, degree=1)
    path = tmp_path / "bad.spz"
    v3 = encode_spz(g, version=3)
    raw = gzip.decompress(v3)
    path.write_bytes(v3[: len(v3) // 2])
    _refused(path, "truncated")
    path.write_bytes(gzip.compress(b"XXXX" + raw[4:]))
    _refused(path, "not an SPZ file")
    path.write_bytes(gzip.compress(raw[:8] + struct.pack("<I", 10**9) + raw[12:]))
    _refused(path, "claims 1,000,000,000 splats")
    path.write_bytes(gzip.compress(raw[:8] + struct.pack("<I", 300) + raw[12:]))
    _refused(path, "truncated", "300 splats")
    path.write_bytes(gzip.compress(raw + b"\0" * 10_000))  # more data than the header declares
    _refused(path, "data after")
    path.write_bytes(gzip.compress(raw[:4] + struct.pack("<I", 9) + raw[8:]))
    _refused(path, "version 9")
    path.write_bytes(gzip.compress(raw[:12] + bytes([4]) + raw[13:]))
    _refused(path, "SH degree 4")
    v4 = encode_spz(g, version=4)
    path.write_bytes(v4[:-5])
    _refused(path, "streams total")
    path.write_bytes(v4[:8] + struct.pack("<I", 150) + v4[12:])
    _refused(path, "declares")
    path.write_bytes(v4[:32] + bytes(8) + v4[40:])  # the first stream's compressed size zeroed
    _refused(path, "streams total")
    path.write_bytes(v4[:40] + bytes(8) + v4[48:])  # its uncompressed size zeroed
    _refused(path, "stream 0 declares 0 bytes")
    path.write_bytes(v4[:16] + struct.pack("<I", 10**6) + v4[20:])
    _refused(path, "table of contents")
    first = 32 + 16 * v4[15]  # the first ZSTD frame, after the table of contents
    path.write_bytes(v4[:first] + b"\0\0\0\0" + v4[first + 4 :])  # its frame magic broken
    _refused(path, "corrupt ZSTD stream 0")


def test_bad_dotsplat_and_unknown_files(tmp_path):
    path = tmp_path / "bad.splat"
    good = bytearray(encode_dotsplat(random_gaussians(n=4, degree=0)))
    path.write_bytes(bytes(good[:-1]))
    _refused(path, "multiple of 32")
    path.write_bytes(b"")
    _refused(path, "multiple of 32")
    nan = good.copy()
    nan[32 + 4 : 32 + 8] = struct.pack("<f", math.nan)
    path.write_bytes(bytes(nan))
    _refused(path, "position", "NaN", "row 1")
    zero = good.copy()
    zero[28:32] = bytes([128] * 4)
    path.write_bytes(bytes(zero))
    _refused(path, "zero rotation quaternion")
    other = tmp_path / "notes.txt"
    other.write_bytes(bytes(64))
    _refused(other, "not a known splat file")
    _refused(tmp_path, "not a regular file")
    _refused(tmp_path / "missing.spz", "no such file")
    with pytest.raises(SplatFormatError, match="not a regular file"):
        load_dotsplat(tmp_path)
    with pytest.raises(SplatFormatError, match="not a compressed PLY"):
        save_splat(tmp_path / "plain.ply", random_gaussians(n=3, degree=0))
        load_compressed_ply(tmp_path / "plain.ply")
