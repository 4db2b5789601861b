"""Niantic SPZ files: load_spz and save_spz (versions 2, 3 and 4).

The format (nianticlabs/spz, src/cc/load-spz.cc and load-spz.h) stores N splats as separate
attribute blocks, in this order: positions (N x 3 x 3 bytes), alphas (N), colours (N x 3),
scales (N x 3), rotations (N x 3 in version 2, N x 4 from version 3), SH (N x (K - 1) x 3,
coefficient-major with the channels interleaved).

  versions 2, 3  one gzip stream: a 16-byte header (uint32 magic 0x5053474e "NGSP", version,
                 numPoints; uint8 shDegree, fractionalBits, flags, reserved) then the blocks
  version 4      a plaintext 32-byte header (magic, version, numPoints; uint8 shDegree,
                 fractionalBits, flags, numStreams; uint32 tocByteOffset; 12 reserved bytes),
                 optional extensions, a table of contents (numStreams x (uint64 compressed size,
                 uint64 uncompressed size)) at tocByteOffset, then one ZSTD stream per non-empty
                 block

Decoding, with quantisation steps (half a step is the largest error of a decoded value):
  position  24-bit signed fixed point / 2^fractionalBits          step 2^-fractionalBits
  alpha     byte / 255 is the opacity                             step 1/255
  colour    SH DC = (byte / 255 - 0.5) / 0.15                     step 1/(255 * 0.15) = 0.026
  scale     log scale = byte / 16 - 10 (so in [-10, 5.94])        step 1/16 in log
  rotation  v2: x, y, z = byte / 127.5 - 1, w = sqrt(1 - |xyz|^2) >= 0
            v3+: smallest three: 2-bit index of the largest component (x, y, z, w order),
            then three (sign bit, 9-bit magnitude) components of magnitude m / 511 / sqrt(2)
                                                                  step 1/(511 sqrt 2) = 0.0014
  SH        (byte - 128) / 128                                    step 1/128

Coordinates: SPZ stores right-up-back (RUB) axes, the PLY right-down-front (RDF, OpenCV, as
3DGS trains). Reading and writing convert between them, a rotation by 180 degrees about x:
y and z of positions and of the quaternion's vector part change sign, and so do the SH
coefficients odd in y and z together (load-spz.h's flip table). Checked on the real files:
biker.spz decodes to biker.ply's positions within half a step only with the conversion. Files
with extensions (flag 0x2, e.g. another coordinate system) are read as RUB, their extensions
ignored; the antialiased flag (0x1) is ignored.

save_spz writes every SH coefficient with all 8 bits (the reference writer keeps 5 bits for
degree 1 and 4 above, which compresses better).
"""

from __future__ import annotations

import gzip
import io
import math
import os
import struct
import zlib
from pathlib import Path

import numpy as np

from extrinsplat.io.files import write_atomically
from extrinsplat.io.gaussians import Gaussians, scale_from_log
from extrinsplat.io.packed import (
    SplatFormatError,
    check_writable,
    make_gaussians,
    open_regular,
    read_exact,
    unit_quaternions,
)

MAGIC = 0x5053474E  # "NGSP" little-endian
COLOR_SCALE = 0.15
VERSIONS = (2, 3, 4)
_ZSTD_VERSION = 4
_LEGACY_HEADER = struct.Struct("<IIIBBBB")  # 16 bytes
_HEADER = struct.Struct("<IIIBBBBI12s")  # 32 bytes
# A deflate stream expands at most about 1032 times; zstd's limit is far higher, so both caps
# use the reference loader's 1024 (a header claiming more splats than that is refused).
_MAX_RATIO = 1024
_MAX_EXTENSION_BYTES = 1 << 24  # bytes of extensions read past the blocks of a gzip file (then ignored)
_SH_DIM = {0: 0, 1: 3, 2: 8, 3: 15}  # SH coefficients per channel beyond DC, by degree

