"""The end-to-end pipeline on tiny synthetic scenes written to disk in the INRIA, COLMAP and
nerfstudio layouts: scene loading, the build, resuming (stage hashes), the VLM cache, SAM
masks resumed per view, the contact sheet, the report and the progress printer."""

from __future__ import annotations

import io
import json
import resource
import sys
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest

from extrinsplat import load_ply, render, save_ply
from extrinsplat.build.errors import PipelineError
from extrinsplat.build.pipeline import build_scene_index, open_built
from extrinsplat.build.progress import Progress
from extrinsplat.build.scene import Scene, load_scene, reopen_scene
from extrinsplat.index import query
from extrinsplat.io.cameras import Camera, load_cameras, save_gs_cameras_json
from extrinsplat.io.files import to_uint8
from extrinsplat.semantics.vlm import VLMError
from extrinsplat.testing import synthetic
from helpers import write_inria_scene

pytest.importorskip("onnxruntime")
ALL_STAGES = {"groups", "key views", "hypotheses", "index", "contact sheet"}


@pytest.fixture(scope="module")
def scene_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene")
    return root, write_inria_scene(root)


@pytest.fixture(scope="module")
def built(scene_root, tmp_path_factory):
    root, truth = scene_root
    out = tmp_path_factory.mktemp("built") / "out"
    result = build_scene_index(root / "output", out, masks=root / "source" / "object_mask",
                               hypotheses=root / "nouns.json", quiet=True)  # fmt: skip
    return out, result, truth


def _build(root, out, **kw):
    args = dict(masks=root / "source" / "object_mask", hypotheses=root / "nouns.json", quiet=True)
    args.update(kw)
    return build_scene_index(root / "output", out, **args)


def _skipped(result) -> set:
    return {k for k, v in result.status.items() if v == "skipped (done)"}


# -- scenes ------------------------------------------------------------------------------------


def test_save_gs_cameras_json_round_trip(tmp_path):
    cam = Camera.look_at((2.0, -1.0, 1.5), (0.0, 0.2, 0.1), width=40, height=30)
    K = cam.K.copy()
    K[0, 2] += 3.5  # an off-centre principal point is written as cx
    off = Camera(cam.viewmat, K, cam.width, cam.height, "a")
    save_gs_cameras_json(tmp_path / "cameras.json", [off])
    back = load_cameras(tmp_path / "cameras.json")[0]
    np.testing.assert_allclose(back.viewmat, off.viewmat, atol=1e-12)
    np.testing.assert_allclose(back.K, off.K, atol=1e-12)
    with pytest.raises(FileExistsError):
        save_gs_cameras_json(tmp_path / "cameras.json", [off])


def test_load_inria_output_latest_iteration_and_images_from_cfg_args(scene_root):
    root, truth = scene_root
    scene = load_scene(root / "output")
    assert scene.kind == "inria" and len(scene.gaussians) == len(truth.gaussians)
    assert [c.name for c in scene.cameras] == sorted(c.name for c in truth.cameras)
    assert all(Path(c.image_path).parent == root / "source" / "images" for c in scene.cameras)
    assert scene.image(0).shape == (48, 64, 3)
    assert len(load_scene(root / "output", 7000).gaussians) == 10
    half = load_scene(root / "output", scale=0.5)
    assert (half.cameras[0].width, half.cameras[0].height) == (32, 24) and half.image(0).shape == (24, 32, 3)
    with pytest.raises(PipelineError, match=r"no iteration 5 \(found 7000, 30000\)"):
        load_scene(root / "output", 5)


