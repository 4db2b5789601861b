"""Objects added by hand: a prompted selection appended to an index folder, with its label images.

The prompted route (`extrinsplat.masks.prompted.select_by_prompt`) gives the Gaussians of one
object and its mask in every view it reached. `extrinsplat.index.add_object` appends them to an index as one more
object map (G_i, Q_i) (ExtrinSplat, CVPR 2026, Sec. 3.5) with the nouns the user typed, and
`save_prompted_object` writes the index back into its folder together with the masks as label
images (OUT/prompted/<object id>/<view>.png, 1 = the object) and a record of the prompt
(OUT/prompted/objects.json), so that `query`, `edit` and `view` find the object like any other.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from extrinsplat.index import ExtrinsicIndex
from extrinsplat.io.files import write_atomically
from extrinsplat.io.labels import save_label_image

__all__ = ["PROMPTED_FOLDER", "parse_nouns", "save_prompted_object"]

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