# RUB <-> RDF: x kept, y and z negated (flipP); the quaternion's x, y, z scaled by (y z, x z, x y)
# = (1, -1, -1); SH coefficients 1..15 by the parity of their basis polynomial in y and z.
_FLIP_POSITION = np.array([1.0, -1.0, -1.0])
_FLIP_QUAT_WXYZ = np.array([1.0, 1.0, -1.0, -1.0])
_FLIP_SH = np.array([-1, -1, 1, -1, 1, 1, -1, 1, -1, 1, -1, -1, 1, -1, 1], np.float64)


def _block_sizes(n: int, degree: int, version: int) -> list[int]:
    """Byte sizes of the positions, alphas, colours, scales, rotations and SH blocks."""
    return [9 * n, n, 3 * n, 3 * n, (3 if version == 2 else 4) * n, 3 * _SH_DIM[degree] * n]


# ----------------------------------------------------------------------------------- reading


def load_spz(path: str | os.PathLike) -> Gaussians:
    """Read a Niantic SPZ file (version 2, 3 or 4) into Gaussians, in the PLY's RDF axes.

    Parameters
    ----------
    path : str or PathLike
        The .spz file (the content decides: gzip for versions 2 and 3, an "NGSP" header for 4).

    Returns
    -------
    Gaussians
        N Gaussians in file order: means (N, 3), quats (N, 4) w, x, y, z unit, scales (N, 3)
        linear, opacities (N,) = alpha byte / 255, sh (N, K, 3), K = (degree + 1)^2. All float32;
        see the module docstring for the quantisation and the axes.

    Raises
    ------
    SplatFormatError
        Not a regular file, not SPZ (magic), an unsupported version or SH degree (4 and above:
        Gaussians hold degree <= 3), a count the file cannot hold, a truncated or corrupt
        stream, or a table of contents that does not match the header.
    """
    path = Path(path)
    f, size = open_regular(path)
    with f:
        head = f.read(4)
        f.seek(0)
        if head[:2] == b"\x1f\x8b":
            blocks, (version, n, degree, bits) = _read_gzip(path, f, size)
        elif len(head) == 4 and struct.unpack("<I", head)[0] == MAGIC:
            blocks, (version, n, degree, bits) = _read_zstd(path, f, size)
        else:
            raise SplatFormatError(f"{path}: not an SPZ file (neither gzip nor the NGSP magic)")
    return _decode(path, blocks, version, n, degree, bits)


def _check_header(path: Path, magic: int, version: int, n: int, degree: int, bits: int, file_size: int) -> None:
    if magic != MAGIC:
        raise SplatFormatError(f"{path}: not an SPZ file (magic {magic:#010x}, expected {MAGIC:#010x})")
    if version not in VERSIONS:
        raise SplatFormatError(f"{path}: SPZ version {version} is not supported (2, 3, 4)")
    if degree not in _SH_DIM:
        raise SplatFormatError(f"{path}: SH degree {degree} is not supported (0..3)")
    if bits > 23:
        raise SplatFormatError(f"{path}: {bits} fractional bits do not fit 24-bit positions (0..23)")
    if n > file_size * _MAX_RATIO // 9:
        raise SplatFormatError(
            f"{path}: header claims {n:,} splats, more than a {file_size:,}-byte file can hold "
            f"(at most {file_size * _MAX_RATIO // 9:,})"
        )


