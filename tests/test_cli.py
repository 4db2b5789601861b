"""The `extrinsplat` command line: demo folder handling and arguments, info, render, and the
installed console script (the demo's results: tests/test_demo.py)."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from extrinsplat import raster
from extrinsplat.build.demo import MARKER
from extrinsplat.cli.app import main
from extrinsplat.io.cameras import Camera
from extrinsplat.io.files import to_uint8
from extrinsplat.io.ply import save_ply
from helpers import DEMO_FILES, random_gaussians, run_cli

TINY_DEMO_ARGS = ["--views", "2", "--gaussians-per-object", "60", "--size", "40x30"]
GAP = 4  # viz.side_by_side / stack_rows default gap


# -- demo ------------------------------------------------------------------------------------


def test_demo_rerun_into_its_own_folder(tmp_path, capsys):
    out = tmp_path / "out"
    assert run_cli("demo", *TINY_DEMO_ARGS, "--out", out) == 0
    (out / "summary.json").write_text("stale")
    assert run_cli("demo", *TINY_DEMO_ARGS, "--out", out) == 0  # the marker allows it
    assert json.loads((out / "summary.json").read_text())["views"] == 2
    assert {p.name for p in out.iterdir()} == {MARKER, *DEMO_FILES}  # no temp files
    # the folder is a build folder too: query and edit work on it
    capsys.readouterr()
    assert run_cli("query", out, "mug", "--no-render") == 0
    assert "L0_" in capsys.readouterr().out
    assert run_cli("edit", out, "mug", "--remove", "--out", tmp_path / "no_mug.ply") == 0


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
    assert not (out / MARKER).exists()  # still the user's folder: the next run asks again
    assert run_cli("demo", *TINY_DEMO_ARGS, "--out", out) == 2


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
    assert run_cli(*argv) == 2


@pytest.mark.parametrize("command", ["demo", "render"])
def test_out_naming_an_existing_file_is_a_clean_error(command, tmp_path, capsys):
    target = tmp_path / "afile"
    target.write_text("not a folder")
    if command == "demo":
        argv = ["demo", *TINY_DEMO_ARGS, "--out", target]
    else:
        ply, cams, _ = write_scene(tmp_path)
        argv = ["render", ply, "--cameras", cams, "--out", target]
    assert run_cli(*argv) == 2
    assert str(target) in capsys.readouterr().err
    assert target.read_text() == "not a folder"


# -- info ------------------------------------------------------------------------------------


# random Gaussians (n, seed, degree=) in a small blob at the origin, all visible
gaussians = functools.partial(random_gaussians, mean_scale=0.2, spread=0.3, opacity=(0.3, 0.95), sh_scale=0.3)


@pytest.mark.parametrize("n, degree", [(7, 0), (1234, 1), (3, 3)])
def test_info_prints_count_and_sh_degree(n, degree, tmp_path, capsys):
    path = tmp_path / "scene.ply"
    save_ply(path, gaussians(n, degree=degree))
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
    save_ply(path, gaussians(0, degree=0))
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
    # one --overwrite does not make the folder the command's: the next run asks again, and
    # the demo does not take a render folder for its own either
    capsys.readouterr()
    assert run_cli("render", ply, "--cameras", cams, "--out", foreign) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert run_cli("demo", *TINY_DEMO_ARGS, "--out", out) == 2


def test_render_views_by_comma_or_space(tmp_path, capsys):
    ply, cams, _ = write_scene(tmp_path)
    assert run_cli("render", ply, "--cameras", cams, "--out", tmp_path / "a", "--views", "0,1") == 0
    assert len(png_names(tmp_path / "a")) == 2
    assert run_cli("render", ply, "--cameras", cams, "--out", tmp_path / "b", "--views", "1") == 0
    assert len(png_names(tmp_path / "b")) == 1
    capsys.readouterr()
    assert run_cli("render", ply, "--cameras", cams, "--out", tmp_path / "c", "--views", "0,7") == 2
    err = capsys.readouterr().err
    assert err.startswith("extrinsplat render: error:") and "no camera named or numbered 7" in err


def test_render_cameras_sharing_a_stem_keep_both_views(tmp_path, capsys):
    ply, cams, _ = write_scene(tmp_path, img_names=["cam0/0001.png", "cam1/0001.png"])
    out = tmp_path / "renders"
    assert run_cli("render", ply, "--cameras", cams, "--out", out) == 0
    assert len(png_names(out)) == 2


def test_render_names_stay_distinct_and_follow_the_camera_file(tmp_path, capsys):
    cams = [scene_cameras()[0]] * 3
    ply, cam_json, _ = write_scene(tmp_path, cams=cams, img_names=["0001_a.png", "x/a.png", "y/a.png"])
    out = tmp_path / "renders"
    assert run_cli("render", ply, "--cameras", cam_json, "--out", out) == 0
    assert png_names(out) == ["0001_a.png", "0001_a_1.png", "0002_a.png"]  # three views, three files
    assert "(with loading the compiled kernels)" in capsys.readouterr().out.splitlines()[0]
    again = tmp_path / "again"
    assert run_cli("render", ply, "--cameras", cam_json, "--out", again, "--views", "2") == 0
    assert png_names(again) == ["0002_a.png"]  # named by its place in the file, not in --views
    for views in (",", ""):
        capsys.readouterr()
        assert run_cli("render", ply, "--cameras", cam_json, "--out", tmp_path / "none", "--views", views) == 2
        assert "--views names no camera" in capsys.readouterr().err


def test_demo_checks_its_scene_before_making_the_folder(tmp_path, capsys):
    out = tmp_path / "demo"
    assert run_cli("demo", "--views", "2", "--gaussians-per-object", "10", "--size", "40x30", "--out", out) == 2
    assert "too few" in capsys.readouterr().err and not out.exists()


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


def test_library_hints_are_given_as_options():
    from extrinsplat.cli.app import _in_cli_words

    assert (
        _in_cli_words("x.json: file exists; pass overwrite=True to replace it")
        == "x.json: file exists; pass --overwrite to replace it"
    )
    assert "(pass --allow-missing to use empty labels" in _in_cli_words(
        "... (pass allow_missing=True to use empty labels for them)"
    )


def test_negative_seed_is_an_option_error(capsys):
    assert run_cli("demo", "--seed", "-5") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["extrinsplat demo: error: argument --seed: must be 0 or more, got -5 (see extrinsplat demo --help)"]


def test_output_cut_short_by_the_reader_is_not_an_error():
    """`extrinsplat ... | head -1`: the closed pipe ends the command quietly."""
    code = ("import sys, extrinsplat.cli.app as c\n"
            "c.cmd_info = lambda args: [print('x' * 100) for _ in range(100000)] and 0\n"
            "sys.exit(c.main(['info', 'any.ply']))")  # fmt: skip
    proc = subprocess.run(
        f'{sys.executable} -c "{code}" | head -n 1', shell=True, capture_output=True, text=True, timeout=120
    )
    assert proc.stdout == "x" * 100 + "\n" and "Broken pipe" not in proc.stderr and "Traceback" not in proc.stderr, (
        proc.stderr
    )
