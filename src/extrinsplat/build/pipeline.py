"""From a scene folder to a searchable index, end to end, resumable.

    scene = load_scene("output/garden")                     # INRIA output, COLMAP or nerfstudio folder
    result = build_scene_index(scene, "garden_index", masks="garden/object_mask",
                               hypotheses="nouns.json")     # or vlm=OpenAICompatibleVLM(...)
    result.index                                            # ExtrinsicIndex, also in garden_index/index.npz
    built = open_built("garden_index")                      # later: the index, its encoder, the scene

Stages, each writing its result into the output folder:

    masks        a label folder (checked), label images given in memory (written to masks/), or
                 SAM ONNX automatic masks per view (masks_sam/, one file per view) associated
                 across views (masks/level<k>/)
    groups       group_objects -> groups.npz
    key views    the largest-mask views with the green outline -> keyviews/<object>_<k>.jpg
    hypotheses   a VLM (answers cached in vlm_cache/) or a hypotheses file -> hypotheses.json
    index        the text encoder and index.build_index -> index.npz, encoder.json
    contact sheet  contact_sheet/<object>.png and index.html

manifest.json holds, per finished stage, a hash of its inputs and parameters (the previous
stages' hashes included) and the files it wrote. A stage whose hash and files are there is
skipped, so a run that stopped (Ctrl-C, a VLM outage, a power cut) resumes where it was, and
changing a parameter reruns that stage and the ones after it. Every file is written atomically.
timings.json and a printed table give the time of each step and the peak memory.

The parts live in their own modules: scene (scene folders), manifest (the resume engine),
mask_stages and stages (the stages), encoders (the text encoder of encoder.json) and report
(BuildResult, the timing table); this module runs them in order and reopens a built folder.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from extrinsplat._checks import is_whole
from extrinsplat.build.encoders import encoder_of, make_encoder
from extrinsplat.build.errors import PipelineError
from extrinsplat.build.manifest import _Run, read_json_object
from extrinsplat.build.mask_stages import masks_stage
from extrinsplat.build.report import BuildResult, format_report, peak_rss_mb, write_report
from extrinsplat.build.scene import Scene, load_scene, reopen_scene
from extrinsplat.build.stages import (
    GroupSettings,
    HypothesesInputs,
    check_same_scene,
    contact_sheet_stage,
    groups_stage,
    hypotheses_stage,
    index_stage,
    keyviews_stage,
    record_scene,
)
from extrinsplat.grouping import NEUTRAL_MODES
from extrinsplat.index import load_index

# the public names of the build, documented in docs/api.md under extrinsplat.build.pipeline
__all__ = [
    "BuildResult",
    "BuiltIndex",
    "PipelineError",
    "Scene",
    "build_scene_index",
    "format_report",
    "load_scene",
    "make_encoder",
    "open_built",
    "peak_rss_mb",
    "reopen_scene",
]


def build_scene_index(
    scene,
    out_dir,
    *,
    masks=None,
    sam=None,
    sam_settings=None,
    vlm=None,
    hypotheses=None,
    encoder="minilm",
    clip_model=None,
    clip_merges=None,
    views=None,
    tau_h: float = 0.9,
    tau_alpha: float = 0.1,
    neutral: str = "both",
    n_key_views: int = 3,
    max_side: int = 1024,
    n_nouns: int = 5,
    vlm_workers: int = 4,
    allow_missing: bool = False,
    overwrite: bool = False,
    quiet: bool = False,
    log: Callable[[str], None] | None = None,
    client=None,
) -> BuildResult:
    """Build the index of a scene into `out_dir`, resuming what an earlier run left.

    Each stage is skipped when its inputs are unchanged (see the module docstring). Exactly one
    of `masks` / `sam` and one of `vlm` / `hypotheses` is given.

    Parameters
    ----------
    scene : Scene, str or os.PathLike
        A Scene or a scene folder (see load_scene).
    out_dir : str or os.PathLike
        The output folder; made when absent.
    masks : path, list of paths, sequence or callable, optional
        A label folder (object_mask/, level<k>/ subfolders, or a list of folders, one per level;
        see io.labels), or per-view (L, H, W) label images in memory (a sequence or a callable
        ``f(view, camera)``).
    sam : (encoder ONNX, decoder ONNX) or SamOnnx, optional
        A SAM-family model: automatic masks per view, then associated across views through the
        scene.
    sam_settings : AutoMaskSettings, optional
        The automatic masks' settings (masks.auto).
    vlm : VLM, optional
        A client (semantics.vlm) asked for `n_nouns` nouns per object, shown its key views.
    hypotheses : str, os.PathLike or Mapping, optional
        A hypotheses file (JSON {object id: [nouns]}) or such a mapping.
    encoder : str or TextEncoder
        "minilm" (default), "clip" (with `clip_model`, `clip_merges`) or an encoder object.
    clip_model, clip_merges : str or os.PathLike, optional
        CLIP's text tower as ONNX and its BPE merges file.
    views : None, int or sequence of int
        None (all), a stride, or the view indices used for masks and grouping.
    tau_h, tau_alpha : float
        Entropy and opacity thresholds of the neutral points, ExtrinSplat (CVPR 2026), Sec. 3.3,
        Eq. (4).
    neutral : str
        Which neutral points are removed (grouping.group_objects).
    n_key_views : int
        Key views per object (>= 1).
    max_side : int
        Longest side of a key view image, pixels.
    n_nouns : int
        Nouns asked of the VLM per object.
    vlm_workers : int
        Concurrent VLM requests.
    allow_missing : bool
        Index objects whose hypotheses failed or are absent (they never match), and accept label
        folders without files for some views.
    overwrite : bool
        Write into a non-empty folder that is not an earlier build, or replace the build of
        another scene; the entries the folder held before are never replaced, nor is a
        hypotheses.json edited since a build wrote it.
    quiet : bool
        No progress bars and no printed report.
    log : callable, optional
        ``log(str)`` receives the report lines (default: print them unless `quiet`).
    client : distributed.Client, optional
        Run the per-view stages on this Dask cluster (see docs/distributed.md): the SAM masks
        (one task per view, the model loaded once per worker), the grouping
        (grouping.group_objects_dask) and the key views (one task per run of views); the
        workers read the photos, label folders and model files from their paths. The files are
        the same bit for bit, so a build made with or without it resumes with the other. The
        association of SAM masks, the VLM, the encoder and the contact sheet run here.

    Returns
    -------
    BuildResult
        The folder, the index, the groups, the hypotheses and the timings.

    Raises
    ------
    PipelineError
        For a bad option, a hypotheses file without nouns for some objects (unless
        `allow_missing`), VLM failures (the answers so far are cached), a scene without
        Gaussians, or no object with any Gaussian.
    FileExistsError
        For a non-empty folder that is not an earlier build (unless `overwrite`).
    """
    log = log or (lambda s: None if quiet else print(s))
    _check_options(masks, sam, vlm, hypotheses, n_key_views)
    _check_inputs(masks, sam, hypotheses, clip_model, clip_merges, views, tau_h, tau_alpha, neutral)
    if not isinstance(scene, Scene):
        scene = load_scene(scene)  # before the folder is touched: a scene that cannot be read leaves nothing
    check_vlm(vlm)
    run = _Run(Path(out_dir), overwrite, log, quiet)
    try:
        return _build(
            run,
            scene,
            masks,
            sam,
            sam_settings,
            vlm,
            hypotheses,
            encoder,
            clip_model,
            clip_merges,
            views,
            tau_h,
            tau_alpha,
            neutral,
            n_key_views,
            max_side,
            n_nouns,
            vlm_workers,
            allow_missing,
            overwrite,
            client,
        )
    except Exception:
        run.undo_start()  # a first run that failed before any work leaves the folder as it was
        raise


def _build(
    run,
    scene,
    masks,
    sam,
    sam_settings,
    vlm,
    hypotheses,
    encoder,
    clip_model,
    clip_merges,
    views,
    tau_h,
    tau_alpha,
    neutral,
    n_key_views,
    max_side,
    n_nouns,
    vlm_workers,
    allow_missing,
    overwrite,
    client=None,
) -> BuildResult:
    """The stages of build_scene_index in order, into the opened run."""
    t_start = time.perf_counter()
    scene, scene_key = _open_scene(run, scene, overwrite)

    labels, masks_key = masks_stage(run, scene, scene_key, masks, sam, sam_settings, views, allow_missing, client)
    settings = GroupSettings(views=views, tau_h=tau_h, tau_alpha=tau_alpha, neutral=neutral, client=client)
    groups, groups_key = groups_stage(run, scene, scene_key, labels, masks_key, settings)
    objects = [oid for oid, n in zip(groups.object_ids, groups.sizes()) if n > 0]
    if not objects:
        raise PipelineError("no object has any Gaussian: check that the masks belong to these cameras")
    view_files, keyviews_key = keyviews_stage(
        run, scene, groups, groups_key, labels, objects, n_key_views, max_side, client
    )
    inputs = HypothesesInputs(
        groups=groups,
        objects=objects,
        view_files=view_files,
        keyviews_key=keyviews_key,
        vlm=vlm,
        hypotheses=hypotheses,
        n_nouns=n_nouns,
        workers=vlm_workers,
        allow_missing=allow_missing,
    )
    hyps, failures, _ = hypotheses_stage(run, inputs)
    enc, spec = encoder_of(encoder, clip_model, clip_merges)
    nouns_key = run.key("nouns", hypotheses=hyps)  # what the VLM or the file gave, whatever its stage key
    index = index_stage(run, groups, groups_key, hyps, nouns_key, enc, spec, scene.gaussians, n_key_views)
    contact_sheet_stage(run, groups, objects, view_files, hyps, n_key_views, keyviews_key, nouns_key)

    total = time.perf_counter() - t_start
    result = BuildResult(run.out, index, groups, hyps, failures, dict(run.seconds), dict(run.status), peak_rss_mb())
    write_report(run, result, total)
    return result


def _check_options(masks: Any, sam: Any, vlm: Any, hypotheses: Any, n_key_views: Any) -> None:
    """Refuse options that do not fit, before the output folder is touched."""
    if masks is not None and sam is not None:
        raise PipelineError("give masks (a label folder) or SAM model files, not both")
    if masks is None and sam is None:
        raise PipelineError("no masks: give a label folder (--masks) or SAM ONNX files (--sam-encoder, --sam-decoder)")
    if vlm is not None and hypotheses is not None:
        raise PipelineError("give a VLM or a hypotheses file, not both")
    if vlm is None and hypotheses is None:
        raise PipelineError(
            "no hypotheses: give a VLM (--vlm-url / --vlm-model, or EXTRINSPLAT_VLM_* in the environment) "
            "or a hypotheses file (--hypotheses)"
        )
    if not is_whole(n_key_views, 1):
        raise PipelineError(f"n_key_views must be a whole number >= 1, got {n_key_views!r}")


def _check_inputs(masks, sam, hypotheses, clip_model, clip_merges, views, tau_h, tau_alpha, neutral) -> None:
    """Refuse, before the output folder is touched, options out of range and input files that are not there."""
    if neutral not in NEUTRAL_MODES:
        raise PipelineError(f"neutral must be one of {', '.join(NEUTRAL_MODES)}, got {neutral!r}")
    for name, value in (("tau_h", tau_h), ("tau_alpha", tau_alpha)):  # an entropy in bits, an opacity
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= float(value) <= 1.0:
            meaning = "a binary entropy in bits" if name == "tau_h" else "an opacity"
            raise PipelineError(f"{name} must be in [0, 1] ({meaning}), got {value!r}")
    if views is not None and not (isinstance(views, int) and not isinstance(views, bool)):
        try:
            list(views)
        except TypeError:
            raise PipelineError(f"views must be None, a stride or view indices, got {views!r}") from None
    elif isinstance(views, int) and views < 1:
        raise PipelineError(f"views: a stride must be at least 1, got {views}")
    folders = [masks] if isinstance(masks, (str, os.PathLike)) else masks if _paths(masks) else []
    for folder in folders:
        if not Path(folder).is_dir():
            raise PipelineError(f"{folder}: no such folder (the label folder of --masks)")
    if sam is not None and isinstance(sam, (tuple, list)):
        for what, path in zip(("SAM encoder", "SAM decoder"), sam):
            if isinstance(path, (str, os.PathLike)) and not Path(path).is_file():
                raise PipelineError(f"{path}: no such {what} file")
    if isinstance(hypotheses, (str, os.PathLike)) and not Path(hypotheses).is_file():
        raise PipelineError(f"{hypotheses}: no such hypotheses file (--hypotheses)")
    for what, path in (("CLIP model", clip_model), ("CLIP merges", clip_merges)):
        if isinstance(path, (str, os.PathLike)) and not Path(path).is_file():
            raise PipelineError(f"{path}: no such {what} file")


def _paths(value) -> bool:
    """Whether `value` is a non-empty list or tuple of paths (label folders, one per level)."""
    return isinstance(value, (list, tuple)) and bool(value) and all(isinstance(v, (str, os.PathLike)) for v in value)


def check_vlm(vlm) -> None:
    """Ask a VLM client whether its server answers and knows its model, before any heavy stage.

    Clients with a ``check()`` method (those of semantics.vlm) are asked; others pass.

    Parameters
    ----------
    vlm : VLM or None
        The client; None passes.

    Raises
    ------
    PipelineError
        Saying why, when the server cannot be reached or does not know the model.
    """
    check = getattr(vlm, "check", None)
    if vlm is None or not callable(check):
        return
    try:
        check()
    except Exception as e:  # the client's error says what is wrong; the build has not started
        raise PipelineError(f"the VLM cannot be used: {e}") from None


def _open_scene(run: _Run, scene: Any, overwrite: bool) -> tuple[Scene, str]:
    """The scene (loaded when a folder is given), checked against the folder and recorded in it.

    Returns the scene and its fingerprint; refuses a scene without Gaussians.
    """
    t0 = time.perf_counter()
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    scene_key = scene.fingerprint()
    check_same_scene(run, scene, overwrite)
    record_scene(run, scene, scene_key)
    run.add("I/O", time.perf_counter() - t0)
    if len(scene.gaussians) == 0:
        where = scene.source.get("ply") or scene.source.get("path") or "the scene given"
        raise PipelineError(f"{where}: holds no Gaussians; nothing to index")
    run.log(f"scene: {len(scene.gaussians):,} Gaussians, {len(scene.cameras)} cameras ({scene.kind})")
    return scene, scene_key


# =============================================================================================
# Reading a built folder


@dataclass
class BuiltIndex:
    """An output folder of build_scene_index opened for queries.

    Parameters
    ----------
    out_dir : Path
        The folder.
    index : ExtrinsicIndex
        Its index.npz.
    encoder : TextEncoder
        The text encoder of its encoder.json (or the one given to open_built).
    """

    out_dir: Path
    index: Any
    encoder: Any
    _scene: Scene | None = None

    @property
    def scene(self) -> Scene:
        """The scene the folder was built from, reopened from its scene.json on first use.

        Raises
        ------
        PipelineError
            When scene.json is missing or damaged, or names a scene that is gone.
        SceneMismatchError
            When the scene's Gaussians are not the ones indexed.
        """
        if self._scene is None:
            scene = reopen_scene(self.out_dir)
            self.index.check_scene(scene.gaussians)  # kept only once it is known to be the indexed one
            self._scene = scene
        return self._scene


def open_built(out_dir, encoder=None) -> BuiltIndex:
    """Open an output folder for queries.

    Parameters
    ----------
    out_dir : str or os.PathLike
        A folder written by build_scene_index.
    encoder : TextEncoder, optional
        The text encoder (default: the one encoder.json describes; MiniLM without one).

    Returns
    -------
    BuiltIndex
        Its index.npz, the encoder, and the scene on first use.

    Raises
    ------
    PipelineError
        When there is no index.npz, or encoder.json describes no encoder that can be made.
    """
    out_dir = Path(out_dir)
    if not (out_dir / "index.npz").is_file():
        raise PipelineError(f"{out_dir}: no index.npz; build it first (extrinsplat build SCENE --out {out_dir})")
    index = load_index(out_dir / "index.npz")
    if encoder is None:
        spec_path = out_dir / "encoder.json"
        spec = read_json_object(spec_path) if spec_path.is_file() else {"kind": "minilm"}
        try:
            encoder = make_encoder(spec)
        except (KeyError, TypeError, ValueError) as e:
            raise PipelineError(f"{spec_path}: cannot make the encoder it describes ({e})") from None
    return BuiltIndex(out_dir, index, encoder)
