"""Gaussians: the trained 3DGS scene as plain NumPy arrays, and INRIA PLY I/O.

Conventions (see docs/concepts.md):
  means      (N, 3) float32  world positions
  quats      (N, 4) float32  rotation quaternions w, x, y, z, unit length
  scales     (N, 3) float32  linear standard deviations along the local axes (the PLY stores log)
  opacities  (N,)   float32  in (0, 1) (the PLY stores logits)
  sh         (N, K, 3) float32, K = (degree + 1)^2; sh[:, 0] is the DC term
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import plyfile

from .fileio import write_atomically

SH_COUNTS = {1: 0, 4: 1, 9: 2, 16: 3}  # number of SH coefficients -> degree


@dataclass(frozen=True, eq=False)
class Gaussians:
    """A set of 3D Gaussians. Arrays are stored C-contiguous float32; see the module docstring."""

    means: np.ndarray
    quats: np.ndarray
    scales: np.ndarray
    opacities: np.ndarray
    sh: np.ndarray

    def __post_init__(self) -> None:
        for name in ("means", "quats", "scales", "opacities", "sh"):
            # read-only views: values are checked once, here, and caches (the GPU's uploaded
            # copy) may key on the arrays; edits make new Gaussians (replace, subset, edit.*)
            array = np.ascontiguousarray(getattr(self, name), dtype=np.float32).view()
            array.setflags(write=False)
            object.__setattr__(self, name, array)
        n = self.means.shape[0] if self.means.ndim == 2 else -1
        expected = {
            "means": (n, 3),
            "quats": (n, 4),
            "scales": (n, 3),
            "opacities": (n,),
        }
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(
                    f"Gaussians.{name} must have shape {shape} (N = {n}), got {getattr(self, name).shape}"
                )
        if self.sh.ndim != 3 or self.sh.shape[0] != n or self.sh.shape[2] != 3 or self.sh.shape[1] not in SH_COUNTS:
            raise ValueError(
                f"Gaussians.sh must have shape (N, K, 3) with N = {n} and K in 1, 4, 9, 16; got {self.sh.shape}"
            )
        self._check_values()

    def _check_values(self) -> None:
        """ValueError for values the rasterizer would turn into silent garbage (and a PLY could
        not hold): NaN/inf, negative scales, opacities outside [0, 1], zero quaternions."""
        for name in ("means", "quats", "scales", "opacities", "sh"):
            bad = int(np.count_nonzero(~np.isfinite(getattr(self, name))))
            if bad:
                raise ValueError(f"Gaussians.{name} has {bad} NaN/inf values")
        if len(self) == 0:
            return
        if self.scales.min() < 0:
            raise ValueError(f"Gaussians.scales must be >= 0 (linear, not log), got min {self.scales.min():g}")
        if self.opacities.min() < 0 or self.opacities.max() > 1:
            raise ValueError(
                "Gaussians.opacities must be in [0, 1] (not logits), got "
                f"[{self.opacities.min():g}, {self.opacities.max():g}]"
            )
        zero = int(np.count_nonzero(~np.any(self.quats, axis=1)))
        if zero:
            raise ValueError(f"Gaussians.quats has {zero} zero quaternions")

    def __len__(self) -> int:
        return self.means.shape[0]

    @property
    def sh_degree(self) -> int:
        """Spherical-harmonics degree (0..3)."""
        return SH_COUNTS[self.sh.shape[1]]

    def subset(self, index) -> "Gaussians":
        """The Gaussians selected by `index` (an index array or a boolean mask), in that order."""
        index = np.asarray(index)
        if index.dtype == bool and index.shape != (len(self),):
            raise ValueError(f"boolean mask must have shape ({len(self)},), got {index.shape}")
        return Gaussians(
            self.means[index], self.quats[index], self.scales[index], self.opacities[index], self.sh[index]
        )

    def replace(self, **arrays) -> "Gaussians":
        """A copy with some arrays replaced, e.g. g.replace(means=new_means)."""
        fields = {name: getattr(self, name) for name in ("means", "quats", "scales", "opacities", "sh")}
        unknown = set(arrays) - set(fields)
        if unknown:
            raise TypeError(f"unknown Gaussians fields: {sorted(unknown)}")
        fields.update(arrays)
        return Gaussians(**fields)


def concatenate(parts: list[Gaussians]) -> Gaussians:
    """Join several Gaussian sets (SH degrees are padded with zeros to the largest)."""
    if not parts:
        raise ValueError("concatenate needs at least one Gaussians")
    k = max(p.sh.shape[1] for p in parts)
    sh = [np.pad(p.sh, ((0, 0), (0, k - p.sh.shape[1]), (0, 0))) for p in parts]
    return Gaussians(
        np.concatenate([p.means for p in parts]),
        np.concatenate([p.quats for p in parts]),
        np.concatenate([p.scales for p in parts]),
        np.concatenate([p.opacities for p in parts]),
        np.concatenate(sh),
    )


# ---------------------------------------------------------------------------------------------
# INRIA 3DGS PLY reading and writing
#
# The INRIA layout is one PLY element "vertex" with one float32 property per number:
#   x y z [nx ny nz] f_dc_0..2 [f_rest_0..M-1] opacity scale_0..2 rot_0..3
# where opacity is a logit, scale_* are natural logs and rot_* is a quaternion w, x, y, z.
# f_rest is channel-major: f_rest[c * (K - 1) + j] is SH coefficient j + 1 of colour channel c.
#
# Round trip. load_ply converts each float32 file value v to float32 f(v), with f computed in
# float64 (f = sigmoid for opacities, exp for scales). save_ply does not compute an inverse
# (logit, log); it searches the float32 numbers for the one whose f is nearest the value to
# write, and takes the smallest such number. So:
#   * load_ply(save_ply(g)) == g bit for bit for every g that load_ply returned (each of its
#     values has a float32 preimage: the value in the file), and for every g whose values
#     have one (every opacity in [0.25, 1] and every scale in [1/e, e] has);
#   * other values come back as the nearest value a float32 file can hold: for normal
#     float32 values x the relative error is below (1 + |ln x|) * 2^-24, at most 64 ulps
#     (scales within 1e-5 of float32's maximum excepted: they come back as 3.40280e38);
#   * save_ply(load_ply(save_ply(g))) writes the same bytes as save_ply(g).
# These were checked exhaustively (monotonicity of both maps over every float32 in their
# ranges) and on every 37th/97th float32 (the round trips); the tests check samples.
# They hold for one NumPy build: a platform whose float64 exp differs in the last bit could
# round a rare value to the neighbouring float32.
# The file's own logits are not always reproduced: many logits map to one float32 opacity
# (every logit above 17.33 gives exactly 1.0), and save_ply writes the smallest of them.
# Quaternions are normalised on load unless they are already unit to within _UNIT_TOL, so
# normalising again never changes them.
# ---------------------------------------------------------------------------------------------

SH_REST_COUNTS = {0: 0, 9: 1, 24: 2, 45: 3}  # number of f_rest_* properties -> SH degree

# A quaternion with | |q| - 1 | <= _UNIT_TOL is unit to float32 precision and kept as it is.
# Rounding a float64-normalised quaternion to float32 leaves | |q| - 1 | <= 2^-24, well inside.
_UNIT_TOL = 2 * float(np.finfo(np.float32).eps)  # 2.4e-7
_LOGIT_RANGE = (-120.0, 120.0)  # sigmoid rounds to exactly 0.0 / 1.0 in float32 at these ends
_LOG_SCALE_RANGE = (-120.0, 89.0)  # exp rounds to 0.0 at the low end, overflows at the high end


class PlyFormatError(ValueError):
    """A PLY file that load_ply cannot read; the message names the file and the problem."""


class PlyFileNotFoundError(PlyFormatError, FileNotFoundError):
    """The PLY file does not exist (also a FileNotFoundError)."""


def opacity_from_logit(logits: np.ndarray) -> np.ndarray:
    """Opacities (float32, in [0, 1]) from float32 logits: sigmoid computed in float64.

    Numerically stable for any finite logit, without warnings. After rounding to float32,
    logits above 17.33 give exactly 1.0 and logits below about -104 give exactly 0.0.
    """
    x = np.asarray(logits, dtype=np.float32).astype(np.float64)
    e = np.exp(-np.abs(x))  # in (0, 1]: never overflows
    return np.where(x >= 0, 1.0 / (1.0 + e), e / (1.0 + e)).astype(np.float32)


def scale_from_log(log_scales: np.ndarray) -> np.ndarray:
    """Linear scales (float32) from float32 natural-log scales: exp computed in float64.

    Log-scales above about 88.72 overflow float32 and give inf.
    """
    x = np.asarray(log_scales, dtype=np.float32).astype(np.float64)
    with np.errstate(over="ignore"):
        return np.exp(x).astype(np.float32)


def logit_from_opacity(opacities: np.ndarray) -> np.ndarray:
    """Float32 logits that opacity_from_logit maps to `opacities` (in [0, 1]), or nearest to it.

    Among the float32 logits giving the nearest opacity it returns the smallest, so the result
    depends only on that opacity. Always finite: 1.0 gives about 17.33, 0.0 gives -120.
    """
    return _float32_preimage(opacity_from_logit, opacities, *_LOGIT_RANGE)


def log_from_scale(scales: np.ndarray) -> np.ndarray:
    """Float32 log-scales that scale_from_log maps to `scales` (finite, >= 0), or nearest to it.

    Like logit_from_opacity: the smallest float32 among those giving the nearest scale.
    0.0 gives -120.
    """
    return _float32_preimage(scale_from_log, scales, *_LOG_SCALE_RANGE)


def _float32_to_key(x: np.ndarray) -> np.ndarray:
    """Map float32 values to int64 keys in the same order (consecutive floats, consecutive keys)."""
    bits = np.asarray(x, dtype=np.float32).view(np.int32).astype(np.int64)
    return np.where(bits >= 0, bits, -(bits & 0x7FFFFFFF))


def _key_to_float32(key: np.ndarray) -> np.ndarray:
    """Inverse of _float32_to_key (key 0 gives +0.0)."""
    bits = np.where(key >= 0, key, (-key) | 0x80000000)
    return bits.astype(np.uint32).view(np.float32)


def _smallest_key_reaching(forward, target: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Per target: the key of the smallest float32 x in [lo, hi] with forward(x) >= target.

    `forward` must be non-decreasing and forward(hi) >= every target (bisection on keys).
    """
    klo = np.full(target.shape, _float32_to_key(np.float32(lo)), dtype=np.int64)
    khi = np.full(target.shape, _float32_to_key(np.float32(hi)), dtype=np.int64)
    while np.any(klo < khi):
        mid = (klo + khi) // 2
        reached = forward(_key_to_float32(mid)) >= target
        khi = np.where(reached, mid, khi)
        klo = np.where(reached, klo, mid + 1)
    return klo


