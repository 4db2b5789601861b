"""The first hour with a trained scene: the trained resolution from cfg_args, `info` on a scene folder,
the preflight of a build (nothing left behind), progress on a pipe, and recoverable build folders."""

from __future__ import annotations

import io
import json
import shutil
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from extrinsplat.build.manifest import MANIFEST, _Run
from extrinsplat.build.pipeline import PipelineError, build_scene_index
from extrinsplat.build.progress import Progress, plural
from extrinsplat.build.scene import load_scene, read_cfg_args, trained_resolution, trained_size
from extrinsplat.io.cameras import Camera
from extrinsplat.semantics.vlm import OllamaVLM, OpenAICompatibleVLM, VLMError
from helpers import run_cli, write_inria_scene

SNOWMIKU = Path("/work/shared/data/snowmiku")


def _set_resolution(output: Path, resolution) -> None:
    cfg = output / "cfg_args"
    text = cfg.read_text().replace(", resolution=-1", "")
    cfg.write_text(text.rstrip(")") + f", resolution={resolution})")


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- the trained resolution ------------------------------------------------------------------------


def test_trained_size_follows_the_inria_trainer():
    assert trained_size(990, 742, 4) == (248, 186)  # snowmiku: round(247.5), round(185.5) as Python rounds
    assert trained_size(990, 742, 1) == (990, 742)
    assert trained_size(990, 742, -1) == (990, 742)  # at most 1600 wide: kept
    assert trained_size(3958, 2968, -1) == (1600, 1199)  # the 1.6k rule: int(2968 / (3958 / 1600))
    assert trained_size(1000, 800, 500) == (500, 400)  # -r W: W pixels wide


def test_cfg_args_is_parsed_never_evaluated(tmp_path):
    (tmp_path / "cfg_args").write_text("Namespace(sh_degree=3, source_path='/d/x', resolution=4, data_device='cuda')")
    assert read_cfg_args(tmp_path)["resolution"] == 4 and trained_resolution(tmp_path) == 4
    (tmp_path / "cfg_args").write_text("Namespace(resolution=__import__('os').system('false'))")
    assert trained_resolution(tmp_path) is None
    (tmp_path / "cfg_args").write_text("Namespace(resolution=0)")
    assert trained_resolution(tmp_path) is None


@pytest.mark.skipif(not (SNOWMIKU / "trained" / "point_cloud.ply").is_file(), reason="snowmiku data not here")
def test_a_real_r4_folder_loads_at_its_trained_size_without_scale(tmp_path):
    out = tmp_path / "output"
    (out / "point_cloud" / "iteration_3743").mkdir(parents=True)
    (out / "point_cloud" / "iteration_3743" / "point_cloud.ply").symlink_to(SNOWMIKU / "trained" / "point_cloud.ply")
    shutil.copy(SNOWMIKU / "cameras.json", out / "cameras.json")
    (out / "cfg_args").write_text(f"Namespace(sh_degree=1, source_path='{SNOWMIKU}', images='images', resolution=4)")
    scene = load_scene(out)
    assert {(c.width, c.height) for c in scene.cameras} == {(248, 186)}
    assert scene.source["resolution"] == 4 and scene.image(0).shape == (186, 248, 3)
    assert {(c.width, c.height) for c in load_scene(out, scale=1.0).cameras} == {(990, 742)}  # --scale overrides


def test_an_r4_folder_builds_renders_and_queries_with_no_scale(tmp_path, capsys):
    write_inria_scene(tmp_path, n_views=4, width=128, height=96)
    _set_resolution(tmp_path / "output", 4)
    out = tmp_path / "built"
    rc = run_cli(
        "build",
        str(tmp_path / "output"),
        "--out",
        str(out),
        "--masks",
        str(tmp_path / "source" / "object_mask"),
        "--hypotheses",
        str(tmp_path / "nouns.json"),
        "--quiet",
        "--allow-missing",
    )
    assert rc == 0, capsys.readouterr().err
    assert json.loads((out / "scene.json").read_text())["resolution"] == 4
    renders = tmp_path / "renders"
    assert (
        run_cli(
            "render",
            str(tmp_path / "output" / "point_cloud" / "iteration_30000" / "point_cloud.ply"),
            "--cameras",
            str(tmp_path / "output"),
            "--out",
            str(renders),
        )
        == 0
    )
    from PIL import Image

    sizes = {Image.open(p).size for p in renders.glob("*.png")}
    assert sizes == {(32, 24)}
    noun = next(iter(json.loads((tmp_path / "nouns.json").read_text()).values()))[0]
    assert run_cli("query", str(out), noun, "--top-k", "1") == 0
    highlights = list((out / "queries").rglob("*_highlight.png"))
    assert highlights and Image.open(highlights[0]).size == (32, 24)
    # query writes nothing through a symbolic link standing for OUT/queries
    shutil.rmtree(out / "queries")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (out / "queries").symlink_to(elsewhere)
    assert run_cli("query", str(out), noun) == 2
    assert "symbolic link" in capsys.readouterr().err and not any(elsewhere.iterdir())


# -- info on a scene folder ------------------------------------------------------------------------


def test_info_summarises_a_scene_folder(tmp_path, capsys):
    write_inria_scene(tmp_path, n_views=4, width=64, height=48)
    _set_resolution(tmp_path / "output", 2)
    (tmp_path / "source" / "images" / "view_001.png").unlink()
    assert run_cli("info", str(tmp_path / "output")) == 0
    text = capsys.readouterr().out
    assert "inria scene folder" in text and "SH degree 0" in text and "bounds" in text
    assert "resolution=2" in text and "4, 64x48 as recorded" in text and "32x24 at the trained resolution" in text
    assert "3 found" in text and "1 missing" in text and "view_001" in text
    assert "build" in text and "--scale overrides" in text


