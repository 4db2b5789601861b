"""The `extrinsplat` command line: demo, info, render, and the installed console script."""

from __future__ import annotations

import contextlib
import io
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from extrinsplat import raster
from extrinsplat.cameras import Camera
from extrinsplat.cli import main
from extrinsplat.demo import MARKER, run_demo
from extrinsplat.fileio import to_uint8
from extrinsplat.gaussians import Gaussians, save_ply

# Small demo settings: 4 views -> every view gets a row of the contact sheet (4 rows).
DEMO_W, DEMO_H, DEMO_VIEWS, DEMO_GPO = 96, 72, 4, 200
DEMO_ARGS = ["--views", str(DEMO_VIEWS), "--gaussians-per-object", str(DEMO_GPO), "--size", f"{DEMO_W}x{DEMO_H}"]
TINY_DEMO_ARGS = ["--views", "2", "--gaussians-per-object", "60", "--size", "40x30"]
GAP = 4  # viz.side_by_side / stack_rows default gap
SUMMARY_KEYS = {
    "gaussians", "views", "width", "height", "seed", "render_ms_median", "contributions_ms_median",
    "objects", "parts", "mean_object_iou", "mean_part_iou", "total_seconds",
}  # fmt: skip


def run_cli(*argv) -> int:
    return main([str(a) for a in argv])


def exit_code(*argv) -> int:
    """main's return code, or the code of a SystemExit (argparse errors)."""
    try:
        return run_cli(*argv)
    except SystemExit as e:
        return e.code


# -- demo ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """One demo run into a fresh folder: (folder, return code, stdout)."""
    out = tmp_path_factory.mktemp("demo") / "out"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        rc = run_cli("demo", *DEMO_ARGS, "--out", out)
    return out, rc, stdout.getvalue()


def test_demo_writes_png_and_summary(demo_run):
    out, rc, stdout = demo_run
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "demo.png", "summary.json"])
    assert "mean IoU" in stdout and str(out / "demo.png") in stdout


def test_demo_png_layout(demo_run):
    """4 views -> 4 rows of (render | objects | parts), separated by white gaps."""
    out, _, _ = demo_run
    with Image.open(out / "demo.png") as im:
        im.verify()  # a complete, valid PNG
    with Image.open(out / "demo.png") as im:
        assert im.format == "PNG" and im.mode == "RGB"
        pixels = np.asarray(im)
    rows = 4
    assert pixels.shape == (rows * DEMO_H + (rows - 1) * GAP, 3 * DEMO_W + 2 * GAP, 3)
    # The gaps between the panels and between the rows are white.
    for k in (1, 2):
        x0 = k * DEMO_W + (k - 1) * GAP
        assert (pixels[:, x0 : x0 + GAP] == 255).all()
    for r in range(1, rows):
        y0 = r * DEMO_H + (r - 1) * GAP
        assert (pixels[y0 : y0 + GAP] == 255).all()
    # The panels are pictures, not blank.
    assert pixels[:DEMO_H, :DEMO_W].std() > 5


def test_demo_summary(demo_run):
    out, _, _ = demo_run
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == SUMMARY_KEYS
    assert (summary["views"], summary["width"], summary["height"], summary["seed"]) == (DEMO_VIEWS, DEMO_W, DEMO_H, 0)
    assert summary["gaussians"] >= 6 * DEMO_GPO
    assert len(summary["objects"]) == 6 and len(summary["parts"]) > 6
    for group in ("objects", "parts"):
        for key, entry in summary[group].items():
            assert int(key) > 0
            assert set(entry) == {"name", "truth", "found", "iou"}
            assert isinstance(entry["name"], str) and entry["name"]
            assert entry["truth"] >= 0 and entry["found"] >= 0
            assert 0.0 <= entry["iou"] <= 1.0
    for key, group in (("mean_object_iou", "objects"), ("mean_part_iou", "parts")):
        assert 0.0 <= summary[key] <= 1.0
        assert summary[key] == pytest.approx(np.mean([e["iou"] for e in summary[group].values()]))
    assert summary["mean_object_iou"] > 0.5  # the W1 > W0 rule recovers most of each object
    for key in ("render_ms_median", "contributions_ms_median", "total_seconds"):
        assert math.isfinite(summary[key]) and summary[key] >= 0


