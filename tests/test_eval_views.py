"""Scoring a selection against view masks (extrinsplat.evaluation.views)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from extrinsplat.evaluation.views import load_view_masks, score_mask, score_views, selection_share
from extrinsplat.testing.synthetic import make_scene

MASKS = Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "snowmiku_masks"


def test_score_mask_figures():
    a = np.zeros((4, 4), bool)
    b = a.copy()
    a[:2] = True
    b[1:3] = True
    s = score_mask(a, b, "tune")
    assert s.iou == pytest.approx(4 / 12) and s.accuracy == pytest.approx(8 / 16)
    assert s.precision == pytest.approx(0.5) and s.recall == pytest.approx(0.5) and s.split == "tune"
    assert score_mask(np.zeros((2, 2), bool), np.zeros((2, 2), bool)).iou == 1.0
    with pytest.raises(ValueError, match="shape"):
        score_mask(a, b[:2])


def test_selection_share_and_scores_on_a_synthetic_scene():
    scene = make_scene(n_objects=2, gaussians_per_object=300, n_views=3, width=64, height=48, seed=0)
    g, cams = scene.gaussians, scene.cameras
    everything = np.arange(len(g))
    share = selection_share(g, cams[0], everything)
    covered = share > 0.5
    assert np.allclose(share[covered], 1.0, atol=1e-4)
    assert selection_share(g, cams[0], np.zeros(0, np.int64)).max() < 1e-6  # float32 rounding of the colours
    truth = {cams[0].name: (covered, "tune"), cams[1].name: selection_share(g, cams[1], everything) > 0.5}
    s = score_views(g, cams, everything, truth)
    assert s.miou == pytest.approx(1.0) and s.macc == pytest.approx(1.0)
    assert list(s.subset("tune").per_view) == [cams[0].name]
    assert s.summary()["n_views"] == 2
    with pytest.raises(ValueError, match="no camera"):
        score_views(g, cams, everything, {"nope": covered})


def test_load_view_masks(tmp_path):
    lab = np.zeros((3, 4), np.uint8)
    lab[1, 1:3] = 2
    Image.fromarray(lab).save(tmp_path / "a.png")
    meta = {"size": [4, 3], "labels": {"cup": 2}, "views": {"a": {"objects": ["cup"], "split": "holdout"}}}
    (tmp_path / "masks.json").write_text(json.dumps(meta))
    m = load_view_masks(tmp_path, "cup")
    assert list(m) == ["a"] and m["a"][0].sum() == 2 and m["a"][1] == "holdout"
    assert load_view_masks(tmp_path, 2, split="tune") == {}
    with pytest.raises(ValueError, match="no object"):
        load_view_masks(tmp_path, "plate")
    with pytest.raises(ValueError, match="masks.json"):
        load_view_masks(tmp_path / "x", "cup")


def test_the_snowmiku_masks_are_there():
    meta = json.loads((MASKS / "masks.json").read_text())
    assert meta["labels"] == {"doll": 1, "door": 2, "bed": 3}
    doll = load_view_masks(MASKS, "doll")
    assert len(doll) == 13 and {s for _, s in doll.values()} == {"tune", "holdout"}
    assert all(m.shape == (186, 248) and m.any() for m, _ in doll.values())
    assert len(load_view_masks(MASKS, "door")) >= 4 and len(load_view_masks(MASKS, "bed")) >= 4


def test_cli_eval_views_scores_an_ids_file(tmp_path, capsys):
    from extrinsplat.build.pipeline import load_scene
    from helpers import run_cli, write_inria_scene

    write_inria_scene(tmp_path, n_objects=2, per_object=200, n_views=3)
    scene = load_scene(tmp_path / "output")
    g, cams = scene.gaussians, scene.cameras
    ids = np.arange(len(g) // 2)
    masks = tmp_path / "masks"
    masks.mkdir()
    views = {}
    for i, cam in enumerate(cams):
        Image.fromarray((selection_share(g, cam, ids) >= 0.5).astype(np.uint8)).save(masks / f"{cam.name}.png")
        views[cam.name] = {"objects": ["thing"], "split": "tune" if i else "holdout"}
    meta = {"size": [cams[0].width, cams[0].height], "labels": {"thing": 1}, "views": views}
    (masks / "masks.json").write_text(json.dumps(meta))
    (tmp_path / "ids.txt").write_text(" ".join(map(str, ids)))
    report = tmp_path / "report.json"
    argv = ["eval", "views", tmp_path / "output", "--masks", masks, "--object", "thing", "--ids", tmp_path / "ids.txt"]
    assert run_cli(*argv, "--json", report) == 0
    out = json.loads(report.read_text())
    assert out["miou"] == pytest.approx(1.0) and out["n_views"] == 3
    assert out["tune_miou"] == pytest.approx(1.0) and out["holdout_miou"] == pytest.approx(1.0)
    assert "mIoU 1.0000" in capsys.readouterr().out
    assert run_cli(*argv, "--json", report) == 2  # not replaced without --overwrite
    assert run_cli(*argv, "--split", "holdout") == 0
    assert "holdout  mIoU" in capsys.readouterr().out
    assert run_cli(*argv[:-2], "--ids", tmp_path / "none.txt") == 2
