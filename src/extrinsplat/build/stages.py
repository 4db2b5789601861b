"""The stages of a build after the masks, and the scene record before them.

Each writes its result into the output folder and records it in the manifest (see
extrinsplat.build.manifest); it is skipped when its key and files are there:

    scene          scene.json (and scene/ for a scene made in memory)
    masks          label images (in extrinsplat.build.mask_stages)
    groups         group_objects -> groups.npz
    key views      the largest-mask views with the green outline -> keyviews/<object>_<k>.jpg
                   (on a Dask client: one task per run of views, the workers reading the photos)
    hypotheses     a VLM (answers cached in vlm_cache/) or a hypotheses file -> hypotheses.json
    index          the text encoder and build_index -> index.npz, encoder.json
    contact sheet  contact_sheet/<object>.png and index.html

Each stage returns what the next ones need and the key that their keys include, so that a
changed input reruns a stage and the ones after it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from extrinsplat.build.cluster import map_unordered
from extrinsplat.build.contact_sheet import SheetObject, write_contact_sheet
from extrinsplat.build.encoders import encoder_files
from extrinsplat.build.errors import PipelineError
from extrinsplat.build.manifest import _Run, read_json_object, write_json
from extrinsplat.build.progress import announce_compilation, plural
from extrinsplat.build.scene import IN_FOLDER_SCENE, Scene, save_scene_files
from extrinsplat.grouping import ObjectGroups, group_objects, group_objects_dask, load_groups
from extrinsplat.grouping.distributed import view_chunks
from extrinsplat.index import ExtrinsicIndex, build_index, load_index
from extrinsplat.io.files import write_atomically
from extrinsplat.io.views import resolve_views
from extrinsplat.semantics.cache import VLMCache, vlm_name
from extrinsplat.semantics.hypotheses import (
    HypothesisError,
    HypothesisFailure,
    ask_hypotheses,
    load_hypotheses,
    make_prompt,
    save_hypotheses,
    validate_hypotheses,
)
from extrinsplat.semantics.keyviews import key_view_images
from extrinsplat.semantics.vlm import VLM

# =============================================================================================
# Scene


def check_same_scene(run: _Run, scene: Scene, overwrite: bool) -> None:
    """Refuse to build another scene into a build folder, unless `overwrite`.

    A build folder holds one scene: another one replaces it only with overwrite, and then the
    query and eval results of the old one go with it. The same scene file with other content (a
    retrained PLY) is the same scene, but its old query and eval results go too (their Gaussian
    ids are the old ones). A scene made in memory is told by its content alone.

    Parameters
    ----------
    run : _Run
        The build.
    scene : Scene
        The scene about to be built.
    overwrite : bool
        Replace the build of another scene.

    Raises
    ------
    PipelineError
        When the folder holds the build of another scene and `overwrite` is False.
    """
    recorded = run.out / "scene.json"
    # query and eval results hold Gaussian ids: the cameras do not matter here
    old_key = run.manifest.get("gaussians_key")
    scene_key = scene.gaussians_fingerprint()
    run.manifest["gaussians_key"] = scene_key
    if not recorded.is_file():
        return
    old = read_json_object(recorded).get("path")
    new = scene.source.get("path") or "scene"
    same_source = not isinstance(old, str) or old == new or Path(old).resolve() == Path(new).resolve()
    same_content = old_key in (None, scene_key)  # a manifest without a key: nothing to compare
    if same_source and same_content:
        return
    if not same_source or not scene.source:
        if not overwrite:
            raise PipelineError(
                f"{run.out}: holds the build of another scene ({old}); choose another output folder, "
                "or pass overwrite=True to replace it"
            )
        run.log(f"{run.out}: replacing the build of {old}")
    else:
        run.log(f"{run.out}: {new} changed since the last build; its old query and eval results are removed")
    for stale in [run.out / "queries", *run.out.glob("eval_*.json")]:
        if stale.exists() and stale.name not in run.manifest.get("foreign", ()):
            shutil.rmtree(stale) if stale.is_dir() else stale.unlink()


def record_scene(run: _Run, scene: Scene, scene_key: str) -> None:
    """Write OUT/scene.json, so that query / edit / eval reopen the scene.

    A scene made in memory is first written into the folder (scene/point_cloud.ply,
    scene/cameras.json) and recorded as IN_FOLDER_SCENE.

    Parameters
    ----------
    run : _Run
        The build.
    scene : Scene
        The scene.
    scene_key : str
        Its fingerprint (Scene.fingerprint), the key of the in-folder copy.
    """
    source = dict(scene.source)
    if not source:
        key = run.key("scene", scene=scene_key)
        if not run.done("scene", key):
            save_scene_files(run.clear("scene"), scene.gaussians, scene.cameras)
            run.finish("scene", key, ["scene/point_cloud.ply", "scene/cameras.json"])
        source = dict(IN_FOLDER_SCENE)
    write_json(run.path("scene.json"), source)


# =============================================================================================
# Groups


@dataclass(frozen=True)
class GroupSettings:
    """The parameters of object-level grouping (grouping.group_objects).

    Parameters
    ----------
    views : None, int or sequence of int
        The views whose masks are lifted.
    tau_h : float
        Entropy threshold of the neutral points, ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (4).
    tau_alpha : float
        Opacity threshold of the neutral points.
    neutral : str
        Which neutral points are removed (see group_objects).
    client : distributed.Client, optional
        Group on this Dask cluster (group_objects_dask: the same groups bit for bit, so it is
        no part of the stage's key and a build resumes across it).
    """

    views: int | Sequence[int] | None = None
    tau_h: float = 0.9
    tau_alpha: float = 0.1
    neutral: str = "both"
    client: Any = field(default=None, compare=False)


def groups_stage(
    run: _Run, scene: Scene, scene_key: str, labels: Any, masks_key: str, settings: GroupSettings
) -> tuple[ObjectGroups, str]:
    """Lift the masks to objects of Gaussians (OUT/groups.npz).

    Parameters
    ----------
    run : _Run
        The build.
    scene : Scene
        The scene.
    scene_key : str
        Its fingerprint.
    labels : LabelSource
        The masks stage's label images.
    masks_key : str
        The masks stage's key.
    settings : GroupSettings
        The grouping parameters.

    Returns
    -------
    groups : ObjectGroups
        The objects.
    key : str
        The groups' key.
    """
    used_views = resolve_views(settings.views, len(scene.cameras)).tolist()  # None, 1 and every index alike
    key = run.key(
        "groups",
        scene=scene_key,
        masks=masks_key,
        views=used_views,
        tau_h=settings.tau_h,
        tau_alpha=settings.tau_alpha,
        neutral=settings.neutral,
    )
    if run.done("groups", key):
        t0 = time.perf_counter()
        groups = load_groups(run.out / "groups.npz")
        run.add("I/O", time.perf_counter() - t0)
        run.status["groups"] = "skipped (done)"
        return groups, key
    timings: dict = {}
    announce_compilation("extrinsplat.raster", quiet=run.quiet)  # the first views include it
    with run.progress("grouping", len(used_views)) as bar:
        distributed = settings.client is not None
        lift = (lambda *a, **k: group_objects_dask(settings.client, *a, **k)) if distributed else group_objects
        groups = lift(
            scene.gaussians,
            scene.cameras,
            labels,
            settings.tau_h,
            settings.tau_alpha,
            neutral=settings.neutral,
            views=settings.views,
            progress=bar.callback(),
            timings=timings,
        )
    run.add("matching (contributions)", timings.get("contributions", 0.0))
    run.add("grouping + neutral points", timings.get("grouping", 0.0))
    t0 = time.perf_counter()
    groups.save(run.path("groups.npz"), overwrite=True)
    run.add("I/O", time.perf_counter() - t0)
    run.finish("groups", key, ["groups.npz"], objects=len(groups))
    run.status["groups"] = plural(len(groups), "object")
    return groups, key


# =============================================================================================
# Key views


def keyviews_stage(
    run: _Run,
    scene: Scene,
    groups: ObjectGroups,
    groups_key: str,
    labels: Any,
    objects: list[str],
    n: int,
    max_side: int,
    client: Any = None,
) -> tuple[dict[str, list[str]], str]:
    """The key views of the objects, outlined in green (OUT/keyviews/<object>_<k>.jpg).

    Parameters
    ----------
    run : _Run
        The build.
    scene : Scene
        The scene (its photos).
    groups : ObjectGroups
        The objects.
    groups_key : str
        The groups' key.
    labels : LabelSource
        The label images the outlines are drawn from.
    objects : list of str
        The ids of the objects that have Gaussians.
    n : int
        Key views per object.
    max_side : int
        Longest side of a key view image, pixels.
    client : distributed.Client, optional
        Draw the images on this Dask cluster, one task per run of the views needed; the workers
        read the photos and label images from their paths. The same bytes as without it.

    Returns
    -------
    view_files : dict
        {object id: [file names in OUT/keyviews]}.
    key : str
        The key views' key.

    Raises
    ------
    PipelineError
        When the images are missing right after they were written.
    """
    key = run.key("keyviews", groups=groups_key, images=scene.images_fingerprint(), n=n, max_side=max_side)
    view_files = key_view_files(run) if run.done("keyviews", key) else None
    if view_files is not None:
        run.status["key views"] = "skipped (done)"
        return view_files, key
    run.forget("keyviews")
    _write_key_views(run, scene, groups, labels, objects, n, max_side, client)
    run.finish("keyviews", key, ["keyviews/keyviews.json"], objects=len(objects))
    view_files = key_view_files(run)
    if view_files is None:
        raise PipelineError(f"{run.out / 'keyviews'}: key view images missing right after they were written")
    return view_files, key


def _write_key_views(
    run: _Run,
    scene: Scene,
    groups: ObjectGroups,
    labels: Any,
    objects: list[str],
    n: int,
    max_side: int,
    client: Any = None,
) -> None:
    """OUT/keyviews/<object>_<k>.jpg and their listing keyviews.json; each photo is read once."""
    t0 = time.perf_counter()
    folder = run.clear("keyviews")
    rows = [groups.index_of(o) for o in objects]
    needed = sorted({int(v) for o in rows for v in groups.key_views(o, n)})
    with run.progress("key views", len(needed)) as bar:
        if client is not None:
            made = _key_views_on_cluster(client, scene, groups, labels, objects, n, max_side, needed, bar)
        else:

            def image(v: int) -> np.ndarray:
                out = scene.image(v)
                bar.update()
                return out

            made = key_view_images(
                groups, image, labels.__getitem__, n, objects=objects, max_side=max_side, encode="jpeg"
            )
    files = {}
    for oid, images in made.items():
        names = []
        for k, data in enumerate(images):
            name = f"{oid}_{k}.jpg"
            write_atomically(folder / name, lambda f, d=data: f.write(d), overwrite=True)
            names.append(name)
        files[oid] = names
    write_json(folder / "keyviews.json", files)
    run.add("key views", time.perf_counter() - t0)
    run.status["key views"] = f"{len(needed)} views read, {sum(map(len, files.values()))} images"


@dataclass(frozen=True)
class _KeyViewTable:
    """What key_view_images reads of the groups, with each object's key views cut to a run of views.

    object_ids, levels, labels, view_names as ObjectGroups has them; views[o] the key views of
    object o (largest mask first) among the views in `keep` (all of them when None).
    """

    object_ids: tuple
    levels: np.ndarray
    labels: np.ndarray
    view_names: tuple
    views: dict
    keep: frozenset | None = None

    def key_views(self, o: int, n: int) -> list[int]:
        return [v for v in self.views[o][:n] if self.keep is None or v in self.keep]


def _key_view_task(photos: Scene, table: _KeyViewTable, labels: Any, n: int, max_side: int, run_views) -> dict:
    """On a worker: {(object id, view): JPEG bytes} of the key views among `run_views`."""
    part = dataclasses.replace(table, keep=frozenset(int(v) for v in run_views))
    objects = [table.object_ids[o] for o in table.views if part.key_views(o, n)]
    made = key_view_images(part, photos.image, labels.__getitem__, n, objects=objects, max_side=max_side, encode="jpeg")
    rows = {oid: o for o, oid in enumerate(table.object_ids)}
    return {(oid, v): data for oid, images in made.items() for v, data in zip(part.key_views(rows[oid], n), images)}


def _key_views_on_cluster(
    client, scene: Scene, groups: ObjectGroups, labels: Any, objects: list[str], n: int, max_side: int, needed, bar
) -> dict[str, list[bytes]]:
    """key_view_images' result, drawn on the cluster: one task per run of views, photos read there.

    Each task outlines the objects of its views with key_view_images itself (the same code,
    so the same bytes); an object whose key views fall in several runs gets its images from
    each, put back in its key views' order.
    """
    rows = [groups.index_of(o) for o in objects]
    views = {o: [int(v) for v in groups.key_views(o, n)] for o in rows}
    table = _KeyViewTable(
        tuple(groups.object_ids), np.asarray(groups.levels), np.asarray(groups.labels), tuple(groups.view_names), views
    )
    per_view = np.bincount([v for o in rows for v in views[o]], minlength=max(needed, default=0) + 1)[needed]
    threads = max(1, sum(client.nthreads().values()))
    runs = [[needed[i] for i in run] for run in view_chunks(per_view + 1.0, 4 * threads)]  # + 1: the photo read
    photos = dataclasses.replace(scene, gaussians=None)  # the workers need the photos only
    images: dict = {}
    with contextlib.closing(
        map_unordered(client, _key_view_task, runs, shared=(photos, table, labels, n, max_side), name="key-views")
    ) as done:
        for part in done:
            images.update(part)
            bar.update(len({v for _, v in part}))
    return {groups.object_ids[o]: [images[groups.object_ids[o], v] for v in views[o]] for o in rows}


def key_view_files(run: _Run) -> dict[str, list[str]] | None:
    """The key view listing of OUT/keyviews.

    Parameters
    ----------
    run : _Run
        The build.

    Returns
    -------
    dict or None
        {object id: [key view file names]}, or None when the listing or a listed image is gone.
    """
    listing = run.out / "keyviews" / "keyviews.json"
    if not listing.is_file():
        return None
    files = read_json_object(listing)
    names = [name for value in files.values() for name in (value if isinstance(value, list) else [None])]
    if not all(isinstance(name, str) and (run.out / "keyviews" / name).is_file() for name in names):
        return None
    return files


# =============================================================================================
# Hypotheses


@dataclass(frozen=True)
class HypothesesInputs:
    """What the hypotheses stage works from.

    Parameters
    ----------
    groups : ObjectGroups
        The objects.
    objects : list of str
        The ids of the objects that have Gaussians (those that need nouns).
    view_files : dict
        {object id: [key view file names in OUT/keyviews]}.
    keyviews_key : str
        The key views' key (a VLM's answers depend on the images it was shown).
    vlm : VLM or None
        A client asked for nouns per object; or else
    hypotheses : str, os.PathLike, Mapping or None
        A hypotheses file (JSON {object id: [nouns]}) or such a mapping.
    n_nouns : int
        Nouns asked per object.
    workers : int
        Concurrent VLM requests.
    allow_missing : bool
        Index objects without nouns (failed or absent) instead of stopping.
    """

    groups: ObjectGroups
    objects: list[str]
    view_files: dict[str, list[str]]
    keyviews_key: str
    vlm: VLM | None = None
    hypotheses: str | os.PathLike | Mapping | None = None
    n_nouns: int = 5
    workers: int = 4
    allow_missing: bool = False


def hypotheses_stage(run: _Run, inputs: HypothesesInputs) -> tuple[dict, list[HypothesisFailure], str]:
    """The nouns of each object (OUT/hypotheses.json), from a file or a mapping, or asked of a VLM.

    Parameters
    ----------
    run : _Run
        The build.
    inputs : HypothesesInputs
        The objects, their key views and where the nouns come from.

    Returns
    -------
    hypotheses : dict
        {object id: [nouns]}.
    failures : list of HypothesisFailure
        The objects the VLM gave no answer for (with allow_missing; empty otherwise).
    key : str
        The stage's key.

    Raises
    ------
    PipelineError
        When both or neither of a VLM and hypotheses are given, objects lack nouns (without
        allow_missing), the VLM answered for none, or OUT/hypotheses.json was edited by hand and
        would be replaced or ignored.
    """
    if inputs.vlm is not None and inputs.hypotheses is not None:
        raise PipelineError("give a VLM or a hypotheses file, not both")
    if inputs.vlm is None and inputs.hypotheses is None:
        raise PipelineError(
            "no hypotheses: give a VLM (--vlm-url / --vlm-model, or EXTRINSPLAT_VLM_* in the environment) "
            "or a hypotheses file (--hypotheses)"
        )
    if inputs.hypotheses is not None:
        return _given_hypotheses_stage(run, inputs)
    return _vlm_hypotheses_stage(run, inputs)


def _given_hypotheses_stage(run: _Run, inputs: HypothesesInputs) -> tuple[dict, list, str]:
    """The hypotheses of a file or a mapping, written to OUT/hypotheses.json."""
    t0 = time.perf_counter()
    given = None if isinstance(inputs.hypotheses, Mapping) else inputs.hypotheses  # a file: its edits are used
    hyps = _given_hypotheses(inputs.hypotheses, inputs.groups, inputs.allow_missing, run.log)
    _check_missing(hyps, inputs.objects, inputs.allow_missing, "the hypotheses file")  # on every run, done or not
    # keyed by the nouns themselves (not the file's bytes: given back, OUT/hypotheses.json is the
    # same nouns in this build's layout) and by the objects they must cover
    key = run.key("hypotheses", given=hyps, ids=list(inputs.groups.object_ids), objects=inputs.objects)
    out_file = run.out / "hypotheses.json"
    if run.done("hypotheses", key):
        run.check_not_edited("hypotheses.json", given=given, fate="would be ignored")
        run.status["hypotheses"] = "skipped (done)"
        return load_hypotheses(out_file), [], key
    run.check_not_edited("hypotheses.json", given=given)
    save_hypotheses(out_file, hyps, overwrite=True)
    run.record_written("hypotheses.json")
    run.add("I/O", time.perf_counter() - t0)
    run.finish("hypotheses", key, ["hypotheses.json"], source="file", objects=len(hyps))
    run.status["hypotheses"] = f"{plural(len(hyps), 'object')} from the file"
    return hyps, [], key


def _vlm_hypotheses_stage(run: _Run, inputs: HypothesesInputs) -> tuple[dict, list, str]:
    """The hypotheses a VLM gives, shown each object's key views; answers cached in OUT/vlm_cache."""
    vlm = inputs.vlm
    prompt = make_prompt(inputs.n_nouns)
    key = run.key(
        "hypotheses",
        keyviews=inputs.keyviews_key,
        model=vlm_name(vlm),
        url=getattr(vlm, "base_url", None),
        prompt=prompt,
        allow_missing=inputs.allow_missing,
    )
    out_file = run.out / "hypotheses.json"
    # a stage that indexed some objects without nouns (allow_missing) asks for those again
    if run.done("hypotheses", key) and not run.info("hypotheses").get("failed"):
        run.check_not_edited("hypotheses.json", fate="would be ignored")
        run.status["hypotheses"] = "skipped (done)"
        return load_hypotheses(out_file), [], key
    run.forget("hypotheses")
    run.check_not_edited("hypotheses.json")  # before asking: the answers would replace the edits
    t0 = time.perf_counter()
    cache = VLMCache(run.path("vlm_cache"))
    hyps, failures = _ask_vlm(run, inputs, prompt, cache)
    run.add("VLM", time.perf_counter() - t0)
    _record_failures(run, failures, len(inputs.objects), answered=bool(hyps), allow_missing=inputs.allow_missing)
    try:
        save_hypotheses(out_file, hyps, overwrite=True)
    except HypothesisError as e:
        raise PipelineError(str(e)) from None
    run.record_written("hypotheses.json")
    name = vlm_name(vlm)
    run.finish("hypotheses", key, ["hypotheses.json"], source=name, objects=len(hyps), failed=len(failures))
    run.status["hypotheses"] = (
        f"{plural(len(hyps), 'object')} from {name}, {len(failures)} failed, "
        f"{plural(len(cache), 'answer cached', 'answers cached')}"
    )
    return hyps, failures, key


