"""Plain helper functions shared by several test modules (tests import them as `from helpers import ...`;
tests/ is on sys.path through pytest's rootdir insertion, and as the script folder of tests run as scripts).

Fixtures live in conftest.py; what a test calls with arguments lives here.
"""

from __future__ import annotations

import hashlib
import json
import threading
import zlib
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import pytest

from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.testing import synthetic as sy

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
    from extrinsplat.cli.app import main

    try:
        return main([str(a) for a in argv])
    except SystemExit as e:
        return e.code


# what `extrinsplat demo` writes into its folder, besides the marker file (extrinsplat.build.demo.MARKER)
DEMO_FILES = frozenset(
    {
        "demo.png",
        "queries.png",
        "summary.json",
        "index.npz",
        "index.html",
        "keyviews",
        "contact_sheet",
        "scene",
        "scene.json",
    }
)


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


# -- a Hugging Face Hub ------------------------------------------------------------------------

HUB_COMMITS = {"main": "a" * 40, "v1": "b" * 40}  # the revisions FakeHub knows, and their commits


class FakeHub:
    """A 127.0.0.1 server, in a thread, that speaks the Hub's file protocol: HEAD and GET on
    /{repo}/resolve/{revision}/{file} with the headers huggingface_hub needs (ETag, X-Repo-Commit,
    Content-Length). Files by (repo, commit, path), revisions as HUB_COMMITS; `requests` records
    (method, path) of every request; `url` is the endpoint. Call stop() when done (the `hub`
    fixture of conftest.py points HF_ENDPOINT at one and stops it)."""

    def __init__(self):
        self.files: dict[tuple[str, str, str], bytes] = {}
        self.requests: list[tuple[str, str]] = []
        hub = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def _answer(self, body: bool):
                hub.requests.append((self.command, self.path))
                parts = unquote(self.path.split("?")[0]).lstrip("/").split("/")
                if len(parts) < 5 or parts[2] != "resolve":
                    return self._error(404, "RepoNotFound")
                repo, revision, name = "/".join(parts[:2]), parts[3], "/".join(parts[4:])
                commit = HUB_COMMITS.get(revision, revision)
                if not any(r == repo for r, _, _ in hub.files):
                    return self._error(404, "RepoNotFound")
                if commit not in HUB_COMMITS.values():
                    return self._error(404, "RevisionNotFound")
                data = hub.files.get((repo, commit, name))
                if data is None:
                    return self._error(404, "EntryNotFound")
                self.send_response(200)
                self.send_header("ETag", '"' + hashlib.sha1(data).hexdigest() + '"')
                self.send_header("X-Repo-Commit", commit)
                self.send_header("Content-Length", str(len(data)))
                self.send_header("Content-Type", "application/octet-stream")
                self.end_headers()
                if body:
                    self.wfile.write(data)

            def _error(self, status: int, code: str):
                self.send_response(status)
                self.send_header("X-Error-Code", code)
                self.send_header("Content-Length", "0")
                self.end_headers()

            def do_HEAD(self):
                self._answer(body=False)

            def do_GET(self):
                self._answer(body=True)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def add(self, repo: str, files: dict[str, bytes], revision: str = "main") -> None:
        for name, data in files.items():
            self.files[(repo, HUB_COMMITS[revision], name)] = data

    def stop(self) -> None:
        self.server.shutdown()
        self.server.server_close()


# -- tiny ONNX models (onnx is imported inside each builder: helpers imports cheaply) --------


def _onnx():
    """The onnx package; the calling test is skipped where it is not installed."""
    return pytest.importorskip("onnx")


def _const(name, array):
    from onnx import helper, numpy_helper

    return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(np.asarray(array), name))


