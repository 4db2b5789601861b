"""The example scripts run as a user runs them (their main() with tiny options), so they cannot rot.

The synthetic defaults of query_scene.py, edit_scene.py and own_vlm.py (the latter with its
stand-in VLM and with a local OpenAI-compatible server), and snowmiku_doll.py on the real scene
with small options (realdata; skipped when the data is absent).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import extrinsplat as xs
from extrinsplat.build.pipeline import open_built
from helpers import ChatServer

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
sys.path.insert(0, str(EXAMPLES))

import edit_scene  # noqa: E402 (found on the path set above)
import own_vlm  # noqa: E402 (found on the path set above)
import query_scene  # noqa: E402 (found on the path set above)
import snowmiku_doll  # noqa: E402 (found on the path set above)

TINY = ["--objects", "2", "--gaussians-per-object", "300", "--synthetic-views", "4", "--size", "48x36"]


def test_query_scene_builds_a_synthetic_index_and_answers(tmp_path, capsys):
    out = tmp_path / "q"
    assert query_scene.main(["--out", str(out), *TINY]) == 0
    answers = {a["text"]: a for a in json.loads((out / "queries.json").read_text())}
    assert set(answers) == set(query_scene.SYNTHETIC_QUERIES)
    mug = answers["mug"]
    assert mug["objects"][0] == "L0_1" and mug["scores"][0] > 0.99 and mug["nouns"][0] == "mug"
    assert answers["coffee cup"]["objects"][:1] == ["L0_1"]  # a synonym, through the encoder
    assert answers["giraffe"]["objects"] == [] and answers["giraffe"]["n_gaussians"] == 0
    ids = np.load(out / "mug" / "ids.npy", allow_pickle=False)
    built = open_built(out / "index")
    np.testing.assert_array_equal(ids, xs.query(built.index, "mug", built.encoder).gaussians)
    assert len(ids) == mug["n_gaussians"] > 0
    assert list((out / "mug").glob("*_highlight.png")) and list((out / "mug").glob("*_alone.png"))
    assert not list((out / "giraffe").glob("*.png"))
    printed = capsys.readouterr().out
    assert "'giraffe': no object matches; best" in printed and "L0_1" in printed

    # a non-empty output folder is refused without --overwrite; a built folder is opened as it is
    assert query_scene.main(["--out", str(out), *TINY]) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    other = tmp_path / "q2"
    assert query_scene.main(["--index", str(out / "index"), "cup", "--views", "0,1", "--out", str(other)]) == 0
    (answer,) = json.loads((other / "queries.json").read_text())
    assert answer["objects"][0] == "L0_1" and len(list((other / "cup").glob("*_highlight.png"))) == 2
    assert query_scene.main(["--index", str(tmp_path / "nothing"), "cup", "--out", str(tmp_path / "q3")]) == 2
    assert "no index.npz" in capsys.readouterr().err


def test_edit_scene_removes_recolours_and_moves_the_selection(tmp_path, capsys):
    out = tmp_path / "e"
    argv = [
        "--out",
        str(out),
        "--remove",
        "mug",
        "--recolor",
        "table",
        "--translate",
        "table",
        "--color",
        "0",
        "0",
        "1",
        *TINY,
    ]
    assert edit_scene.main(argv) == 0
    report = json.loads((out / "edits.json").read_text())
    assert set(report) == {"remove", "recolor", "translate"}
    built = open_built(out / "index")
    g = built.scene.gaussians
    mug = xs.query(built.index, "mug", built.encoder).gaussians
    table = xs.query(built.index, "table", built.encoder).gaussians
    assert len(xs.load_ply(out / "removed.ply")) == len(g) - len(mug) == len(g) - report["remove"]["n_gaussians"]
    recolored = xs.load_ply(out / "recolored.ply")
    dc = (np.array([0.0, 0.0, 1.0]) - 0.5) / 0.28209479177387814
    np.testing.assert_allclose(recolored.sh[table, 0], np.broadcast_to(dc, (len(table), 3)), atol=1e-5)
    others = np.setdiff1d(np.arange(len(g)), table)
    np.testing.assert_array_equal(recolored.sh[others], g.sh[others])
    moved = xs.load_ply(out / "translated.ply")
    shift = moved.means[table] - g.means[table]
    assert np.allclose(shift, shift[0], atol=1e-5) and shift[0, 0] > 0 and np.allclose(shift[0, 1:], 0)
    np.testing.assert_array_equal(moved.means[others], g.means[others])
    assert len(xs.load_ply(out / "edited.ply")) == len(g) - len(mug)
    for op in report.values():  # the pixels that changed are where the selection is
        assert op["changed_pixels"] > 0 and op["changed_share_on_selection"] > 0.9, op
    assert all((out / f"{op}.png").is_file() for op in report)
    assert edit_scene.main(["--out", str(tmp_path / "e2"), "--remove", "giraffe", *TINY]) == 2
    assert "matches no object" in capsys.readouterr().err


def test_stand_in_names_the_colour_inside_the_green_outline():
    import cv2

    image = np.full((60, 80, 3), 255, np.uint8)
    cv2.circle(image, (40, 30), 18, (200, 30, 30), -1)
    cv2.circle(image, (40, 30), 18, (0, 255, 0), 2)
    assert own_vlm.colour_name(own_vlm.outlined_colour(image)) == "red"
    assert own_vlm.outlined_colour(np.full((20, 20, 3), 128, np.uint8)) is None
    assert [
        own_vlm.colour_name(np.array(c)) for c in ([0.1, 0.2, 0.9], [0.95, 0.95, 0.95], [0.45, 0.3, 0.1], [0.05] * 3)
    ] == ["blue", "white", "brown", "black"]


def test_own_vlm_with_the_stand_in_and_its_cache(tmp_path, capsys):
    out = tmp_path / "v"
    assert own_vlm.main(["--out", str(out), *TINY]) == 0
    summary = json.loads((out / "own_vlm.json").read_text())
    hyps = summary["hypotheses"]
    assert "STAND-IN" in summary["vlm"] and len(hyps) >= 2 and all(len(n) == 5 for n in hyps.values())
    assert summary["requests"] == len(hyps) + 1  # one per object, none when asked again, one raw answer
    assert summary["cached"] == len(hyps)
    printed = capsys.readouterr().out
    assert "asked again with the cache: 0 requests" in printed
    # a rerun reuses the finished build: only the raw answer is asked
    assert own_vlm.main(["--out", str(out), "--overwrite", *TINY]) == 0
    assert json.loads((out / "own_vlm.json").read_text())["requests"] == 1


def test_own_vlm_against_an_openai_compatible_server(tmp_path, monkeypatch):
    monkeypatch.delenv("EXTRINSPLAT_VLM_API_KEY", raising=False)
    server = ChatServer("1. Mug\n2. Cup\n3. Coffee mug\n4. Teacup\n5. Vessel")
    try:
        out = tmp_path / "v"
        assert own_vlm.main(["--out", str(out), "--vlm-url", server.url, "--vlm-model", "fake-vl", *TINY]) == 0
    finally:
        server.close()
    summary = json.loads((out / "own_vlm.json").read_text())
    assert all(n == ["mug", "cup", "coffee mug", "teacup", "vessel"] for n in summary["hypotheses"].values())
    assert len(server.requests) == summary["requests"] == len(summary["hypotheses"]) + 1
    assert all(
        path == "/v1/chat/completions" and model == "fake-vl" and 1 <= k <= 3 for path, model, k in server.requests
    )


def test_snowmiku_doll_says_when_the_data_is_absent(tmp_path, capsys):
    assert snowmiku_doll.main(["--data", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    assert "skipped: the Snow Miku scene is not in" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.realdata
def test_snowmiku_doll_on_the_real_scene(shared_data, tmp_path):
    data = shared_data("snowmiku")
    shared_data("snowmiku", "trained", "point_cloud.ply")
    out, figures = tmp_path / "out", tmp_path / "figures"
    small = [
        "--data",
        str(data),
        "--figures",
        str(figures),
        "--rounds",
        "1",
        "--propagate-every",
        "24",
        "--heldout",
        "0",
    ]
    assert snowmiku_doll.main([*small, "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["group_equals_selection"] and 10_000 < s["group_size"] < 60_000
    doll, door = s["queries"]
    assert doll["text"] == "doll" and doll["matched"] and doll["score"] > 0.99 and doll["gaussians"] == s["group_size"]
    assert door["text"] == "door" and not door["matched"] and door["score"] < 0.8
    assert set(s["box_checks"]) == set(snowmiku_doll.CHECK_BOXES)  # held-out photos only
    assert not set(s["propagated_into"]) & set(s["box_checks"])
    assert s["weight_inside_mean"] > 0.7, s["box_checks"]
    removed = s["group_size"] + s["remnants_removed"]
    assert s["no_doll_gaussians"] == len(xs.load_ply(out / "snowmiku_no_doll.ply")) == 105_308 - removed
    filled = len(xs.load_ply(out / "snowmiku_filled.ply"))
    assert filled == s["filled_gaussians"] == s["no_doll_gaussians"] - s["fill_dropped"] + s["fill_added"]
    assert s["fill_added"] > 0 and s["fill_views"] and not set(s["fill_views"]) & set(s["box_checks"])
    assert set(s["ghost"]) == set(s["box_checks"])  # measured in the held-out photos rendered
    assert s["ghost_mean"]["filled"]["hole_contrast"] < s["ghost_mean"]["remnants"]["hole_contrast"]
    assert all((figures / f"snowmiku_doll_{n}.png").is_file() for n in snowmiku_doll.FIGURES)
    # the pictures are not replaced without --overwrite
    assert snowmiku_doll.main([*small, "--out", str(tmp_path / "out2")]) == 2
    assert not (tmp_path / "out2").exists()