def _ask_vlm(run: _Run, inputs: HypothesesInputs, prompt: str, cache: VLMCache) -> tuple[dict, list[HypothesisFailure]]:
    """Ask the VLM about every object, in batches of 4 per worker (so the progress bar moves)."""
    folder = run.out / "keyviews"

    def images(oid: str) -> list[bytes]:
        return [(folder / name).read_bytes() for name in inputs.view_files.get(oid, [])]

    hyps, failures = {}, []
    objects = inputs.objects
    batch = max(1, 4 * inputs.workers)
    with run.progress("VLM", len(objects)) as bar:
        for start in range(0, len(objects), batch):
            part = objects[start : start + batch]
            answer = ask_hypotheses(
                part, inputs.vlm, images, inputs.n_nouns, prompt=prompt, cache=cache, max_workers=inputs.workers
            )
            hyps.update(answer.hypotheses)
            failures.extend(answer.failures)
            bar.update(len(part))
    return hyps, failures


def _record_failures(
    run: _Run, failures: list[HypothesisFailure], n_objects: int, *, answered: bool, allow_missing: bool
) -> None:
    """OUT/hypotheses_failures.json, written when objects failed and removed when none did.

    Raises
    ------
    PipelineError
        When the VLM answered for no object, or for some but not all and not allow_missing (the
        answers so far stay cached, so a rerun asks only for the rest).
    """
    failures_file = run.path("hypotheses_failures.json")
    if not failures:
        if failures_file.is_file():  # from an earlier run whose failures are answered now
            failures_file.unlink()
        return
    write_json(failures_file, [f.__dict__ for f in failures])
    first = failures[0]
    if not answered:  # allow_missing indexes some objects without nouns, not all of them
        run.forget("hypotheses")
        raise PipelineError(
            f"hypotheses: the VLM answered for none of the {n_objects} objects (first: {first.object_id}: "
            f"{first.error}); check the server and the model, then run again"
        )
    if not allow_missing:
        run.forget("hypotheses")
        raise PipelineError(
            f"hypotheses: {len(failures)} of {n_objects} objects failed (first: {first.object_id}: {first.error}); "
            f"the answers so far are cached in {run.out / 'vlm_cache'}: run again to ask only for the rest, "
            "or pass --allow-missing to index without them"
        )


