"""The extrinsic index: per object its Gaussian ids (compressed), level, nouns, key views and the
nouns' embeddings; one versioned file; text queries.

    idx = build_index(groups, {"L0_3": ["mug", "cup", ...], ...}, encoder, gaussians=g)
    idx.save("scene.xsi"); idx = load_index("scene.xsi"); idx.check_scene(g)
    sel = query(idx, "tea cup", encoder)        # sel.objects, sel.scores, sel.gaussians

Group coding (docs/index_format.md): each group's sorted ids are stored in the smallest of
  RANGE       ids are one run lo..lo+k-1: no payload
  BITMAP      one bit per id in [lo, hi]
  ELIAS_FANO  ids - lo in [0, u), u = hi - lo + 1: k low parts of l = floor(log2(u / k)) bits,
              then the high parts as a unary bit vector of k + ((u - 1) >> l) + 1 bits, one bit
              stream
  VARINT      gaps ids[i+1] - ids[i] - 1 as LEB128 bytes
  COMPLEMENT  Elias-Fano of the ids in [lo, hi] that are NOT in the group (dense groups)
and a group contained in a larger one (a part inside its whole) may instead store the positions
of its ids inside that parent's sorted ids, coded the same way. Parents are always larger (or
equal and earlier), so decoding in order of decreasing size never needs an undecoded parent.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import scipy.sparse as sp

from .fileio import DamagedNpzError, read_npz, write_atomically

FORMAT = "extrinsplat-index"
VERSION = 1
# Gaussian ids are int32 in the groups' CSR matrices
MAX_GAUSSIANS = np.iinfo(np.int32).max
# the group table's members in the file, each "group_" + name
_TABLE_FIELDS = ("codecs", "parents_plus_one", "lows", "universes", "counts", "offsets", "payload")
EMPTY, RANGE, BITMAP, ELIAS_FANO, VARINT, COMPLEMENT = range(6)
CODEC_NAMES = ("empty", "range", "bitmap", "elias-fano", "varint", "complement elias-fano")


class IndexFileError(ValueError):
    """An index file that cannot be read: not an index, corrupt, or from a newer version."""


class SceneMismatchError(ValueError):
    """An index used with a scene other than the one it was built for."""


class EncoderMismatchError(ValueError):
    """A query encoder other than the one the index was built with."""


# -------------------------------------------------------------------------------------------
# Coding one sorted set of ids


def _ef_low_bits(count: int, universe: int) -> int:
    return int(math.floor(math.log2(universe / count))) if universe > count else 0


def _varint_lengths(values: np.ndarray) -> np.ndarray:
    """LEB128 byte count of each non-negative value."""
    lengths = np.ones(values.shape, np.int64)
    for j in range(1, 10):
        lengths += values >= (np.uint64(1) << np.uint64(7 * j))
    return lengths


def coded_sizes(ids: np.ndarray) -> dict[int, int]:
    """Payload bytes of each codec that can hold the sorted unique ids."""
    k = len(ids)
    if k == 0:
        return {EMPTY: 0}
    universe = int(ids[-1] - ids[0]) + 1
    if universe == k:
        return {RANGE: 0}
    gaps = (np.diff(ids) - 1).astype(np.uint64)
    return {
        BITMAP: -(-universe // 8),
        ELIAS_FANO: _elias_fano_bytes(k, universe),
        VARINT: int(_varint_lengths(gaps).sum()),
        COMPLEMENT: _elias_fano_bytes(universe - k, universe),
    }


def _elias_fano_bytes(k: int, universe: int) -> int:
    low = _ef_low_bits(k, universe)
    return -(-(k * low + k + ((universe - 1) >> low) + 1) // 8)


def encode_ids(ids: np.ndarray, codec: int | None = None) -> tuple[int, int, int, bytes]:
    """Sorted unique int64 ids -> (codec, lo, universe, payload), by default with the codec of
    the smallest payload (`codec` forces one of those that coded_sizes lists)."""
    ids = np.asarray(ids, np.int64)
    sizes = coded_sizes(ids)
    if codec is None:
        codec = min(sizes, key=lambda c: (sizes[c], c))
    elif codec not in sizes:
        raise ValueError(f"codec {CODEC_NAMES[codec]} cannot hold these ids (possible: {[CODEC_NAMES[c] for c in sizes]})")
    if codec == EMPTY:
        return EMPTY, 0, 0, b""
    lo, universe = int(ids[0]), int(ids[-1] - ids[0]) + 1
    x = ids - lo
    if codec == RANGE:
        payload = b""
    elif codec == BITMAP:
        bits = np.zeros(universe, bool)
        bits[x] = True
        payload = np.packbits(bits, bitorder="little").tobytes()
    elif codec == ELIAS_FANO:
        payload = _elias_fano(x, universe)
    elif codec == COMPLEMENT:
        outside = np.ones(universe, bool)
        outside[x] = False
        payload = _elias_fano(np.flatnonzero(outside).astype(np.int64), universe)
    else:
        payload = _varint((np.diff(ids) - 1).astype(np.uint64))
    assert len(payload) == sizes[codec]
    return codec, lo, universe, payload


def _elias_fano(x: np.ndarray, universe: int) -> bytes:
    k = len(x)
    low = _ef_low_bits(k, universe)
    low_bits = ((x[:, None] >> np.arange(low)) & 1).astype(bool).ravel()
    upper = np.zeros(k + ((universe - 1) >> low) + 1, bool)
    upper[(x >> low) + np.arange(k)] = True
    return np.packbits(np.concatenate([low_bits, upper]), bitorder="little").tobytes()


def _varint(values: np.ndarray) -> bytes:
    lengths = _varint_lengths(values)
    starts = np.cumsum(lengths) - lengths
    out = np.zeros(int(lengths.sum()), np.uint8)
    for j in range(int(lengths.max(initial=0))):
        sel = lengths > j
        byte = (values[sel] >> np.uint64(7 * j)) & np.uint64(0x7F)
        more = np.where(lengths[sel] > j + 1, 0x80, 0).astype(np.uint64)
        out[starts[sel] + j] = (byte | more).astype(np.uint8)
    return out.tobytes()


def decode_ids(codec: int, lo: int, universe: int, count: int, payload: bytes | np.ndarray) -> np.ndarray:
    """The sorted int64 ids that encode_ids coded; ValueError when the payload does not fit."""
    buf = np.frombuffer(payload, np.uint8) if isinstance(payload, (bytes, bytearray)) else np.asarray(payload, np.uint8)
    if codec != EMPTY and not 0 < count <= universe:
        raise ValueError(f"{count} ids do not fit a range of {universe}")
    if codec == EMPTY:
        ids = np.zeros(0, np.int64)
    elif codec == RANGE:
        ids = lo + np.arange(count, dtype=np.int64)
    elif codec == BITMAP:
        if len(buf) != -(-universe // 8):
            raise ValueError("bitmap payload of the wrong length")
        ids = lo + np.flatnonzero(np.unpackbits(buf, count=universe, bitorder="little")).astype(np.int64)
    elif codec == ELIAS_FANO:
        ids = lo + _decode_elias_fano(buf, count, universe)
    elif codec == VARINT:
        ids = _decode_varint(buf, lo, count)
    elif codec == COMPLEMENT:
        if count == universe:
            raise ValueError("complement of an empty set (a full range is stored as a range)")
        inside = np.ones(universe, bool)
        inside[_decode_elias_fano(buf, universe - count, universe)] = False
        ids = lo + np.flatnonzero(inside).astype(np.int64)
    else:
        raise ValueError(f"unknown codec {codec}")
    if len(ids) != count or (count and (ids[0] != lo or ids[-1] != lo + universe - 1)):
        raise ValueError("decoded ids do not match the stored count and range")
    if count > 1 and not (np.diff(ids) > 0).all():
        raise ValueError("decoded ids are not increasing")
    return ids


def _decode_elias_fano(buf: np.ndarray, k: int, universe: int) -> np.ndarray:
    low = _ef_low_bits(k, universe)
    upper_len = k + ((universe - 1) >> low) + 1
    if len(buf) != _elias_fano_bytes(k, universe):
        raise ValueError("Elias-Fano payload of the wrong length")
    bits = np.unpackbits(buf, count=k * low + upper_len, bitorder="little")
    lows = (bits[: k * low].reshape(k, low).astype(np.int64) << np.arange(low)).sum(axis=1)
    ones = np.flatnonzero(bits[k * low :])
    if len(ones) != k:
        raise ValueError("Elias-Fano upper bits do not hold the stored count")
    return ((ones - np.arange(k)) << low) | lows


def _decode_varint(buf: np.ndarray, lo: int, k: int) -> np.ndarray:
    if k <= 1 or (len(buf) and buf[-1] >= 0x80):
        if k == 1 and not len(buf):
            return np.array([lo], np.int64)
        raise ValueError("varint payload does not hold the stored count")
    ends = np.flatnonzero(buf < 0x80)
    if len(ends) != k - 1:
        raise ValueError("varint payload does not hold the stored count")
    starts = np.concatenate([[0], ends[:-1] + 1]).astype(np.int64)
    group = np.repeat(np.arange(k - 1), ends - starts + 1)
    shift = (np.arange(len(buf)) - starts[group]) * 7
    if len(shift) and shift.max() > 63:
        raise ValueError("varint value too long")
    terms = (buf & 0x7F).astype(np.uint64) << shift.astype(np.uint64)
    gaps = np.add.reduceat(terms, starts)
    return lo + np.concatenate([[0], np.cumsum(gaps.astype(np.int64) + 1)])


# -------------------------------------------------------------------------------------------
# Coding all groups


@dataclass(frozen=True)
class GroupTable:
    """All groups, coded. Per object o: codec, parent (-1, or the object whose sorted ids the
    stored values index into), lo and universe of the stored values, count |G_o|, and its payload
    bytes payload[offsets[o]:offsets[o+1]]."""

    codecs: np.ndarray  # (O,) uint8
    parents: np.ndarray  # (O,) int32
    lows: np.ndarray  # (O,) int64
    universes: np.ndarray  # (O,) int64
    counts: np.ndarray  # (O,) int64
    offsets: np.ndarray  # (O+1,) int64
    payload: np.ndarray  # (bytes,) uint8

    @property
    def nbytes(self) -> int:
        """Bytes of the whole table as stored (payload + per-object fields)."""
        return sum(int(getattr(self, f).nbytes) for f in self.__dataclass_fields__)


def _containing_parents(members: sp.csr_matrix) -> np.ndarray:
    """(O,) for each group the smallest other group that contains it (-1 if none), with ties in
    size broken towards the earlier row so that the parent relation has no cycles."""
    m = members.astype(np.int32)
    sizes = np.diff(m.indptr)
    overlap = (m @ m.T).tocoo()
    o, p, shared = overlap.row, overlap.col, overlap.data
    ok = (o != p) & (shared == sizes[o]) & (sizes[o] > 0) & ((sizes[p] > sizes[o]) | ((sizes[p] == sizes[o]) & (p < o)))
    parents = np.full(len(sizes), -1, np.int32)
    o, p = o[ok], p[ok]
    order = np.lexsort((p, sizes[p], o))  # per child, the smallest parent first
    o, p = o[order], p[order]
    first = np.r_[True, o[1:] != o[:-1]] if len(o) else np.zeros(0, bool)
    parents[o[first]] = p[first]
    return parents


def encode_groups(members: sp.csr_matrix, relative: bool = True) -> GroupTable:
    """Code every row of an (O, N) boolean sparse matrix: its non-zero entries (stored zeros
    are no members, repeated entries one). The caller's matrix is left as it was."""
    members = sp.csr_matrix(members, dtype=bool, copy=True)
    members.sum_duplicates()  # sorts each row's columns and merges repeats
    members.eliminate_zeros()
    n_objects = members.shape[0]
    parents = _containing_parents(members) if relative else np.full(n_objects, -1, np.int32)
    fields = np.zeros((n_objects, 3), np.int64)
    codecs = np.zeros(n_objects, np.uint8)
    chunks = []
    for o in range(n_objects):
        ids = members.indices[members.indptr[o] : members.indptr[o + 1]].astype(np.int64)
        coded = encode_ids(ids)
        if parents[o] >= 0:
            parent_ids = members.indices[members.indptr[parents[o]] : members.indptr[parents[o] + 1]]
            inside = encode_ids(np.searchsorted(parent_ids, ids).astype(np.int64))
            if len(inside[3]) < len(coded[3]):
                coded = inside
            else:
                parents[o] = -1
        codecs[o], fields[o, 0], fields[o, 1] = coded[0], coded[1], coded[2]
        fields[o, 2] = len(ids)
        chunks.append(coded[3])
    offsets = np.concatenate([[0], np.cumsum([len(c) for c in chunks], dtype=np.int64)]).astype(np.int64)
    payload = np.frombuffer(b"".join(chunks), np.uint8).copy()
    return GroupTable(codecs, parents, fields[:, 0].copy(), fields[:, 1].copy(), fields[:, 2].copy(), offsets, payload)