def _save_onnx(graph, path):
    onnx = _onnx()
    from onnx import helper

    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def make_sam_encoder(path, layout="sam", hwc=False):
    """Encoder: the image embedding's 64x64 channels all hold input channel 0 sampled at the
    centres of the 16x16 cells (pixel 8 + 16 c). SAM 2 also outputs high-res features (zeros
    of the official shapes)."""
    _onnx()
    from onnx import TensorProto, helper

    F = TensorProto.FLOAT
    nodes = [
        _const("starts", np.array([0], np.int64)), _const("ends", np.array([1], np.int64)),
        _const("axis1", np.array([1], np.int64)),
    ]  # fmt: skip
    if hwc:  # samexporter's --use-preprocess: (h, w, 3) resized RGB, padding inside
        inp = helper.make_tensor_value_info("input_image", F, ["h", "w", 3])
        nodes += [
            helper.make_node("Transpose", ["input_image"], ["chw"], perm=[2, 0, 1]),
            helper.make_node("Unsqueeze", ["chw", "starts"], ["nchw0"]),
            _const("pads", np.array([0, 0, 0, 0, 0, 0, 1024, 1024], np.int64)),  # pad generously, then crop
            helper.make_node("Pad", ["nchw0", "pads"], ["big"]),
            _const("zero2", np.array([0, 0], np.int64)), _const("s1024", np.array([1024, 1024], np.int64)),
            _const("axes23", np.array([2, 3], np.int64)),
            helper.make_node("Slice", ["big", "zero2", "s1024", "axes23"], ["x"]),
        ]  # fmt: skip
        src = "x"
    else:
        name = "pixel_values" if layout == "sam_hf" else "image"
        inp = helper.make_tensor_value_info(name, F, [1, 3, 1024, 1024])
        src = name
    nodes += [
        _const("c8", np.array([8, 8], np.int64)),
        _const("c1024", np.array([1024, 1024], np.int64)),
        _const("ax23", np.array([2, 3], np.int64)),
        _const("c16", np.array([16, 16], np.int64)),
        helper.make_node("Slice", [src, "c8", "c1024", "ax23", "c16"], ["pooled"]),
        helper.make_node("Slice", ["pooled", "starts", "ends", "axis1"], ["c0"]),
        _const("shape", np.array([1, 256, 64, 64], np.int64)),
    ]
    emb_name = "image_embed" if layout == "sam2" else "image_embeddings"
    nodes.append(helper.make_node("Expand", ["c0", "shape"], [emb_name]))
    outputs = [helper.make_tensor_value_info(emb_name, F, [1, 256, 64, 64])]
    if layout == "sam2":
        for name, shape in (("high_res_feats_0", [1, 32, 256, 256]), ("high_res_feats_1", [1, 64, 128, 128])):
            nodes.append(_const(name, np.zeros(shape, np.float32)))
            outputs.append(helper.make_tensor_value_info(name, F, shape))
    if layout == "sam_hf":  # transformers.js: the dense positional encoding is an encoder output too
        nodes.append(_const("image_positional_embeddings", np.ones((1, 256, 64, 64), np.float32)))
        outputs.append(helper.make_tensor_value_info("image_positional_embeddings", F, [1, 256, 64, 64]))
    return _save_onnx(helper.make_graph(nodes, "encoder", [inp], outputs), path)