def test_load_colmap_and_nerfstudio_folders(scene_root, tmp_path):
    from scipy.spatial.transform import Rotation

    root, _ = scene_root
    inria = load_scene(root / "output")
    colmap = tmp_path / "colmap"
    (colmap / "sparse" / "0").mkdir(parents=True)
    (colmap / "images").symlink_to(root / "source" / "images")
    c0 = inria.cameras[0]
    (colmap / "sparse/0/cameras.txt").write_text(f"1 PINHOLE {c0.width} {c0.height} {c0.fx} {c0.fy} {c0.cx} {c0.cy}\n")
    lines = []
    for i, c in enumerate(inria.cameras, 1):
        x, y, z, w = Rotation.from_matrix(c.R).as_quat()
        lines.append(f"{i} {w} {x} {y} {z} {c.t[0]} {c.t[1]} {c.t[2]} 1 {c.name}.png\n\n")
    (colmap / "sparse/0/images.txt").write_text("".join(lines))
    (colmap / "sparse/0/points3D.txt").write_text("")
    with pytest.raises(PipelineError, match="no trained 3DGS PLY found"):
        load_scene(colmap)
    save_ply(colmap / "point_cloud.ply", inria.gaussians)
    nerf = tmp_path / "nerf"
    nerf.mkdir()
    frames = []
    for c in inria.cameras:
        c2w = np.linalg.inv(c.viewmat) @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV -> OpenGL axes
        frames.append({"file_path": f"images/{c.name}.png", "transform_matrix": c2w.tolist()})
    (nerf / "transforms.json").write_text(json.dumps({"fl_x": c0.fx, "fl_y": c0.fy, "cx": c0.cx, "cy": c0.cy,
                                                      "w": c0.width, "h": c0.height, "frames": frames}))  # fmt: skip
    (nerf / "exports" / "splat").mkdir(parents=True)
    save_ply(nerf / "exports" / "splat" / "splat.ply", inria.gaussians)
    for folder, kind in ((colmap, "colmap"), (nerf, "nerfstudio")):
        scene = load_scene(folder)
        assert scene.kind == kind and len(scene.gaussians) == len(inria.gaussians)
        for a, b in zip(inria.cameras, scene.cameras):
            assert a.name == b.name
            np.testing.assert_allclose(b.viewmat, a.viewmat, atol=1e-6)
    first = load_scene(colmap).cameras[0]
    assert Path(first.image_path).samefile(root / "source" / "images" / f"{first.name}.png")
    save_ply(colmap / "other.ply", inria.gaussians)
    (colmap / "point_cloud.ply").rename(colmap / "a.ply")
    with pytest.raises(PipelineError, match=r"several PLY files \(a.ply, other.ply\)"):
        load_scene(colmap)


def test_scene_folder_errors_say_what_was_looked_for(tmp_path):
    with pytest.raises(PipelineError, match="no such folder"):
        load_scene(tmp_path / "missing")
    with pytest.raises(PipelineError, match="looked for point_cloud/ with cameras.json .* transforms.json"):
        load_scene(tmp_path)
    (tmp_path / "f.ply").write_text("x")
    with pytest.raises(PipelineError, match="expected a scene folder"):
        load_scene(tmp_path / "f.ply")


# -- the build -----------------------------------------------------------------------------------


def test_build_end_to_end(built):
    out, result, truth = built
    for name in ("manifest.json", "groups.npz", "hypotheses.json", "index.npz", "encoder.json", "timings.json",
                 "index.html", "scene.json", "keyviews/keyviews.json"):  # fmt: skip
        assert (out / name).is_file(), name
    assert not [p for p in out.rglob("*.tmp")]
    idx = result.index
    assert len(idx) == len(result.groups) and idx.encoder_name == "all-MiniLM-L6-v2"
    opened = open_built(out)
    sel = query(opened.index, "mug", opened.encoder)
    assert sel.object_ids[0] == "L0_1"
    true_mug = np.flatnonzero(truth.labels[0] == 1)
    got = opened.index.gaussians("L0_1")
    assert len(np.intersect1d(got, true_mug)) / len(np.union1d(got, true_mug)) > 0.8
    timings = json.loads((out / "timings.json").read_text())
    assert {"matching (contributions)", "grouping + neutral points", "encoding", "key views"} <= set(timings["seconds"])
    assert timings["total"] >= sum(timings["seconds"].values())
    # MiB of this process's peak so far (getrusage: kB on Linux): a wrong unit is 1024 times off
    peak_now = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / (1024 * 1024 if sys.platform == "darwin" else 1024)
    assert 50 < timings["peak_rss_mb"] <= peak_now
    views = json.loads((out / "keyviews" / "keyviews.json").read_text())
    assert len(views["L0_1"]) == 3 and (out / "keyviews" / views["L0_1"][0]).read_bytes()[:3] == b"\xff\xd8\xff"
    assert opened.scene.kind == "inria" and len(opened.scene.gaussians) == len(truth.gaussians)


def test_rerun_skips_every_stage(built, scene_root):
    out, _, _ = built
    root, _ = scene_root
    before = {p: p.stat().st_mtime_ns for p in (out / "groups.npz", out / "index.npz", out / "index.html")}
    again = _build(root, out)
    assert ALL_STAGES <= _skipped(again)
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert again.index.object_ids == built[1].index.object_ids