def decode_group(table: GroupTable, o: int, cache: dict | None = None) -> np.ndarray:
    """Sorted int64 Gaussian ids of object o (parents decoded first, through `cache`)."""
    cache = {} if cache is None else cache
    chain = [o]
    while table.parents[chain[-1]] >= 0 and chain[-1] not in cache:
        chain.append(int(table.parents[chain[-1]]))
    for obj in reversed(chain):
        if obj in cache:
            continue
        values = decode_ids(
            int(table.codecs[obj]),
            int(table.lows[obj]),
            int(table.universes[obj]),
            int(table.counts[obj]),
            table.payload[table.offsets[obj] : table.offsets[obj + 1]],
        )
        parent = int(table.parents[obj])
        if parent >= 0:
            parent_ids = cache[parent]
            if len(values) and values[-1] >= len(parent_ids):
                raise ValueError(f"object {obj} indexes past its parent {parent}")
            values = parent_ids[values]
        cache[obj] = values
    return cache[o]


def information_bound_bits(sizes: Sequence[int], n: int) -> float:
    """sum_o log2 C(n, |G_o|): the bits any code needs for the groups in the scene's own order."""
    lg = math.lgamma
    return sum((lg(n + 1) - lg(k + 1) - lg(n - k + 1)) / math.log(2) for k in sizes)


