r"""The extrinsic semantic index in memory and on disk: `ExtrinsicIndex`, one versioned file.

ExtrinSplat (CVPR 2026), Sec. 3.5: the index layer L = {(G_i, Q_i)} holds per object group i its
geometric component G_i = F_i \ C_i (the Gaussian ids, coded by `extrinsplat.index.codec`) and its
semantic component Q_i (the CLIP text features of the VLM's nouns, Sec. 3.4), beside the scene
rather than inside it. The file is an uncompressed .npz of plain arrays (docs/index_format.md);
`load_index` checks every field and decodes every group before it answers.

    idx.save("scene.xsi"); idx = load_index("scene.xsi"); idx.check_scene(g)
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from extrinsplat.index.codec import CODEC_NAMES, COMPLEMENT, EMPTY, RANGE, GroupTable, decode_group
from extrinsplat.io.files import DamagedNpzError, read_npz, write_atomically

FORMAT = "extrinsplat-index"
VERSION = 1
# Gaussian ids are int32 in the groups' CSR matrices
MAX_GAUSSIANS = np.iinfo(np.int32).max
# the group table's members in the file, each "group_" + name
_TABLE_FIELDS = ("codecs", "parents_plus_one", "lows", "universes", "counts", "offsets", "payload")


class IndexFileError(ValueError):
    """An index file that cannot be read: not an index, corrupt, or from a newer version."""


class SceneMismatchError(ValueError):
    """An index used with a scene other than the one it was built for."""


class EncoderMismatchError(ValueError):
    """A query encoder other than the one the index was built with."""


def scene_hash(means: np.ndarray) -> str:
    """The fingerprint of a scene, from its Gaussian centres.

    Parameters
    ----------
    means : (N, 3) array
        The Gaussian means.

    Returns
    -------
    str
        sha256 (hex) of the means as little-endian float32 bytes.
    """
    means = np.ascontiguousarray(np.asarray(means), dtype="<f4")
    return hashlib.sha256(means.tobytes()).hexdigest()


def _means_of(scene) -> np.ndarray:
    """The (N, 3) means of Gaussians or of an (N, 3) array; TypeError otherwise."""
    means = getattr(scene, "means", scene)
    means = np.asarray(means)
    if means.ndim != 2 or means.shape[1] != 3:
        raise TypeError(f"expected Gaussians or an (N, 3) means array, got shape {means.shape}")
    return means


@dataclass(eq=False)
class ExtrinsicIndex:
    """The object maps (G_i, Q_i) of one scene (ExtrinSplat, CVPR 2026, Sec. 3.5).

    Made by `extrinsplat.index.build_index` or `load_index`; queried by `extrinsplat.index.query`.

    Attributes
    ----------
    object_ids : tuple of str, (O,)
        "L{level}_{label}" of each object.
    levels, labels : (O,) int32
        The mask level and label each object came from.
    nouns : tuple of tuple of str
        Per object its nouns (the VLM's hypotheses); an object without nouns never matches.
    key_views : tuple of tuple of str
        Per object the names of its key views.
    embeddings : (M, dim) float16
        Q_i of every object, one row per noun, M = total nouns; object o's rows are
        ``noun_offsets[o]:noun_offsets[o + 1]``.
    noun_offsets : (O + 1,) int64
        Start of each object's nouns and embeddings, and their end.
    encoder_name : str
        The text encoder that made the embeddings.
    dim : int
        Its embedding dimension.
    n_gaussians : int
        N, the Gaussians in the scene.
    means_sha256 : str
        `scene_hash` of the scene's means, or "" when built without the scene.
    groups : GroupTable
        The coded G_i.
    glosses : tuple of tuple of str
        Per object the dictionary definitions of its nouns (`extrinsplat.semantics.lexicon`),
        which the relative rule reads for use queries; empty tuples for an index built without
        them (or read from a file written before they existed).
    gloss_embeddings : (M_g, dim) float16
        Their embeddings by the same encoder, object o's rows ``gloss_offsets[o]:gloss_offsets[o + 1]``.
    gloss_offsets : (O + 1,) int64
        Start of each object's glosses, and their end.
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
    glosses: tuple[tuple[str, ...], ...] = ()
    gloss_embeddings: np.ndarray | None = None
    gloss_offsets: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        n_objects = len(self.object_ids)
        if not self.glosses:
            self.glosses = ((),) * n_objects
            self.gloss_embeddings = np.zeros((0, self.dim), np.float16)
            self.gloss_offsets = np.zeros(n_objects + 1, np.int64)
        if len(self.glosses) != n_objects or self.gloss_offsets.shape != (n_objects + 1,):
            raise ValueError(f"glosses are given for {len(self.glosses)} objects, the index has {n_objects}")
        if self.gloss_embeddings.shape != (int(self.gloss_offsets[-1]), self.dim):
            raise ValueError(
                f"gloss embeddings have shape {self.gloss_embeddings.shape}, "
                f"expected ({int(self.gloss_offsets[-1])}, {self.dim})"
            )

    def __len__(self) -> int:
        return len(self.object_ids)

    def index_of(self, object_id: str) -> int:
        """The row of an object.

        Parameters
        ----------
        object_id : str
            "L{level}_{label}".

        Returns
        -------
        int
            Its row in this index.

        Raises
        ------
        KeyError
            When there is no such object.
        """
        try:
            return self.object_ids.index(object_id)
        except ValueError:
            raise KeyError(f"no object {object_id!r} in this index") from None

    def gaussians(self, o: int | str) -> np.ndarray:
        """The Gaussians G_o of one object.

        Parameters
        ----------
        o : int or str
            The object's row or object id.

        Returns
        -------
        (|G_o|,) int64 array
            Its sorted Gaussian ids (a copy).

        Raises
        ------
        KeyError
            For an unknown object id.
        IndexError
            For a row out of range.
        """
        o = self.index_of(o) if isinstance(o, str) else int(o)
        if not 0 <= o < len(self):
            raise IndexError(f"object {o} out of range for {len(self)} objects")
        return decode_group(self.groups, o, self._cache).copy()

    def sizes(self) -> np.ndarray:
        """The size of each group.

        Returns
        -------
        (O,) int64 array
            |G_o| for every object.
        """
        return self.groups.counts.copy()

    def members(self) -> sp.csr_matrix:
        """All groups, decoded.

        Returns
        -------
        (O, N) bool scipy.sparse.csr_matrix
            Row o holds G_o.
        """
        rows = [self.gaussians(o) for o in range(len(self))]
        indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int64)
        indices = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        data = np.ones(len(indices), bool)
        return sp.csr_matrix((data, indices, indptr), shape=(len(self), self.n_gaussians))

    def check_scene(self, scene) -> None:
        """Check that a scene is the indexed one.

        Parameters
        ----------
        scene : Gaussians or (N, 3) array
            The scene, or its means.

        Raises
        ------
        SceneMismatchError
            When its Gaussian count differs, or its means' `scene_hash` does (checked when the
            index was built with the scene).
        TypeError
            When `scene` has no (N, 3) means.
        """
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
        """Bytes held in memory, by part.

        Returns
        -------
        dict of str to int
            "group_payload" (the coded ids), "group_table" (the per-object fields),
            "embeddings" (of the nouns and the glosses) and "text" (object ids, nouns and glosses,
            UTF-8).
        """
        words = (n for ns in (*self.nouns, *self.glosses) for n in ns)
        text = sum(len(s.encode()) for s in self.object_ids) + sum(len(n.encode()) for n in words)
        return {
            "group_payload": int(self.groups.payload.nbytes),
            "group_table": int(self.groups.nbytes - self.groups.payload.nbytes),
            "embeddings": int(self.embeddings.nbytes + self.gloss_embeddings.nbytes),
            "text": text,
        }

    def save(self, path: str | os.PathLike, overwrite: bool = False) -> Path:
        """Write the index as one .npz file (no pickled objects), atomically.

        Parameters
        ----------
        path : str or os.PathLike
            The file to write.
        overwrite : bool, default False
            Replace an existing file.

        Returns
        -------
        Path
            The file written.

        Raises
        ------
        FileExistsError
            When `path` exists and `overwrite` is False.
        """
        arrays = _to_arrays(self)
        return write_atomically(path, lambda f: np.savez(f, **arrays), overwrite)


