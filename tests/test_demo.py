"""The built-in demo: the whole method on a synthetic scene, its files, its summary, and the
VLM path (a local stand-in VLM) with its cache."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
from PIL import Image

from extrinsplat import load_index
from extrinsplat.build.demo import MARKER, QUERIES, run_demo
from extrinsplat.cli.app import main
from helpers import DEMO_FILES

W, H, VIEWS, GPO = 96, 72, 4, 200
ARGS = ["--views", str(VIEWS), "--gaussians-per-object", str(GPO), "--size", f"{W}x{H}"]
GAP = 4  # viz.side_by_side / stack_rows default gap


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """One CLI demo run into a fresh folder: (folder, return code, stdout, summary)."""
    out = tmp_path_factory.mktemp("demo") / "out"
    stdout = io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        for name in ("EXTRINSPLAT_VLM_API", "EXTRINSPLAT_VLM_URL", "EXTRINSPLAT_VLM_MODEL"):
            mp.delenv(name, raising=False)
        with contextlib.redirect_stdout(stdout):
            rc = main(["demo", *ARGS, "--out", str(out)])
    return out, rc, stdout.getvalue(), json.loads((out / "summary.json").read_text())


def test_demo_files(demo_run):
    out, rc, stdout, _ = demo_run
    assert rc == 0
    names = {p.name for p in out.iterdir()}
    assert names == {MARKER, *DEMO_FILES}
    objects = summary_objects(out)
    assert {p.name for p in (out / "contact_sheet").iterdir()} == {f"{o}.png" for o in objects}
    page = (out / "index.html").read_text()
    assert all(f"contact_sheet/{o}.png" in page for o in objects) and "coffee mug" in page
    for name in ("demo.png", "queries.png", "summary.json", "index.npz", "index.html"):
        assert str(out / name) in stdout
    assert "ground truth used: masks" in stdout and "nouns (the known names" in stdout


def summary_objects(out) -> list[str]:
    return list(load_index(out / "index.npz").object_ids)


def test_demo_pictures(demo_run):
    out = demo_run[0]
    with Image.open(out / "demo.png") as im:
        demo = np.asarray(im.convert("RGB"))
    assert demo.shape == (4 * H + 3 * GAP, 3 * W + 2 * GAP, 3)  # 4 views x (render | objects | parts)
    with Image.open(out / "queries.png") as im:
        queries = np.asarray(im.convert("RGB"))
    assert queries.shape == (len(QUERIES) * H + (len(QUERIES) - 1) * GAP, 2 * W + GAP, 3)
    assert demo[:H, :W].std() > 5 and queries[:H, :W].std() > 5


def test_demo_summary_and_queries(demo_run):
    out, _, _, summary = demo_run
    assert (summary["views"], summary["width"], summary["height"], summary["seed"]) == (VIEWS, W, H, 0)
    assert summary["hypotheses"] == "ground truth" and len(summary["ground_truth_used"]) == 2
    assert summary["groups"]["objects"]["true"] == 6 and summary["groups"]["objects"]["mean_best_iou"] > 0.6
    by_text = {q["text"]: q for q in summary["queries"]}
    assert set(by_text) == {q[0] for q in QUERIES}
    assert by_text["giraffe"]["matched"] == [] and by_text["giraffe"]["gaussians"] == 0
    assert by_text["mug"]["matched"] and by_text["mug"]["iou"] > 0.5
    assert by_text["mug"]["matched"][0] in by_text["coffee cup"]["matched"]  # the synonym finds the mug
    for q in summary["queries"]:
        assert 0.0 <= q["iou"] <= 1.0 and len(q["scores"]) == len(q["matched"])
    seconds = summary["stage_seconds"]
    for stage in ("masks", "association", "matching", "encoding", "contributions", "grouping + neutral points"):
        assert seconds[stage] > 0, stage  # timed (a stage left out of the timings reads 0.0)
    assert seconds["contributions"] + seconds["grouping + neutral points"] <= seconds["matching"]  # parts of it
    outer = sum(v for k, v in seconds.items() if k not in ("contributions", "grouping + neutral points"))
    assert outer <= summary["total_seconds"]


def test_demo_index_belongs_to_its_scene(demo_run):
    from extrinsplat.testing import synthetic

    index = load_index(demo_run[0] / "index.npz")
    scene = synthetic.make_scene(n_objects=6, gaussians_per_object=GPO, n_views=VIEWS, width=W, height=H, seed=0)
    index.check_scene(scene.gaussians)


def test_demo_is_deterministic(demo_run, tmp_path):
    again = run_demo(
        tmp_path / "again", n_views=VIEWS, gaussians_per_object=GPO, width=W, height=H, log=lambda *a: None
    )
    first = demo_run[3]
    for key in ("gaussians", "groups", "neutral_removed", "queries"):
        assert json.loads(json.dumps(again.summary[key])) == first[key]


class StandInVLM:
    """A local VLM: checks it is shown images and a prompt, and names every object a mug."""

    def __init__(self):
        self.calls = 0

    def __repr__(self):
        return "StandInVLM()"

    def describe(self, images, prompt):
        assert images and "five" in prompt.lower()
        self.calls += 1
        return "mug / cup / coffee mug / teacup / beaker"


def test_demo_asks_a_configured_vlm_and_caches(tmp_path):
    vlm = StandInVLM()
    args = dict(n_views=2, gaussians_per_object=60, width=40, height=30, log=lambda *a: None)
    first = run_demo(tmp_path / "o", vlm=vlm, **args)
    assert first.summary["hypotheses"] == "vlm" and first.summary["vlm_failures"] == []
    assert first.summary["ground_truth_used"] == ["masks (rendered from the known labels, then degraded and shuffled)"]
    asked = vlm.calls
    assert asked == sum(level["groups"] for level in first.summary["groups"].values())  # once per object
    by_text = {q["text"]: q for q in first.summary["queries"]}
    assert by_text["mug"]["matched"]  # every object answered "mug"
    run_demo(tmp_path / "o", vlm=vlm, **args)  # the same folder: answers come from the cache
    assert vlm.calls == asked


def test_demo_at_a_size_too_small_to_hold_the_objects(tmp_path):
    """4x3 pixels: levels whose masks hold no object at all (the association indexed an empty
    table); the demo finds nothing and says so, without failing."""
    result = run_demo(tmp_path / "tiny", n_views=2, gaussians_per_object=GPO, width=4, height=3, log=lambda *a: None)
    assert json.loads((tmp_path / "tiny" / "summary.json").read_text()) == json.loads(json.dumps(result.summary))
    assert [level["groups"] for level in result.summary["groups"].values()] == [0, 0]
    assert all(q["matched"] == [] and q["gaussians"] == 0 for q in result.summary["queries"])
