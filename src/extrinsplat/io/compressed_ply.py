"""SuperSplat / PlayCanvas compressed PLY: load_compressed_ply and save_compressed_ply.

The format (playcanvas/splat-transform, src/lib/readers/decompress-ply.ts and
src/lib/writers/write-compressed-ply.ts) is a binary little-endian PLY with these elements:

  chunk   ceil(N / 256) rows of float32: min_x min_y min_z max_x max_y max_z, min_scale_x..z,
          max_scale_x..z (log scales), and optionally min_r min_g min_b max_r max_g max_b
          (18 properties; the older 12-property table has no colour bounds)
  vertex  N rows of uint32: packed_position, packed_rotation, packed_scale, packed_color
  sh      optional, N rows of uint8 f_rest_0..M-1 (M = 9, 24 or 45), channel-major as in INRIA

Splat i belongs to chunk i // 256. Within its chunk a value is lerp(min, max, t) with t an
unsigned fraction of 2^bits - 1:
  packed_position  x 11 bits (31..21), y 10 bits (20..11), z 11 bits (10..0)
  packed_scale     the same layout over the log scales
  packed_rotation  bits 31..30: index (in rot_0..3 = w, x, y, z) of the largest-magnitude
                   component, made positive and left out; then the other three in order, 10 bits
                   each, stored as c / sqrt(2) + 0.5 (so c in [-1/sqrt2, 1/sqrt2])
  packed_color     r, g, b, opacity 8 bits each (31..24, 23..16, 15..8, 7..0): colour
                   c = lerp(min_c, max_c, t) (t itself without colour bounds) is SH DC
                   (c - 0.5) / SH_C0; the opacity byte is sigmoid(logit) * 255, i.e. the opacity
  sh               byte b is (b + 0.5) / 256 * 8 - 4 (0 gives -4, 255 gives +4)

Quantisation steps (the largest error of a decoded value is half a step, one step for SH):
position (max - min) / 2047 (x, z) or / 1023 (y) per chunk; log scale the same over the log
bounds; rotation components sqrt(2) / 1023 (about 0.0014); colour (max_c - min_c) / 255 per chunk,
in SH units / SH_C0; opacity 1 / 255; SH 8 / 256 = 1 / 32.

save_compressed_ply keeps the splats' order (the reference writer sorts them in Morton order
first, which tightens the chunk bounds; this project's indices name Gaussians by position, so
the order is kept: sort before writing for smaller errors).
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path

import numpy as np

from extrinsplat.io.files import write_atomically
from extrinsplat.io.gaussians import SH_COUNTS, Gaussians, scale_from_log
from extrinsplat.io.packed import (
    SH_C0,
    SplatFormatError,
    check_finite,
    check_writable,
    make_gaussians,
    open_regular,
    read_exact,
    unit_quaternions,
)

CHUNK_SIZE = 256
_MAX_HEADER = 1 << 16  # bytes; a PLY header longer than this is refused

_POSITION_BOUNDS = ["min_x", "min_y", "min_z", "max_x", "max_y", "max_z"]
_SCALE_BOUNDS = ["min_scale_x", "min_scale_y", "min_scale_z", "max_scale_x", "max_scale_y", "max_scale_z"]
_COLOR_BOUNDS = ["min_r", "min_g", "min_b", "max_r", "max_g", "max_b"]
_PACKED = ["packed_position", "packed_rotation", "packed_scale", "packed_color"]
_SCALE_CLAMP = 20.0  # log-scale bounds are clamped to [-20, 20] (zero or huge scales)

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


# ----------------------------------------------------------------------------------- header


def read_ply_header(path: Path) -> tuple[list[tuple[str, int, list[tuple[str, str]]]], str, int]:
    """Parse a PLY header: its elements [(name, count, [(property, numpy type)])], format and length.

    Parameters
    ----------
    path : Path
        The PLY file (a regular file).

    Returns
    -------
    elements : list of (str, int, list of (str, str))
        Element name, row count and scalar properties with their NumPy type codes ("u4", ...).
    format : str
        "binary_little_endian", "binary_big_endian" or "ascii".
    header_bytes : int
        Length of the header, through the newline after ``end_header``.

    Raises
    ------
    SplatFormatError
        Not a PLY file, no ``end_header`` within 64 KiB, or a malformed line. List properties
        are reported as properties of type "list" (a packed format has none).
    """
    f, _ = open_regular(path)
    with f:
        head = f.read(_MAX_HEADER)
    if not head.startswith(b"ply\n") and not head.startswith(b"ply\r\n"):
        raise SplatFormatError(f"{path}: not a PLY file (no 'ply' magic line)")
    end = head.find(b"end_header")
    newline = head.find(b"\n", end) if end >= 0 else -1
    if newline < 0:
        raise SplatFormatError(f"{path}: PLY header has no end_header within {_MAX_HEADER:,} bytes")
    try:
        lines = head[:newline].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise SplatFormatError(f"{path}: PLY header is not ASCII text") from None
    fmt, elements = "", []
    for number, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info", "end_header"):
            continue
        if words[0] == "format" and len(words) == 3:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements and len(words) >= 3:
            if words[1] == "list":
                elements[-1][2].append((words[-1], "list"))
            elif words[1] in _PLY_TYPES and len(words) == 3:
                elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise SplatFormatError(f"{path}: PLY header line {number} has an unknown property type: {line!r}")
        else:
            raise SplatFormatError(f"{path}: PLY header line {number} is malformed: {line!r}")
    if fmt not in ("binary_little_endian", "binary_big_endian", "ascii"):
        raise SplatFormatError(f"{path}: PLY header has no valid format line (got {fmt or 'none'!r})")
    return elements, fmt, newline + 1


def is_compressed_ply(elements) -> bool:
    """Whether parsed PLY elements (see `read_ply_header`) are a compressed PLY's: chunk and packed vertex."""
    names = {name: props for name, _, props in elements}
    return "chunk" in names and any(p == "packed_position" for p, _ in names.get("vertex", []))


