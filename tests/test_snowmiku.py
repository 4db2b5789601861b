"""Real scene, end to end: the trained Snow Miku 3DGS scene against its held-out photos.

The scene (../shared/data/snowmiku/trained, 105,308 Gaussians, SH degree 1) was trained at
248x186 with a black background on 84 of 97 views; every 8th view in file-name order is held out
(13 views). Rendering those views with the INRIA rules, clamping to [0, 1] and comparing with the
photos resized by PIL LANCZOS gives the PSNRs pinned below (measured with this renderer; an
independent renderer that follows the INRIA rules exactly gets a 28.74 dB mean). See
docs/real_scene.md. Skips cleanly when the shared data is absent.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import extrinsplat as xs

SIZE = (248, 186)  # training resolution: the 990x742 photos / 4
HELDOUT = [
    "20240212_003919",
    "20240212_003927",
    "20240212_003936",
    "20240212_003946",
    "20240212_003956",
    "20240212_004006",
    "20240212_004014",
    "20240212_004023",
    "20240212_004037",
    "20240212_004053",
    "20240212_004107",
    "20240212_004121",
    "20240212_004138",
]

# Measured PSNR (dB) at 248x186, fast exp; exact exp agrees to < 1e-4 dB.
MEASURED = {
    "20240212_003927": 33.4054,  # typical view (README: 33.41)
    "20240212_003956": 19.3762,  # worst view, mostly an exposure difference (README: 19.38)
    "20240212_004014": 30.0979,  # looks through a large, faint near-camera Gaussian (README: 30.70)
}
MEASURED_MEAN = 28.7390
INDEPENDENT_MEAN = 28.74  # an independent exact-INRIA renderer
TOL = 0.05


@functools.lru_cache(maxsize=1)
def _scene(root: str):
    root = Path(root)
    g = xs.load_ply(root / "trained" / "point_cloud.ply")
    cams = sorted(xs.load_cameras(root / "sparse" / "0"), key=lambda c: c.name)
    held = xs.scale_cameras(cams, SIZE)[::8]
    return g, {c.name: c for c in held}


@functools.cache
def _photo(path: str) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB").resize(SIZE, Image.LANCZOS), np.float32) / 255.0


@pytest.fixture
def scene(shared_data):
    shared_data("snowmiku", "trained", "point_cloud.ply")
    shared_data("snowmiku", "sparse", "0")
    return _scene(str(shared_data("snowmiku")))


def _psnr(g, cam, settings=xs.INRIA) -> float:
    rgb = xs.render(g, cam, settings=settings, background=(0.0, 0.0, 0.0)).rgb
    mse = np.mean((np.clip(rgb, 0.0, 1.0).astype(np.float64) - _photo(cam.image_path)) ** 2)
    return float(10.0 * np.log10(1.0 / mse))


def test_heldout_split_and_training_intrinsics(scene):
    g, held = scene
    assert len(g) == 105_308 and g.sh_degree == 1
    assert list(held) == HELDOUT
    for cam in held.values():
        assert (cam.width, cam.height) == SIZE
        # README: fx=205.33, fy=205.36, cx=124, cy=93 (fx is 819.6429 * 248/990 = 205.3247).
        assert cam.fx == pytest.approx(205.3247, abs=1e-3)
        assert cam.fy == pytest.approx(205.3593, abs=1e-3)
        assert (cam.cx, cam.cy) == (124.0, 93.0)


@pytest.mark.parametrize("name", list(MEASURED))
def test_heldout_view_psnr(scene, name):
    g, held = scene
    assert _psnr(g, held[name]) == pytest.approx(MEASURED[name], abs=TOL)


def test_heldout_view_psnr_exact_exp(scene):
    g, held = scene
    cam = held["20240212_003927"]
    fast = _psnr(g, cam)
    assert _psnr(g, cam, xs.INRIA.with_(exact_exp=True)) == pytest.approx(fast, abs=1e-3)


def test_heldout_mean_psnr(scene):
    g, held = scene
    mean = float(np.mean([_psnr(g, cam) for cam in held.values()]))
    assert mean == pytest.approx(MEASURED_MEAN, abs=TOL)
    assert abs(mean - INDEPENDENT_MEAN) < 0.1