# -------------------------------------------------------------------------------------------
# The index


def scene_hash(means: np.ndarray) -> str:
    """sha256 of the means as little-endian float32 bytes (hex)."""
    means = np.ascontiguousarray(np.asarray(means), dtype="<f4")
    return hashlib.sha256(means.tobytes()).hexdigest()


def _means_of(scene) -> np.ndarray:
    means = getattr(scene, "means", scene)
    means = np.asarray(means)
    if means.ndim != 2 or means.shape[1] != 3:
        raise TypeError(f"expected Gaussians or an (N, 3) means array, got shape {means.shape}")
    return means


@dataclass(eq=False)
class ExtrinsicIndex:
    """Objects (groups of Gaussian ids with nouns and their embeddings) of one scene.

    object_ids   (O,) "L{level}_{label}"        levels, labels  (O,) int32
    nouns        per object a tuple of nouns    key_views       per object a tuple of view names
    embeddings   (M, dim) float16, M = total nouns, rows of object o at noun_offsets[o]:noun_offsets[o+1]
    encoder_name, dim                            the encoder that made the embeddings
    n_gaussians, means_sha256                    the scene (means_sha256 "" when built without it)
    groups       GroupTable (compressed Gaussian ids)
    """

    object_ids: tuple[str, ...]
    levels: np.ndarray
    labels: np.ndarray
    nouns: tuple[tuple[str, ...], ...]
    key_views: tuple[tuple[str, ...], ...]
    embeddings: np.ndarray
    noun_offsets: np.ndarray
    encoder_name: str
    dim: int
    n_gaussians: int
    means_sha256: str
    groups: GroupTable
    _cache: dict = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return len(self.object_ids)

    def index_of(self, object_id: str) -> int:
        try:
            return self.object_ids.index(object_id)
        except ValueError:
            raise KeyError(f"no object {object_id!r} in this index") from None

    def gaussians(self, o: int | str) -> np.ndarray:
        """Sorted int64 Gaussian ids of object o (row or object id)."""
        o = self.index_of(o) if isinstance(o, str) else int(o)
        if not 0 <= o < len(self):
            raise IndexError(f"object {o} out of range for {len(self)} objects")
        return decode_group(self.groups, o, self._cache).copy()

    def sizes(self) -> np.ndarray:
        """(O,) number of Gaussians in each group."""
        return self.groups.counts.copy()

    def members(self) -> sp.csr_matrix:
        """(O, N) boolean CSR matrix of all groups, decoded."""
        rows = [self.gaussians(o) for o in range(len(self))]
        indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int64)
        indices = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        data = np.ones(len(indices), bool)
        return sp.csr_matrix((data, indices, indptr), shape=(len(self), self.n_gaussians))

    def check_scene(self, scene) -> None:
        """SceneMismatchError unless `scene` (Gaussians or (N, 3) means) is the indexed scene."""
        means = _means_of(scene)
        if len(means) != self.n_gaussians:
            raise SceneMismatchError(
                f"this index is for a scene of {self.n_gaussians:,} Gaussians; the scene given has {len(means):,}"
            )
        if self.means_sha256 and scene_hash(means) != self.means_sha256:
            raise SceneMismatchError(
                f"this index is for another scene: same Gaussian count ({self.n_gaussians:,}) but the means differ "
                f"(sha256 {scene_hash(means)[:12]}..., index has {self.means_sha256[:12]}...)"
            )

    def size_report(self) -> dict[str, int]:
        """Bytes held in memory: groups (payload and per-object fields), embeddings, text."""
        text = sum(len(s.encode()) for s in self.object_ids) + sum(len(n.encode()) for ns in self.nouns for n in ns)
        return {
            "group_payload": int(self.groups.payload.nbytes),
            "group_table": int(self.groups.nbytes - self.groups.payload.nbytes),
            "embeddings": int(self.embeddings.nbytes),
            "text": text,
        }

    def save(self, path: str | os.PathLike, overwrite: bool = False) -> Path:
        """Write the index as one .npz file (no pickled objects), atomically."""
        arrays = _to_arrays(self)
        return write_atomically(path, lambda f: np.savez(f, **arrays), overwrite)