# -- preflight: fails in seconds, leaves nothing ------------------------------------------------------


def _build_args(tmp_path, out, *extra):
    return ["build", str(tmp_path / "output"), "--out", str(out), "--quiet", *extra]


@pytest.fixture
def scene_dir(tmp_path):
    write_inria_scene(tmp_path, n_views=3, width=48, height=36)
    return tmp_path


@pytest.mark.parametrize(
    "options, message",
    [
        (["--tau-h", "2"], "tau_h must be"),
        (["--tau-alpha", "-0.5"], "tau_alpha must be"),
        (["--masks", "MISSING"], "no such folder"),
        (["--hypotheses", "MISSING.json"], "no such hypotheses file"),
    ],
)
def test_a_bad_option_or_missing_input_fails_at_once_and_leaves_no_folder(scene_dir, capsys, options, message):
    out = scene_dir / "built"
    masks = ["--masks", str(scene_dir / "source" / "object_mask")]
    hyps = ["--hypotheses", str(scene_dir / "nouns.json")]
    extra = [str(scene_dir / o) if o.startswith("MISSING") else o for o in options]
    if "--masks" not in options:
        extra += masks
    if "--hypotheses" not in options:
        extra += hyps
    t = time.perf_counter()
    assert run_cli(*_build_args(scene_dir, out, *extra)) == 2
    assert message in capsys.readouterr().err
    assert not out.exists() and time.perf_counter() - t < 10


def test_an_unreachable_vlm_fails_in_seconds_before_any_stage(scene_dir, capsys):
    out = scene_dir / "built"
    url = f"http://127.0.0.1:{_closed_port()}/v1"
    t = time.perf_counter()
    rc = run_cli(
        *_build_args(
            scene_dir, out, "--masks", str(scene_dir / "source" / "object_mask"), "--vlm-url", url, "--vlm-model", "m"
        )
    )
    assert rc == 2 and "does not answer" in capsys.readouterr().err
    assert not out.exists() and time.perf_counter() - t < 10


def test_a_vlm_check_names_an_unknown_model():
    import threading
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self):
            body = (
                {"models": [{"name": "llava:latest"}]}
                if self.path == "/api/tags"
                else {"data": [{"id": "qwen2.5vl:7b"}]}
            )
            data = json.dumps(body).encode()
            self.send_response(200)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, *args):
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        base = f"http://127.0.0.1:{server.server_address[1]}"
        OpenAICompatibleVLM("qwen2.5vl:7b", base + "/v1", api_key="").check()
        with pytest.raises(VLMError, match="does not know the model 'qwen2.5vl:3b'") as err:
            OpenAICompatibleVLM("qwen2.5vl:3b", base + "/v1", api_key="").check()
        assert err.value.fatal
        OllamaVLM("llava", base).check()  # the implied :latest tag
        with pytest.raises(VLMError, match="does not know"):
            OllamaVLM("moondream", base).check()
    finally:
        server.shutdown()


def test_a_failed_first_build_leaves_the_folder_as_it_was(scene_dir):
    out = scene_dir / "built"
    out.mkdir()
    (out / "notes.txt").write_text("mine")

    def masks(view, cam):  # label images that do not fit the cameras: the masks stage fails
        return np.zeros((1, 3, 3), np.int32)

    with pytest.raises((PipelineError, ValueError)):
        build_scene_index(scene_dir / "output", out, masks=masks, hypotheses={"x": ["y"]}, overwrite=True, quiet=True)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


# -- progress and wording ----------------------------------------------------------------------------


def test_progress_on_a_pipe_prints_plain_lines_periodically(monkeypatch):
    pipe = io.StringIO()
    monkeypatch.setattr(Progress, "PLAIN_INTERVAL_S", 0.0)
    with Progress("grouping", 3, stream=pipe) as bar:
        for _ in range(3):
            bar.update()
    lines = pipe.getvalue().splitlines()
    assert len(lines) >= 3 and all(line.startswith("grouping") for line in lines) and "\r" not in pipe.getvalue()
    assert "3/3" in lines[-1]


def test_counts_are_worded_in_the_singular_and_plural():
    assert plural(1, "object") == "1 object" and plural(2, "object") == "2 objects"
    assert plural(1, "answer cached", "answers cached") == "1 answer cached"


# -- recoverable folders ----------------------------------------------------------------------------------


def test_a_kill_during_the_first_manifest_write_resumes_and_temp_files_are_removed(tmp_path):
    out = tmp_path / "built"
    out.mkdir()
    orphan = out / f".{MANIFEST}.0123456789ab.tmp"
    orphan.write_text('{"form')  # what a write killed half-way leaves: the same build resumes
    run = _Run(out, overwrite=False, log=lambda s: None, quiet=True)
    assert (out / MANIFEST).is_file() and not orphan.exists() and run.first
    (out / "masks").mkdir()
    deep = out / "masks" / ".view_0.png.abcdefabcdef.tmp"
    deep.write_bytes(b"\x89PNG")
    keep = out / "masks" / ".hidden.tmp"  # not a name write_atomically gives: left alone
    keep.write_bytes(b"x")
    _Run(out, overwrite=False, log=lambda s: None, quiet=True)  # a later run removes them anywhere
    assert not deep.exists() and keep.exists()


def test_camera_names_with_nul_or_control_characters_are_refused():
    with pytest.raises(ValueError, match="NUL or control"):
        Camera(np.eye(4), np.diag([10.0, 10.0, 1.0]), 8, 6, "a\x00b")