def test_changed_parameter_reruns_from_that_stage(scene_root, tmp_path):
    root, _ = scene_root
    out = tmp_path / "out"
    _build(root, out)
    changed = _build(root, out, tau_h=0.5)
    # new groups: key views, index and sheet rerun; the file's nouns for the same objects do not
    assert _skipped(changed) & ALL_STAGES == {"hypotheses"}
    nouns = json.loads((root / "nouns.json").read_text())
    edited = tmp_path / "nouns.json"
    edited.write_text(json.dumps({**nouns, "L0_1": ["teacup <b>&"]}))
    later = _build(root, out, tau_h=0.5, hypotheses=edited)
    assert {"groups", "key views"} <= _skipped(later)
    assert not ({"hypotheses", "index", "contact sheet"} & _skipped(later))
    assert later.index.nouns[later.index.index_of("L0_1")] == ("teacup <b>&",)
    page = (out / "index.html").read_text()
    assert "teacup &lt;b&gt;&amp;" in page and "teacup <b>" not in page
    assert 'src="contact_sheet/L0_1.png"' in page and (out / "contact_sheet" / "L0_1.png").is_file()


def test_missing_nouns_are_an_error_unless_allowed(scene_root, tmp_path):
    root, _ = scene_root
    partial = tmp_path / "nouns.json"
    partial.write_text(json.dumps({"L0_1": ["mug"]}))
    with pytest.raises(PipelineError, match=r"no nouns for \d+ of \d+ objects .*--allow-missing"):
        _build(root, tmp_path / "a", hypotheses=partial)
    result = _build(root, tmp_path / "a", hypotheses=partial, allow_missing=True)
    assert result.index.nouns[result.index.index_of("L0_1")] == ("mug",)
    with pytest.raises(PipelineError, match="no nouns for"):  # the finished stage is checked too
        _build(root, tmp_path / "a", hypotheses=partial)
    assert _skipped(_build(root, tmp_path / "a", hypotheses=partial, allow_missing=True)) == ALL_STAGES


