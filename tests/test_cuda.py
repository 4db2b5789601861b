"""The CUDA backend (raster/cuda.py) against the CPU kernels, on tiny scenes and edge cases.

Without a GPU the CUDA kernels run under numba's CUDA simulator, which must be switched on
(NUMBA_ENABLE_CUDASIM=1) before numba.cuda is first imported, so it runs in a child process:
`python tests/test_cuda.py OUT.npz` computes the CUDA results of every case and saves them;
the tests here compute the CPU results in this process and compare. With a real GPU (or when
this process already runs under the simulator) the CUDA results are computed in-process.
The simulator runs every GPU thread as a Python thread: the scenes stay tiny.
"""

from __future__ import annotations

import functools
import logging
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from extrinsplat import raster
from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians
from helpers import EYE, camera, random_gaussian_arrays

# random Gaussian arrays (n, rng, **overrides) near the origin, mostly small and opaque enough to see
_random = functools.partial(random_gaussian_arrays, mean_scale=0.6, log_scale=-2.2, spread=0.6, opacity=(0.05, 1.0))


def _join(*parts):
    return Gaussians(**{key: np.concatenate([p[key] for p in parts]) for key in parts[0]})


def _mixed_scene():
    """Visible Gaussians plus the edge cases: behind the camera, between it and the near plane,
    off-screen, on the image edge, huge, transparent (opacity 0, below and near 1/255), needles."""
    rng = np.random.default_rng(7)
    view_dir = -EYE / np.linalg.norm(EYE)
    side = np.cross(view_dir, [0, 0, 1.0])
    parts = [_random(30, rng)]
    behind = _random(5, rng)
    behind["means"] = EYE - view_dir * rng.uniform(0.5, 3, (5, 1)) + rng.normal(size=(5, 3)) * 0.2
    behind["means"][:2] = EYE + view_dir * np.array([[0.05], [0.15]])  # in front of it, before the near plane
    off = _random(6, rng, log_scale=-1.5)
    off["means"] = side * np.array([[4.0], [-4.0], [6.0], [-6.0], [1.55], [-1.4]]) + rng.normal(size=(6, 3)) * 0.1
    huge = _random(2, rng, log_scale=1.0, spread=0.1, opacity=(0.3, 0.5))
    clear = _random(4, rng)
    clear["opacities"] = np.array([0.0, 0.002, 1.01 / 255, 0.004])
    needles = _random(3, rng)
    needles["scales"] = np.array([[1.0, 1e-3, 1e-3], [1e-3, 2.0, 1e-3], [0.5, 0.5, 1e-4]])
    return _join(*parts, behind, off, huge, clear, needles)


def _mixed_labels(width, height):
    y, x = np.mgrid[0:height, 0:width]
    objects = 1 + x // 12 + 4 * (y // 10)
    objects[(x + y) % 11 == 0] = 0
    objects[objects == 3] = 9  # labels with gaps, up to 9
    parts = ((x // 3 + y // 4) % 4).astype(np.int64)
    empty = np.zeros_like(objects)
    return np.stack([objects, parts, empty])


def _stack_scene():
    """Many opaque overlapping Gaussians (pixels stop at T < t_min), SH degree 3."""
    rng = np.random.default_rng(3)
    part = _random(60, rng, log_scale=-1.3, spread=0.3, opacity=(0.85, 0.99), degree=3)
    part["means"] *= 0.3
    return _join(part)


def _many_labels(width, height):
    """Random per-pixel labels (far more label slots per tile than SLOT_CAP) and a level of
    one label everywhere."""
    rng = np.random.default_rng(5)
    return np.stack([rng.integers(0, 400, (height, width)), np.full((height, width), 2)])


def _empty_scene():
    return Gaussians(np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 1, 3)))


def _culled_scene():
    rng = np.random.default_rng(1)
    part = _random(5, rng)
    part["means"] = EYE + EYE / np.linalg.norm(EYE) * 2 + rng.normal(size=(5, 3)) * 0.1
    return _join(part)