def test_demo_is_deterministic(demo_run, tmp_path):
    out, _, _ = demo_run
    result = run_demo(tmp_path / "again", n_views=DEMO_VIEWS, gaussians_per_object=DEMO_GPO,
                      width=DEMO_W, height=DEMO_H, log=lambda *a: None)  # fmt: skip
    first = json.loads((out / "summary.json").read_text())
    for key in ("gaussians", "objects", "parts", "mean_object_iou", "mean_part_iou"):
        assert json.loads(json.dumps(result.summary[key])) == first[key]
    assert (np.asarray(Image.open(out / "demo.png")) == np.asarray(Image.open(tmp_path / "again" / "demo.png"))).all()


def test_demo_rerun_into_its_own_folder(tmp_path, capsys):
    out = tmp_path / "out"
    assert run_cli("demo", *TINY_DEMO_ARGS, "--out", out) == 0
    (out / "summary.json").write_text("stale")
    assert run_cli("demo", *TINY_DEMO_ARGS, "--out", out) == 0  # the marker allows it
    assert json.loads((out / "summary.json").read_text())["views"] == 2
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "demo.png", "summary.json"])  # no temp files


def test_demo_into_empty_existing_folder(tmp_path, capsys):
    out = tmp_path / "empty"
    out.mkdir()
    assert run_cli("demo", *TINY_DEMO_ARGS, "--out", out) == 0
    assert (out / "demo.png").is_file() and (out / MARKER).is_file()


def test_demo_refuses_a_foreign_non_empty_folder(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    capsys.readouterr()
    assert run_cli("demo", *TINY_DEMO_ARGS, "--out", out) == 2
    err = capsys.readouterr().err
    assert str(out) in err and "--overwrite" in err and "Traceback" not in err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]  # nothing written, no marker
    assert (out / "notes.txt").read_text() == "keep me"

    assert run_cli("demo", *TINY_DEMO_ARGS, "--out", out, "--overwrite") == 0
    assert (out / "notes.txt").read_text() == "keep me"
    assert (out / "demo.png").is_file() and (out / "summary.json").is_file()