def test_an_interrupted_rerun_leaves_no_stage_with_another_runs_files(scene_root, tmp_path, monkeypatch):
    import extrinsplat.build.manifest as manifest

    root, _ = scene_root
    out = tmp_path / "out"
    _build(root, out)
    finish = manifest._Run.finish

    def interrupted(self, stage, *args, **kw):
        if stage == "groups":
            raise KeyboardInterrupt  # after the new groups.npz was written, before the manifest says so
        return finish(self, stage, *args, **kw)

    monkeypatch.setattr(manifest._Run, "finish", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _build(root, out, tau_h=0.5)
    monkeypatch.setattr(manifest._Run, "finish", finish)
    again, fresh = _build(root, out), _build(root, tmp_path / "fresh")
    assert (again.groups.members != fresh.groups.members).nnz == 0  # not the interrupted run's groups


def test_given_back_hypotheses_and_equal_views_do_not_rerun(scene_root, tmp_path):
    root, _ = scene_root
    out = tmp_path / "out"
    _build(root, out)
    _build(root, out, hypotheses=out / "hypotheses.json")  # the same nouns in the build's own layout
    assert _skipped(_build(root, out, hypotheses=out / "hypotheses.json")) == ALL_STAGES
    assert _skipped(_build(root, out, hypotheses=out / "hypotheses.json", views=1)) == ALL_STAGES  # every view


def test_a_damaged_manifest_is_refused_not_guessed(scene_root, tmp_path):
    root, _ = scene_root
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    first = _build(root, out, overwrite=True)
    for damage in ('{"format": ', '{"format": "extrinsplat.build", "stages": []}'):
        (out / "manifest.json").write_text(damage)
        with pytest.raises(PipelineError, match=r"manifest.json: damaged.*build into a new folder"):
            _build(root, out, overwrite=True)
        assert (out / "notes.txt").read_text() == "mine"
    # an older build's manifest, without the user's entries and the written files, still resumes
    (out / "manifest.json").write_text(json.dumps({"format": "extrinsplat.build", "version": 1, "stages": {}}))
    assert list(_build(root, out).index.object_ids) == list(first.index.object_ids)


def test_a_retrained_scene_drops_its_old_query_results(tmp_path):
    root = tmp_path / "scene"
    write_inria_scene(root)
    out = tmp_path / "out"
    _build(root, out)
    (out / "queries").mkdir()
    (out / "eval_lerf_opengaussian.json").write_text("{}")
    ply = root / "output" / "point_cloud" / "iteration_30000" / "point_cloud.ply"
    g = load_ply(ply)
    save_ply(ply, g.replace(opacities=g.opacities * 0.9), overwrite=True)
    _build(root, out)
    assert not (out / "queries").exists() and not (out / "eval_lerf_opengaussian.json").exists()


def test_refuses_a_foreign_non_empty_folder(scene_root, tmp_path):
    root, _ = scene_root
    (tmp_path / "mine.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="holds no manifest.json"):
        _build(root, tmp_path)
    assert (tmp_path / "mine.txt").read_text() == "keep me"


def test_needs_masks_and_hypotheses(scene_root, tmp_path):
    root, _ = scene_root
    with pytest.raises(PipelineError, match="no masks"):
        _build(root, tmp_path / "a", masks=None)
    with pytest.raises(PipelineError, match="no hypotheses"):
        _build(root, tmp_path / "b", hypotheses=None)


class FakeVLM:
    """Answers the object's nouns from a fixed list; fails (not fatally) after `budget` answers."""

    model = "fake-vlm"

    def __init__(self, budget=None):
        self.budget, self.calls = budget, 0
        self.lock = threading.Lock()

    def describe(self, images, prompt):
        with self.lock:
            if self.budget is not None and self.calls >= self.budget:
                raise VLMError("server unavailable (503)", status=503)
            self.calls += 1
            return f"thing/object/item{self.calls}/piece/part"


def test_vlm_stage_resumes_from_the_cache(scene_root, tmp_path):
    root, _ = scene_root
    out = tmp_path / "out"
    with pytest.raises(PipelineError, match=r"objects failed .* run again to ask only for the rest"):
        _build(root, out, hypotheses=None, vlm=FakeVLM(budget=4))
    failed = json.loads((out / "hypotheses_failures.json").read_text())
    vlm = FakeVLM()
    result = _build(root, out, hypotheses=None, vlm=vlm)
    n_objects = len(json.loads((out / "keyviews" / "keyviews.json").read_text()))
    assert len(failed) == n_objects - 4  # all but the 4 answers the budget allowed
    assert vlm.calls == n_objects - 4  # the 4 cached answers were not asked again
    assert len(result.hypotheses) == n_objects and {"groups", "key views"} <= _skipped(result)
    assert ALL_STAGES <= _skipped(_build(root, out, hypotheses=None, vlm=FakeVLM(budget=0)))
    assert not (out / "hypotheses_failures.json").exists()  # answered since


def test_objects_left_without_nouns_are_asked_again_and_reach_the_index(scene_root, tmp_path):
    root, _ = scene_root
    out = tmp_path / "out"
    first = _build(root, out, hypotheses=None, vlm=FakeVLM(budget=4), allow_missing=True)
    missing = [f.object_id for f in first.failures]
    n_asked = len(json.loads((out / "keyviews" / "keyviews.json").read_text()))  # objects with key views
    assert len(missing) == n_asked - 4  # all but the 4 answers the budget allowed
    assert all(not first.index.nouns[first.index.index_of(oid)] for oid in missing)
    vlm = FakeVLM()
    again = _build(root, out, hypotheses=None, vlm=vlm, allow_missing=True)
    assert vlm.calls == len(missing)  # only those, the others from the cache
    assert all(again.index.nouns[again.index.index_of(oid)] for oid in missing)  # the index follows the nouns
    assert "thing" in (out / "index.html").read_text()


def test_scene_in_memory_with_label_arrays(tmp_path):
    s = synthetic.make_scene(n_objects=2, gaussians_per_object=200, n_views=4, width=48, height=36, seed=1)
    photos = [to_uint8(render(s.gaussians, c).rgb) for c in s.cameras]
    scene = Scene(s.gaussians, list(s.cameras), images=lambda v: photos[v], image_fingerprint="seed1")
    masks = [synthetic.render_label_images(s, c) for c in s.cameras]
    hyps = {"L0_1": ["mug"], "L0_2": ["table"]}
    out = tmp_path / "out"
    result = build_scene_index(scene, out, masks=masks, hypotheses=hyps, quiet=True, allow_missing=True)
    assert (out / "masks" / "level0").is_dir() and (out / "scene" / "point_cloud.ply").is_file()
    again = reopen_scene(out)
    np.testing.assert_array_equal(again.gaussians.means, s.gaussians.means)
    assert query(result.index, "mug", open_built(out).encoder).object_ids[0] == "L0_1"
    assert ALL_STAGES <= _skipped(
        build_scene_index(scene, out, masks=masks, hypotheses=hyps, quiet=True, allow_missing=True)
    )


def test_label_folder_at_full_size_with_a_scaled_scene(scene_root, tmp_path):
    root, _ = scene_root
    scene = load_scene(root / "output", scale=0.5)
    result = build_scene_index(scene, tmp_path / "out", masks=root / "source" / "object_mask",
                               hypotheses={"L0_1": ["mug"]}, quiet=True, allow_missing=True)  # fmt: skip
    assert "L0_1" in result.index.object_ids
    assert json.loads((tmp_path / "out" / "scene.json").read_text())["scale"] == 0.5


def test_sam_masks_resume_per_view(scene_root, tmp_path):
    from extrinsplat.masks.auto import AutoMaskSettings
    from helpers import SAM_DECODER
    from helpers import make_sam_model as make_model

    root, _ = scene_root
    model = make_model(tmp_path, "sam", **SAM_DECODER)
    settings = AutoMaskSettings(points_per_side=4, min_region_area=0, min_label_area=4)
    out = tmp_path / "out"
    kw = dict(masks=None, sam=model, sam_settings=settings, hypotheses=None, vlm=FakeVLM(), quiet=True)
    first = _build(root, out, **kw)
    files = sorted(p.name for p in (out / "masks_sam").glob("*.npy"))
    assert len(files) == 6 and first.status["masks (SAM)"] == "6 views"
    assert (out / "masks" / "level0").is_dir() and len(first.groups) > 0
    (out / "masks_sam" / files[2]).unlink()  # as if the run had stopped before this view
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["stages"]["sam"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    second = _build(root, out, **kw)
    assert second.status["masks (SAM)"] == "1 views" and second.status["association"] == "skipped (done)"


# -- progress --------------------------------------------------------------------------------


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_draws_a_bar_on_a_terminal_plain_lines_on_a_pipe_and_nothing_when_quiet():
    pipe = io.StringIO()
    with Progress("views", 10, stream=pipe) as bar:
        bar.update(3)
    # a pipe or log file gets plain lines (no carriage returns): here only the closing one
    assert pipe.getvalue().count("\n") == 1 and "3/10" in pipe.getvalue() and "\r" not in pipe.getvalue()
    tty = _Tty()
    with Progress("views", 10, stream=tty) as bar:
        bar.callback()(3, 10)
        assert "3/10" in bar.line() and "30%" in bar.line()
        bar.set(10)
    assert tty.getvalue().endswith("\n") and "10/10" in tty.getvalue()
    quiet = _Tty()
    with Progress("views", 10, stream=quiet, quiet=True) as bar:
        bar.update(10)
    assert quiet.getvalue() == ""


def test_missing_photo_names_the_camera_and_the_option(scene_root):
    root, truth = scene_root
    scene = Scene(truth.gaussians, list(truth.cameras), kind="inria", source={"images": str(root / "nowhere")})
    with pytest.raises(PipelineError, match=r"no image file for camera 'view_000' \(looked in .*nowhere\).*--images"):
        scene.image(0)


def test_hand_edited_hypotheses_are_never_replaced(scene_root, tmp_path):
    root, _ = scene_root
    out = tmp_path / "out"
    _build(root, out)
    edited = json.loads((out / "hypotheses.json").read_text())
    edited["L0_1"] = ["my own noun"]
    (out / "hypotheses.json").write_text(json.dumps(edited))
    # an upstream change reruns the VLM stage, whose answers would replace the edits: refused
    with pytest.raises(PipelineError, match=r"hypotheses.json: changed since the last build wrote it .*--hypotheses"):
        _build(root, out, hypotheses=None, vlm=FakeVLM(), n_key_views=2)
    other = tmp_path / "other_nouns.json"
    other.write_text(json.dumps({**edited, "L0_1": ["another noun"]}))
    with pytest.raises(PipelineError, match="changed since the last build"):
        _build(root, out, hypotheses=other)  # another file: also refused
    assert json.loads((out / "hypotheses.json").read_text())["L0_1"] == ["my own noun"]
    result = _build(root, out, hypotheses=out / "hypotheses.json", n_key_views=2)  # given back: used
    assert (
        result.hypotheses["L0_1"] == ["my own noun"]
        and "L0_1" in query(result.index, "my own noun", open_built(out).encoder).object_ids
    )
    _build(root, out, hypotheses=None, vlm=FakeVLM(), n_key_views=3)  # unchanged since: replaced
    assert json.loads((out / "hypotheses.json").read_text())["L0_1"][0] == "thing"


def test_hand_edits_to_a_finished_stage_are_not_ignored(scene_root, tmp_path):
    root, _ = scene_root
    out = tmp_path / "out"
    _build(root, out)
    (out / "hypotheses.json").write_text(
        json.dumps({**json.loads((out / "hypotheses.json").read_text()), "L0_1": ["mine"]})
    )
    with pytest.raises(
        PipelineError, match=r"hypotheses.json: changed since the last build wrote it .*would be ignored.*--hypotheses"
    ):
        _build(root, out)  # the same command: its stage is done, but the index would not have the edits
    result = _build(root, out, hypotheses=out / "hypotheses.json")
    assert result.index.nouns[result.index.index_of("L0_1")] == ("mine",)


def test_contact_sheet_lists_the_key_views_sent(scene_root, tmp_path):
    import re

    root, _ = scene_root
    for n in (1, 2):
        result = _build(root, tmp_path / f"out{n}", n_key_views=n, vlm=FakeVLM(), hypotheses=None)
        page = (tmp_path / f"out{n}" / "index.html").read_text()
        listed = re.search(r'<tr id="L0_1">.*?<small>(.*?)</small>', page).group(1).split(", ")
        assert len(listed) == len(result.groups.key_views(result.groups.index_of("L0_1"), n)) == n


def test_overwrite_never_replaces_what_the_folder_held(scene_root, tmp_path):
    root, _ = scene_root
    out = tmp_path / "user"
    (out / "masks").mkdir(parents=True)
    (out / "masks" / "painted.png").write_bytes(b"mine")
    (out / "notes.txt").write_text("mine")
    masks = [np.stack([np.zeros((48, 64), np.int32)] * 2) for _ in range(6)]
    with pytest.raises(PipelineError, match=r"user/masks: was in the output folder before the build .* move it away"):
        build_scene_index(root / "output", out, masks=masks, hypotheses=root / "nouns.json", quiet=True, overwrite=True)
    assert (out / "masks" / "painted.png").read_bytes() == b"mine" and (out / "notes.txt").read_text() == "mine"
    # entries of other names stay beside the build's own
    (out / "masks" / "painted.png").unlink()
    (out / "masks").rmdir()
    _build(root, out, overwrite=True)
    assert (out / "notes.txt").read_text() == "mine" and (out / "index.npz").is_file()


def test_damaged_build_files_are_named(built, tmp_path):
    import shutil

    out, _, _ = built
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    for name, content, problem in [
        ("encoder.json", '{"kind": "minilm",', "damaged, not readable JSON"),
        ("encoder.json", "[1, 2]", "damaged: a JSON list, expected an object"),
        ("encoder.json", '{"kind": "nonsense"}', "cannot make the encoder"),
        ("scene.json", b"\xff\xfe", "damaged, not readable JSON"),
        ("scene.json", '{"path": null}', "damaged: path=None"),
        ("scene.json", "[" * 100000 + "]" * 100000, "damaged, not readable JSON"),
    ]:
        good = (copy / name).read_bytes()
        (copy / name).write_bytes(content if isinstance(content, bytes) else content.encode())
        with pytest.raises(PipelineError, match=f"{name}: {problem}"):
            open_built(copy) if name == "encoder.json" else reopen_scene(copy)
        (copy / name).write_bytes(good)


def test_scene_without_gaussians_is_refused(tmp_path):
    s = synthetic.make_scene(n_objects=1, gaussians_per_object=50, n_views=2, width=16, height=12, seed=2)
    scene = Scene(
        s.gaussians.subset(np.zeros(0, np.int64)), list(s.cameras), images=lambda v: np.zeros((12, 16, 3), np.uint8)
    )
    with pytest.raises(PipelineError, match="holds no Gaussians"):
        build_scene_index(
            scene, tmp_path / "out", masks=[np.zeros((1, 12, 16), np.int32)] * 2, hypotheses={}, quiet=True
        )


def test_only_the_views_used_need_label_files(scene_root, tmp_path):
    import shutil

    root, _ = scene_root
    masks = tmp_path / "masks"
    shutil.copytree(root / "source" / "object_mask", masks)
    names = sorted(p.stem for p in (masks / "level0").iterdir())
    for level in masks.iterdir():  # the odd views have no label files
        for name in names[1::2]:
            (level / f"{name}.png").unlink()
    logged = []
    result = build_scene_index(root / "output", tmp_path / "out", masks=masks, vlm=FakeVLM(), views=2,
                               quiet=True, log=logged.append)  # no allow_missing needed  # fmt: skip
    assert len(result.groups) > 0 and not any("no label file" in line for line in logged)
    with pytest.raises(PipelineError, match=r"no label file for 3 of the 6 views used: .*allow_missing=True"):
        build_scene_index(root / "output", tmp_path / "out2", masks=masks, vlm=FakeVLM(), quiet=True)
    (masks / "level1" / f"{names[0]}.png").unlink()  # one level missing in a used view: logged, not warned
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        build_scene_index(root / "output", tmp_path / "out3", masks=masks, vlm=FakeVLM(), views=2,
                          quiet=True, allow_missing=True, log=logged.append)  # fmt: skip
    assert any(line.startswith("masks: view") and "those levels are empty" in line for line in logged)


def test_allow_missing_does_not_index_a_vlm_that_answered_nothing(scene_root, tmp_path):
    root, _ = scene_root
    with pytest.raises(PipelineError, match="the VLM answered for none of the"):
        _build(root, tmp_path / "out", hypotheses=None, vlm=FakeVLM(budget=0), allow_missing=True)


def test_a_build_folder_holds_one_scene(scene_root, tmp_path):
    import shutil

    root, _ = scene_root
    out = tmp_path / "out"
    _build(root, out)
    (out / "queries" / "mug").mkdir(parents=True)
    (out / "eval_lerf_opengaussian.json").write_text("{}")
    other = tmp_path / "other_output"
    shutil.copytree(root / "output", other)  # the same content elsewhere: another scene folder
    args = dict(masks=root / "source" / "object_mask", hypotheses=root / "nouns.json", quiet=True)
    with pytest.raises(PipelineError, match=r"holds the build of another scene .*overwrite=True"):
        build_scene_index(other, out, **args)
    build_scene_index(other, out, overwrite=True, **args)
    assert not (out / "queries").exists() and not (out / "eval_lerf_opengaussian.json").exists()
    assert json.loads((out / "scene.json").read_text())["path"] == str(other.resolve())
    shutil.rmtree(other)  # moved away after the build
    with pytest.raises(
        PipelineError, match=r"scene.json: records the scene at .*other_output, which is no longer there"
    ):
        reopen_scene(out)


def test_iteration_only_for_inria_output_folders(scene_root, tmp_path):
    root, truth = scene_root
    with pytest.raises(PipelineError, match="not both"):
        load_scene(root / "output", 7000, ply=root / "output" / "point_cloud" / "iteration_7000" / "point_cloud.ply")
    folder = tmp_path / "plain"
    folder.mkdir()
    (folder / "cameras.json").write_bytes((root / "output" / "cameras.json").read_bytes())
    (folder / "splat.ply").write_bytes(
        (root / "output" / "point_cloud" / "iteration_30000" / "point_cloud.ply").read_bytes()
    )
    assert len(load_scene(folder).gaussians) == len(truth.gaussians)  # iteration_30000's PLY (7000's holds 10)
    with pytest.raises(PipelineError, match="an iteration applies to INRIA output folders only"):
        load_scene(folder, 7000)


def test_a_scene_that_is_not_the_indexed_one_is_refused_every_time(scene_root, tmp_path):
    import shutil

    from extrinsplat.index import SceneMismatchError

    root, truth = scene_root
    output = tmp_path / "output"
    shutil.copytree(root / "output", output)
    out = tmp_path / "out"
    build_scene_index(output, out, masks=root / "source" / "object_mask", hypotheses=root / "nouns.json", quiet=True)
    ply = output / "point_cloud" / "iteration_30000" / "point_cloud.ply"
    ply.unlink()
    save_ply(ply, truth.gaussians.subset(np.arange(len(truth.gaussians) - 1)))  # retrained meanwhile
    built = open_built(out)
    for _ in range(2):  # a second look (a rerun notebook cell) must not get the wrong scene
        with pytest.raises(SceneMismatchError):
            _ = built.scene