def _needle_scene():
    """A needle so long that its float32 conic rounds to a degenerate one (the projection then
    keeps its whole tile rectangle), and a Gaussian whose radius passes int32."""
    ang, qs = 2.55496381, np.sin(2.55496381 / 2)
    needle = dict(
        means=np.array([[0.02, 0.0, -0.03]]),
        quats=np.array([[np.cos(ang / 2), 0, qs, 0]]),
        scales=np.array([[1621.55488369, 1e-4, 1e-4]]),
        opacities=np.array([0.6]),
        sh=np.full((1, 1, 3), 0.5),
    )
    huge = dict(
        means=np.array([[0.0, 0.3, 0.0]]),
        quats=np.array([[1.0, 0, 0, 0]]),
        scales=np.full((1, 3), 1e9),
        opacities=np.array([0.2]),
        sh=np.full((1, 1, 3), 0.3),
    )
    return _join(needle, huge)


def _faint_scene(cam):
    """Opacity exactly 1/255 on large footprints: alpha reaches the 1/255 cut only at the centre,
    where the exponent is a tiny negative number (2^-tiny must round below 1, as libm's exp)."""
    rng = np.random.default_rng(2)
    u, v = rng.uniform(2, cam.width - 2, 12), rng.uniform(2, cam.height - 2, 12)
    means = np.stack([(u - cam.cx) / cam.fx * 5, np.zeros(12), -(v - cam.cy) / cam.fy * 5], axis=1)
    scales = np.repeat(np.exp(rng.uniform(np.log(3), np.log(40), 12))[:, None], 3, 1) / cam.fx * 50
    return Gaussians(
        means, np.tile([1.0, 0, 0, 0], (12, 1)), scales, np.full(12, np.float32(1 / 255)), np.full((12, 1, 3), 1.0)
    )


def cases():
    """name -> (Gaussians, Camera, labels (L,H,W), settings, background)."""
    front = Camera.look_at([0, -5, 0], [0, 0, 0], width=32, height=24)
    stripes = np.mgrid[0:24, 0:32][1][None] // 8
    mixed, cam, labels = _mixed_scene(), camera(30, 20), _mixed_labels(30, 20)  # partial tiles
    return {
        "mixed": (mixed, cam, labels, raster.INRIA, (0.0, 0.0, 0.0)),
        "mixed_gsplat_exact": (mixed, cam, labels[:1], raster.GSPLAT.with_(exact_exp=True), (0.2, 0.5, 1.0)),
        "stack_many_labels": (_stack_scene(), camera(16, 16), _many_labels(16, 16), raster.INRIA, (1.0, 1.0, 1.0)),
        "empty": (_empty_scene(), camera(16, 16), np.zeros((1, 16, 16), int), raster.INRIA, (0.0, 0.0, 0.0)),
        "culled": (_culled_scene(), camera(20, 20), np.ones((2, 20, 20), int), raster.INRIA, (0.0, 0.0, 0.0)),
        "needle_and_huge": (_needle_scene(), front, stripes, raster.INRIA, (0.0, 0.0, 0.0)),
        "needle_and_huge_gsplat": (_needle_scene(), front, stripes, raster.GSPLAT, (0.0, 0.0, 0.0)),
        "faint": (_faint_scene(front), front, stripes, raster.INRIA, (0.0, 0.0, 0.0)),
    }


