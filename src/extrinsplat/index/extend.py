"""Extending an index by hand: one more object map (G_i, Q_i) (ExtrinSplat, CVPR 2026, Sec. 3.5).

Objects selected by a prompt (a box or clicks in one photo, `extrinsplat.masks.select_by_prompt`)
join the index with the nouns the user typed, so that a query finds them like any other.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from extrinsplat.index.codec import encode_groups
from extrinsplat.index.format import ExtrinsicIndex
from extrinsplat.semantics.lexicon import choose_glosses

__all__ = ["add_object"]


def _next_label(index: ExtrinsicIndex | None, level: int) -> int:
    if index is None or len(index) == 0:
        return 1
    labels = np.asarray(index.labels)[np.asarray(index.levels) == level]
    return int(labels.max()) + 1 if labels.size else 1


def add_object(
    index: ExtrinsicIndex | None,
    gaussians,
    nouns,
    encoder,
    *,
    n_gaussians: int,
    means_sha256: str = "",
    level: int = 0,
    key_views=(),
) -> tuple[ExtrinsicIndex, str]:
    """An index with one more object: the given Gaussians, named by the given nouns.

    Parameters
    ----------
    index : ExtrinsicIndex or None
        The index to extend; None starts a new one.
    gaussians : array_like
        (M,) integer Gaussian ids of the object, in 0..n_gaussians-1.
    nouns : sequence of str
        Its nouns (at least one), embedded by `encoder`.
    encoder : TextEncoder
        The index's encoder (name, dim, encode).
    n_gaussians : int
        N, the Gaussians in the scene (checked against the index's).
    means_sha256 : str, optional
        The scene's `scene_hash`, for a new index.
    level : int, optional
        The level recorded for the object (0: a whole object).
    key_views : sequence of str, optional
        View names recorded as its key views (the prompt view first).

    Returns
    -------
    index : ExtrinsicIndex
        A new index; the input is unchanged.
    object_id : str
        The new object's id, "L{level}_{label}" with the next free label of its level.

    Raises
    ------
    ValueError
        For no nouns, no Gaussians or ids out of range, another scene size or another encoder.
    """
    nouns = [str(n).strip() for n in nouns if str(n).strip()]
    if not nouns:
        raise ValueError("a new object needs at least one noun")
    ids = np.unique(np.asarray(gaussians, dtype=np.int64).ravel())
    if ids.size == 0:
        raise ValueError("a new object needs at least one Gaussian")
    if ids[0] < 0 or ids[-1] >= n_gaussians:
        raise ValueError(f"Gaussian ids must be in 0..{n_gaussians - 1}, got {ids[0]}..{ids[-1]}")
    if index is not None:
        if index.n_gaussians != n_gaussians:
            raise ValueError(f"the index is over {index.n_gaussians:,} Gaussians, the scene has {n_gaussians:,}")
        if index.encoder_name != encoder.name or index.dim != encoder.dim:
            raise ValueError(f"the index was built with {index.encoder_name!r}; the encoder given is {encoder.name!r}")
    vectors = np.asarray(encoder.encode(nouns), np.float32)
    if vectors.shape != (len(nouns), encoder.dim) or not np.all(np.isfinite(vectors)):
        raise ValueError(
            f"encoder {encoder.name} returned shape {vectors.shape}, expected ({len(nouns)}, {encoder.dim})"
        )
    label = _next_label(index, level)
    object_id = f"L{level}_{label}"
    row = sp.csr_matrix((np.ones(ids.size, bool), ids, [0, ids.size]), shape=(1, n_gaussians))
    if index is None or len(index) == 0:
        members, old = row, None
    else:
        members, old = sp.vstack([index.members(), row], format="csr"), index
    offsets = np.asarray(old.noun_offsets if old else np.zeros(1), np.int64)
    glosses, gloss_vectors, _ = choose_glosses([nouns], [vectors], encoder)
    gloss_offsets = np.asarray(old.gloss_offsets if old else np.zeros(1), np.int64)
    out = ExtrinsicIndex(
        object_ids=(*(old.object_ids if old else ()), object_id),
        levels=np.append(old.levels if old else np.zeros(0, np.int32), level).astype(np.int32),
        labels=np.append(old.labels if old else np.zeros(0, np.int32), label).astype(np.int32),
        nouns=(*(old.nouns if old else ()), tuple(nouns)),
        key_views=(*(old.key_views if old else ()), tuple(str(k) for k in key_views)),
        embeddings=np.concatenate(
            [old.embeddings if old else np.zeros((0, encoder.dim), np.float16), vectors.astype(np.float16)]
        ),
        noun_offsets=np.append(offsets, offsets[-1] + len(nouns)).astype(np.int64),
        encoder_name=str(encoder.name),
        dim=int(encoder.dim),
        n_gaussians=int(n_gaussians),
        means_sha256=old.means_sha256 if old else means_sha256,
        groups=encode_groups(members),
        glosses=(*(old.glosses if old else ()), glosses[0]),
        gloss_embeddings=np.concatenate(
            [old.gloss_embeddings if old else np.zeros((0, encoder.dim), np.float16), gloss_vectors.astype(np.float16)]
        ),
        gloss_offsets=np.append(gloss_offsets, gloss_offsets[-1] + len(glosses[0])).astype(np.int64),
    )
    return out, object_id
