"""The built-in demo: the whole method on a synthetic scene, with no network and no model files.

`extrinsplat demo` (the README's first command) runs every stage on a procedural scene of
named objects with parts:

  masks        label images rendered from the scene's known labels, degraded (jittered
               boundaries, dropped, split and merged masks), and their ids shuffled per view, as
               a segmenter without a tracker would give them                  [ground truth]
  association  the shuffled ids made scene-wide through the geometry (masks.association)
  grouping     every object of both levels lifted at once, neutral points removed
  hypotheses   nouns per object from the known names (and a small table of synonyms): five
               per whole object, two or three per part
               [ground truth], or from the VLM configured through the environment
               (EXTRINSPLAT_VLM_URL / _MODEL / _API_KEY), shown its key views
  index        the nouns embedded by the offline MiniLM encoder, saved as index.npz
  queries      a whole, a part, a synonym and a query that matches nothing, each scored by 3D
               IoU against the known Gaussians, with renders of the selection

It writes into the output folder: summary.json, index.npz, queries.png (per query the
selection highlighted and alone), demo.png (render | objects | parts for 4 views), the key
views of every object (keyviews/) and the contact sheet (index.html, contact_sheet/): per
object its key views and its nouns.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from extrinsplat.build.contact_sheet import SheetObject, write_contact_sheet
from extrinsplat.build.scene import IN_FOLDER_SCENE, save_scene_files
from extrinsplat.edit import highlight_render
from extrinsplat.grouping import group_objects
from extrinsplat.index import build_index, query
from extrinsplat.io.files import save_png, to_uint8, write_atomically
from extrinsplat.masks.association import associate_masks
from extrinsplat.raster import render
from extrinsplat.semantics import MiniLMEncoder, VLMCache, ask_hypotheses, key_view_images, vlm_from_env
from extrinsplat.testing import synthetic
from extrinsplat.viz import overlay_labels, side_by_side, stack_rows

MARKER = ".extrinsplat-demo"  # marks a folder the demo made, so that a rerun may replace its files

# Nouns a VLM would plausibly give for each object kind (the demo's ground-truth hypotheses).
KIND_NOUNS = {
    "mug": ["mug", "cup", "coffee mug", "teacup", "beaker"],
    "table": ["table", "desk", "dining table", "tabletop", "furniture"],
    "chair": ["chair", "seat", "dining chair", "stool", "furniture"],
    "lamp": ["lamp", "floor lamp", "light", "lampshade", "lantern"],
    "teddy bear": ["teddy bear", "bear", "plush toy", "stuffed animal", "toy"],
    "car": ["car", "automobile", "vehicle", "toy car", "sedan"],
    "bookshelf": ["bookshelf", "bookcase", "shelf", "shelving", "cabinet"],
    "plant pot": ["plant pot", "flower pot", "planter", "pot", "houseplant"],
    "bottle": ["bottle", "flask", "water bottle", "jar", "container"],
    "sofa": ["sofa", "couch", "settee", "loveseat", "furniture"],
    "monitor": ["monitor", "screen", "display", "computer screen", "television"],
}
QUERIES = (  # (text, what it is, the level and name of the true object(s); None: nothing)
    ("mug", "a whole", 0, "mug"),
    ("bear nose", "a part", 1, "bear nose"),
    ("coffee cup", "a synonym", 0, "mug"),
    ("giraffe", "nothing", None, None),
)
DEGRADE = synthetic.Degradations(boundary_jitter_px=1, drop_prob=0.1, split_prob=0.05, merge_prob=0.05)


@dataclass
class DemoResult:
    """What run_demo made.

    Parameters
    ----------
    out_dir : Path
        The output folder.
    summary : dict
        The content of out_dir/summary.json (groups, 3D IoUs of the queries, stage seconds).
    """

    out_dir: Path
    summary: dict


def check_out_dir(out_dir: Path, overwrite: bool, marker: str = MARKER) -> bool:
    """Whether `out_dir` is this command's own: absent, empty, or holding its `marker`.

    Parameters
    ----------
    out_dir : Path
        The output folder.
    overwrite : bool
        Accept a non-empty folder without the marker (it stays the user's: False is returned).
    marker : str
        The name of the file that marks a folder this command made.

    Returns
    -------
    bool
        True when the folder is the command's own (or absent), False for a user's folder accepted
        with `overwrite`.

    Raises
    ------
    FileExistsError
        For a file, or a non-empty folder without the marker unless `overwrite`.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise FileExistsError(f"{out_dir}: exists and is not a folder; choose another --out")
    if out_dir.exists() and any(out_dir.iterdir()) and not (out_dir / marker).exists():
        if not overwrite:
            raise FileExistsError(
                f"{out_dir}: folder exists and is not empty; choose another --out or pass --overwrite"
            )
        return False
    return True


def prepare_out_dir(out_dir: Path, overwrite: bool, marker: str = MARKER) -> None:
    """Create `out_dir`, refusing a non-empty folder this command did not make unless `overwrite`.

    Only a folder made here gets the marker: one written into with overwrite stays the user's,
    and the next run asks again.

    Parameters
    ----------
    out_dir : Path
        The output folder.
    overwrite : bool
        Write into a non-empty folder that holds no `marker`.
    marker : str
        The name of the file that marks a folder this command made.

    Raises
    ------
    FileExistsError
        As check_out_dir.
    """
    if check_out_dir(out_dir, overwrite, marker):
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / marker).touch()