def _given_hypotheses(
    hypotheses: str | os.PathLike | Mapping, groups: ObjectGroups, allow_missing: bool, log: Callable[[str], None]
) -> dict:
    """The nouns given as a mapping or a file, for the objects of these groups.

    Ids of objects the groups do not hold (a coarser --scale or fewer --views can lose small ones)
    are an error, or with allow_missing left out with a note.
    """
    if isinstance(hypotheses, Mapping):
        hyps, where = validate_hypotheses(hypotheses, "hypotheses"), "hypotheses"
    else:
        path = Path(hypotheses)
        if not path.is_file():
            raise PipelineError(f"{path}: no such hypotheses file")
        hyps, where = load_hypotheses(path), str(path)
    known = set(groups.object_ids)
    unknown = [oid for oid in hyps if oid not in known]
    if unknown and not allow_missing:
        validate_hypotheses(hyps, where, groups.object_ids)  # its error names them
    if unknown:
        shown = ", ".join(unknown[:8])
        log(f"hypotheses: {len(unknown)} ids of {where} are no objects of this build, left out: {shown}")
    return {oid: nouns for oid, nouns in hyps.items() if oid not in unknown}


def _check_missing(hyps: dict, objects: list[str], allow_missing: bool, where: str) -> None:
    missing = [o for o in objects if o not in hyps]
    if missing and not allow_missing:
        shown = ", ".join(missing[:8]) + (" ..." if len(missing) > 8 else "")
        raise PipelineError(
            f"{where} has no nouns for {len(missing)} of {len(objects)} objects ({shown}); "
            "add them (see contact_sheet / index.html for what they are) or pass --allow-missing"
        )