def results(backend: str) -> dict[str, np.ndarray]:
    """Every case's render, contributions and tile lists, flattened to named arrays."""
    out = {}
    for name, (g, cam, labels, settings, background) in cases().items():
        r = raster.render(g, cam, settings, background=background, backend=backend)
        c = raster.contributions(g, cam, labels, settings, backend=backend)
        out.update({f"{name}/rgb": r.rgb, f"{name}/alpha": r.alpha, f"{name}/depth": r.depth})
        out.update({f"{name}/weights": c.weights.toarray(), f"{name}/level_offsets": c.level_offsets})
        out.update({f"{name}/total": c.total, f"{name}/visible": c.visible, f"{name}/centre": c.centre_labels})
        out[f"{name}/backend"] = np.array([r.backend, c.backend])
        if name in ("empty", "culled"):  # no tile lists to compare
            continue
        if backend == "cpu":
            bins = raster.bin_tiles(raster.project(g, cam, settings), cam.width, cam.height)
            order, tile_start, entries = bins.order, bins.tile_start, bins.entries
        else:
            from extrinsplat.raster import cuda as cuda_backend

            view = cuda_backend.DeviceView(g, cam, settings)
            order, tile_start, entries = (a.copy_to_host() for a in (view.order, view.tile_start, view.entries))
        out.update({f"{name}/order": order, f"{name}/tile_start": tile_start, f"{name}/entries": entries})
    r = raster.render(*cases()["culled"][:2], backend="auto")
    out["auto/backend"] = np.array([r.backend])
    # from two threads at once: the same images as one at a time (the GPU path's buffers are
    # shared by all callers, so its calls take turns)
    jobs = [cases()[name][:2] for name in ("mixed", "stack_many_labels")]
    alone = [raster.render(g, cam, backend=backend).rgb for g, cam in jobs]
    with ThreadPoolExecutor(2) as pool:
        together = list(pool.map(lambda job: raster.render(*job, backend=backend).rgb, jobs * 2))
    out["threads/same"] = np.array([np.array_equal(rgb, alone[i % 2]) for i, rgb in enumerate(together)])
    out["scan/input"] = np.random.default_rng(0).integers(0, 1000, 3000)  # several chunks
    if backend == "cpu":
        out["scan/output"] = np.concatenate([[0], np.cumsum(out["scan/input"])])
    else:
        from numba import cuda

        from extrinsplat.raster import cuda as cuda_backend

        scanned = cuda.device_array(3001, np.int64)
        cuda_backend.exclusive_scan(cuda.to_device(out["scan/input"]), scanned)
        out["scan/output"] = scanned.copy_to_host()
    return out