def _strings(values: Sequence[str]) -> np.ndarray:
    return np.array(list(values), dtype=f"<U{max([1, *map(len, values)])}")


def _flat(nested: Sequence[Sequence[str]]) -> tuple[np.ndarray, np.ndarray]:
    flat = [s for row in nested for s in row]
    offsets = np.concatenate([[0], np.cumsum([len(row) for row in nested])]).astype(np.int64)
    return _strings(flat), offsets


def _compact(values: np.ndarray) -> np.ndarray:
    """Non-negative integers in the smallest unsigned dtype that holds them (read back as int64)."""
    return values.astype(np.min_scalar_type(int(values.max(initial=0))))


def _to_arrays(idx: ExtrinsicIndex) -> dict[str, np.ndarray]:
    meta = {
        "encoder_name": idx.encoder_name,
        "dim": idx.dim,
        "n_gaussians": idx.n_gaussians,
        "means_sha256": idx.means_sha256,
    }
    nouns, noun_offsets = _flat(idx.nouns)
    views, view_offsets = _flat(idx.key_views)
    g = idx.groups
    return {
        "format": np.array(FORMAT),
        "version": np.array(VERSION, np.int64),
        "meta": np.frombuffer(json.dumps(meta).encode(), np.uint8),
        "object_ids": _strings(idx.object_ids),
        "levels": idx.levels.astype(np.int32),
        "labels": idx.labels.astype(np.int32),
        "nouns": nouns,
        "noun_offsets": noun_offsets,
        "key_views": views,
        "key_view_offsets": view_offsets,
        "embeddings": idx.embeddings.astype(np.float16),
        "group_codecs": g.codecs,
        "group_parents_plus_one": _compact(g.parents.astype(np.int64) + 1),
        "group_lows": _compact(g.lows),
        "group_universes": _compact(g.universes),
        "group_counts": _compact(g.counts),
        "group_offsets": _compact(g.offsets),
        "group_payload": g.payload,
    }