# =============================================================================================
# Index and contact sheet


def index_stage(
    run: _Run,
    groups: ObjectGroups,
    groups_key: str,
    hyps: dict,
    nouns_key: str,
    encoder: Any,
    spec: dict,
    gaussians: Any,
    n_key_views: int,
) -> ExtrinsicIndex:
    """Embed the nouns and build the index (OUT/index.npz, OUT/encoder.json).

    Parameters
    ----------
    run : _Run
        The build.
    groups : ObjectGroups
        The objects.
    groups_key : str
        The groups' key.
    hyps : dict
        {object id: [nouns]}; objects without nouns never match.
    nouns_key : str
        The key of the nouns themselves (whatever the hypotheses stage's key).
    encoder : TextEncoder
        The text encoder.
    spec : dict
        Its description (encoders.encoder_of), written to encoder.json.
    gaussians : Gaussians
        The scene's Gaussians (the index records their fingerprint).
    n_key_views : int
        Key view names kept per object.

    Returns
    -------
    ExtrinsicIndex
        The index.

    Raises
    ------
    PipelineError
        When build_index refuses the hypotheses.
    """
    key = run.key(
        "index",
        groups=groups_key,
        nouns=nouns_key,
        encoder=spec,
        name=encoder.name,
        files=encoder_files(spec),
        n_key_views=n_key_views,
    )
    if run.done("index", key):
        t0 = time.perf_counter()
        index = load_index(run.out / "index.npz")
        run.add("I/O", time.perf_counter() - t0)
        run.status["index"] = "skipped (done)"
        return index
    t0 = time.perf_counter()
    try:
        index = build_index(groups, hyps, encoder, gaussians=gaussians, n_key_views=n_key_views, allow_missing=True)
    except KeyError as e:
        raise PipelineError(f"hypotheses: {e.args[0]}") from None
    run.add("encoding", time.perf_counter() - t0)
    t0 = time.perf_counter()
    index.save(run.path("index.npz"), overwrite=True)
    write_json(run.path("encoder.json"), spec)
    run.add("I/O", time.perf_counter() - t0)
    run.finish("index", key, ["index.npz", "encoder.json"], objects=len(index))
    run.status["index"] = f"{plural(len(index), 'object')}, {plural(sum(len(n) for n in index.nouns), 'noun')}"
    return index