class Stages:
    """Wall time per named stage."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    def run(self, name: str, fn, *args, **kw):
        """Call ``fn(*args, **kw)``, add its wall time to stage `name`, and return its result."""
        t0 = time.perf_counter()
        out = fn(*args, **kw)
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0
        return out


def shuffled_local_ids(labels: np.ndarray, rng) -> np.ndarray:
    """(L, H, W) labels with the ids of each level renumbered by a random permutation (0 kept)."""
    out = np.zeros_like(labels)
    for level, image in enumerate(labels):
        ids = np.unique(image[image > 0])
        lut = np.zeros(int(image.max()) + 1, labels.dtype)
        lut[ids] = rng.permutation(ids.size) + 1
        out[level] = lut[image]
    return out


def truth_match(scene: synthetic.SyntheticScene, groups) -> list[tuple[int, float]]:
    """Per object: (the true label of its level that it overlaps most, their 3D IoU)."""
    out = []
    for o in range(len(groups)):
        level, ids = int(groups.levels[o]), groups.gaussians(o)
        true = scene.labels[level]
        counts = np.bincount(true[ids], minlength=true.max() + 1) if ids.size else np.zeros(1, np.int64)
        counts[0] = 0
        k = int(np.argmax(counts))
        iou = counts[k] / (ids.size + np.count_nonzero(true == k) - counts[k]) if k else 0.0
        out.append((k, float(iou)))
    return out


def truth_nouns(scene, groups, matches) -> dict[str, list[str]]:
    """Ground-truth hypotheses: the names of the true objects and parts, with synonyms."""
    out = {}
    for o, (k, _) in enumerate(matches):
        level = int(groups.levels[o])
        if k == 0:
            continue  # a group that matches nothing true gets no nouns (it never matches a query)
        name = scene.names[level][k]
        if level == 0:
            out[groups.object_ids[o]] = list(KIND_NOUNS.get(name, [name]))
        else:
            kind = scene.names[0][scene.parents[level][k]] if level == 1 else name.split()[0]
            last = name.split()[-1]
            out[groups.object_ids[o]] = list(dict.fromkeys([name, f"{kind} {last}", last]))
    return out


def write_key_views(out_dir: Path, groups, photos, masks) -> dict[str, list[Path]]:
    """Each object's 3 key views (largest masks, green outline) as JPEG files in out_dir/keyviews."""
    folder = out_dir / "keyviews"
    folder.mkdir(exist_ok=True)
    files = {}
    for oid, images in key_view_images(groups, photos, masks, n=3, encode="jpeg").items():
        files[oid] = []
        for i, data in enumerate(images):
            path = folder / f"{oid}_{i}.jpg"
            write_atomically(path, lambda f, d=data: f.write(d), overwrite=True)
            files[oid].append(path)
    return files


def vlm_nouns(vlm, groups, key_views: dict, out_dir: Path) -> tuple[dict, list]:
    """Hypotheses asked of a configured VLM, shown each object's key views (cached in out_dir)."""
    images = {oid: [p.read_bytes() for p in paths] for oid, paths in key_views.items()}
    result = ask_hypotheses(groups, vlm, images, cache=VLMCache(out_dir / "vlm_cache"))
    return result.hypotheses, result.failures


def write_sheet(out_dir: Path, groups, key_views: dict, hypotheses: dict) -> Path:
    """The contact sheet: per object its key views and nouns (out_dir/index.html)."""
    sizes = groups.sizes()
    rows = [
        SheetObject(
            oid,
            int(groups.levels[o]),
            int(sizes[o]),
            tuple(hypotheses.get(oid, ())),
            tuple(key_views.get(oid, ())),
            tuple(groups.view_names[v] for v in groups.key_views(o, 3)),
        )
        for o, oid in enumerate(groups.object_ids)
    ]
    return write_contact_sheet(out_dir, rows, title="extrinsplat demo: objects, key views and nouns")