def load_index(path: str | os.PathLike) -> ExtrinsicIndex:
    """Read a file written by ExtrinsicIndex.save; IndexFileError naming the file and the problem
    when it is not an index, is corrupt (every group is decoded and checked), or is newer."""
    path = Path(path)
    try:
        arrays = read_npz(path)
    except FileNotFoundError:
        raise IndexFileError(f"{path}: index file not found") from None
    except DamagedNpzError as e:
        raise IndexFileError(f"{path}: corrupt index file ({e})") from None
    except (ValueError, OSError) as e:
        raise IndexFileError(f"{path}: not an index file ({e})") from None
    try:
        return _from_arrays(arrays)
    except IndexFileError as e:
        raise IndexFileError(f"{path}: {e}") from None
    except (KeyError, ValueError, TypeError, IndexError, RecursionError) as e:
        raise IndexFileError(f"{path}: corrupt index file ({type(e).__name__}: {e})") from None
    except MemoryError:
        raise IndexFileError(f"{path}: corrupt index file (its groups need more memory than there is)") from None


def _from_arrays(a: dict[str, np.ndarray]) -> ExtrinsicIndex:
    if "format" not in a or a["format"].shape != () or str(a["format"]) != FORMAT:
        raise IndexFileError(f"not an {FORMAT} file")
    version = int(a["version"])
    if version > VERSION:
        raise IndexFileError(
            f"written with index format version {version}; this extrinsplat reads up to version {VERSION}: upgrade extrinsplat"
        )
    if version < 1:
        raise IndexFileError(f"unknown index format version {version}")
    meta = json.loads(a["meta"].tobytes().decode())
    if not isinstance(meta, dict):
        raise IndexFileError("its metadata is not a JSON object")
    for name in ("object_ids", "nouns", "key_views"):
        if a[name].dtype.kind != "U" or a[name].ndim != 1:
            raise IndexFileError(f"{name} are stored as {a[name].dtype} of shape {a[name].shape}, expected a list of text")
    for name in ("levels", "labels", "noun_offsets", "key_view_offsets", *(f"group_{f}" for f in _TABLE_FIELDS)):
        if a[name].dtype.kind not in "iu":
            raise IndexFileError(f"{name} are stored as {a[name].dtype}, expected integers")
    object_ids = tuple(str(s) for s in a["object_ids"])
    if len(set(object_ids)) != len(object_ids):
        raise IndexFileError("an object id appears twice")
    n_objects = len(object_ids)
    nouns = _unflat(a["nouns"], a["noun_offsets"], n_objects, "nouns")
    views = _unflat(a["key_views"], a["key_view_offsets"], n_objects, "key views")
    dim = int(meta["dim"])
    embeddings = a["embeddings"]
    if embeddings.dtype != np.float16 or embeddings.shape != (len(a["nouns"]), dim):
        raise IndexFileError(f"embeddings have shape {embeddings.shape} {embeddings.dtype}, expected ({len(a['nouns'])}, {dim}) float16")
    if not np.isfinite(embeddings).all():
        raise IndexFileError("embeddings hold NaN or infinite values")
    table = GroupTable(
        a["group_codecs"].astype(np.uint8),
        a["group_parents_plus_one"].astype(np.int64).astype(np.int32) - 1,
        a["group_lows"].astype(np.int64),
        a["group_universes"].astype(np.int64),
        a["group_counts"].astype(np.int64),
        a["group_offsets"].astype(np.int64),
        a["group_payload"].astype(np.uint8),
    )
    n = int(meta["n_gaussians"])
    if not 0 <= n <= MAX_GAUSSIANS:
        raise IndexFileError(f"n_gaussians {n} is outside [0, {MAX_GAUSSIANS}]")
    _check_table(table, n_objects, n)
    for arr, name in ((a["levels"], "levels"), (a["labels"], "labels")):
        if arr.shape != (n_objects,):
            raise IndexFileError(f"{name} has shape {arr.shape}, expected ({n_objects},)")
    return ExtrinsicIndex(
        object_ids, a["levels"].astype(np.int32), a["labels"].astype(np.int32), nouns, views, embeddings,
        a["noun_offsets"].astype(np.int64), str(meta["encoder_name"]), dim, n, str(meta["means_sha256"]), table,
    )


