"""pytest-benchmark entry points for the rasterizer (not part of the test run):

    .venv/bin/python -m pytest benchmarks/ --benchmark-only

Figures for the README and docs/performance.md come from bench_raster.py, which prints stage
times, ratios and peak memory; these give pytest-benchmark's statistics for the same calls.
"""

from __future__ import annotations

import numpy as np
import pytest

import bench_raster
import extrinsplat as xs


@pytest.fixture(scope="module")
def biker():
    w = bench_raster.biker_workload(2)
    if w is None:
        pytest.skip("biker.ply not available")
    return w


@pytest.fixture(scope="module")
def room():
    return bench_raster.room_workload(2, 200_000)


@pytest.fixture(scope="module", params=["biker", "room"])
def workload(request):
    return request.getfixturevalue(request.param)


def _warm(fn):
    fn()
    return fn


def test_render(benchmark, workload):
    _, g, cams, _ = workload
    benchmark(_warm(lambda: xs.render(g, cams[1])))


def test_contributions(benchmark, workload):
    _, g, cams, labels = workload
    view_labels = labels[1]
    benchmark(_warm(lambda: xs.contributions(g, cams[1], view_labels)))


def test_label_render(benchmark, workload):
    _, g, cams, _ = workload
    one_label = np.ones((1, len(g)), np.int32)
    benchmark(_warm(lambda: xs.render_labels(g, cams[1], one_label)))
