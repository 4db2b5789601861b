"""`extrinsplat build / query / edit / eval` on a tiny synthetic scene in the INRIA layout
(see helpers.write_inria_scene): outputs, refusals to overwrite, and one-line errors."""

from __future__ import annotations

import dataclasses
import io
import json

import cv2
import numpy as np
import plyfile
import pytest

from extrinsplat import load_ply
from extrinsplat.build.pipeline import open_built
from extrinsplat.evaluation import lerf
from extrinsplat.index import query
from helpers import run_cli, write_inria_scene

pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    truth = write_inria_scene(root)
    out = root / "out"
    rc = run_cli("build", root / "output", "--out", out, "--masks", root / "source" / "object_mask",
                 "--hypotheses", root / "nouns.json", "--quiet")  # fmt: skip
    assert rc == 0
    return root, out, truth


def _one_error_line(capsys, needle: str) -> None:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0] and needle in err[0], err


def test_build_prints_the_report_and_resumes(built, capsys):
    root, out, _ = built
    args = [
        "build",
        root / "output",
        "--out",
        out,
        "--masks",
        root / "source" / "object_mask",
        "--hypotheses",
        root / "nouns.json",
    ]
    assert run_cli(*args) == 0
    printed = capsys.readouterr().out
    assert "peak memory" in printed and "groups: skipped (done)" in printed and "index.npz: 15 objects" in printed


def test_query_prints_writes_ids_renders_and_ply(built, capsys, tmp_path):
    _, out, truth = built
    assert run_cli("query", out, "mug", "giraffe", "--views", "0,view_002", "--ply", tmp_path / "mug.ply") == 2
    _one_error_line(capsys, "--ply writes one selection")
    assert run_cli("query", out, "mug", "giraffe", "--views", "0,view_002", "--out", tmp_path / "q") == 0
    printed = capsys.readouterr().out
    assert "'mug': 2 objects" in printed and "L0_1" in printed and "margin +" in printed
    assert "'giraffe': no object matches (rule relative); closest L" in printed and "short of the rule's bar" in printed
    folder = tmp_path / "q" / "mug"
    ids = np.load(folder / "ids.npy", allow_pickle=False)
    assert ids.tolist() == [int(x) for x in (folder / "ids.txt").read_text().split()]
    assert json.loads((folder / "selection.json").read_text())["objects"][0] == "L0_1"
    for name in ("view_000_highlight.png", "view_000_alone.png", "view_002_highlight.png", "view_002_alone.png"):
        assert cv2.imread(str(folder / name)).shape == (48, 64, 3)
    # an empty answer writes its selection.json only (ids only with --write-empty)
    assert sorted(p.name for p in (tmp_path / "q" / "giraffe").iterdir()) == ["selection.json"]
    assert json.loads((tmp_path / "q" / "giraffe" / "selection.json").read_text())["objects"] == []
    assert run_cli("query", out, "mug", "--no-render", "--ply", tmp_path / "mug.ply", "--out", tmp_path / "q2") == 0
    g = load_ply(tmp_path / "mug.ply")
    assert len(g) == len(ids)
    np.testing.assert_allclose(g.means, truth.gaussians.means[ids], atol=1e-6)
    assert run_cli("query", out, "mug", "--ply", tmp_path / "mug.ply") == 2
    _one_error_line(capsys, "file exists; pass --overwrite")
    assert run_cli("query", out, "mug", "--views", "99") == 2
    _one_error_line(capsys, "no camera named or numbered '99'")


def test_query_results_are_not_replaced_unasked(built, capsys, tmp_path):
    _, out, _ = built
    mine = tmp_path / "mine" / "mug"
    mine.mkdir(parents=True)
    (mine / "ids.txt").write_text("my notes")
    assert run_cli("query", out, "mug", "--no-render", "--out", tmp_path / "mine") == 2
    _one_error_line(capsys, "mug: holds earlier results; pass --overwrite")
    assert (mine / "ids.txt").read_text() == "my notes"
    assert run_cli("query", out, "mug", "--no-render", "--out", tmp_path / "mine", "--overwrite") == 0
    assert (mine / "ids.txt").read_text() != "my notes"
    # two texts of one file name: two folders, in order
    assert run_cli("query", out, "mug", "Mug!", "giraffe", "--no-render", "--out", tmp_path / "two") == 0
    capsys.readouterr()
    texts = [
        json.loads((tmp_path / "two" / name / "selection.json").read_text())["text"]
        for name in ("mug", "mug_2", "giraffe")
    ]
    assert texts == ["mug", "Mug!", "giraffe"]
    assert run_cli("query", out, "mug", "--threshold", "nan", "--no-render") == 2
    _one_error_line(capsys, "threshold must be a cosine in [-1, 1]")