# -------------------------------------------------------------------------------------------
# Arrays of the file


def _strings(values: Sequence[str]) -> np.ndarray:
    return np.array(list(values), dtype=f"<U{max([1, *map(len, values)])}")


def _flat(nested: Sequence[Sequence[str]]) -> tuple[np.ndarray, np.ndarray]:
    flat = [s for row in nested for s in row]
    offsets = np.concatenate([[0], np.cumsum([len(row) for row in nested])]).astype(np.int64)
    return _strings(flat), offsets


def _compact(values: np.ndarray) -> np.ndarray:
    """Non-negative integers in the smallest unsigned dtype that holds them (read back as int64)."""
    return values.astype(np.min_scalar_type(int(values.max(initial=0))))


_INDEX_MEMBERS = frozenset(
    (
        "format",
        "version",
        "meta",
        "object_ids",
        "levels",
        "labels",
        "nouns",
        "noun_offsets",
        "key_views",
        "key_view_offsets",
        "embeddings",
        "glosses",
        "gloss_offsets",
        "gloss_embeddings",
        "group_codecs",
        "group_parents_plus_one",
        "group_lows",
        "group_universes",
        "group_counts",
        "group_offsets",
        "group_payload",
    )
)
"""The members of an index file that load_index reads (the arrays _to_arrays writes); the three
gloss members are optional (files written before them have none)."""


