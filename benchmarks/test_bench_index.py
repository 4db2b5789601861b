"""pytest-benchmark entry points for the index (not part of the test run):

    .venv/bin/python -m pytest benchmarks/test_bench_index.py --benchmark-only

Figures for docs/index_format.md come from bench_index.py (sizes against the information bound,
times, peak memory); these give pytest-benchmark's statistics for the same calls on a 200k scene.
"""

from __future__ import annotations

import numpy as np
import pytest

import bench_index
from extrinsplat.index import build_index, load_index, query
from extrinsplat.index.codec import encode_groups


@pytest.fixture(scope="module", params=["coherent", "random"])
def scene(request):
    points, rows, levels = bench_index.scene_groups(200_000)
    if request.param == "coherent":
        permutation = bench_index.morton_order(points)
    else:
        permutation = np.random.default_rng(2).permutation(len(points))
    groups = bench_index.make_groups(bench_index.reorder(rows, permutation), levels, len(points))
    encoder = bench_index.RandomEncoder(384)
    index = build_index(groups, bench_index.hypotheses(groups), encoder, gaussians=points[permutation])
    return groups, encoder, index


def test_encode_groups(benchmark, scene):
    groups, _, _ = scene
    benchmark(lambda: encode_groups(groups.members))


def test_load(benchmark, scene, tmp_path):
    _, _, index = scene
    path = index.save(tmp_path / "scene.xsi")
    benchmark(lambda: load_index(path))


def test_query_many(benchmark, scene):
    _, encoder, index = scene
    texts = [f"query {i}" for i in range(32)]
    benchmark(lambda: query(index, texts, encoder, top_k=3))