def make_sam_decoder(
    path,
    layout="sam",
    radii=(6, 10, 6, 3),
    tolerances=(9, 9, 9, 9),
    ious=(0.99, 0.95, 0.93, 0.91),
    sharpness=8.0,
    batch=1,
    drop_input=None,
    extra_input=None,
):
    """Decoder whose low-res logits (B, M, 256, 256), M = len(radii), are

        min(sharpness * (tolerance_m - |E - E(p)|), radius_m^2 - |q - c(p)|^2)

    with q a low-res pixel centre, c(p) the first prompt point (model frame, pixel index) in the
    low-res frame, E the embedding channel 0 upsampled to 256 and E(p) its value at the point:
    a disc of radius_m low-res pixels around the point, cut to the pixels whose image value is
    within tolerance_m of the value under the point. iou_predictions are the constants ious[:M]."""
    _onnx()
    from onnx import TensorProto, helper

    F = TensorProto.FLOAT
    m = len(radii)
    emb = "image_embed" if layout == "sam2" else "image_embeddings"
    b = batch if batch is not None else "num_labels"
    inputs = [helper.make_tensor_value_info(emb, F, [1, 256, 64, 64])]
    if layout == "sam2":
        inputs += [
            helper.make_tensor_value_info("high_res_feats_0", F, [1, 32, 256, 256]),
            helper.make_tensor_value_info("high_res_feats_1", F, [1, 64, 128, 128]),
        ]
    if layout == "sam_hf":  # transformers.js: (1, point batch, points, 2) and int64 labels
        inputs += [
            helper.make_tensor_value_info("image_positional_embeddings", F, [1, 256, 64, 64]),
            helper.make_tensor_value_info("input_points", F, [1, b, "num_points", 2]),
            helper.make_tensor_value_info("input_labels", TensorProto.INT64, [1, b, "num_points"]),
        ]
    else:
        inputs += [
            helper.make_tensor_value_info("point_coords", F, [b, "num_points", 2]),
            helper.make_tensor_value_info("point_labels", F, [b, "num_points"]),
            helper.make_tensor_value_info("mask_input", F, [b, 1, 256, 256]),
            helper.make_tensor_value_info("has_mask_input", F, [1 if layout == "sam" else b]),
        ]
    if layout == "sam":
        inputs.append(helper.make_tensor_value_info("orig_im_size", F, [2]))
    if extra_input:
        inputs.append(helper.make_tensor_value_info(extra_input, F, [1]))
    if drop_input:
        inputs = [i for i in inputs if i.name != drop_input]
    g = np.arange(256, dtype=np.float32) + 0.5
    nodes = [
        _const("i0", np.array([0], np.int64)), _const("i1", np.array([1], np.int64)),
        _const("i2", np.array([2], np.int64)),
        _const("roi", np.array([], np.float32)), _const("scales", np.array([1, 1, 4, 4], np.float32)),
        helper.make_node("Slice", [emb, "i0", "i1", "i1"], ["e64"]),
        helper.make_node("Resize", ["e64", "roi", "scales"], ["E"], mode="nearest",
                         coordinate_transformation_mode="asymmetric", nearest_mode="floor"),
        helper.make_node("Slice", ["point_coords", "i0", "i1", "i1"], ["p"]),  # (B, 1, 2)
        _const("half", np.array(0.5, np.float32)), _const("quarter", np.array(0.25, np.float32)),
        helper.make_node("Add", ["p", "half"], ["p_c"]),
        helper.make_node("Mul", ["p_c", "quarter"], ["c"]),  # low-res continuous coordinates
        _const("shape4", np.array([-1, 1, 1, 1], np.int64)),
        helper.make_node("Slice", ["c", "i0", "i1", "i2"], ["cx3"]),
        helper.make_node("Slice", ["c", "i1", "i2", "i2"], ["cy3"]),
        helper.make_node("Reshape", ["cx3", "shape4"], ["cx"]),
        helper.make_node("Reshape", ["cy3", "shape4"], ["cy"]),
        _const("GX", np.broadcast_to(g[None, :], (256, 256)).reshape(1, 1, 256, 256).copy()),
        _const("GY", np.broadcast_to(g[:, None], (256, 256)).reshape(1, 1, 256, 256).copy()),
        helper.make_node("Sub", ["GX", "cx"], ["dx"]), helper.make_node("Sub", ["GY", "cy"], ["dy"]),
        helper.make_node("Mul", ["dx", "dx"], ["dx2"]), helper.make_node("Mul", ["dy", "dy"], ["dy2"]),
        helper.make_node("Add", ["dx2", "dy2"], ["d2"]),  # (B, 1, 256, 256)
        _const("minus2", np.array(-2.0, np.float32)),
        helper.make_node("Mul", ["d2", "minus2"], ["nd2"]), helper.make_node("Exp", ["nd2"], ["w"]),
        helper.make_node("Mul", ["w", "E"], ["wE"]),
        _const("axes23", np.array([2, 3], np.int64)),
        helper.make_node("ReduceSum", ["wE", "axes23"], ["swE"], keepdims=1),
        helper.make_node("ReduceSum", ["w", "axes23"], ["sw"], keepdims=1),
        helper.make_node("Div", ["swE", "sw"], ["v"]),
        helper.make_node("Sub", ["E", "v"], ["Ev"]), helper.make_node("Abs", ["Ev"], ["diff"]),
        _const("T", np.array(tolerances[:m], np.float32).reshape(1, m, 1, 1)),
        _const("K", np.array(sharpness, np.float32)),
        helper.make_node("Sub", ["T", "diff"], ["tdiff"]), helper.make_node("Mul", ["tdiff", "K"], ["region"]),
        _const("R2", (np.array(radii, np.float32) ** 2).reshape(1, m, 1, 1)),
        helper.make_node("Sub", ["R2", "d2"], ["disc"]),
        helper.make_node("Min", ["region", "disc"], ["low_res_masks"]),
        helper.make_node("Identity", ["low_res_masks"], ["masks"]),
        _const("zero", np.array(0.0, np.float32)),
        helper.make_node("Mul", ["low_res_masks", "zero"], ["zeros"]),
        _const("IOU", np.array(ious[:m], np.float32).reshape(1, m, 1, 1)),
        helper.make_node("Add", ["zeros", "IOU"], ["iou4"]),
        helper.make_node("ReduceMax", ["iou4"], ["iou_predictions"], axes=[2, 3], keepdims=0),
    ]  # fmt: skip
    outputs = [
        helper.make_tensor_value_info("masks", F, [b, m, "h", "w"]),
        helper.make_tensor_value_info("iou_predictions", F, [b, m]),
    ]
    if layout == "sam_hf":  # the same graph between (1, B, ...) inputs and outputs
        squeeze = helper.make_node("Squeeze", ["input_points", "i0_"], ["point_coords"])
        nodes = [_const("i0_", np.array([0], np.int64)), squeeze, *nodes]
        nodes.append(helper.make_node("Unsqueeze", ["low_res_masks", "i0_"], ["pred_masks"]))
        nodes.append(helper.make_node("Unsqueeze", ["iou_predictions", "i0_"], ["iou_scores"]))
        outputs = [
            helper.make_tensor_value_info("iou_scores", F, [1, b, m]),
            helper.make_tensor_value_info("pred_masks", F, [1, b, m, 256, 256]),
        ]
    if layout == "sam":
        outputs.append(helper.make_tensor_value_info("low_res_masks", F, [b, m, 256, 256]))
    return _save_onnx(helper.make_graph(nodes, "decoder", inputs, outputs), path)


