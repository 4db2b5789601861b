r"""The extrinsic semantic index (ExtrinSplat, CVPR 2026, Sec. 3.5), one file beside the scene.

Per object group its Gaussian ids G_i = F_i \ C_i (compressed), its nouns and their text
embeddings Q_i, and the text query over them (Eq. (5)-(7)).

    from extrinsplat.index import build_index, load_index, query

Modules: `codec` (coding the groups' ids), `format` (ExtrinsicIndex and its file), `build`
(build_index), `query` (Selection, object_scores, query).
"""

from extrinsplat.index.build import build_index
from extrinsplat.index.extend import add_object
from extrinsplat.index.format import (
    EncoderMismatchError,
    ExtrinsicIndex,
    IndexFileError,
    SceneMismatchError,
    load_index,
    scene_hash,
)
from extrinsplat.index.search import Selection, object_scores, query

__all__ = [
    "add_object",
    "EncoderMismatchError",
    "ExtrinsicIndex",
    "IndexFileError",
    "SceneMismatchError",
    "Selection",
    "build_index",
    "load_index",
    "object_scores",
    "query",
    "scene_hash",
]