def _float32_preimage(forward, values, lo: float, hi: float) -> np.ndarray:
    """Per value: the smallest float32 x in [lo, hi] whose forward(x) is nearest the value.

    forward: float32 array -> float32 array, non-decreasing, forward(hi) >= every value.
    """
    target = np.asarray(values, dtype=np.float32).reshape(-1)
    above = _smallest_key_reaching(forward, target, lo, hi)
    below = np.maximum(above - 1, _float32_to_key(np.float32(lo)))
    err_above = np.abs(forward(_key_to_float32(above)).astype(np.float64) - target)
    err_below = np.abs(forward(_key_to_float32(below)).astype(np.float64) - target)
    key = np.where(err_below < err_above, below, above)
    # `below` is the nearest but perhaps not the smallest x giving its value: search again.
    redo = err_below < err_above
    if np.any(redo):
        reached = forward(_key_to_float32(key[redo]))
        key[redo] = _smallest_key_reaching(forward, reached, lo, hi)
    return _key_to_float32(key).reshape(np.shape(values))


# ----------------------------------------------------------------------------------- reading


def load_ply(path: str | os.PathLike) -> Gaussians:
    """Read an INRIA 3DGS PLY file (binary little/big endian or ASCII) into Gaussians.

    Reads the 'vertex' element: x y z, f_dc_0..2, f_rest_* (0, 9, 24 or 45 of them: SH degree
    0..3), opacity (logit), scale_0..2 (natural log), rot_0..3 (quaternion w, x, y, z).
    Normals (nx ny nz) and any other properties are ignored. Values are read as float32.

    Returns Gaussians with means (N,3) in file units, quats (N,4) unit length, scales (N,3)
    linear (exp of the file's), opacities (N,) in [0,1] (sigmoid of the file's logits), and
    sh (N,K,3) with K = (degree+1)^2 and sh[:,0,:] = f_dc.

    Raises PlyFormatError (a ValueError; PlyFileNotFoundError, also a FileNotFoundError, when
    the file is missing) naming the file and the problem: not a PLY, truncated, no 'vertex'
    element, missing properties, a bad f_rest count, NaN/inf values, zero quaternions, or
    log-scales whose exp overflows float32.
    """
    path = Path(path)
    vertex = _read_vertex_element(path)
    columns = _read_columns(path, vertex)
    return Gaussians(
        means=_stack(columns, ["x", "y", "z"]),
        quats=_unit_quaternions(path, _stack(columns, [f"rot_{i}" for i in range(4)])),
        scales=_scales(path, columns),
        opacities=opacity_from_logit(columns["opacity"]),
        sh=_sh_from_columns(columns),
    )