def query_truth(scene, level, name) -> np.ndarray:
    """(N,) bool: the true Gaussians of every object or part of `level` called `name`."""
    if level is None:
        return np.zeros(len(scene.gaussians), bool)
    ids = [k for k, n in scene.names[level].items() if n == name]
    return np.isin(scene.labels[level], ids)


def iou(found: np.ndarray, truth: np.ndarray) -> float:
    """The 3D IoU of two (N,) bool selections of Gaussians; 1.0 when both are empty."""
    union = np.count_nonzero(found | truth)
    return float(np.count_nonzero(found & truth) / union) if union else 1.0


def run_demo(
    out_dir: str | Path = "demo_out",
    *,
    seed: int = 0,
    n_views: int = 24,
    gaussians_per_object: int = 3000,
    width: int = 320,
    height: int = 240,
    overwrite: bool = False,
    vlm=None,
    log=print,
) -> DemoResult:
    """Run the demo on a synthetic scene and write its files into out_dir (see the module docstring).

    Parameters
    ----------
    out_dir : str or Path
        The output folder (a folder the demo made is replaced; another needs `overwrite`).
    seed : int
        Seed of the scene, the mask degradations and the id shuffles.
    n_views : int
        Cameras around the scene (>= 1).
    gaussians_per_object : int
        Gaussians per object.
    width, height : int
        Image size, pixels.
    overwrite : bool
        Write into a non-empty folder the demo did not make.
    vlm : VLM, None or False
        A VLM to ask for the nouns; None: the one configured in the environment, if any; False:
        none (the known names are used).
    log : callable
        ``log(str)`` receives the summary lines.

    Returns
    -------
    DemoResult
        The folder and the summary.

    Raises
    ------
    ValueError
        When `n_views` < 1.
    FileExistsError
        As check_out_dir.
    """
    if n_views < 1:
        raise ValueError(f"the demo needs at least one view, got {n_views}")
    out_dir = Path(out_dir)
    check_out_dir(out_dir, overwrite)  # before the work; the folder is made once the scene is
    t_start, stages = time.perf_counter(), Stages()
    scene = stages.run(
        "scene",
        synthetic.make_scene,
        n_objects=6,
        gaussians_per_object=gaussians_per_object,
        n_views=n_views,
        width=width,
        height=height,
        seed=seed,
    )
    prepare_out_dir(out_dir, overwrite)
    g, cams = scene.gaussians, scene.cameras
    log(
        f"synthetic scene: {len(g):,} Gaussians, {len(scene.names[0])} objects, {len(scene.names[1])} parts, "
        f"{n_views} views at {width}x{height}"
    )

    photos = stages.run("render", lambda: [render(g, cam, background=(1.0, 1.0, 1.0)).rgb for cam in cams])
    rng = np.random.default_rng(seed)
    local = stages.run(
        "masks",
        lambda: [
            shuffled_local_ids(synthetic.render_label_images(scene, cam, degrade=DEGRADE, rng=seed * 1000 + v), rng)
            for v, cam in enumerate(cams)
        ],
    )
    masks = stages.run("association", associate_masks, g, cams, local).to_array()
    timings: dict = {}
    groups = stages.run("matching", group_objects, g, cams, masks, timings=timings)
    matches = truth_match(scene, groups)

    if vlm is None:
        vlm = vlm_from_env()
    failures: list = []
    photos8 = [to_uint8(p) for p in photos]
    key_views = stages.run("key views", write_key_views, out_dir, groups, photos8, masks)
    if vlm:
        log(f"hypotheses: asking {vlm!r} about {len(groups)} objects")
        hypotheses, failures = stages.run("vlm", vlm_nouns, vlm, groups, key_views, out_dir)
    else:
        hypotheses = stages.run("hypotheses", truth_nouns, scene, groups, matches)
    encoder = stages.run("encoder load", MiniLMEncoder)
    index = stages.run("encoding", build_index, groups, hypotheses, encoder, gaussians=g, allow_missing=True)
    stages.run("io", index.save, out_dir / "index.npz", overwrite=True)
    stages.run("io", write_scene, out_dir, g, cams)

    answers = stages.run("queries", query, index, [q[0] for q in QUERIES], encoder)
    queries = []
    for (text, kind, level, name), sel in zip(QUERIES, answers):
        found = np.zeros(len(g), bool)
        found[sel.gaussians] = True
        queries.append(
            dict(
                text=text,
                kind=kind,
                truth=name,
                matched=list(sel.object_ids),
                scores=[round(float(s), 4) for s in sel.scores],
                gaussians=int(sel.gaussians.size),
                iou=iou(found, query_truth(scene, level, name)),
            )
        )
    stages.run("pictures", _pictures, out_dir, scene, photos, masks, answers)
    stages.run("contact sheet", write_sheet, out_dir, groups, key_views, hypotheses)
    summary = _summary(scene, groups, matches, queries, stages, timings, vlm, failures, seed, width, height)
    summary["total_seconds"] = time.perf_counter() - t_start
    payload = json.dumps(summary, indent=2).encode()
    write_atomically(out_dir / "summary.json", lambda f: f.write(payload), overwrite=True)
    _print_summary(summary, out_dir, log)
    return DemoResult(out_dir, summary)


