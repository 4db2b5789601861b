"""INRIA 3DGS PLY files: load_ply and save_ply.

The INRIA layout is one PLY element "vertex" with one float32 property per number:
  x y z [nx ny nz] f_dc_0..2 [f_rest_0..M-1] opacity scale_0..2 rot_0..3
where opacity is a logit, scale_* are natural logs and rot_* is a quaternion w, x, y, z.
f_rest is channel-major: f_rest[c * (K - 1) + j] is SH coefficient j + 1 of colour channel c.

Round trip. load_ply converts each float32 file value v to float32 f(v), with f computed in
float64 (f = sigmoid for opacities, exp for scales). save_ply does not compute an inverse
(logit, log); it searches the float32 numbers for the one whose f is nearest the value to
write, and takes the smallest such number (extrinsplat.io.gaussians.logit_from_opacity,
log_from_scale). So:
  * load_ply(save_ply(g)) == g bit for bit for every g that load_ply returned (each of its
    values has a float32 preimage: the value in the file), and for every g whose values
    have one (every opacity in [0.25, 1] and every scale in [1/e, e] has);
  * other values come back as the nearest value a float32 file can hold: for normal
    float32 values x the relative error is below (1 + |ln x|) * 2^-24, at most 64 ulps
    (scales within 1e-5 of float32's maximum excepted: they come back as 3.40280e38);
  * save_ply(load_ply(save_ply(g))) writes the same bytes as save_ply(g).
These rest on both maps being non-decreasing over every float32 in their ranges (verified
exhaustively over those ranges); the tests check samples of the round trips. They assume
NumPy's float64 exp rounds the same on every platform: one that differs in the last bit could
round a rare value to the neighbouring float32.
The file's own logits are not always reproduced: many logits map to one float32 opacity
(every logit above 17.33 gives exactly 1.0), and save_ply writes the smallest of them.
Quaternions are normalised on load unless they are already unit to within _UNIT_TOL, so
normalising again never changes them.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import plyfile

from extrinsplat.io.files import open_regular, write_atomically
from extrinsplat.io.gaussians import Gaussians, log_from_scale, logit_from_opacity, opacity_from_logit, scale_from_log

SH_REST_COUNTS = {0: 0, 9: 1, 24: 2, 45: 3}  # number of f_rest_* properties -> SH degree

# A quaternion with | |q| - 1 | <= _UNIT_TOL is unit to float32 precision and kept as it is.
# Rounding a float64-normalised quaternion to float32 leaves | |q| - 1 | <= 2^-24, well inside.
_UNIT_TOL = 2 * float(np.finfo(np.float32).eps)  # 2.4e-7


class PlyFormatError(ValueError):
    """A PLY file that `load_ply` cannot read; the message names the file and the problem."""


class PlyFileNotFoundError(PlyFormatError, FileNotFoundError):
    """The PLY file does not exist (also a FileNotFoundError)."""


# ----------------------------------------------------------------------------------- reading


def load_ply(path: str | os.PathLike) -> Gaussians:
    """Read an INRIA 3DGS PLY file (binary little/big endian or ASCII) into Gaussians.

    Reads the 'vertex' element: x y z, f_dc_0..2, f_rest_* (0, 9, 24 or 45 of them: SH degree
    0..3), opacity (logit), scale_0..2 (natural log), rot_0..3 (quaternion w, x, y, z).
    Normals (nx ny nz) and any other properties are ignored. Values are read as float32.

    Parameters
    ----------
    path : str or PathLike
        The PLY file.

    Returns
    -------
    Gaussians
        means (N, 3) in file units, quats (N, 4) unit length, scales (N, 3) linear (exp of the
        file's), opacities (N,) in [0, 1] (sigmoid of the file's logits), and sh (N, K, 3) with
        K = (degree + 1)^2 and ``sh[:, 0, :]`` = f_dc; all float32.

    Raises
    ------
    PlyFileNotFoundError
        The file does not exist (a PlyFormatError and a FileNotFoundError).
    PlyFormatError
        A ValueError naming the file and the problem: not a regular file, unreadable, not a
        PLY, truncated or with data after the declared elements, no 'vertex' element, missing
        or list properties, a bad f_rest count, NaN/inf values, zero quaternions, or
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
    _check_header_counts(path)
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


_MAX_HEADER_BYTES = 1 << 20  # a PLY header longer than this is not a 3DGS file


def _check_header_counts(path: Path) -> None:
    """Refuse element counts that the file cannot hold, before plyfile allocates for them.

    Every row of an element takes at least one byte, so a count above the file's size is
    damage (plyfile would raise OverflowError for counts past int64, or allocate for them).
    """
    try:
        with open_regular(path, 1 << 62, "PLY file") as f:
            size = os.fstat(f.fileno()).st_size
            head = f.read(min(size, _MAX_HEADER_BYTES))
    except PermissionError as e:
        raise PlyFormatError(f"{path}: cannot read file ({e.strerror})") from e
    except ValueError as e:
        raise PlyFormatError(str(e)) from None
    end = head.find(b"end_header")
    if end < 0:
        return  # no header end within the limit: plyfile says what is wrong
    for line in head[:end].split(b"\n"):
        words = line.split()
        if len(words) >= 3 and words[0] == b"element":
            try:
                count = int(words[2])
            except ValueError:
                continue  # plyfile reports a malformed count
            if not 0 <= count <= size:
                name = words[1].decode("ascii", "replace")
                raise PlyFormatError(
                    f"{path}: the header declares {count:,} '{name}' rows, more than a file of {size:,} bytes holds"
                )


def _check_nothing_after_the_elements(path: Path, ply: plyfile.PlyData) -> None:
    """Raise PlyFormatError when data is left after the elements the header declares.

    That happens for a vertex count too small, or a property type that does not match the data
    (rows then misalign).
    """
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
        raise PlyFormatError(f"{path}: {len(rest)} f_rest_* properties; expected 0, 9, 24 or 45 (SH degree 0..3)")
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
            f"{path}: rotation quaternion (rot_0..3) is zero in {zero.size} of {len(q)} rows (first: row {zero[0]})"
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
    Logits and log-scales are the float32 numbers that `load_ply` maps back to g's values (see
    `logit_from_opacity`), so ``load_ply(save_ply(g)) == g`` bit for bit for Gaussians that came
    from `load_ply`; other values come back as the nearest value a float32 file can hold (at
    most 64 float32 ulps away; see the round-trip notes in the module docstring).

    The file is written to a temporary file in the same folder and then moved into place, so a
    reader never sees a partial file.

    Parameters
    ----------
    path : str or PathLike
        The file to write.
    g : Gaussians
        The Gaussians (N of them, SH degree 0..3).
    overwrite : bool, optional
        Replace an existing file.

    Raises
    ------
    FileExistsError
        `path` exists and `overwrite` is False.
    ValueError
        g holds values a PLY cannot represent (NaN/inf, opacities outside [0, 1], negative
        scales, zero quaternions).
    IsADirectoryError, FileNotFoundError, PermissionError
        `path` is a folder, its folder does not exist, or it cannot be written there.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: file exists; pass overwrite=True to replace it")
    g._check_values()  # again: an array passed in as contiguous float32 is shared and may have changed since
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
