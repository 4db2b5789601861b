"""Tests of group_objects_dask: the same groups as group_objects bit for bit, on a LocalCluster
of two worker processes, whatever the chunks and shards; label folders read by the workers; a
worker killed mid-run loses nothing. The cluster tests skip without dask[distributed]."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from extrinsplat import group_objects
from extrinsplat.grouping.distributed import gaussian_ranges, group_objects_dask, view_chunks
from extrinsplat.io.labels import load_label_folders, save_label_images
from extrinsplat.testing.synthetic import Degradations, make_scene, render_all_label_images


@pytest.fixture(scope="module")
def scene():
    """About 1,600 Gaussians, 3 levels, 8 views at 56x42."""
    return make_scene(n_objects=4, gaussians_per_object=300, n_views=8, width=56, height=42, seed=3,
                      levels=3, floor_gaussians=400)  # fmt: skip


@pytest.fixture(scope="module")
def masks(scene):
    d = Degradations(boundary_jitter_px=1, drop_prob=0.25, split_prob=0.2, merge_prob=0.2)
    return np.stack(list(render_all_label_images(scene, degrade=d, seed=5)))


@pytest.fixture(scope="module")
def reference(scene, masks):
    # also compiles (and caches) the kernels in this process before the workers load them
    return group_objects(scene.gaussians, scene.cameras, masks)


@pytest.fixture(scope="module")
def client():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
    ) as cluster, distributed.Client(cluster) as c:  # fmt: skip
        yield c


def assert_identical(groups, reference):
    """Every array of the result equal bit for bit (the memory figures aside: summed per shard)."""
    assert len(groups) == len(reference)
    np.testing.assert_array_equal(groups.levels, reference.levels)
    np.testing.assert_array_equal(groups.labels, reference.labels)
    for name in ("indptr", "indices"):
        np.testing.assert_array_equal(getattr(groups.members, name), getattr(reference.members, name))
    assert (groups.view_areas != reference.view_areas).nnz == 0
    assert groups.view_names == reference.view_names
    for key, value in reference.diagnostics.items():
        if key in ("accumulator_bytes", "view_totals_bytes"):
            continue
        got = groups.diagnostics[key]
        if isinstance(value, np.ndarray):
            assert got.dtype == value.dtype, key
            assert got.tobytes() == value.tobytes(), key  # bits, not values: NaN-safe and exact
        else:
            assert got == value, key


def test_view_chunks_are_consecutive_and_balanced():
    costs = np.array([1, 1, 1, 1, 10, 1, 1, 1], float)
    runs = view_chunks(costs, 3)
    assert [r.tolist() for r in runs] == [[0, 1, 2, 3], [4], [5, 6, 7]]
    for n_views, k in ((5, 9), (7, 7), (1, 4), (6, 2)):
        runs = view_chunks(np.ones(n_views), k)
        assert len(runs) == min(n_views, k) and all(r.size for r in runs)
        np.testing.assert_array_equal(np.concatenate(runs), np.arange(n_views))
    assert view_chunks(np.ones(0), 3) == []


def test_gaussian_ranges():
    np.testing.assert_array_equal(gaussian_ranges(10, 3), [0, 3, 6, 10])
    np.testing.assert_array_equal(gaussian_ranges(2, 5), [0, 1, 2])
    np.testing.assert_array_equal(gaussian_ranges(0, 4), [0, 0])


@pytest.mark.parametrize("chunks, shards", [(None, None), (3, 5), (8, 1), (2, 3)])
def test_same_bits_as_group_objects(client, scene, masks, reference, chunks, shards):
    seen = []
    timings = {}
    groups = group_objects_dask(
        client, scene.gaussians, scene.cameras, masks, chunks=chunks, shards=shards,
        progress=lambda done, total: seen.append((done, total)), timings=timings,
    )  # fmt: skip
    assert_identical(groups, reference)
    assert seen[-1] == (8, 8) and [d for d, _ in seen] == sorted(d for d, _ in seen)
    assert set(timings) == {"contributions", "grouping", "wall"}


def test_views_and_modes(client, scene, masks):
    for kwargs in (dict(views=2, neutral="off"), dict(views=[5, 1, 2], tau_h=0.5, neutral="entropy")):
        expected = group_objects(scene.gaussians, scene.cameras, masks, **kwargs)
        assert_identical(
            group_objects_dask(client, scene.gaussians, scene.cameras, masks, shards=3, **kwargs), expected
        )


def test_workers_read_label_folders(client, scene, masks, reference, tmp_path):
    save_label_images(tmp_path / "labels", masks, scene.cameras, preview=False)
    source = load_label_folders(tmp_path / "labels", scene.cameras)
    assert_identical(group_objects_dask(client, scene.gaussians, scene.cameras, source), reference)
    assert_identical(group_objects_dask(client, scene.gaussians, scene.cameras, str(tmp_path / "labels")), reference)


def test_errors_are_those_of_group_objects(client, scene, masks):
    g, cams = scene.gaussians, scene.cameras
    with pytest.raises(ValueError, match="neutral"):
        group_objects_dask(client, g, cams, masks, neutral="maybe")
    with pytest.raises(ValueError, match="masks has 3 views"):
        group_objects_dask(client, g, cams, masks[:3])
    with pytest.raises(ValueError, match="chunks"):
        group_objects_dask(client, g, cams, masks, chunks=0)
    uneven = [masks[v] if v != 6 else masks[v, :2] for v in range(len(cams))]  # view 6 has 2 levels
    with pytest.raises(ValueError, match="levels"):
        group_objects_dask(client, g, cams, uneven, chunks=4)
    with pytest.raises(ValueError, match="levels"):
        group_objects_dask(client, g, cams, uneven, chunks=1)


def test_build_cli_on_a_dask_scheduler(client, tmp_path):
    """`extrinsplat build --dask ADDRESS` writes the groups of the plain build, bit for bit."""
    pytest.importorskip("onnxruntime")
    from extrinsplat.grouping import load_groups
    from helpers import run_cli, write_inria_scene

    write_inria_scene(tmp_path)
    common = ["--masks", tmp_path / "source" / "object_mask", "--hypotheses", tmp_path / "nouns.json", "--quiet"]
    assert run_cli("build", tmp_path / "output", "--out", tmp_path / "plain", *common) == 0
    address = client.scheduler.address
    assert run_cli("build", tmp_path / "output", "--out", tmp_path / "dask", "--dask", address, *common) == 0
    assert_identical(load_groups(tmp_path / "dask" / "groups.npz"), load_groups(tmp_path / "plain" / "groups.npz"))


class DiesOnce:
    """Label images from an array, the worker process that first reads view `v` dying on it (once)."""

    def __init__(self, masks: np.ndarray, v: int, flag: Path):
        self.masks, self.v, self.flag = masks, v, str(flag)

    def __call__(self, v, camera):
        if v == self.v:
            try:
                os.close(os.open(self.flag, os.O_CREAT | os.O_EXCL))  # atomic: only one process dies
            except FileExistsError:
                pass
            else:
                os._exit(1)  # the worker dies mid-task; its nanny starts a new one
        return self.masks[v]


def test_a_killed_worker_loses_nothing(client, scene, masks, reference, tmp_path):
    flag = tmp_path / "killed"
    groups = group_objects_dask(client, scene.gaussians, scene.cameras, DiesOnce(masks, 5, flag), chunks=8)
    assert flag.exists()  # a worker did die
    assert_identical(groups, reference)
    client.wait_for_workers(2, timeout=60)  # the nanny's new worker, for any test after this one