def write_scene(out_dir: Path, g, cams) -> None:
    """Write scene/ and scene.json, as a build records a scene made in memory.

    So `extrinsplat query` and `edit` work on the demo's folder too.

    Parameters
    ----------
    out_dir : Path
        The demo's folder.
    g : Gaussians
        The scene's Gaussians.
    cams : list of Camera
        Its cameras.
    """
    (out_dir / "scene").mkdir(exist_ok=True)
    save_scene_files(out_dir / "scene", g, cams, overwrite=True)
    record = json.dumps(IN_FOLDER_SCENE).encode()
    write_atomically(out_dir / "scene.json", lambda f: f.write(record), overwrite=True)


def _pictures(out_dir: Path, scene, photos, masks, answers) -> None:
    """demo.png (render | objects | parts, 4 views) and queries.png (highlight | alone per query)."""
    n_views = len(scene.cameras)
    chosen = list(range(0, n_views, max(1, n_views // 4)))[:4]
    rows = [
        side_by_side([photos[v], overlay_labels(photos[v], masks[v][0]), overlay_labels(photos[v], masks[v][1])])
        for v in chosen
    ]
    save_png(out_dir / "demo.png", stack_rows(rows), overwrite=True)
    cam = scene.cameras[0]
    rows = []
    for sel in answers:
        h = highlight_render(scene.gaussians, cam, sel.gaussians, background=(1.0, 1.0, 1.0))
        rows.append(side_by_side([h.highlight, h.alone]))
    save_png(out_dir / "queries.png", stack_rows(rows), overwrite=True)


def _summary(scene, groups, matches, queries, stages, timings, vlm, failures, seed, width, height) -> dict:
    per_level = {}
    for level, name in ((0, "objects"), (1, "parts")):
        rows = [o for o in groups.objects_at(level)]
        best: dict[int, float] = {}
        for o in rows:  # the best group for each true label (splits leave extra groups)
            k, value = matches[o]
            if k:
                best[k] = max(best.get(k, 0.0), value)
        per_level[name] = dict(
            groups=len(rows),
            true=len(scene.names[level]),
            mean_best_iou=float(np.mean([best.get(k, 0.0) for k in scene.names[level]])),
        )
    seconds = dict(stages.seconds)
    seconds["contributions"] = timings.get("contributions", 0.0)
    seconds["grouping + neutral points"] = timings.get("grouping", 0.0)
    return dict(
        gaussians=len(scene.gaussians),
        views=len(scene.cameras),
        width=width,
        height=height,
        seed=seed,
        ground_truth_used=["masks (rendered from the known labels, then degraded and shuffled)"]
        + ([] if vlm else ["nouns (the known names with synonyms; set EXTRINSPLAT_VLM_URL to ask a VLM)"]),
        hypotheses="vlm" if vlm else "ground truth",
        vlm_failures=[f.object_id for f in failures],
        groups=per_level,
        neutral_removed=int(groups.diagnostics["neutral_removed"].sum()),
        queries=queries,
        stage_seconds=seconds,
    )


def _print_summary(summary: dict, out_dir: Path, log) -> None:
    for level, s in summary["groups"].items():
        log(f"{level}: {s['groups']} groups for {s['true']} true {level}, mean best 3D IoU {s['mean_best_iou']:.3f}")
    log(f"neutral points removed: {summary['neutral_removed']}")
    log("ground truth used: " + "; ".join(summary["ground_truth_used"]))
    log(f"  {'query':<12} {'is':<10} {'matched objects (score)':<44} {'3D IoU':>6}")
    for q in summary["queries"]:
        matched = ", ".join(f"{o} ({s:.2f})" for o, s in zip(q["matched"], q["scores"])) or "nothing"
        log(f"  {q['text']:<12} {q['kind']:<10} {matched:<44} {q['iou']:>6.3f}")
    log("stage seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in summary["stage_seconds"].items()))
    log(
        f"wrote {out_dir / 'demo.png'}, {out_dir / 'queries.png'}, {out_dir / 'index.npz'}, the contact sheet "
        f"{out_dir / 'index.html'} and {out_dir / 'summary.json'} in {summary['total_seconds']:.1f} s"
    )