# ----------------------------------------------------------------------------------- reading


def load_compressed_ply(path: str | os.PathLike) -> Gaussians:
    """Read a SuperSplat / PlayCanvas compressed PLY file into Gaussians.

    Parameters
    ----------
    path : str or PathLike
        The file (``*.compressed.ply`` by convention; the content decides).

    Returns
    -------
    Gaussians
        N Gaussians in file order: means (N, 3) and scales (N, 3, linear) from the chunk bounds,
        quats (N, 4) w, x, y, z unit, opacities (N,) = opacity byte / 255, sh (N, K, 3) with
        K = 1 + (number of f_rest bytes) / 3. All float32. See the module docstring for the
        quantisation.

    Raises
    ------
    SplatFormatError
        Not a regular file, not a compressed PLY (elements, property names or types), counts
        that do not match each other or the file size (truncated or trailing data), NaN or
        inf chunk bounds, or log-scale bounds whose exp overflows float32.
    """
    path = Path(path)
    elements, fmt, header_bytes = read_ply_header(path)
    if not is_compressed_ply(elements):
        raise SplatFormatError(f"{path}: not a compressed PLY (needs elements 'chunk' and 'vertex' with packed_*)")
    if fmt != "binary_little_endian":
        raise SplatFormatError(f"{path}: compressed PLY must be binary_little_endian, got {fmt}")
    tables = _read_elements(path, elements, header_bytes)
    chunk, vertex, sh = tables["chunk"], tables["vertex"], tables.get("sh")
    n = len(vertex)
    bounds = {name: chunk[name].astype(np.float64) for name in chunk.dtype.names}
    for name, values in bounds.items():
        check_finite(path, f"chunk property '{name}'", values)
    row = np.arange(n) // CHUNK_SIZE  # the chunk of each splat

    def lerp(lo: str, hi: str, t: np.ndarray) -> np.ndarray:
        a, b = bounds[lo][row], bounds[hi][row]
        return a * (1.0 - t) + b * t

    position = _unpack_111011(vertex["packed_position"])
    means = np.stack([lerp(f"min_{a}", f"max_{a}", position[:, i]) for i, a in enumerate("xyz")], axis=1)
    scale = _unpack_111011(vertex["packed_scale"])
    log_scales = np.stack([lerp(f"min_scale_{a}", f"max_scale_{a}", scale[:, i]) for i, a in enumerate("xyz")], axis=1)
    scales = scale_from_log(log_scales.astype(np.float32))
    check_finite(path, "scale (exp of the log-scale bounds overflows float32)", scales)
    color = _unpack_8888(vertex["packed_color"])
    if "min_r" in bounds:
        rgb = np.stack([lerp(f"min_{c}", f"max_{c}", color[:, i]) for i, c in enumerate("rgb")], axis=1)
    else:
        rgb = color[:, :3]
    dc = (rgb - 0.5) / SH_C0
    rest = np.zeros((n, 0, 3))
    if sh is not None:
        m = len(sh.dtype.names)
        b = np.stack([sh[f"f_rest_{i}"] for i in range(m)], axis=1).astype(np.float64)
        value = np.where(b == 0, 0.0, np.where(b == 255, 1.0, (b + 0.5) / 256.0))
        rest = ((value - 0.5) * 8.0).reshape(n, 3, m // 3).transpose(0, 2, 1)  # channel-major in the file
    return make_gaussians(
        path,
        means=means.astype(np.float32),
        quats=_unpack_rotation(vertex["packed_rotation"]),
        scales=scales,
        opacities=color[:, 3].astype(np.float32),
        sh=np.concatenate([dc[:, None, :], rest], axis=1).astype(np.float32),
    )


def _read_elements(path: Path, elements, header_bytes: int) -> dict[str, np.ndarray]:
    """The elements' rows as structured arrays, after checking names, types and the file size."""
    names = [name for name, _, _ in elements]
    if names not in (["chunk", "vertex"], ["chunk", "vertex", "sh"]):
        raise SplatFormatError(f"{path}: compressed PLY elements must be chunk, vertex[, sh]; got {', '.join(names)}")
    expected = {
        "chunk": (_POSITION_BOUNDS + _SCALE_BOUNDS, _POSITION_BOUNDS + _SCALE_BOUNDS + _COLOR_BOUNDS),
        "vertex": (_PACKED,),
    }
    dtypes = {}
    for name, count, props in elements:
        prop_names = [p for p, _ in props]
        if name == "sh":
            allowed = tuple([f"f_rest_{i}" for i in range(3 * (k - 1))] for k in SH_COUNTS if k > 1)
            kind = "u1"
        else:
            allowed = expected[name]
            kind = "f4" if name == "chunk" else "u4"
        if not any(sorted(prop_names) == sorted(a) for a in allowed):
            raise SplatFormatError(
                f"{path}: element '{name}' has properties {', '.join(prop_names) or 'none'}; expected "
                + " or ".join("(" + " ".join(a) + ")" for a in allowed)
            )
        wrong = [p for p, t in props if t != kind]
        if wrong:
            raise SplatFormatError(f"{path}: element '{name}' properties must be {kind}: {', '.join(wrong)}")
        dtypes[name] = (count, np.dtype([(p, "<" + t) for p, t in props]))
    n, n_chunks = dtypes["vertex"][0], dtypes["chunk"][0]
    if n_chunks != math.ceil(n / CHUNK_SIZE):
        raise SplatFormatError(
            f"{path}: {n_chunks:,} chunks for {n:,} splats; expected ceil({n:,} / {CHUNK_SIZE}) = "
            f"{math.ceil(n / CHUNK_SIZE):,}"
        )
    if "sh" in dtypes and dtypes["sh"][0] != n:
        raise SplatFormatError(f"{path}: element 'sh' has {dtypes['sh'][0]:,} rows for {n:,} splats")
    data_bytes = sum(count * dtype.itemsize for count, dtype in dtypes.values())
    size = os.stat(path).st_size
    if size - header_bytes < data_bytes:
        raise SplatFormatError(
            f"{path}: truncated: the header's counts need {data_bytes:,} data bytes, the file holds "
            f"{size - header_bytes:,}"
        )
    if size - header_bytes > data_bytes:
        raise SplatFormatError(
            f"{path}: {size - header_bytes - data_bytes:,} bytes after the last element the header declares"
        )
    f, _ = open_regular(path)
    with f:
        f.seek(header_bytes)
        return {
            name: np.frombuffer(read_exact(f, count * dtype.itemsize, path, f"element '{name}'"), dtype)
            for name, (count, dtype) in dtypes.items()
        }


def _unorm(value: np.ndarray, shift: int, bits: int) -> np.ndarray:
    top = (1 << bits) - 1
    return ((value >> np.uint32(shift)) & np.uint32(top)).astype(np.float64) / top


def _unpack_111011(value: np.ndarray) -> np.ndarray:
    """(N,) uint32 -> (N, 3) fractions in [0, 1]: 11, 10, 11 bits from the top."""
    return np.stack([_unorm(value, 21, 11), _unorm(value, 11, 10), _unorm(value, 0, 11)], axis=1)


def _unpack_8888(value: np.ndarray) -> np.ndarray:
    """(N,) uint32 -> (N, 4) fractions in [0, 1]: four bytes from the top."""
    return np.stack([_unorm(value, s, 8) for s in (24, 16, 8, 0)], axis=1)


def _unpack_rotation(value: np.ndarray) -> np.ndarray:
    """(N,) uint32 smallest-three quaternions -> (N, 4) float32 w, x, y, z, unit length."""
    n = len(value)
    small = np.stack([(_unorm(value, s, 10) - 0.5) * math.sqrt(2.0) for s in (20, 10, 0)], axis=1)
    largest = (value >> np.uint32(30)).astype(np.int64)
    big = np.sqrt(np.maximum(0.0, 1.0 - np.sum(small * small, axis=1)))
    q = np.empty((n, 4))
    slots = np.arange(4)[None, :] != largest[:, None]  # the three stored components, in order
    q[slots] = small.reshape(-1)
    q[np.arange(n), largest] = big
    return unit_quaternions(q)


# ----------------------------------------------------------------------------------- writing


def save_compressed_ply(path: str | os.PathLike, g: Gaussians, *, overwrite: bool = False) -> None:
    """Write Gaussians as a compressed PLY (18-float chunk table; an sh element for degree >= 1).

    Splats keep their order; each run of 256 is one chunk (see the module docstring for the
    quantisation). Log-scale bounds are clamped to [-20, 20]; colours beyond a chunk's bounds
    and SH beyond [-4, 4] are clamped. Written atomically.

    Parameters
    ----------
    path : str or PathLike
        The file to write.
    g : Gaussians
        N Gaussians, SH degree 0..3.
    overwrite : bool, optional
        Replace an existing file.

    Raises
    ------
    FileExistsError
        `path` exists and `overwrite` is False.
    ValueError
        g holds NaN/inf, negative scales or zero quaternions.
    IsADirectoryError, FileNotFoundError, PermissionError
        As for `extrinsplat.io.files.write_atomically`.
    """
    path = Path(path)
    check_writable(path, g, overwrite)
    write_atomically(path, lambda f: f.write(encode_compressed_ply(g)), overwrite)


def encode_compressed_ply(g: Gaussians) -> bytes:
    """The bytes of a compressed PLY file holding `g` (see `save_compressed_ply`)."""
    n, k = len(g), g.sh.shape[1]
    n_chunks = math.ceil(n / CHUNK_SIZE)
    pad = n_chunks * CHUNK_SIZE - n

    def chunked(a: np.ndarray) -> np.ndarray:  # (N, c) -> (chunks, 256, c), the last row repeated
        a = np.asarray(a, np.float64)
        return np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]).reshape(n_chunks, CHUNK_SIZE, -1)

    with np.errstate(divide="ignore"):
        log_scales = np.log(g.scales.astype(np.float64))  # zero scales give -inf: clamped below
    columns = {
        "position": (g.means, None),
        "scale": (log_scales, _SCALE_CLAMP),
        "color": (g.sh[:, 0, :].astype(np.float64) * SH_C0 + 0.5, None),
    }
    table, fractions = [], {}
    for name, (values, clamp) in columns.items():
        if n == 0:
            table += [np.zeros((0, 3)), np.zeros((0, 3))]
            fractions[name] = np.zeros((0, 3))
            continue
        c = chunked(values)
        lo, hi = c.min(axis=1), c.max(axis=1)
        if clamp is not None:
            lo, hi = np.clip(lo, -clamp, clamp), np.clip(hi, -clamp, clamp)
        lo32, hi32 = lo.astype(np.float32).astype(np.float64), hi.astype(np.float32).astype(np.float64)
        table += [lo32, hi32]
        row = np.arange(n) // CHUNK_SIZE
        fractions[name] = _normalise(np.asarray(values, np.float64), lo32[row], hi32[row])
    chunk = np.concatenate(table, axis=1).astype("<f4")  # min xyz, max xyz, min scale, max scale, min rgb, max rgb
    vertex = np.empty((n, 4), "<u4")
    vertex[:, 0] = _pack_111011(fractions["position"])
    vertex[:, 1] = _pack_rotation(g.quats)
    vertex[:, 2] = _pack_111011(fractions["scale"])
    vertex[:, 3] = _pack_8888(np.concatenate([fractions["color"], g.opacities[:, None]], axis=1))
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment Generated by extrinsplat",
        f"element chunk {n_chunks}",
        *[f"property float {p}" for p in _POSITION_BOUNDS + _SCALE_BOUNDS + _COLOR_BOUNDS],
        f"element vertex {n}",
        *[f"property uint {p}" for p in _PACKED],
    ]
    out = io.BytesIO()
    if k > 1:
        rest = g.sh[:, 1:, :].astype(np.float64).transpose(0, 2, 1).reshape(n, 3 * (k - 1))  # channel-major
        sh = np.clip(np.trunc((rest / 8.0 + 0.5) * 256.0), 0, 255).astype(np.uint8)
        header += [f"element sh {n}", *[f"property uchar f_rest_{i}" for i in range(3 * (k - 1))]]
    out.write(("\n".join(header + ["end_header"]) + "\n").encode("ascii"))
    out.write(chunk.tobytes())
    out.write(vertex.tobytes())
    if k > 1:
        out.write(sh.tobytes())
    return out.getvalue()