def _read_gzip(path: Path, f, size: int) -> tuple[list[bytes], tuple[int, int, int, int]]:
    """Versions 2 and 3: gunzip the 16-byte header, then exactly the blocks it implies (bounded)."""
    data = f.read()
    stream = zlib.decompressobj(16 + zlib.MAX_WBITS)
    try:
        raw = stream.decompress(data, _LEGACY_HEADER.size)
        if len(raw) < _LEGACY_HEADER.size:
            raise SplatFormatError(f"{path}: truncated: the gzip stream ends inside the 16-byte SPZ header")
        magic, version, n, degree, bits, flags, _ = _LEGACY_HEADER.unpack(raw)
        _check_header(path, magic, version, n, degree, bits, size)
        if version == _ZSTD_VERSION:
            raise SplatFormatError(f"{path}: SPZ version 4 must not be gzip-wrapped")
        sizes = _block_sizes(n, degree, version)
        body = stream.decompress(stream.unconsumed_tail, sum(sizes))
        while len(body) < sum(sizes) and stream.unconsumed_tail:
            body += stream.decompress(stream.unconsumed_tail, sum(sizes) - len(body))
        if len(body) < sum(sizes):
            raise SplatFormatError(
                f"{path}: truncated: {n:,} splats need {sum(sizes):,} bytes, the gzip stream holds {len(body):,}"
            )
        tail = stream.decompress(stream.unconsumed_tail, _MAX_EXTENSION_BYTES)
    except zlib.error as e:
        raise SplatFormatError(f"{path}: corrupt gzip stream ({e})") from None
    if tail and not flags & 0x2:
        raise SplatFormatError(f"{path}: data after the {n:,} splats the header declares")
    blocks, offset = [], 0
    for s in sizes:
        blocks.append(body[offset : offset + s])
        offset += s
    return blocks, (version, n, degree, bits)


def _read_zstd(path: Path, f, size: int) -> tuple[list[bytes], tuple[int, int, int, int]]:
    """Version 4: the plaintext header and table of contents, then each ZSTD stream (bounded)."""
    import zstandard

    magic, version, n, degree, bits, _, n_streams, toc, _ = _HEADER.unpack(read_exact(f, _HEADER.size, path, "header"))
    _check_header(path, magic, version, n, degree, bits, size)
    if version != _ZSTD_VERSION:
        raise SplatFormatError(f"{path}: SPZ version {version} with a plaintext header (only version 4 has one)")
    sizes = [s for s in _block_sizes(n, degree, version) if s]
    if n_streams != len(sizes):
        raise SplatFormatError(f"{path}: {n_streams} streams; {n:,} splats of SH degree {degree} need {len(sizes)}")
    if toc < _HEADER.size or toc + 16 * n_streams > size:
        raise SplatFormatError(f"{path}: table of contents at byte {toc:,} lies outside the {size:,}-byte file")
    f.seek(toc)
    entries = [struct.unpack("<QQ", read_exact(f, 16, path, "table of contents")) for _ in range(n_streams)]
    if sum(c for c, _ in entries) != size - toc - 16 * n_streams:
        raise SplatFormatError(
            f"{path}: the table of contents' streams total {sum(c for c, _ in entries):,} bytes, the file holds "
            f"{size - toc - 16 * n_streams:,} after it"
        )
    blocks, full = [], iter(sizes)
    for i, (compressed, uncompressed) in enumerate(entries):
        expected = next(full)
        if uncompressed != expected:
            raise SplatFormatError(
                f"{path}: stream {i} declares {uncompressed:,} bytes; {n:,} splats need {expected:,}"
            )
        reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(read_exact(f, compressed, path, f"stream {i}")))
        try:
            out = bytearray()
            while len(out) <= expected:
                piece = reader.read(expected + 1 - len(out))
                if not piece:
                    break
                out += piece
        except zstandard.ZstdError as e:
            raise SplatFormatError(f"{path}: corrupt ZSTD stream {i} ({e})") from None
        if len(out) != expected:
            raise SplatFormatError(f"{path}: ZSTD stream {i} holds {len(out):,} bytes, expected {expected:,}")
        blocks.append(bytes(out))
    if degree == 0:
        blocks.append(b"")
    return blocks, (version, n, degree, bits)