@pytest.mark.parametrize("size", ["96", "96x", "x72", "0x72", "96x0", "-96x72", "96x72x3", "abc", "9.5x7", ""])
def test_demo_bad_size_is_an_argparse_error(size, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--size", size, "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    assert "--size" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_demo_size_is_case_insensitive(tmp_path, capsys):
    argv = ["demo", "--views", "1", "--gaussians-per-object", "60", "--size", "40X30", "--out", tmp_path / "o"]
    assert run_cli(*argv) == 0
    with Image.open(tmp_path / "o" / "demo.png") as im:
        assert im.size == (3 * 40 + 2 * GAP, 30)  # one view, one row


@pytest.mark.parametrize("views", ["0", "-1"])
def test_demo_zero_views_is_a_clean_error(views, tmp_path, capsys):
    argv = ["demo", "--views", views, "--gaussians-per-object", "60", "--size", "40x30", "--out", tmp_path / "o"]
    assert exit_code(*argv) == 2


@pytest.mark.parametrize("command", ["demo", "render"])
def test_out_naming_an_existing_file_is_a_clean_error(command, tmp_path, capsys):
    target = tmp_path / "afile"
    target.write_text("not a folder")
    if command == "demo":
        argv = ["demo", *TINY_DEMO_ARGS, "--out", target]
    else:
        ply, cams, _ = write_scene(tmp_path)
        argv = ["render", ply, "--cameras", cams, "--out", target]
    assert exit_code(*argv) == 2
    assert str(target) in capsys.readouterr().err
    assert target.read_text() == "not a folder"


# -- info ------------------------------------------------------------------------------------


def gaussians(n, degree=0, seed=0):
    rng = np.random.default_rng(seed)
    return Gaussians(
        rng.normal(size=(n, 3)) * 0.2,
        rng.normal(size=(n, 4)),
        np.exp(rng.normal(-2.5, 0.3, (n, 3))),
        rng.uniform(0.3, 0.95, n),
        rng.normal(size=(n, (degree + 1) ** 2, 3)) * 0.3,
    )


@pytest.mark.parametrize("n, degree", [(7, 0), (1234, 1), (3, 3)])
def test_info_prints_count_and_sh_degree(n, degree, tmp_path, capsys):
    path = tmp_path / "scene.ply"
    save_ply(path, gaussians(n, degree))
    assert run_cli("info", path) == 0
    out = capsys.readouterr().out
    assert f"{path}: {n:,} Gaussians, SH degree {degree}" in out
    assert "bounds" in out and "opacity median" in out


def test_info_missing_file(tmp_path, capsys):
    path = tmp_path / "nope.ply"
    assert run_cli("info", path) == 2
    err = capsys.readouterr().err
    assert err.startswith("extrinsplat info: error:") and str(path) in err


def test_info_not_a_ply(tmp_path, capsys):
    path = tmp_path / "text.ply"
    path.write_text("hello\n")
    assert run_cli("info", path) == 2
    assert str(path) in capsys.readouterr().err


def test_info_empty_ply(tmp_path, capsys):
    path = tmp_path / "empty.ply"
    save_ply(path, gaussians(0))
    assert run_cli("info", path) == 0
    assert "0 Gaussians" in capsys.readouterr().out


# -- render ----------------------------------------------------------------------------------


def scene_cameras():
    return [
        Camera.look_at((0.3, -4.0, 0.8), (0, 0, 0), width=64, height=48, fov_x_deg=40, name="front"),
        Camera.look_at((4.0, 0.5, 1.0), (0, 0, 0), width=50, height=40, fov_x_deg=40, name="side"),
    ]


def gs_entry(i, cam, img_name=None):
    """A 3DGS cameras.json entry: rotation camera -> world, position = camera centre."""
    return dict(id=i, img_name=img_name or cam.name, width=cam.width, height=cam.height,
                position=cam.center.tolist(), rotation=cam.R.T.tolist(), fx=cam.fx, fy=cam.fy)  # fmt: skip


def write_scene(folder: Path, cams=None, img_names=None):
    """A small PLY and a cameras.json for `cams`: (ply path, cameras path, Gaussians)."""
    cams = cams or scene_cameras()
    g = gaussians(300, degree=1)
    ply, cam_json = folder / "scene.ply", folder / "cameras.json"
    save_ply(ply, g)
    names = img_names or [None] * len(cams)
    cam_json.write_text(json.dumps([gs_entry(i, c, n) for i, (c, n) in enumerate(zip(cams, names))]))
    return ply, cam_json, g


def png_names(folder: Path):
    return sorted(p.name for p in folder.glob("*.png"))


def test_render_one_png_per_camera(tmp_path, capsys):
    ply, cams, g = write_scene(tmp_path)
    out = tmp_path / "renders"
    assert run_cli("render", ply, "--cameras", cams, "--out", out) == 0
    assert png_names(out) == ["front.png", "side.png"]
    stdout = capsys.readouterr().out
    for cam in scene_cameras():
        assert f"{out / (cam.name + '.png')}  {cam.width}x{cam.height}" in stdout
        with Image.open(out / f"{cam.name}.png") as im:
            assert im.format == "PNG" and im.size == (cam.width, cam.height) and im.mode == "RGB"
            pixels = np.asarray(im)
        # The cameras.json round trip gives the same view as the camera it was written from.
        expected = to_uint8(raster.render(g, cam).rgb).astype(int)
        assert np.abs(pixels.astype(int) - expected).max() <= 1
        assert pixels[cam.height // 2, cam.width // 2].max() > 0  # the blob is in view
        assert (pixels[0, 0] == 0).all()  # black background


def test_render_white_background_and_scale(tmp_path, capsys):
    ply, cams, _ = write_scene(tmp_path)
    out = tmp_path / "renders"
    assert run_cli("render", ply, "--cameras", cams, "--out", out, "--white", "--scale", "0.5") == 0
    for cam in scene_cameras():
        with Image.open(out / f"{cam.name}.png") as im:
            assert im.size == (round(cam.width * 0.5), round(cam.height * 0.5))
            assert (np.asarray(im)[0, 0] == 255).all()


@pytest.mark.parametrize("views, expected", [(["front"], ["front.png"]), (["1"], ["side.png"]),
                                             (["0", "side"], ["front.png", "side.png"])])  # fmt: skip
def test_render_selects_views_by_name_or_index(views, expected, tmp_path, capsys):
    ply, cams, _ = write_scene(tmp_path)
    out = tmp_path / "renders"
    assert run_cli("render", ply, "--cameras", cams, "--out", out, "--views", *views) == 0
    assert png_names(out) == expected


def test_render_unknown_view(tmp_path, capsys):
    ply, cams, _ = write_scene(tmp_path)
    out = tmp_path / "renders"
    assert run_cli("render", ply, "--cameras", cams, "--out", out, "--views", "back", "7") == 2
    err = capsys.readouterr().err
    assert "back" in err and "7" in err and str(cams) in err
    assert not out.exists()


def test_render_missing_ply(tmp_path, capsys):
    _, cams, _ = write_scene(tmp_path)
    missing = tmp_path / "missing.ply"
    assert run_cli("render", missing, "--cameras", cams, "--out", tmp_path / "renders") == 2
    err = capsys.readouterr().err
    assert err.startswith("extrinsplat render: error:") and str(missing) in err and "Traceback" not in err
    assert not (tmp_path / "renders").exists()


def test_render_missing_cameras(tmp_path, capsys):
    ply, _, _ = write_scene(tmp_path)
    missing = tmp_path / "nowhere" / "cameras.json"
    assert run_cli("render", ply, "--cameras", missing, "--out", tmp_path / "renders") == 2
    assert str(missing) in capsys.readouterr().err


@pytest.mark.parametrize("scale", ["0", "-0.5"])
def test_render_bad_scale(scale, tmp_path, capsys):
    ply, cams, _ = write_scene(tmp_path)
    assert run_cli("render", ply, "--cameras", cams, "--out", tmp_path / "renders", "--scale", scale) == 2
    assert "factor must be positive" in capsys.readouterr().err


def test_render_output_folder_rules(tmp_path, capsys):
    ply, cams, _ = write_scene(tmp_path)
    out = tmp_path / "renders"
    assert run_cli("render", ply, "--cameras", cams, "--out", out) == 0
    assert run_cli("render", ply, "--cameras", cams, "--out", out) == 0  # rerun into its own folder
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "front.png").write_bytes(b"my photo")
    capsys.readouterr()
    assert run_cli("render", ply, "--cameras", cams, "--out", foreign) == 2
    assert str(foreign) in capsys.readouterr().err
    assert (foreign / "front.png").read_bytes() == b"my photo"
    assert run_cli("render", ply, "--cameras", cams, "--out", foreign, "--overwrite") == 0
    assert png_names(foreign) == ["front.png", "side.png"]


def test_render_cameras_sharing_a_stem_keep_both_views(tmp_path, capsys):
    ply, cams, _ = write_scene(tmp_path, img_names=["cam0/0001.png", "cam1/0001.png"])
    out = tmp_path / "renders"
    assert run_cli("render", ply, "--cameras", cams, "--out", out) == 0
    assert len(png_names(out)) == 2


# -- the installed console script --------------------------------------------------------------


def test_console_script_help():
    script = Path(sys.executable).with_name("extrinsplat")
    assert script.is_file(), f"console script not installed beside {sys.executable} (pip install -e .)"
    proc = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: extrinsplat")
    for command in ("demo", "render", "info"):
        assert command in proc.stdout


def test_no_command_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main([])
    assert exc.value.code == 2