def _normalise(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(x - lo) / (hi - lo) in [0, 1]; 0 where the range is below 1e-5 (as the reference writer)."""
    span = hi - lo
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(span < 1e-5, 0.0, (x - lo) / np.where(span > 0, span, 1.0))
    return np.where(x <= lo, 0.0, np.where(x >= hi, 1.0, t))


def _pack_unorm(t: np.ndarray, bits: int) -> np.ndarray:
    top = (1 << bits) - 1
    return np.clip(np.floor(np.asarray(t, np.float64) * top + 0.5), 0, top).astype(np.uint32)


def _pack_111011(t: np.ndarray) -> np.ndarray:
    return (_pack_unorm(t[:, 0], 11) << 21) | (_pack_unorm(t[:, 1], 10) << 11) | _pack_unorm(t[:, 2], 11)


def _pack_8888(t: np.ndarray) -> np.ndarray:
    packed = np.zeros(len(t), np.uint32)
    for i, shift in enumerate((24, 16, 8, 0)):
        packed |= _pack_unorm(t[:, i], 8) << np.uint32(shift)
    return packed


def _pack_rotation(quats: np.ndarray) -> np.ndarray:
    """(N, 4) w, x, y, z -> (N,) uint32 smallest-three (largest made positive and left out)."""
    q = np.asarray(quats, np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    largest = np.argmax(np.abs(q), axis=1)
    q = q * np.where(q[np.arange(len(q)), largest] < 0, -1.0, 1.0)[:, None]
    small = q[np.arange(4)[None, :] != largest[:, None]].reshape(len(q), 3)
    packed = largest.astype(np.uint32)
    for i in range(3):
        packed = (packed << np.uint32(10)) | _pack_unorm(small[:, i] * math.sqrt(0.5) + 0.5, 10)
    return packed