def _decode(path: Path, blocks: list[bytes], version: int, n: int, degree: int, bits: int) -> Gaussians:
    positions, alphas, colors, scales, rotations, sh = blocks
    p = np.frombuffer(positions, np.uint8).reshape(n, 3, 3).astype(np.int32)
    fixed = p[..., 0] | (p[..., 1] << 8) | (p[..., 2] << 16)
    fixed = np.where(fixed & 0x800000, fixed - (1 << 24), fixed)  # sign extension of 24 bits
    means = fixed.astype(np.float64) / (1 << bits) * _FLIP_POSITION
    log_scales = np.frombuffer(scales, np.uint8).reshape(n, 3).astype(np.float32) / 16.0 - 10.0
    dc = (np.frombuffer(colors, np.uint8).reshape(n, 3).astype(np.float64) / 255.0 - 0.5) / COLOR_SCALE
    dim = _SH_DIM[degree]
    rest = (np.frombuffer(sh, np.uint8).reshape(n, dim, 3).astype(np.float64) - 128.0) / 128.0
    rest = rest * _FLIP_SH[:dim, None]
    if version == 2:
        xyz = np.frombuffer(rotations, np.uint8).reshape(n, 3).astype(np.float64) / 127.5 - 1.0
        w = np.sqrt(np.maximum(0.0, 1.0 - np.sum(xyz * xyz, axis=1)))
        q = np.concatenate([w[:, None], xyz], axis=1)
    else:
        q = _unpack_smallest_three(np.frombuffer(rotations, "<u4"))
    return make_gaussians(
        path,
        means=means.astype(np.float32),
        quats=unit_quaternions(q * _FLIP_QUAT_WXYZ),
        scales=scale_from_log(log_scales),
        opacities=np.frombuffer(alphas, np.uint8).astype(np.float32) / np.float32(255.0),
        sh=np.concatenate([dc[:, None, :], rest], axis=1).astype(np.float32),
    )


def _unpack_smallest_three(comp: np.ndarray) -> np.ndarray:
    """(N,) uint32 -> (N, 4) float64 w, x, y, z. Components are stored x, y, z, w, the last first."""
    n = len(comp)
    comp = comp.astype(np.uint32)
    largest = (comp >> np.uint32(30)).astype(np.int64)
    xyzw = np.zeros((n, 4))
    for i in range(3, -1, -1):
        stored = largest != i
        magnitude = (comp & np.uint32(511)).astype(np.float64) * (math.sqrt(0.5) / 511.0)
        value = np.where((comp >> np.uint32(9)) & np.uint32(1), -magnitude, magnitude)
        xyzw[stored, i] = value[stored]
        comp = np.where(stored, comp >> np.uint32(10), comp)
    xyzw[np.arange(n), largest] = np.sqrt(np.maximum(0.0, 1.0 - np.sum(xyzw * xyzw, axis=1)))
    return xyzw[:, [3, 0, 1, 2]]


# ----------------------------------------------------------------------------------- writing


def save_spz(
    path: str | os.PathLike,
    g: Gaussians,
    *,
    version: int = 3,
    fractional_bits: int | None = None,
    overwrite: bool = False,
) -> None:
    """Write Gaussians as an SPZ file (RUB axes, as the format defines), atomically.

    Parameters
    ----------
    path : str or PathLike
        The file to write.
    g : Gaussians
        N Gaussians, SH degree 0..3.
    version : int, optional
        2 or 3 (one gzip stream; every SPZ reader takes 3) or 4 (ZSTD streams, needs the
        ``zstandard`` package).
    fractional_bits : int, optional
        Position resolution 2^-bits, range +-2^(23 - bits). Default: 12 (the reference's), or
        fewer where the positions need the range.
    overwrite : bool, optional
        Replace an existing file.

    Raises
    ------
    FileExistsError
        `path` exists and `overwrite` is False.
    ValueError
        An unknown version, fractional_bits outside 0..23, positions beyond the 24-bit range,
        or g holds NaN/inf, negative scales or zero quaternions.
    IsADirectoryError, FileNotFoundError, PermissionError
        As for `extrinsplat.io.files.write_atomically`.
    """
    path = Path(path)
    check_writable(path, g, overwrite)
    data = encode_spz(g, version=version, fractional_bits=fractional_bits)
    write_atomically(path, lambda f: f.write(data), overwrite)


