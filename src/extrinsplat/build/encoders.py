"""The text encoder of a build: made from its description in encoder.json.

Also the encoder's model files, which the index stage's key depends on.

onnxruntime is imported by the encoders themselves when a model is first run, so importing this
module loads no model and no runtime.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from extrinsplat.build.errors import PipelineError
from extrinsplat.build.manifest import file_stat
from extrinsplat.semantics.encoders import ClipTextEncoder, MiniLMEncoder, minilm_model_path


def make_encoder(spec: Mapping[str, Any]):
    """A text encoder from its description.

    Parameters
    ----------
    spec : Mapping
        ``{"kind": "minilm"}`` or ``{"kind": "clip", "model": path, "merges": path or None}``
        (merges: CLIP's BPE file or a tokenizer.json; with an optional ``"name"``, the encoder's
        name), as encoder.json holds it.

    Returns
    -------
    MiniLMEncoder or ClipTextEncoder
        The encoder.

    Raises
    ------
    PipelineError
        For a CLIP description without its model file, or any other kind (a custom encoder
        object cannot be rebuilt from its description).
    """
    kind = spec.get("kind")
    if kind == "minilm":
        return MiniLMEncoder()
    if kind == "clip":
        if not spec.get("model"):
            raise PipelineError("the CLIP encoder needs its text ONNX file (--clip-model)")
        return ClipTextEncoder(spec["model"], spec.get("merges"), name=spec.get("name"))
    raise PipelineError(
        f"encoder {spec.get('name', kind)!r} cannot be rebuilt from its description; pass the encoder object"
    )


def encoder_of(encoder, clip_model=None, clip_merges=None) -> tuple[Any, dict]:
    """The encoder a build uses and its description.

    Parameters
    ----------
    encoder : str, encoder object or None
        "minilm" (also None), "clip", or an object with ``name``, ``dim`` and ``encode``. A
        `ClipTextEncoder` object (e.g. ``ClipTextEncoder.from_pretrained(hub id)``) is described
        by its files and name, so that a built folder makes it again.
    clip_model, clip_merges : str or os.PathLike, optional
        CLIP's text tower as ONNX and its BPE merges, for "clip".

    Returns
    -------
    encoder : object
        The text encoder.
    spec : dict
        Its description for encoder.json and the index stage's key: the ``make_encoder`` form
        (absolute paths), or ``{"kind": "custom", "name": ..., "dim": ...}`` for any other object.

    Raises
    ------
    PipelineError
        For an unknown encoder name, or "clip" without a model file.
    """
    if encoder is None or encoder == "minilm":
        spec = {"kind": "minilm"}
        return make_encoder(spec), spec
    if encoder == "clip":
        spec = {
            "kind": "clip",
            "model": str(Path(clip_model).resolve()) if clip_model else None,
            "merges": str(Path(clip_merges).resolve()) if clip_merges else None,
        }
        return make_encoder(spec), spec
    if isinstance(encoder, str):
        raise PipelineError(f"unknown encoder {encoder!r}; choose minilm or clip")
    if isinstance(encoder, ClipTextEncoder):  # the name is kept: a Hub cache file's own name is its hash
        spec = {
            "kind": "clip",
            "model": str(Path(encoder.model_path).resolve()),
            "merges": str(Path(encoder.merges_path).resolve()),
            "name": str(encoder.name),
        }
        return encoder, spec
    return encoder, {"kind": "custom", "name": str(encoder.name), "dim": int(encoder.dim)}


def encoder_files(spec: Mapping[str, Any]) -> list:
    """The model files of an encoder description, as `file_stat` gives them.

    Parameters
    ----------
    spec : Mapping
        A description from `encoder_of`.

    Returns
    -------
    list
        One `file_stat` per model file (MiniLM's ONNX; CLIP's model and merges); empty for a
        custom encoder. A model replaced on disk changes this, and so the index stage's key.
    """
    if spec["kind"] == "minilm":
        return [file_stat(minilm_model_path())]
    if spec["kind"] == "clip":
        return [file_stat(spec.get("model")), file_stat(spec.get("merges"))]
    return []