def contact_sheet_stage(
    run: _Run,
    groups: ObjectGroups,
    objects: list[str],
    view_files: dict[str, list[str]],
    hyps: dict,
    n_key_views: int,
    keyviews_key: str,
    nouns_key: str,
) -> None:
    """Per object its key views and nouns (OUT/contact_sheet/<object>.png, OUT/index.html).

    Parameters
    ----------
    run : _Run
        The build.
    groups : ObjectGroups
        The objects.
    objects : list of str
        The ids shown.
    view_files : dict
        {object id: [key view file names in OUT/keyviews]}.
    hyps : dict
        {object id: [nouns]}.
    n_key_views : int
        Key views per object.
    keyviews_key, nouns_key : str
        The keys of the key views and of the nouns, which the sheet shows.
    """
    key = run.key("contact_sheet", keyviews=keyviews_key, nouns=nouns_key)
    sheet = run.out / "contact_sheet"
    if run.done("contact_sheet", key) and sheet.is_dir() and len(list(sheet.iterdir())) == len(objects):
        run.status["contact sheet"] = "skipped (done)"
        return
    t0 = time.perf_counter()
    run.clear("contact_sheet")
    run.path("index.html")  # refused here, before the work, when index.html is the user's
    sizes = groups.sizes()
    rows = []
    for oid in objects:
        o = groups.index_of(oid)
        names = tuple(groups.view_names[v] for v in groups.key_views(o, n_key_views))
        images = tuple(run.out / "keyviews" / f for f in view_files.get(oid, []))
        rows.append(SheetObject(oid, int(groups.levels[o]), int(sizes[o]), tuple(hyps.get(oid, ())), images, names))
    write_contact_sheet(run.out, rows)
    run.add("contact sheet", time.perf_counter() - t0)
    run.finish("contact_sheet", key, ["index.html"])
    run.status["contact sheet"] = plural(len(objects), "object")