def test_edit_operations_write_new_plys(built, capsys, tmp_path):
    _, out, truth = built
    g0 = truth.gaussians
    assert run_cli("edit", out, "mug", "--remove", "--out", tmp_path / "a.ply") == 0
    sel = query(open_built(out).index, "mug", open_built(out).encoder).gaussians
    assert len(load_ply(tmp_path / "a.ply")) == len(g0) - len(sel)
    assert run_cli("edit", out, "mug", "--remove", "--out", tmp_path / "a.ply") == 2
    _one_error_line(capsys, "a.ply: file exists; pass --overwrite")
    assert run_cli("edit", out, "mug", "--translate", "0,0,1", "--out", tmp_path / "a.ply", "--overwrite") == 0
    moved = load_ply(tmp_path / "a.ply")
    np.testing.assert_allclose(moved.means[sel] - g0.means[sel], [[0, 0, 1]] * len(sel), atol=1e-5)
    others = np.setdiff1d(np.arange(len(g0)), sel)
    np.testing.assert_array_equal(moved.means[others], g0.means[others])
    assert run_cli("edit", out, "mug", "--recolor", "1,0,0", "--out", tmp_path / "r.ply") == 0
    c0 = 0.28209479177387814  # SH DC constant: colour = c0 * dc + 0.5
    np.testing.assert_allclose(c0 * load_ply(tmp_path / "r.ply").sh[sel, 0] + 0.5, [[1, 0, 0]] * len(sel), atol=1e-4)
    assert run_cli("edit", out, "mug", "--rotate", "z,90", "--out", tmp_path / "rot.ply") == 0
    rot = load_ply(tmp_path / "rot.ply")
    assert not np.allclose(rot.means[sel], g0.means[sel]) and np.allclose(rot.means[others], g0.means[others])
    assert run_cli("edit", out, "mug", "--scale", "2", "--out", tmp_path / "s.ply") == 0
    np.testing.assert_allclose(load_ply(tmp_path / "s.ply").scales[sel], 2 * g0.scales[sel], rtol=1e-5)
    assert run_cli("edit", out, "mug", "--tint", "0,0,1", "--strength", "0.5", "--out", tmp_path / "t.ply") == 0
    ids_file = tmp_path / "ids.txt"
    ids_file.write_text("0\n1\n2\n")
    assert run_cli("edit", out, "--ids", ids_file, "--keep", "--out", tmp_path / "k.ply") == 0
    assert len(load_ply(tmp_path / "k.ply")) == 3
    huge = tmp_path / "huge.npy"  # a header declaring 10^12 ids over 64 bytes of data
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<i8", "fortran_order": False, "shape": (10**12,)})
    huge.write_bytes(header.getvalue() + b"\0" * 64)
    assert run_cli("edit", out, "--ids", huge, "--keep", "--out", tmp_path / "h.ply") == 2
    _one_error_line(capsys, "huge.npy: not a list of Gaussian ids")
    assert run_cli("edit", out, "giraffe", "--remove", "--out", tmp_path / "g.ply") == 2
    _one_error_line(capsys, "the selection is empty")
    assert not (tmp_path / "g.ply").exists()
    assert run_cli("edit", out, "mug", "--rotate", "w,90", "--out", tmp_path / "x.ply") == 2  # argparse
    assert run_cli("edit", out, "mug", "--out", tmp_path / "x.ply") == 2  # no operation