def _unflat(flat: np.ndarray, offsets: np.ndarray, n_objects: int, what: str) -> tuple[tuple[str, ...], ...]:
    if offsets.shape != (n_objects + 1,) or offsets[0] != 0 or offsets[-1] != len(flat) or np.any(np.diff(offsets) < 0):
        raise IndexFileError(f"{what} offsets do not fit {n_objects} objects and {len(flat)} entries")
    strings = [str(s) for s in flat]
    return tuple(tuple(strings[offsets[o] : offsets[o + 1]]) for o in range(n_objects))


def _check_table(t: GroupTable, n_objects: int, n: int) -> None:
    for name in ("codecs", "parents", "lows", "universes", "counts"):
        if getattr(t, name).shape != (n_objects,):
            raise IndexFileError(f"group {name} has shape {getattr(t, name).shape}, expected ({n_objects},)")
    if t.offsets.shape != (n_objects + 1,) or t.offsets[0] != 0 or t.offsets[-1] != len(t.payload) or np.any(np.diff(t.offsets) < 0):
        raise IndexFileError("group payload offsets do not fit the payload")
    _check_ranges(t, n)
    cache: dict = {}
    for o in np.lexsort((np.arange(n_objects), -t.counts)):  # parents before children
        p = int(t.parents[o])
        if p >= n_objects or (p >= 0 and p not in cache):
            raise IndexFileError(f"group {o} has an invalid parent {p}")
        try:
            ids = decode_group(t, int(o), cache)
        except ValueError as e:
            raise IndexFileError(f"group {o} does not decode: {e}") from None
        if len(ids) and (ids[0] < 0 or ids[-1] >= n):
            raise IndexFileError(f"group {o} holds Gaussian ids outside [0, {n})")


def _check_ranges(t: GroupTable, n: int) -> None:
    """Every group's fields must be consistent before anything is decoded (decoding allocates by
    them): a valid parent, counts that fit their range, and stored values within [0, n) (or
    within the parent's ids)."""
    n_objects = len(t.parents)
    rows = np.arange(n_objects)
    has_parent = t.parents >= 0
    parent = np.where(has_parent & (t.parents < n_objects), t.parents, 0)
    limit = np.where(has_parent, t.counts[parent], n)
    empty = t.codecs == EMPTY
    problems = (
        (has_parent & ((t.parents >= n_objects) | (t.parents == rows) | (t.counts[parent] < t.counts)),
         lambda o: f"has an invalid parent {t.parents[o]}"),
        ((t.lows < 0) | (t.universes < 0) | (t.counts < 0), lambda o: "has a negative start, range or count"),
        ((empty & (t.counts != 0)) | (~empty & ((t.counts > t.universes) | (t.counts == 0)))
         | ((t.codecs == RANGE) & (t.counts != t.universes)) | ((t.codecs == COMPLEMENT) & (t.counts == t.universes)),
         lambda o: f"declares {t.counts[o]} ids in a range of {t.universes[o]} ({CODEC_NAMES[t.codecs[o]] if t.codecs[o] < len(CODEC_NAMES) else 'unknown codec'})"),
        (t.lows > limit - t.universes,
         lambda o: f"holds {'positions' if has_parent[o] else 'Gaussian ids'} [{t.lows[o]}, {t.lows[o] + t.universes[o]}) outside [0, {limit[o]})"),
    )  # fmt: skip
    for bad, describe in problems:
        if bad.any():
            o = int(np.flatnonzero(bad)[0])
            raise IndexFileError(f"group {o} {describe(o)}")


# -------------------------------------------------------------------------------------------
# Building


