"""Objects added by hand: a prompted selection appended to an index folder, with its label images.

The prompted route (`extrinsplat.masks.prompted.select_by_prompt`) gives the Gaussians of one
object and its mask in every view it reached. `add_object` appends them to an index as one more
object map (G_i, Q_i) (ExtrinSplat, CVPR 2026, Sec. 3.5) with the nouns the user typed, and
`save_prompted_object` writes the index back into its folder together with the masks as label
images (OUT/prompted/<object id>/<view>.png, 1 = the object) and a record of the prompt
(OUT/prompted/objects.json), so that `query`, `edit` and `view` find the object like any other.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from extrinsplat.index import ExtrinsicIndex
from extrinsplat.index.codec import encode_groups
from extrinsplat.io.files import write_atomically
from extrinsplat.io.labels import save_label_image

__all__ = ["PROMPTED_FOLDER", "add_object", "parse_nouns", "save_prompted_object"]

PROMPTED_FOLDER = "prompted"  # OUT/prompted/: label images and the record of objects added by a prompt


def parse_nouns(text: str) -> list[str]:
    """The nouns of a comma-separated text, stripped, empty ones and repeats dropped.

    Parameters
    ----------
    text : str
        E.g. ``"mug, coffee cup,cup"``.

    Returns
    -------
    list of str
        The nouns in their order, e.g. ``["mug", "coffee cup", "cup"]``.
    """
    return list(dict.fromkeys(n.strip() for n in str(text).split(",") if n.strip()))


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
    )
    return out, object_id


def save_prompted_object(out_dir, index: ExtrinsicIndex, object_id: str, cameras, masks: dict, prompt: dict) -> Path:
    """Write an index holding a prompted object into its folder, with the object's masks.

    Parameters
    ----------
    out_dir : str or os.PathLike
        The index folder: receives index.npz (replaced), prompted/<object_id>/<view name>.png
        ((H, W) label images at the cameras' sizes, 1 = the object) and prompted/objects.json
        (per object: its nouns, prompt view, box and points, in pixels of that camera).
    index : ExtrinsicIndex
        The index, `object_id` among its objects.
    object_id : str
        The prompted object.
    cameras : sequence of Camera
        The scene's cameras (their names name the label images).
    masks : dict of int to numpy.ndarray
        {camera index: (H, W) bool mask} of the object.
    prompt : dict
        What made it (JSON-serialisable): e.g. view, box, points, nouns.

    Returns
    -------
    Path
        The index file written.

    Raises
    ------
    KeyError
        When `object_id` is not in `index`.
    """
    out_dir = Path(out_dir)
    o = index.index_of(object_id)
    folder = out_dir / PROMPTED_FOLDER / object_id
    folder.mkdir(parents=True, exist_ok=True)
    for v, mask in sorted(masks.items()):
        save_label_image(folder / f"{cameras[v].name or v}.png", np.asarray(mask).astype(np.uint8), overwrite=True)
    record_path = out_dir / PROMPTED_FOLDER / "objects.json"
    record = json.loads(record_path.read_text()) if record_path.is_file() else {}
    record[object_id] = dict(prompt, nouns=list(index.nouns[o]), gaussians=int(index.sizes()[o]))
    payload = json.dumps(record, indent=2).encode()
    write_atomically(record_path, lambda f: f.write(payload), overwrite=True)
    return index.save(out_dir / "index.npz", overwrite=True)