def make_sam_model(tmp_path, layout="sam", hwc=False, **decoder):
    """A SamOnnx of make_sam_encoder's and make_sam_decoder's files, written into tmp_path."""
    from extrinsplat.masks.sam import SamOnnx

    enc = make_sam_encoder(tmp_path / f"{layout}_enc.onnx", layout, hwc)
    dec = make_sam_decoder(tmp_path / f"{layout}_dec.onnx", layout, **decoder)
    return SamOnnx(enc, dec)


# decoders of the three-mask transformers.js layout (Xenova / onnx-community SAM and SlimSAM)
SAM_HF_DECODER = {"radii": (10, 6, 3), "tolerances": (9, 9, 9), "ious": (0.95, 0.93, 0.91), "batch": None}
# Decoders for test_auto_masks.scene_image, whose ImageNet-normalised values are bg -2.12, C -0.23,
# B 1.22, A 2.16. Small tolerance: one region; large tolerance (1.1): A and B together.
SAM_DECODER = {
    "radii": (500, 500, 500, 500),
    "tolerances": (0.45, 0.45, 0.45, 1.1),
    "ious": (0.99, 0.95, 0.93, 0.91),
    "sharpness": 50.0,
}
SAM2_DECODER = {
    "radii": (500, 500, 500),
    "tolerances": (0.45, 0.45, 1.1),
    "ious": (0.95, 0.93, 0.91),
    "sharpness": 50.0,
    "batch": None,
}
# Local masks with soft edges: discs of 12-40 low-res pixels, logits crossing +-1 over a few pixels.
SAM_LOCAL_DECODERS = {
    "sam": {
        "radii": (30, 40, 20, 12),
        "tolerances": (0.45, 0.45, 0.45, 1.1),
        "ious": (0.99, 0.95, 0.93, 0.91),
        "sharpness": 2.0,
    },
    "sam2": {
        "radii": (40, 20, 12),
        "tolerances": (0.45, 0.45, 1.1),
        "ious": (0.95, 0.93, 0.91),
        "sharpness": 2.0,
        "batch": None,
    },
}