def _clean_nouns(object_id: str, nouns) -> tuple[str, ...]:
    if isinstance(nouns, str) or not isinstance(nouns, Sequence):
        raise TypeError(f"hypotheses[{object_id!r}] must be a list of nouns, got {type(nouns).__name__}")
    bad = [type(n).__name__ for n in nouns if not isinstance(n, str)]
    if bad:
        raise TypeError(f"hypotheses[{object_id!r}] holds a {bad[0]}, expected strings")
    return tuple(n.strip() for n in nouns if n.strip())


def build_index(
    groups,
    hypotheses,
    encoder,
    *,
    gaussians=None,
    n_key_views: int = 3,
    allow_missing: bool = False,
    images=None,
    masks=None,
    n_nouns: int = 5,
    vlm_cache=None,
) -> ExtrinsicIndex:
    """Index the object groups with their nouns.

    groups       ObjectGroups (members (O, N) CSR, levels, labels, object_ids, key_views(o, n), view_names)
    hypotheses   {object id: [nouns]}; every object needs at least one noun unless allow_missing
                 (objects without nouns are kept but never match a query). Or a VLM (anything
                 with describe(images, prompt) -> str, see extrinsplat.semantics), which is then
                 asked for n_nouns nouns per object about its n_key_views key views, the object
                 outlined in green: `images` and `masks` give, per view index (a sequence or a
                 callable), the (H, W, 3) photo and the (L, H, W) label images the groups came
                 from; vlm_cache, a directory, keeps the answers so that a rerun asks nothing twice.
                 Objects the VLM fails on are an error unless allow_missing.
    encoder      a TextEncoder; all nouns are embedded in one call and stored as float16
    gaussians    the scene (Gaussians or (N, 3) means) for the fingerprint; without it only the
                 Gaussian count is checked by check_scene
    """
    if not isinstance(hypotheses, Mapping):
        if not callable(getattr(hypotheses, "describe", None)):
            raise TypeError(
                f"hypotheses must be a mapping {{object id: [nouns]}} or a VLM (with a describe method), "
                f"got {type(hypotheses).__name__}"
            )
        hypotheses = _ask_vlm(groups, hypotheses, images, masks, n_key_views, n_nouns, vlm_cache, allow_missing)
    object_ids = tuple(groups.object_ids)
    unknown = sorted(set(hypotheses) - set(object_ids))
    if unknown:
        raise KeyError(f"hypotheses name {len(unknown)} objects that are not in the groups: {unknown[:5]}")
    nouns = tuple(_clean_nouns(o, hypotheses.get(o, ())) for o in object_ids)
    missing = [o for o, ns in zip(object_ids, nouns) if not ns]
    if missing and not allow_missing:
        raise ValueError(
            f"{len(missing)} objects have no nouns: {missing[:5]}; add them to the hypotheses or pass allow_missing=True"
        )
    flat = [n for ns in nouns for n in ns]
    vectors = np.asarray(encoder.encode(flat), np.float32)
    if vectors.shape != (len(flat), encoder.dim) or not np.all(np.isfinite(vectors)):
        raise ValueError(f"encoder {encoder.name} returned shape {vectors.shape} (or non-finite values), expected ({len(flat)}, {encoder.dim})")
    n = int(groups.n_gaussians)
    means_sha256 = ""
    if gaussians is not None:
        means = _means_of(gaussians)
        if len(means) != n:
            raise SceneMismatchError(f"the groups are over {n:,} Gaussians, the scene given has {len(means):,}")
        means_sha256 = scene_hash(means)
    names = tuple(groups.view_names)
    key_views = tuple(tuple(names[v] for v in groups.key_views(o, n_key_views)) for o in range(len(object_ids)))
    return ExtrinsicIndex(
        object_ids=object_ids,
        levels=np.asarray(groups.levels, np.int32).copy(),
        labels=np.asarray(groups.labels, np.int32).copy(),
        nouns=nouns,
        key_views=key_views,
        embeddings=vectors.astype(np.float16),
        noun_offsets=np.concatenate([[0], np.cumsum([len(ns) for ns in nouns])]).astype(np.int64),
        encoder_name=str(encoder.name),
        dim=int(encoder.dim),
        n_gaussians=n,
        means_sha256=means_sha256,
        groups=encode_groups(groups.members),
    )


def _ask_vlm(groups, vlm, images, masks, n_key_views: int, n_nouns: int, cache, allow_missing: bool) -> dict:
    """build_index's hypotheses from a VLM: every object's key views, outlined, then its nouns."""
    from .semantics.hypotheses import ask_hypotheses
    from .semantics.keyviews import key_view_images

    if images is None or masks is None:
        raise TypeError("with a VLM for hypotheses, build_index needs images= and masks= (per view photos and label images)")
    views = key_view_images(groups, images, masks, n_key_views)
    result = ask_hypotheses(groups, vlm, views, n_nouns, cache=cache)
    if result.failures and not allow_missing:
        shown = "; ".join(f"{f.object_id}: {f.error}" for f in result.failures[:3])
        raise ValueError(
            f"the VLM gave no nouns for {len(result.failures)} of {len(groups.object_ids)} objects ({shown}); "
            "pass allow_missing=True to index them without nouns, or vlm_cache= to keep the answers and retry"
        )
    return result.hypotheses