def _read_vertex_element(path: Path) -> plyfile.PlyElement:
    """Parse the file with plyfile and return its 'vertex' element (PlyFormatError otherwise)."""
    if not path.exists():
        raise PlyFileNotFoundError(f"{path}: no such file")
    if not path.is_file():
        raise PlyFormatError(f"{path}: not a regular file")
    try:
        ply = plyfile.PlyData.read(str(path))
    except PermissionError as e:
        raise PlyFormatError(f"{path}: cannot read file ({e.strerror})") from e
    except plyfile.PlyHeaderParseError as e:
        raise PlyFormatError(f"{path}: not a valid PLY file (bad header: {e})") from e
    except plyfile.PlyElementParseError as e:
        raise PlyFormatError(f"{path}: truncated or corrupt PLY data ({e})") from e
    except (plyfile.PlyParseError, ValueError, EOFError, UnicodeDecodeError, MemoryError) as e:
        raise PlyFormatError(f"{path}: cannot parse PLY file ({type(e).__name__}: {e})") from e
    names = [element.name for element in ply.elements]
    if "vertex" not in names:
        raise PlyFormatError(f"{path}: no 'vertex' element (elements: {names or 'none'})")
    _check_nothing_after_the_elements(path, ply)
    return ply["vertex"]


def _check_nothing_after_the_elements(path: Path, ply: plyfile.PlyData) -> None:
    """PlyFormatError when data is left after the elements the header declares: a vertex count
    too small, or a property type that does not match the data (rows then misalign)."""
    with open(path, "rb") as f:
        head = f.read(1 << 20)
        end = head.find(b"end_header")
        if end < 0:
            return  # plyfile parsed it, so the header is longer than this: nothing to compare
        f.seek(head.index(b"\n", end) + 1)
        if ply.text:
            rows = sum(e.count for e in ply.elements)
            left = sum(1 for line in f if line.strip()) - rows
            unit = "lines"
        elif any(isinstance(p, plyfile.PlyListProperty) for e in ply.elements for p in e.properties):
            return  # list rows have no fixed size
        else:
            data = sum(e.count * e.dtype(ply.byte_order).itemsize for e in ply.elements)
            left = os.fstat(f.fileno()).st_size - f.tell() - data
            unit = "bytes"
    if left > 0:
        raise PlyFormatError(
            f"{path}: {left:,} {unit} after the last element the header declares: the header's counts or "
            "property types do not match the data"
        )