def _write_lerf_labels(folder, truth, frames=("view_000", "view_003")) -> None:
    """LangSplat label files for the mug (level 0 id 1) and the table (id 2), polygons traced
    from the masks rendered from the known labels."""
    from extrinsplat.testing import synthetic

    folder.mkdir()
    cams = {c.name: c for c in truth.cameras}
    for k, name in enumerate(frames):
        labels = synthetic.render_label_images(truth, cams[name])[0]
        objects = []
        for label, category in ((1, "mug"), (2, "table")):
            contours, _ = cv2.findContours((labels == label).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            for c in contours:
                if len(c) >= 3:
                    objects.append({"category": category, "segmentation": c[:, 0, :].tolist()})
        info = {"name": f"{name}.png", "width": 64, "height": 48}
        (folder / f"frame_{k:05d}.json").write_text(json.dumps({"info": info, "objects": objects}))


def test_eval_lerf(built, capsys, tmp_path):
    _, out, truth = built
    labels = tmp_path / "labels"
    _write_lerf_labels(labels, truth)
    assert run_cli("eval", "lerf", out, "--labels", labels) == 0
    printed = capsys.readouterr().out
    report = json.loads((out / "eval_lerf_opengaussian.json").read_text())
    assert report["n_pairs"] == 4 and f"mIoU {report['mIoU']:.4f}" in printed
    opened = open_built(out)
    anns = lerf.load_lerf_annotations(labels)
    direct = lerf.evaluate_lerf(opened.scene.gaussians, lerf.cameras_for_frames(opened.scene.cameras, anns), anns,
                                lambda t: query(opened.index, t, opened.encoder).gaussians)  # fmt: skip
    assert report["mIoU"] == pytest.approx(direct.miou) and direct.miou > 0.4
    assert (
        run_cli("eval", "lerf", out, "--labels", labels, "--protocol", "langsplat_2d", "--json", tmp_path / "r.json")
        == 0
    )
    assert json.loads((tmp_path / "r.json").read_text())["protocol"] == "langsplat_2d"
    assert run_cli("eval", "lerf", out, "--labels", labels, "--json", tmp_path / "r.json") == 2
    _one_error_line(capsys, "r.json: file exists; pass --overwrite")
    # checked before anything is evaluated: the missing labels are not reached
    assert run_cli("eval", "lerf", out, "--labels", tmp_path / "none", "--json", tmp_path / "r.json") == 2
    _one_error_line(capsys, "r.json: file exists; pass --overwrite")
    assert run_cli("eval", "lerf", out, "--labels", labels, "--threshold", "2") == 2
    _one_error_line(capsys, "threshold must be in [0, 1]")
    assert run_cli("eval", "lerf", out, "--labels", tmp_path) == 2
    _one_error_line(capsys, "no label files matching")
    for target, message in [(tmp_path, "is a folder, not a file"), (tmp_path / "no" / "r.json", "does not exist")]:
        assert run_cli("eval", "lerf", out, "--labels", tmp_path / "none", "--json", target, "--overwrite") == 2
        _one_error_line(capsys, message)  # before the labels are read
    kitchen = tmp_path / "waldo_kitchen"  # named after a LERF-OVS scene, without its frames
    _write_lerf_labels(kitchen, truth)
    assert run_cli("eval", "lerf", out, "--labels", kitchen, "--json", tmp_path / "k.json") == 2
    _one_error_line(capsys, "--partial on the command line")
    assert run_cli("eval", "lerf", out, "--labels", kitchen, "--partial", "--json", tmp_path / "k.json") == 0
    assert run_cli("eval", "lerf", out, "--labels", labels, "--eta", "5") == 2
    _one_error_line(capsys, "--eta must be a cosine in [-1, 1], got 5.0")
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "frame_00000.json").write_text(
        json.dumps({"info": {"name": "view_000.png", "width": 64, "height": 48}, "objects": []})
    )
    assert run_cli("eval", "lerf", out, "--labels", empty) == 2
    _one_error_line(capsys, "name no (frame, category) pair")


def _write_scannet_labels(path, truth) -> None:
    """NYU40 labels per Gaussian: table (7) and chair (5); the mug and the floor unlabelled."""
    nyu = np.select([truth.labels[0] == 2, truth.labels[0] == 3], [7, 5], 0)
    vertex = np.zeros(len(nyu), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("label", "u2")])
    vertex["label"] = nyu
    plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex")]).write(str(path))


def test_eval_scannet(built, capsys, tmp_path):
    _, out, truth = built
    _write_scannet_labels(tmp_path / "scene.labels.ply", truth)
    assert run_cli("eval", "scannet", out, "--labels", tmp_path / "scene.labels.ply", "--classes", "10") == 0
    printed = capsys.readouterr().out
    report = json.loads((out / "eval_scannet_10.json").read_text())
    assert sorted(report["present"]) == ["chair", "table"] and report["mIoU"] > 0.5
    assert f"mIoU {report['mIoU']:.4f}" in printed
    vertex = np.zeros(5, dtype=[("x", "f4"), ("label", "u2")])
    plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex")]).write(str(tmp_path / "small.ply"))
    assert run_cli("eval", "scannet", out, "--labels", tmp_path / "small.ply") == 2
    _one_error_line(capsys, "5 labelled points but the scene has")
    _write_scannet_labels(tmp_path / "none.labels.ply", dataclasses.replace(truth, labels=truth.labels * 0))
    assert run_cli("eval", "scannet", out, "--labels", tmp_path / "none.labels.ply") == 2
    _one_error_line(capsys, "nothing to score")