# -------------------------------------------------------------------------------------------
# Querying


@dataclass(frozen=True)
class Selection:
    """The answer to one text query: matched objects best first, each with its score (the
    cosine of the query and its best noun) and that noun, and the sorted union of their Gaussians."""

    text: str
    objects: np.ndarray  # (K,) int64 object rows
    object_ids: tuple[str, ...]
    scores: np.ndarray  # (K,) float32
    nouns: tuple[str, ...]
    gaussians: np.ndarray  # sorted unique int64

    def __len__(self) -> int:
        return len(self.objects)


def object_scores(index: ExtrinsicIndex, query_vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, O) best cosine of each query with each object's nouns (-inf for an object without
    nouns), and (T, O) the row of that best noun. One (T, D) x (D, M) product for all queries."""
    sims = query_vectors.astype(np.float32) @ index.embeddings.astype(np.float32).T  # (T, M)
    counts = np.diff(index.noun_offsets)
    has = counts > 0
    scores = np.full((len(query_vectors), len(index)), -np.inf, np.float32)
    best = np.full((len(query_vectors), len(index)), -1, np.int64)
    if sims.shape[1]:
        starts = index.noun_offsets[:-1][has]
        scores[:, has] = np.maximum.reduceat(sims, starts, axis=1)
        owner = np.repeat(np.arange(len(index)), counts)
        # the best noun's row: the first noun of the object reaching its max
        is_max = sims == scores[:, owner]
        rows = np.where(is_max, np.arange(sims.shape[1]), sims.shape[1])
        best[:, has] = np.minimum.reduceat(rows, starts, axis=1)
    return scores, best


def query(
    index: ExtrinsicIndex,
    text: str | Sequence[str],
    encoder,
    threshold: float | None = None,
    top_k: int | None = None,
    best_if_none: bool = False,
) -> Selection | list[Selection]:
    """Objects whose best noun has cosine > threshold with the text (paper's rule).

    threshold     η; None: the encoder's default_threshold (unless top_k alone is given)
    top_k         keep the k best; with threshold None, the k best regardless of η (ranking mode)
    best_if_none  when nothing passes η, answer the single best object instead of nothing
    A list of texts gives a list of Selections (one matrix product for all)."""
    if encoder.name != index.encoder_name or encoder.dim != index.dim:
        raise EncoderMismatchError(
            f"the index was built with the encoder {index.encoder_name!r} (dim {index.dim}); "
            f"the query encoder is {encoder.name!r} (dim {encoder.dim}): use the same encoder"
        )
    if top_k is not None and (not isinstance(top_k, (int, np.integer)) or top_k < 1):
        raise ValueError(f"top_k must be a positive integer, got {top_k!r}")
    if threshold is not None and not -1.0 <= float(threshold) <= 1.0:  # a cosine; NaN fails too
        raise ValueError(f"threshold must be a cosine in [-1, 1], got {threshold}")
    single = isinstance(text, str)
    texts = [text] if single else list(text)
    eta = None if (threshold is None and top_k is not None) else float(encoder.default_threshold if threshold is None else threshold)
    scores, best = object_scores(index, np.asarray(encoder.encode(texts), np.float32))
    flat_nouns = [n for ns in index.nouns for n in ns]
    answers = [_select(index, t, s, b, eta, top_k, best_if_none, flat_nouns) for t, s, b in zip(texts, scores, best)]
    return answers[0] if single else answers


def _select(index, text, scores, best, eta, top_k, best_if_none, flat_nouns) -> Selection:
    valid = np.isfinite(scores)
    passing = valid & (scores > eta) if eta is not None else valid
    if not passing.any() and best_if_none and valid.any():
        passing = scores == scores[valid].max()
        passing &= np.cumsum(passing) == 1  # one object
    objects = np.flatnonzero(passing)
    objects = objects[np.lexsort((objects, -scores[objects]))]  # best first, ties by row
    if top_k is not None:
        objects = objects[:top_k]
    parts = [index.gaussians(o) for o in objects]
    union = np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)
    return Selection(
        text=text,
        objects=objects.astype(np.int64),
        object_ids=tuple(index.object_ids[o] for o in objects),
        scores=scores[objects].astype(np.float32),
        nouns=tuple(flat_nouns[best[o]] for o in objects),
        gaussians=union.astype(np.int64),
    )
