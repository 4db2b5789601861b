"""`extrinsplat build --sam HUB_ID --clip HUB_ID` end to end against a local server that speaks the
Hub's file protocol (helpers.FakeHub), on a tiny synthetic scene folder (helpers.write_inria_scene)
with the nouns from a file, so that no VLM and no internet is needed; `query` / `edit` `--ply` in
each splat format."""

from __future__ import annotations

import numpy as np
import pytest

from extrinsplat.build.pipeline import open_built
from extrinsplat.io import load_splat
from helpers import SAM_HF_DECODER, clip_repo, make_sam_decoder, make_sam_encoder, run_cli, write_inria_scene

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")


def _sam_repo(tmp_path):
    """The transformers.js SAM layout; discs of 60, 40 and 20 low-res pixels (15, 10, 5 px here)."""
    make_sam_encoder(tmp_path / "e.onnx", "sam_hf")
    make_sam_decoder(tmp_path / "d.onnx", "sam_hf", **{**SAM_HF_DECODER, "radii": (60, 40, 20)})
    return {
        "onnx/vision_encoder.onnx": (tmp_path / "e.onnx").read_bytes(),
        "onnx/prompt_encoder_mask_decoder.onnx": (tmp_path / "d.onnx").read_bytes(),
    }


def _one_error_line(capsys, needle: str) -> None:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0] and needle in err[0], err


def test_build_with_hub_models_then_query_and_edit_in_every_format(tmp_path, hub, monkeypatch, capsys):
    write_inria_scene(tmp_path / "scene")
    hub.add("Xenova/slimsam-tiny", _sam_repo(tmp_path))
    hub.add("Xenova/clip-tiny", clip_repo(tmp_path / "clip"))
    out = tmp_path / "out"
    args = ["build", tmp_path / "scene" / "output", "--out", out, "--sam", "Xenova/slimsam-tiny"]
    args += ["--clip", "Xenova/clip-tiny", "--points-per-side", "4", "--hypotheses", tmp_path / "scene" / "nouns.json"]
    args += ["--allow-missing", "--quiet"]
    assert run_cli(*args) == 0
    assert (out / "masks_sam").is_dir() and (out / "masks").is_dir()
    built = open_built(out)  # encoder.json makes the CLIP encoder again, from the Hub cache's files
    assert built.encoder.name.startswith("clip-text:text_model:") and built.encoder.dim == 5
    assert str(tmp_path / "hf") in str(built.encoder.model_path)

    capsys.readouterr()
    hub.stop()  # offline, the cache serves the same files: every stage is skipped
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    assert run_cli(*args[:-1]) == 0
    printed = capsys.readouterr().out
    assert "masks (SAM): skipped (done)" in printed and "index: skipped (done)" in printed

    g = built.scene.gaussians
    sel = tmp_path / "mug.spz"
    assert run_cli("query", out, "mug", "--no-render", "--ply", sel) == 0
    ids = np.loadtxt(out / "queries" / "mug" / "ids.txt", dtype=np.int64, ndmin=1)
    assert len(ids) and len(load_splat(sel)) == len(ids)
    for name in ("no_mug.ply", "no_mug.compressed.ply", "no_mug.spz", "no_mug.splat"):
        assert run_cli("edit", out, "mug", "--remove", "--ply", tmp_path / name) == 0
        edited = load_splat(tmp_path / name)
        assert len(edited) == len(g) - len(ids)
    np.testing.assert_array_equal(load_splat(tmp_path / "no_mug.ply").means, np.delete(g.means, ids, axis=0))
    capsys.readouterr()
    assert run_cli("edit", out, "mug", "--remove", "--out", tmp_path / "no_mug.obj") == 2
    _one_error_line(capsys, "the suffix picks the format")


def test_hub_options_that_do_not_fit(tmp_path, hub, capsys):
    write_inria_scene(tmp_path / "scene", nouns=True)
    hub.add("Xenova/slimsam-tiny", _sam_repo(tmp_path))
    scene, nouns = tmp_path / "scene" / "output", tmp_path / "scene" / "nouns.json"
    base = ["build", scene, "--out", tmp_path / "out", "--hypotheses", nouns]
    assert run_cli(*base, "--sam", "Xenova/slimsam-tiny", "--revision", "v9") == 2
    _one_error_line(capsys, "no revision 'v9'")
    assert run_cli(*base, "--sam", "org/nothing") == 2
    _one_error_line(capsys, "pass that folder instead of the repository id")
    assert run_cli(*base, "--sam", "Xenova/slimsam-tiny", "--masks", tmp_path) == 2
    _one_error_line(capsys, "give --sam or --masks")
    assert run_cli(*base, "--masks", tmp_path / "scene" / "source" / "object_mask", "--revision", "v1") == 2
    _one_error_line(capsys, "--revision pins")
    assert run_cli(*base, "--sam", "Xenova/slimsam-tiny", "--clip", "a/b", "--clip-model", tmp_path / "m.onnx") == 2
    _one_error_line(capsys, "give --clip")
    assert not (tmp_path / "out").exists()