def _to_arrays(idx: ExtrinsicIndex) -> dict[str, np.ndarray]:
    meta = {
        "encoder_name": idx.encoder_name,
        "dim": idx.dim,
        "n_gaussians": idx.n_gaussians,
        "means_sha256": idx.means_sha256,
    }
    nouns, noun_offsets = _flat(idx.nouns)
    views, view_offsets = _flat(idx.key_views)
    glosses, gloss_offsets = _flat(idx.glosses)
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
        "glosses": glosses,
        "gloss_offsets": gloss_offsets,
        "gloss_embeddings": idx.gloss_embeddings.astype(np.float16),
        "group_codecs": g.codecs,
        "group_parents_plus_one": _compact(g.parents.astype(np.int64) + 1),
        "group_lows": _compact(g.lows),
        "group_universes": _compact(g.universes),
        "group_counts": _compact(g.counts),
        "group_offsets": _compact(g.offsets),
        "group_payload": g.payload,
    }


def load_index(path: str | os.PathLike) -> ExtrinsicIndex:
    """Read a file written by `ExtrinsicIndex.save`.

    Parameters
    ----------
    path : str or os.PathLike
        The index file.

    Returns
    -------
    ExtrinsicIndex
        The index, every field checked and every group decoded once.

    Raises
    ------
    IndexFileError
        Naming the file and the problem: not found, not an index, corrupt, or written by a newer
        version of the format.
    """
    path = Path(path)
    try:
        arrays = read_npz(path, members=_INDEX_MEMBERS)  # other members are skipped unread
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
            f"written with index format version {version}; this extrinsplat reads up to version {VERSION}: "
            "upgrade extrinsplat"
        )
    if version < 1:
        raise IndexFileError(f"unknown index format version {version}")
    meta = json.loads(a["meta"].tobytes().decode())
    if not isinstance(meta, dict):
        raise IndexFileError("its metadata is not a JSON object")
    for name in ("object_ids", "nouns", "key_views"):
        if a[name].dtype.kind != "U" or a[name].ndim != 1:
            raise IndexFileError(
                f"{name} are stored as {a[name].dtype} of shape {a[name].shape}, expected a list of text"
            )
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
        raise IndexFileError(
            f"embeddings have shape {embeddings.shape} {embeddings.dtype}, expected ({len(a['nouns'])}, {dim}) float16"
        )
    if not np.isfinite(embeddings).all():
        raise IndexFileError("embeddings hold NaN or infinite values")
    glosses, gloss_embeddings, gloss_offsets = _glosses(a, n_objects, dim)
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
        object_ids=object_ids,
        levels=a["levels"].astype(np.int32),
        labels=a["labels"].astype(np.int32),
        nouns=nouns,
        key_views=views,
        embeddings=embeddings,
        noun_offsets=a["noun_offsets"].astype(np.int64),
        encoder_name=str(meta["encoder_name"]),
        dim=dim,
        n_gaussians=n,
        means_sha256=str(meta["means_sha256"]),
        groups=table,
        glosses=glosses,
        gloss_embeddings=gloss_embeddings,
        gloss_offsets=gloss_offsets,
    )