# -- tiny CLIP text models -------------------------------------------------------------------

# A small merges list; with CLIP's vocabulary layout the merge i gets id 512 + i, then come the
# start and end tokens (519, 520).
CLIP_MERGES = [("t", "e"), ("te", "a</w>"), ("c", "u"), ("cu", "p</w>"), ("a", "b"), ("b", "c</w>"), ("i", "t</w>")]
CLIP_WIDTH = 8  # token vector width
CLIP_TABLE = np.random.default_rng(0).normal(size=(512 + len(CLIP_MERGES) + 2, CLIP_WIDTH)).astype(np.float32)
CLIP_PROJECTION = np.random.default_rng(1).normal(size=(CLIP_WIDTH, 5)).astype(np.float32)
CLIP_SPLIT = r"""<\|startoftext\|>|<\|endoftext\|>|'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+"""


def save_clip_model(tmp_path, name, nodes, inputs, outputs, initializers):
    """tmp_path/<name>.onnx of the graph, with the small merges beside it as tmp_path/merges.txt."""
    onnx = _onnx()
    from onnx import helper

    graph = helper.make_graph(nodes, name, inputs, outputs, initializer=initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path = tmp_path / f"{name}.onnx"
    onnx.save(model, str(path))
    (tmp_path / "merges.txt").write_text("#version: 0.2\n" + "\n".join(f"{a} {b}" for a, b in CLIP_MERGES) + "\n")
    return path


def clip_ids_input(name="input_ids", kind=None, length: int | str = 77):
    """A (batch, length) token input; `kind` an onnx TensorProto type, default INT64."""
    _onnx()
    from onnx import TensorProto, helper

    return helper.make_tensor_value_info(name, TensorProto.INT64 if kind is None else kind, ["batch", length])


def clip_pooled_model(tmp_path, pooled_name="text_embeds", length: int | str = 77, projection=None, name="pooled"):
    """text_embeds = (sum of masked token vectors) @ projection; also a last_hidden_state."""
    _onnx()
    from onnx import TensorProto, helper, numpy_helper

    projection = CLIP_PROJECTION if projection is None else projection
    nodes = [
        helper.make_node("Gather", ["table", "input_ids"], ["last_hidden_state"]),
        helper.make_node("Cast", ["attention_mask"], ["maskf"], to=TensorProto.FLOAT),
        helper.make_node("Unsqueeze", ["maskf", "axis2"], ["mask3"]),
        helper.make_node("Mul", ["last_hidden_state", "mask3"], ["masked"]),
        helper.make_node("ReduceSum", ["masked", "axis1"], ["summed"], keepdims=0),
        helper.make_node("MatMul", ["summed", "projection"], [pooled_name]),
    ]
    inputs = [
        clip_ids_input(length=length),
        helper.make_tensor_value_info("attention_mask", TensorProto.INT64, ["batch", length]),
    ]
    outputs = [
        helper.make_tensor_value_info("last_hidden_state", TensorProto.FLOAT, ["batch", length, CLIP_WIDTH]),
        helper.make_tensor_value_info(pooled_name, TensorProto.FLOAT, ["batch", 5]),
    ]
    inits = [
        numpy_helper.from_array(CLIP_TABLE, "table"),
        numpy_helper.from_array(projection, "projection"),
        numpy_helper.from_array(np.array([2], np.int64), "axis2"),
        numpy_helper.from_array(np.array([1], np.int64), "axis1"),
    ]
    return save_clip_model(tmp_path, name, nodes, inputs, outputs, inits)


def clip_tokenizer_json(path):
    """A tokenizer.json as HuggingFace's CLIPTokenizerFast writes one, for the small merges."""
    tokenizers = pytest.importorskip("tokenizers")
    from tokenizers import AddedToken, Regex, models, normalizers, pre_tokenizers

    from extrinsplat.semantics.bpe import END, START, ClipBPE

    vocab = ClipBPE(CLIP_MERGES).encoder
    tok = tokenizers.Tokenizer(models.BPE(vocab=vocab, merges=CLIP_MERGES, end_of_word_suffix="</w>"))
    tok.normalizer = normalizers.Sequence(
        [normalizers.NFC(), normalizers.Replace(Regex(r"\s+"), " "), normalizers.Lowercase()]
    )
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [
            pre_tokenizers.Split(Regex(CLIP_SPLIT), behavior="removed", invert=True),
            pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
        ]
    )
    tok.add_special_tokens([AddedToken(START, special=True), AddedToken(END, special=True)])
    tok.save(str(path))
    return path


