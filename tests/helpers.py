"""Plain helper functions shared by several test modules (tests import them as `from helpers import ...`;
tests/ is on sys.path through pytest's rootdir insertion, and as the script folder of tests run as scripts).

Fixtures live in conftest.py; what a test calls with arguments lives here.
"""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np

from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians

EYE = np.array([0.3, -5.0, 1.0])  # camera()'s position: in front of the origin, a little to the side and above
EYE.setflags(write=False)


# -- scenes in memory ------------------------------------------------------------------------


def random_gaussian_arrays(
    n,
    seed=0,
    *,
    degree=1,
    mean_scale=1.0,
    log_scale=-2.5,
    spread=0.7,
    opacity=(0.0, 1.0),
    sh_scale=0.4,
    unit_quats=False,
) -> dict[str, np.ndarray]:
    """The float64 arrays of `random_gaussians` (keys as Gaussians' fields), for tests that edit
    some of them before making Gaussians. `seed` is an int or a np.random.Generator (drawn from in
    turn: means, quats, scales, opacities, sh)."""
    rng = np.random.default_rng(seed)
    means = rng.normal(size=(n, 3)) * mean_scale
    quats = rng.normal(size=(n, 4))
    if unit_quats:
        quats = quats / np.linalg.norm(quats, axis=1, keepdims=True)
    return dict(
        means=means,
        quats=quats,
        scales=np.exp(rng.normal(log_scale, spread, (n, 3))),
        opacities=rng.uniform(*opacity, n),
        sh=rng.normal(size=(n, (degree + 1) ** 2, 3)) * sh_scale,
    )


def random_gaussians(n, seed=0, **kwargs) -> Gaussians:
    """N random Gaussians around the origin: means N(0, mean_scale^2) per axis, log-scales
    N(log_scale, spread^2), opacities uniform in `opacity`, SH of `degree` N(0, sh_scale^2);
    see random_gaussian_arrays for the arguments."""
    return Gaussians(**random_gaussian_arrays(n, seed, **kwargs))


def camera(width=90, height=70, eye=EYE, cx=None, cy=None, **kwargs) -> Camera:
    """A look_at camera at `eye` facing the origin (kwargs: Camera.look_at's, e.g. fov_x_deg, name);
    cx, cy given as fractions of the image size move the principal point."""
    cam = Camera.look_at(eye, (0, 0, 0), width=width, height=height, **kwargs)
    if cx is None and cy is None:
        return cam
    K = cam.K.copy()
    if cx is not None:
        K[0, 2] = cx * width
    if cy is not None:
        K[1, 2] = cy * height
    return Camera(cam.viewmat, K, width, height)


# -- the command line ------------------------------------------------------------------------


def run_cli(*argv) -> int:
    """`extrinsplat ARGV...` in-process (arguments may be paths or numbers): main's return code,
    or the code of a SystemExit (argparse errors exit 2)."""
    from extrinsplat.build.cli import main

    try:
        return main([str(a) for a in argv])
    except SystemExit as e:
        return e.code


# -- scenes on disk --------------------------------------------------------------------------


def write_inria_scene(
    root: Path,
    n_objects=3,
    per_object=300,
    n_views=6,
    width=64,
    height=48,
    seed=0,
    *,
    source="source",
    output="output",
    early_iteration=True,
    nouns=True,
    resolution=True,
):
    """A synthetic scene as a trainer leaves it: root/<source>/{images, object_mask/level<k>},
    root/<output>/{point_cloud/iteration_30000 (and iteration_7000 with 10 Gaussians when
    `early_iteration`), cameras.json, cfg_args (with resolution=-1 when `resolution`)}, and, when
    `nouns`, root/nouns.json naming every object present in the masks. Returns the SyntheticScene."""
    from extrinsplat import render, save_ply
    from extrinsplat.io.cameras import save_gs_cameras_json
    from extrinsplat.io.files import save_png
    from extrinsplat.io.labels import save_label_images
    from extrinsplat.testing import synthetic

    s = synthetic.make_scene(
        n_objects=n_objects, gaussians_per_object=per_object, n_views=n_views, width=width, height=height, seed=seed
    )
    src, out = root / source, root / output
    (src / "images").mkdir(parents=True)
    for cam in s.cameras:
        save_png(src / "images" / f"{cam.name}.png", np.clip(render(s.gaussians, cam, background=(1, 1, 1)).rgb, 0, 1))
    labels = [synthetic.render_label_images(s, c) for c in s.cameras]
    save_label_images(src / "object_mask", labels, s.cameras, preview=False)
    final = out / "point_cloud" / "iteration_30000"
    final.mkdir(parents=True)
    save_ply(final / "point_cloud.ply", s.gaussians)
    if early_iteration:
        (out / "point_cloud" / "iteration_7000").mkdir(parents=True)
        save_ply(out / "point_cloud" / "iteration_7000" / "point_cloud.ply", s.gaussians.subset(np.arange(10)))
    save_gs_cameras_json(out / "cameras.json", s.cameras)
    cfg = f"Namespace(sh_degree=0, source_path='{src}', model_path='{out}', images='images'"
    (out / "cfg_args").write_text(cfg + (", resolution=-1)" if resolution else ")"))
    if nouns:
        present = [
            set(np.unique(np.concatenate([lab[lv].ravel() for lab in labels])).tolist()) - {0}
            for lv in range(s.n_levels)
        ]
        hyps = {
            f"L{lv}_{k}": [name] for lv, names in enumerate(s.names) for k, name in names.items() if k in present[lv]
        }
        (root / "nouns.json").write_text(json.dumps(hyps))
    return s


# -- a VLM server ----------------------------------------------------------------------------


class ChatServer:
    """A 127.0.0.1 OpenAI-compatible server: POST /v1/chat/completions with at least one image
    is answered `answer`, anything else 400. `requests` lists (path, model, number of images) of
    every request; `url` is the base URL (…/v1). Call close() when done."""

    def __init__(self, answer: str):
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                images = [p for p in body["messages"][0]["content"] if p.get("type") == "image_url"]
                with server.lock:
                    server.requests.append((self.path, body.get("model"), len(images)))
                ok = self.path == "/v1/chat/completions" and images
                reply = {"choices": [{"message": {"role": "assistant", "content": answer}}]}
                data = json.dumps(reply if ok else {"error": {"message": "bad request"}}).encode()
                self.send_response(200 if ok else 400)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args):
                pass

        self.requests: list[tuple[str, str, int]] = []
        self.lock = threading.Lock()
        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()