def _required_names(names: list[str], path: Path) -> list[str]:
    """The property names load_ply needs, given the names present (checks the f_rest ones)."""
    rest = [n for n in names if re.fullmatch(r"f_rest_\d+", n)]
    if len(rest) not in SH_REST_COUNTS:
        raise PlyFormatError(
            f"{path}: {len(rest)} f_rest_* properties; expected 0, 9, 24 or 45 (SH degree 0..3)"
        )
    base = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"]
    base += [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)]
    return base + [f"f_rest_{i}" for i in range(len(rest))]


def _read_columns(path: Path, vertex: plyfile.PlyElement) -> dict[str, np.ndarray]:
    """The needed properties as float32 (N,) arrays, checked present, scalar and finite."""
    props = {p.name: p for p in vertex.properties}
    needed = _required_names(list(props), path)
    missing = [n for n in needed if n not in props]
    if missing:
        raise PlyFormatError(f"{path}: element 'vertex' lacks properties: {', '.join(missing)}")
    lists = [n for n in needed if isinstance(props[n], plyfile.PlyListProperty)]
    if lists:
        raise PlyFormatError(f"{path}: properties must be scalars, not lists: {', '.join(lists)}")
    columns = {}
    for name in needed:
        with np.errstate(over="ignore"):  # a double beyond float32's range becomes inf: reported
            column = np.array(vertex[name], dtype=np.float32)
        _check_finite(path, name, column)
        columns[name] = column
    return columns


def _check_finite(path: Path, name: str, column: np.ndarray) -> None:
    bad = np.flatnonzero(~np.isfinite(column))
    if bad.size:
        raise PlyFormatError(
            f"{path}: property '{name}' is NaN or inf (or beyond float32 range) in {bad.size} "
            f"of {column.size} rows (first: row {bad[0]})"
        )


def _stack(columns: dict[str, np.ndarray], names: list[str]) -> np.ndarray:
    """Columns side by side: (N, len(names)) float32."""
    return np.stack([columns[n] for n in names], axis=1)