def _in_process_cuda() -> bool:
    """A real GPU here, or this process already runs under the simulator."""
    from extrinsplat.raster import cuda as cuda_backend

    return cuda_backend.is_available()


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """(CUDA results, CPU results) of every case; the CUDA ones on the GPU, or under the
    simulator in a child process that runs while this one computes the CPU results."""
    if _in_process_cuda():
        return results("cuda"), results("cpu")
    path = tmp_path_factory.mktemp("cuda") / "cuda_results.npz"
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    with subprocess.Popen(
        [sys.executable, __file__, str(path)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    ) as child:
        cpu_results = results("cpu")
        out, err = child.communicate(timeout=600)
    assert child.returncode == 0, f"CUDA simulator run failed:\n{out}\n{err}"
    with np.load(path, allow_pickle=False) as data:
        return dict(data), cpu_results


@pytest.fixture(scope="module")
def gpu(both):
    return both[0]


@pytest.fixture(scope="module")
def cpu(both):
    return both[1]


CASES = list(cases())


@pytest.mark.parametrize("name", CASES)
def test_render_matches_cpu(gpu, cpu, name):
    for key in ("rgb", "alpha"):
        np.testing.assert_allclose(gpu[f"{name}/{key}"], cpu[f"{name}/{key}"], atol=1e-5, rtol=0, err_msg=key)
    covered = cpu[f"{name}/alpha"] > 0.05  # below, the expected depth is a ratio of tiny numbers
    np.testing.assert_allclose(gpu[f"{name}/depth"][covered], cpu[f"{name}/depth"][covered], rtol=1e-5, atol=1e-5)
    assert np.array_equal(gpu[f"{name}/backend"], ["cuda", "cuda"])


@pytest.mark.parametrize("name", CASES)
def test_contributions_match_cpu(gpu, cpu, name):
    w_gpu, w_cpu = gpu[f"{name}/weights"], cpu[f"{name}/weights"]
    assert w_gpu.shape == w_cpu.shape
    np.testing.assert_array_equal(gpu[f"{name}/level_offsets"], cpu[f"{name}/level_offsets"])
    np.testing.assert_allclose(w_gpu, w_cpu, rtol=1e-4, atol=1e-7)
    differ = (w_gpu > 0) != (w_cpu > 0)  # the sparsity pattern, up to tiny weights
    assert np.maximum(w_gpu, w_cpu)[differ].max(initial=0) < 1e-6
    np.testing.assert_allclose(gpu[f"{name}/total"], cpu[f"{name}/total"], rtol=1e-4, atol=1e-7)
    solid = cpu[f"{name}/total"] > 1e-6
    np.testing.assert_array_equal(gpu[f"{name}/visible"][solid], cpu[f"{name}/visible"][solid])
    np.testing.assert_array_equal(gpu[f"{name}/centre"], cpu[f"{name}/centre"])


def test_device_scan(gpu, cpu):
    np.testing.assert_array_equal(gpu["scan/output"], cpu["scan/output"])


@pytest.mark.parametrize("name", ["mixed", "mixed_gsplat_exact", "stack_many_labels"])
def test_depth_order_and_tile_lists_match_cpu(gpu, cpu, name):
    for key in ("order", "tile_start", "entries"):
        np.testing.assert_array_equal(gpu[f"{name}/{key}"], cpu[f"{name}/{key}"], err_msg=key)


def test_cases_cover_what_they_claim(cpu):
    """The edge cases exist: culled and transparent Gaussians, stopped pixels, many slots."""
    g, cam, labels, settings, _ = cases()["mixed"]
    proj = raster.project(g, cam, settings)
    assert 0 < proj.visible.sum() < len(g)  # some culled (behind, before the near plane, off-screen)
    assert (~cpu["mixed/visible"][-9:-3]).any()  # a transparent one never reaches 1/255
    assert cpu["mixed/weights"][:, cpu["mixed/level_offsets"][2]].sum() > 0  # the all-zero level
    assert cpu["stack_many_labels/alpha"].max() > 1 - 2e-4  # pixels stopped at T < t_min
    n_slots = len(np.unique(cases()["stack_many_labels"][2][:, :16, :16]))
    assert n_slots > 128  # more slots in a tile than one shared-memory pass holds
    assert cpu["empty/weights"].shape[0] == 0 and not cpu["culled/visible"].any()
    needle = raster.project(*cases()["needle_and_huge"][:2])
    assert needle.alpha_ellipse[0, 1] == np.inf and needle.radii[1, 0] == 2**31 - 1  # degenerate; radius clamped
    assert cpu["needle_and_huge/visible"].all() and cpu["needle_and_huge/alpha"].min() > 0.19
    # the 1/255 Gaussians are binned, but no pixel centre sits exactly on a mean: no weight
    assert raster.project(*cases()["faint"][:2]).visible.all() and not cpu["faint/total"].any()


def test_calls_from_two_threads_at_once(gpu, cpu):
    assert gpu["threads/same"].all() and cpu["threads/same"].all()


def test_auto_picks_cuda_when_usable(gpu):
    assert gpu["auto/backend"][0] == "cuda"


def test_backend_choice_here(caplog):
    g, cam = cases()["culled"][:2]
    with pytest.raises(ValueError, match="backend must be one of"):
        raster.render(g, cam, backend="gpu")
    from extrinsplat.raster import api

    api._auto_choice.clear()  # the choice is logged once: forget earlier ones
    with caplog.at_level(logging.INFO, logger="extrinsplat.raster.api"):
        r = raster.render(g, cam, backend="auto")
    assert r.backend == ("cuda" if _in_process_cuda() else "cpu")
    assert "backend='auto': using" in caplog.text
    if not _in_process_cuda():
        with pytest.raises(RuntimeError, match=r"extrinsplat\[cuda\]"):
            raster.contributions(g, cam, np.zeros((1, 20, 20), int), backend="cuda")
    assert raster.render(g, cam).backend == "cpu"


def test_package_imports_without_numba_cuda():
    code = "import sys, extrinsplat, extrinsplat.raster; print('numba.cuda' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"


if __name__ == "__main__":  # the child: CUDA results of every case under the simulator
    np.savez(sys.argv[1], **results("cuda"))
