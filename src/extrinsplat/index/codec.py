r"""Compressed coding of the index's geometric components, the groups G_i = F_i \ C_i.

ExtrinSplat (CVPR 2026), Sec. 3.5 stores each object map's geometric component G_i as the set
of indices of its Gaussians (the foreground F_i of Sec. 3.3 without its neutral points C_i).
Each group's sorted ids are stored in the smallest of (docs/index_format.md)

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

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

EMPTY, RANGE, BITMAP, ELIAS_FANO, VARINT, COMPLEMENT = range(6)
CODEC_NAMES = ("empty", "range", "bitmap", "elias-fano", "varint", "complement elias-fano")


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
    """Payload bytes of each codec that can hold a set of ids.

    Parameters
    ----------
    ids : (k,) int64 array
        Sorted unique non-negative ids.

    Returns
    -------
    dict of int to int
        {codec: payload bytes} for every codec able to hold `ids`: only EMPTY for no ids, only
        RANGE for one unbroken run, else BITMAP, ELIAS_FANO, VARINT and COMPLEMENT.
    """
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
    """Code a set of ids with one codec, by default the one of the smallest payload.

    Parameters
    ----------
    ids : (k,) array of int
        Sorted unique non-negative ids (converted to int64).
    codec : int, optional
        Force this codec (EMPTY, RANGE, BITMAP, ELIAS_FANO, VARINT or COMPLEMENT); it must be one
        that `coded_sizes` lists for `ids`. Ties in size go to the lower codec number.

    Returns
    -------
    codec : int
        The codec used.
    lo : int
        The smallest id (0 for no ids).
    universe : int
        hi - lo + 1, the length of the range the ids lie in (0 for no ids).
    payload : bytes
        The coded ids; `decode_ids(codec, lo, universe, k, payload)` gives them back.

    Raises
    ------
    ValueError
        When `codec` cannot hold these ids.
    """
    ids = np.asarray(ids, np.int64)
    sizes = coded_sizes(ids)
    if codec is None:
        codec = min(sizes, key=lambda c: (sizes[c], c))
    elif codec not in sizes:
        raise ValueError(
            f"codec {CODEC_NAMES[codec]} cannot hold these ids (possible: {[CODEC_NAMES[c] for c in sizes]})"
        )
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
    """The ids that `encode_ids` coded.

    Parameters
    ----------
    codec, lo, universe : int
        As `encode_ids` returned them.
    count : int
        The number of ids k.
    payload : bytes or (bytes,) uint8 array
        The coded ids.

    Returns
    -------
    (count,) int64 array
        The sorted unique ids, from `lo` to `lo + universe - 1`.

    Raises
    ------
    ValueError
        When the payload does not fit the codec, count and range (a corrupt group).
    """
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
    """All groups G_o of an index, coded.

    Object o's payload bytes are ``payload[offsets[o]:offsets[o + 1]]``; decode them with
    `decode_group`.

    Attributes
    ----------
    codecs : (O,) uint8
        The codec of each group (EMPTY ... COMPLEMENT).
    parents : (O,) int32
        -1, or the object whose sorted ids the stored values index into.
    lows : (O,) int64
        The smallest stored value (an id, or a position in the parent's ids).
    universes : (O,) int64
        The length of the range the stored values lie in.
    counts : (O,) int64
        |G_o|, the number of Gaussians in each group.
    offsets : (O + 1,) int64
        Start of each group's payload, and its end.
    payload : (bytes,) uint8
        All payloads, one after the other.
    """

    codecs: np.ndarray
    parents: np.ndarray
    lows: np.ndarray
    universes: np.ndarray
    counts: np.ndarray
    offsets: np.ndarray
    payload: np.ndarray

    @property
    def nbytes(self) -> int:
        """Bytes of the whole table as stored (payload + per-object fields)."""
        return sum(int(getattr(self, f).nbytes) for f in self.__dataclass_fields__)


def _containing_parents(members: sp.csr_matrix) -> np.ndarray:
    """(O,) for each group the smallest other group that contains it (-1 if none).

    Ties in size are broken towards the earlier row so that the parent relation has no cycles.
    """
    m = members.astype(np.int32)
    sizes = np.diff(m.indptr)
    overlap = (m @ m.T).tocoo()
    o, p, shared = overlap.row, overlap.col, overlap.data
    larger = (sizes[p] > sizes[o]) | ((sizes[p] == sizes[o]) & (p < o))
    ok = (o != p) & (shared == sizes[o]) & (sizes[o] > 0) & larger
    parents = np.full(len(sizes), -1, np.int32)
    o, p = o[ok], p[ok]
    order = np.lexsort((p, sizes[p], o))  # per child, the smallest parent first
    o, p = o[order], p[order]
    first = np.r_[True, o[1:] != o[:-1]] if len(o) else np.zeros(0, bool)
    parents[o[first]] = p[first]
    return parents


def encode_groups(members: sp.csr_matrix, relative: bool = True) -> GroupTable:
    """Code every group, each with its smallest codec.

    Parameters
    ----------
    members : (O, N) sparse matrix
        Row o holds group G_o: its non-zero entries (stored zeros are no members, repeated
        entries one). The caller's matrix is left as it was.
    relative : bool, default True
        Let a group contained in another store its positions inside that parent's ids when
        that is smaller; False codes every group on its own.

    Returns
    -------
    GroupTable
        The coded groups.
    """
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
    """The Gaussian ids of one group, its parents decoded first.

    Parameters
    ----------
    table : GroupTable
        The coded groups.
    o : int
        The object row.
    cache : dict, optional
        {row: ids} of groups decoded before; the parents decoded on the way and `o` are added.

    Returns
    -------
    (|G_o|,) int64 array
        The sorted Gaussian ids of G_o (the array held in `cache`: copy it before changing it).

    Raises
    ------
    ValueError
        When a payload does not decode or indexes past its parent's ids.
    """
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
    """The bits any code needs for the groups, each stored on its own.

    Parameters
    ----------
    sizes : sequence of int
        |G_o| of each group.
    n : int
        The number of Gaussians in the scene.

    Returns
    -------
    float
        sum_o log2 C(n, |G_o|): the information-theoretic lower bound for groups of these sizes
        over the scene's own Gaussian order.
    """
    lg = math.lgamma
    return sum((lg(n + 1) - lg(k + 1) - lg(n - k + 1)) / math.log(2) for k in sizes)