def encode_spz(g: Gaussians, *, version: int = 3, fractional_bits: int | None = None) -> bytes:
    """The bytes of an SPZ file holding `g` (see `save_spz`)."""
    if version not in VERSIONS:
        raise ValueError(f"SPZ version must be one of {VERSIONS}, got {version!r}")
    n, degree = len(g), g.sh_degree
    extent = float(np.abs(g.means).max()) if n else 0.0
    if fractional_bits is None:
        fractional_bits = 12
        while fractional_bits > 0 and round(extent * (1 << fractional_bits)) >= 1 << 23:
            fractional_bits -= 1
    if not 0 <= fractional_bits <= 23:
        raise ValueError(f"fractional_bits must be in 0..23, got {fractional_bits}")
    if round(extent * (1 << fractional_bits)) >= 1 << 23:
        raise ValueError(
            f"positions up to {extent:g} do not fit SPZ's 24-bit fixed point with {fractional_bits} fractional bits"
        )
    fixed = np.round(g.means.astype(np.float64) * _FLIP_POSITION * (1 << fractional_bits)).astype(np.int64)
    fixed &= 0xFFFFFF
    positions = np.stack([fixed & 0xFF, (fixed >> 8) & 0xFF, fixed >> 16], axis=-1).astype(np.uint8)
    alphas = _to_byte(g.opacities.astype(np.float64) * 255.0)
    colors = _to_byte(g.sh[:, 0, :].astype(np.float64) * (COLOR_SCALE * 255.0) + 127.5)
    with np.errstate(divide="ignore"):
        scales = _to_byte((np.log(g.scales.astype(np.float64)) + 10.0) * 16.0)
    q = g.quats.astype(np.float64) * _FLIP_QUAT_WXYZ
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    rotations = _first_three(q) if version == 2 else _smallest_three(q)
    sh = _to_byte(g.sh[:, 1:, :].astype(np.float64) * _FLIP_SH[: _SH_DIM[degree], None] * 128.0 + 128.0)
    blocks = [a.tobytes() for a in (positions, alphas, colors, scales, rotations, sh)]
    if version < _ZSTD_VERSION:
        header = _LEGACY_HEADER.pack(MAGIC, version, n, degree, fractional_bits, 0, 0)
        return gzip.compress(header + b"".join(blocks), mtime=0)
    import zstandard

    streams = [zstandard.ZstdCompressor(level=12).compress(b) for b in blocks if b]
    raw = [b for b in blocks if b]
    header = _HEADER.pack(MAGIC, version, n, degree, fractional_bits, 0, len(streams), _HEADER.size, bytes(12))
    toc = b"".join(struct.pack("<QQ", len(s), len(r)) for s, r in zip(streams, raw))
    return header + toc + b"".join(streams)


def _to_byte(x: np.ndarray) -> np.ndarray:
    """Round to the nearest integer (halves away from zero, as C's round) and clamp to 0..255."""
    x = np.asarray(x, np.float64)
    return np.clip(np.sign(x) * np.floor(np.abs(x) + 0.5), 0, 255).astype(np.uint8)


def _first_three(q_wxyz: np.ndarray) -> np.ndarray:
    """Version 2 rotations: x, y, z of the quaternion with w >= 0, as bytes (x + 1) * 127.5."""
    q = q_wxyz * np.where(q_wxyz[:, :1] < 0, -1.0, 1.0)
    return _to_byte(q[:, 1:] * 127.5 + 127.5)


def _smallest_three(q_wxyz: np.ndarray) -> np.ndarray:
    """Version 3+ rotations: (N, 4) uint8, the little-endian uint32 smallest-three code."""
    xyzw = q_wxyz[:, [1, 2, 3, 0]]
    n = len(xyzw)
    largest = np.argmax(np.abs(xyzw), axis=1)
    negate = xyzw[np.arange(n), largest] < 0
    comp = largest.astype(np.uint32)
    for i in range(4):
        stored = largest != i
        sign = ((xyzw[:, i] < 0) ^ negate).astype(np.uint32)
        magnitude = np.floor(511.0 * np.abs(xyzw[:, i]) / math.sqrt(0.5) + 0.5).astype(np.uint32)
        comp = np.where(stored, (comp << np.uint32(10)) | (sign << np.uint32(9)) | np.minimum(magnitude, 511), comp)
    return comp.astype("<u4").view(np.uint8).reshape(n, 4)