def clip_repo(tmp_path, projection=None):
    """The transformers.js layout: onnx/text_model.onnx (token inputs of any length) + tokenizer.json."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    model = clip_pooled_model(tmp_path, length="sequence", projection=projection, name="text_model")
    return {
        "onnx/text_model.onnx": model.read_bytes(),
        "tokenizer.json": clip_tokenizer_json(tmp_path / "t.json").read_bytes(),
    }


def oracle_segmenter(scene, cam_of_image):
    """A stand-in for SAM: the true object mask under the prompt (the object the init mask
    overlaps most, or under the first point, or under the box centre)."""

    def segment(image, box=None, points=None, labels=None, init_mask=None):
        truth = sy.render_label_images(scene, cam_of_image[id(image)])[0]
        if init_mask is not None:
            ids, counts = np.unique(truth[init_mask >= 0.5], return_counts=True)
            counts[ids == 0] = 0
            k = ids[np.argmax(counts)]
        elif points is not None:
            k = truth[int(points[0][1]), int(points[0][0])]
        else:
            k = truth[(box[1] + box[3]) // 2, (box[0] + box[2]) // 2]
        return truth == k, 1.0  # (mask, score) like a decoder with one output

    return segment


def oracle_prompt(scene, k=3):
    """(k, box around object k in view 0, blank images, the oracle segmenter over them)."""
    cams = scene.cameras
    rows, cols = np.nonzero(sy.render_label_images(scene, cams[0])[0] == k)
    box = (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    images = [np.zeros((c.height, c.width, 3), np.uint8) for c in cams]
    return k, box, images, oracle_segmenter(scene, {id(im): c for im, c in zip(images, cams)})


class WordEncoder:
    """A test encoder: each word a fixed random vector (seeded by its CRC-32), a text the normalised sum.

    Colons and semicolons separate words, as in the WordNet glosses ("lemma: definition").
    """

    name = "test-words"
    dim = 32
    default_threshold = 0.6

    def encode(self, texts):
        out = np.zeros((len(texts), self.dim), np.float32)
        for i, text in enumerate(texts):
            for word in text.lower().replace(":", " ").replace(";", " ").split():
                out[i] += np.random.default_rng(zlib.crc32(word.encode())).normal(size=self.dim)
        return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