def test_report_json_is_strict(tmp_path):
    from extrinsplat.cli.eval_commands import _json_ready

    report = {"mIoU": float("nan"), "per": [np.float32("nan"), 1.5], "n": 3, "inner": {"x": float("inf")}}
    plain = json.loads(json.dumps(report, default=float))
    assert _json_ready(plain) == {"mIoU": None, "per": [None, 1.5], "n": 3, "inner": {"x": None}}


def test_bad_input_is_one_line_with_exit_code_2(built, capsys, tmp_path):
    root, out, _ = built
    cases = [
        (
            [
                "build",
                tmp_path / "nothing",
                "--out",
                tmp_path / "o",
                "--hypotheses",
                root / "nouns.json",
                "--masks",
                "m",
            ],
            "no such folder",
        ),
        (["build", root / "output", "--out", tmp_path / "o", "--hypotheses", root / "nouns.json"], "no masks"),
        (
            [
                "build",
                root / "output",
                "--out",
                tmp_path / "o",
                "--masks",
                tmp_path / "none",
                "--hypotheses",
                root / "nouns.json",
            ],
            "no such folder",
        ),
        (
            [
                "build",
                root / "output",
                "--out",
                tmp_path / "o",
                "--masks",
                "m",
                "--sam-encoder",
                "e",
                "--sam-decoder",
                "d",
            ],
            "not both",
        ),
        (
            ["build", root / "output", "--out", tmp_path / "o", "--masks", root / "source" / "object_mask"],
            "no hypotheses",
        ),
        (
            ["build", root / "output", "--out", tmp_path / "o", "--masks", "m", "--vlm-url", "http://localhost:1/v1"],
            "--vlm-model is required",
        ),
        (
            [
                "build",
                root / "output",
                "--out",
                tmp_path / "o",
                "--masks",
                "m",
                "--hypotheses",
                "h",
                "--encoder",
                "clip",
            ],
            "--clip-model",
        ),
        (
            [
                "build",
                root / "output",
                "--out",
                tmp_path / "o",
                "--iteration",
                "3",
                "--masks",
                "m",
                "--hypotheses",
                "h",
            ],
            "no iteration 3",
        ),
        (["query", tmp_path, "mug"], "no index.npz"),
        (
            ["edit", out, "mug", "--ids", tmp_path / "i.npy", "--remove", "--out", tmp_path / "e.ply"],
            "give a query text or --ids",
        ),
        (["edit", out, "mug", "--recolor", "5,-3,2", "--out", tmp_path / "e.ply"], "must be 3 numbers in [0, 1]"),
        (
            ["edit", out, "mug", "--remove", "--out", tmp_path / "no" / "dir" / "e.ply"],
            "e.ply: cannot write: the folder",
        ),
        (
            [
                "build",
                root / "output",
                "--out",
                tmp_path / "o",
                "--tau-h",
                "nan",
                "--masks",
                root / "source" / "object_mask",
                "--hypotheses",
                root / "nouns.json",
                "--quiet",
            ],
            "tau_h must be in [0, 1]",
        ),
    ]
    for argv, needle in cases:
        assert run_cli(*argv) == 2, argv
        _one_error_line(capsys, needle)
    bad = tmp_path / "nouns.json"
    bad.write_text('{"L0_1": "mug"}')
    assert run_cli("build", root / "output", "--out", tmp_path / "o2", "--masks", root / "source" / "object_mask",
                   "--hypotheses", bad, "--quiet") == 2  # fmt: skip
    _one_error_line(capsys, "expected a list of nouns")


def test_selection_labels_take_the_best_scoring_object(monkeypatch):
    """A Gaussian in several selected objects gets the class whose object scored highest."""
    from types import SimpleNamespace

    import extrinsplat.index as index_module
    from extrinsplat.cli.eval_commands import selection_labels

    rng = np.random.default_rng(0)
    members = [np.sort(rng.choice(50, size=k, replace=False)) for k in (10, 20, 5, 30)]
    index = SimpleNamespace(gaussians=lambda o: members[o].astype(np.int64), n_gaussians=50)
    answers = [SimpleNamespace(objects=np.array([0, 1]), scores=np.array([0.9, 0.85])),
               SimpleNamespace(objects=np.array([3]), scores=np.array([0.95])),
               SimpleNamespace(objects=np.array([], np.int64), scores=np.array([]))]  # fmt: skip
    monkeypatch.setattr(index_module, "query", lambda *a, **k: answers)
    labels = selection_labels(index, None, ["a", "b", "c"])
    expected = np.zeros(50, np.int64)
    best = np.full(50, -np.inf)
    for cls, sel in enumerate(answers, start=1):
        for o, s in zip(sel.objects, sel.scores):
            for g in members[o]:
                if s > best[g]:
                    best[g], expected[g] = s, cls
    np.testing.assert_array_equal(labels, expected)