def _unit_quaternions(path: Path, q: np.ndarray) -> np.ndarray:
    """(N,4) float32 quaternions scaled to unit length (in float64); zero ones are an error.

    Quaternions already unit to within _UNIT_TOL are returned unchanged, so that reading a file
    written from loaded Gaussians gives bit-identical quaternions.
    """
    q64 = q.astype(np.float64)
    norm = np.sqrt(np.sum(q64 * q64, axis=1))
    zero = np.flatnonzero(norm == 0)
    if zero.size:
        raise PlyFormatError(
            f"{path}: rotation quaternion (rot_0..3) is zero in {zero.size} of {len(q)} rows "
            f"(first: row {zero[0]})"
        )
    unit = np.abs(norm - 1.0) <= _UNIT_TOL
    return np.where(unit[:, None], q, (q64 / norm[:, None]).astype(np.float32))


def _scales(path: Path, columns: dict[str, np.ndarray]) -> np.ndarray:
    """(N,3) float32 linear scales, exp of scale_0..2; an overflow to inf is an error."""
    scales = scale_from_log(_stack(columns, ["scale_0", "scale_1", "scale_2"]))
    rows = np.flatnonzero(~np.all(np.isfinite(scales), axis=1))
    if rows.size:
        raise PlyFormatError(
            f"{path}: log-scale (scale_0..2) above 88.72 (exp overflows float32) in {rows.size} "
            f"of {len(scales)} rows (first: row {rows[0]})"
        )
    return scales


def _sh_from_columns(columns: dict[str, np.ndarray]) -> np.ndarray:
    """(N,K,3) float32 SH coefficients from f_dc_0..2 and the channel-major f_rest_*."""
    dc = _stack(columns, ["f_dc_0", "f_dc_1", "f_dc_2"])  # (N, 3)
    m = sum(1 for n in columns if n.startswith("f_rest_"))
    rest = _stack(columns, [f"f_rest_{i}" for i in range(m)]) if m else np.zeros((len(dc), 0), np.float32)
    rest = rest.reshape(len(dc), 3, m // 3).transpose(0, 2, 1)  # (N, K-1, 3)
    return np.concatenate([dc[:, None, :], rest], axis=1)


# ----------------------------------------------------------------------------------- writing


def save_ply(path: str | os.PathLike, g: Gaussians, *, overwrite: bool = False) -> None:
    """Write Gaussians as a binary little-endian INRIA 3DGS PLY file.

    Properties, all float32, in this order: x y z nx ny nz (normals written as 0) f_dc_0..2
    f_rest_0..3*(K-1)-1 (channel-major) opacity (logit) scale_0..2 (natural log) rot_0..3.
    Logits and log-scales are the float32 numbers that load_ply maps back to g's values (see
    logit_from_opacity), so load_ply(save_ply(g)) == g bit for bit for Gaussians that came from
    load_ply; other values come back as the nearest value a float32 file can hold (at most
    64 float32 ulps away; see the round-trip notes at the start of the PLY part of this module).

    The file is written to a temporary file in the same folder and then moved into place, so a
    reader never sees a partial file. Raises FileExistsError if `path` exists and `overwrite`
    is False, and ValueError if g holds values a PLY cannot represent (NaN/inf, opacities
    outside [0,1], negative scales, zero quaternions).
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: file exists; pass overwrite=True to replace it")
    g._check_values()  # again: the arrays may have been changed in place since construction
    ply = plyfile.PlyData([plyfile.PlyElement.describe(_vertex_records(g), "vertex")], byte_order="<")
    write_atomically(path, ply.write, overwrite)


def _vertex_names(sh_count: int) -> list[str]:
    """INRIA property names, in file order, for K = sh_count SH coefficients per channel."""
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * (sh_count - 1))]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    return names


def _vertex_records(g: Gaussians) -> np.ndarray:
    """Structured (N,) little-endian float32 array, one field per INRIA property."""
    n, k = len(g), g.sh.shape[1]
    rest = g.sh[:, 1:, :].transpose(0, 2, 1).reshape(n, 3 * (k - 1))  # channel-major
    table = np.concatenate(
        [
            g.means,
            np.zeros((n, 3), np.float32),
            g.sh[:, 0, :],
            rest,
            logit_from_opacity(g.opacities)[:, None],
            log_from_scale(g.scales),
            g.quats,
        ],
        axis=1,
    )
    dtype = np.dtype([(name, "<f4") for name in _vertex_names(k)])
    return np.ascontiguousarray(table, dtype="<f4").view(dtype).reshape(n)