def _glosses(a: dict[str, np.ndarray], n_objects: int, dim: int):
    """The optional gloss members of a file: (glosses, embeddings, offsets), or ((), None, None)."""
    names = ("glosses", "gloss_offsets", "gloss_embeddings")
    present = [n in a for n in names]
    if not any(present):
        return (), None, None
    if not all(present):
        raise IndexFileError(f"it holds {[n for n, p in zip(names, present) if p]} but not all of {list(names)}")
    if a["glosses"].dtype.kind != "U" or a["glosses"].ndim != 1:
        raise IndexFileError(f"glosses are stored as {a['glosses'].dtype} of shape {a['glosses'].shape}, expected text")
    if a["gloss_offsets"].dtype.kind not in "iu":
        raise IndexFileError(f"gloss_offsets are stored as {a['gloss_offsets'].dtype}, expected integers")
    offsets = a["gloss_offsets"].astype(np.int64)
    glosses = _unflat(a["glosses"], offsets, n_objects, "gloss")
    vectors = a["gloss_embeddings"]
    if vectors.dtype != np.float16 or vectors.shape != (len(a["glosses"]), dim):
        expected = f"({len(a['glosses'])}, {dim}) float16"
        raise IndexFileError(f"gloss embeddings have shape {vectors.shape} {vectors.dtype}, expected {expected}")
    if not np.isfinite(vectors).all():
        raise IndexFileError("gloss embeddings hold NaN or infinite values")
    return glosses, vectors, offsets


def _unflat(flat: np.ndarray, offsets: np.ndarray, n_objects: int, what: str) -> tuple[tuple[str, ...], ...]:
    fits = offsets.shape == (n_objects + 1,) and offsets[0] == 0 and offsets[-1] == len(flat)
    if not fits or np.any(np.diff(offsets) < 0):
        raise IndexFileError(f"{what} offsets do not fit {n_objects} objects and {len(flat)} entries")
    strings = [str(s) for s in flat]
    return tuple(tuple(strings[offsets[o] : offsets[o + 1]]) for o in range(n_objects))


# -------------------------------------------------------------------------------------------
# Checks of a group table read from a file


def _check_table(t: GroupTable, n_objects: int, n: int) -> None:
    for name in ("codecs", "parents", "lows", "universes", "counts"):
        if getattr(t, name).shape != (n_objects,):
            raise IndexFileError(f"group {name} has shape {getattr(t, name).shape}, expected ({n_objects},)")
    fits = t.offsets.shape == (n_objects + 1,) and t.offsets[0] == 0 and t.offsets[-1] == len(t.payload)
    if not fits or np.any(np.diff(t.offsets) < 0):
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


def _codec_name(codec: int) -> str:
    return CODEC_NAMES[codec] if codec < len(CODEC_NAMES) else "unknown codec"


def _check_ranges(t: GroupTable, n: int) -> None:
    """Check every group's fields before anything is decoded (decoding allocates by them).

    Each group needs a valid parent, a count that fits its range, and stored values within
    [0, n) (or within the parent's ids).
    """
    n_objects = len(t.parents)
    rows = np.arange(n_objects)
    has_parent = t.parents >= 0
    parent = np.where(has_parent & (t.parents < n_objects), t.parents, 0)
    limit = np.where(has_parent, t.counts[parent], n)
    empty = t.codecs == EMPTY
    bad_parent = has_parent & ((t.parents >= n_objects) | (t.parents == rows) | (t.counts[parent] < t.counts))
    bad_count = (
        (empty & (t.counts != 0))
        | (~empty & ((t.counts > t.universes) | (t.counts == 0)))
        | ((t.codecs == RANGE) & (t.counts != t.universes))
        | ((t.codecs == COMPLEMENT) & (t.counts == t.universes))
    )

    def where(o: int) -> str:
        what = "positions" if has_parent[o] else "Gaussian ids"
        return f"holds {what} [{t.lows[o]}, {t.lows[o] + t.universes[o]}) outside [0, {limit[o]})"

    problems = (
        (bad_parent, lambda o: f"has an invalid parent {t.parents[o]}"),
        ((t.lows < 0) | (t.universes < 0) | (t.counts < 0), lambda o: "has a negative start, range or count"),
        (
            bad_count,
            lambda o: f"declares {t.counts[o]} ids in a range of {t.universes[o]} ({_codec_name(t.codecs[o])})",
        ),
        (t.lows > limit - t.universes, where),
    )
    for bad, describe in problems:
        if bad.any():
            o = int(np.flatnonzero(bad)[0])
            raise IndexFileError(f"group {o} {describe(o)}")
