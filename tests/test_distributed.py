"""Tests of the build on Dask: group_objects_dask gives the groups of group_objects bit for bit,
on one LocalCluster of two worker processes for the whole module, whatever the chunks and
shards; label folders read by the workers; the build's per-view stages on the cluster (SAM
masks, grouping, key views) write the files of the plain build, byte for byte, and so does the
batch form over two scene folders; a worker killed mid-run loses nothing. The cluster tests
skip without dask[distributed]."""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path

import numpy as np
import pytest

from extrinsplat import group_objects
from extrinsplat.grouping.distributed import gaussian_ranges, group_objects_dask, view_chunks
from extrinsplat.io.labels import load_label_folders, save_label_images
from extrinsplat.testing.synthetic import Degradations, make_scene, render_all_label_images

BUILD_FOLDERS = ("masks_sam", "masks", "keyviews")  # compared file by file, byte for byte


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


# the defaults (one shard per worker), more shards than workers with uneven chunks, and one shard
# over two workers (the parts travel whole); one view per chunk is the killed-worker test's
@pytest.mark.parametrize("chunks, shards", [(None, None), (3, 5), (None, 1)])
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


def test_narrowed_parts_hold_the_same_values():
    """Parts that travel carry column indices and centre labels in the narrowest type; the pool
    reads them back as int32."""
    from extrinsplat.grouping.distributed import _narrow, _widen

    for low, high, dtype in ((0, 255, np.uint8), (-1, 127, np.int8), (0, 256, np.uint16), (-1, 200, np.int16)):
        values = np.array([low, high, 0], np.int32)
        narrow = _narrow(values, low, high)
        assert narrow.dtype == dtype
        back = _widen(narrow)
        assert back.dtype == np.int32 and np.array_equal(back, values)
    wide = np.array([-1, 40_000], np.int32)
    assert _narrow(wide, -1, 40_000) is wide and _widen(wide) is wide


def test_local_cluster_environment():
    """The clusters dask_client starts: Numba's pool the worker's share of the cores, no glibc
    malloc tunable (which would turn off glibc's dynamic mmap threshold), no worker profiler."""
    from extrinsplat.build.cluster import local_cluster_config, worker_environment
    from extrinsplat.grouping.distributed import MALLOC_TUNABLES

    env = worker_environment(2, cores=16)
    assert env["NUMBA_NUM_THREADS"] == "8" and all(env[name] is None for name in MALLOC_TUNABLES)
    assert worker_environment(4, cores=2)["NUMBA_NUM_THREADS"] == "1"
    assert worker_environment(1)["NUMBA_NUM_THREADS"] == str(os.cpu_count() or 1)
    config = local_cluster_config(3, cores=6)
    assert config["distributed.nanny.pre-spawn-environ.NUMBA_NUM_THREADS"] == "2"
    assert config["distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"] is None
    assert config["distributed.worker.profile.enabled"] is False


def worker_environ() -> dict:
    """On a worker: the variables of the spawn environment and whether its profiler runs."""
    import dask
    import numba

    names = ("MALLOC_TRIM_THRESHOLD_", "NUMBA_NUM_THREADS")
    return {**{n: os.environ.get(n) for n in names}, "threads": numba.config.NUMBA_NUM_THREADS,
            "profile": dask.config.get("distributed.worker.profile.enabled")}  # fmt: skip


def test_dask_client_spawns_workers_untuned(client):
    """`--workers N`: the workers have no malloc tunable (even after a cluster with distributed's
    default config, the module's, left one in this process's environment) and a Numba pool of
    cores / N; this process's environment is as it was afterwards."""
    from extrinsplat.build.cluster import dask_client

    os.environ["MALLOC_TRIM_THRESHOLD_"] = "65536"  # as the module's cluster's nanny left it
    before = {n: os.environ.get(n) for n in ("MALLOC_TRIM_THRESHOLD_", "NUMBA_NUM_THREADS")}
    try:
        with dask_client(workers=2) as ours:
            seen = list(ours.run(worker_environ).values())
        assert os.environ.get("MALLOC_TRIM_THRESHOLD_") == "65536"
        assert {n: os.environ.get(n) for n in before} == before
    finally:
        os.environ.pop("MALLOC_TRIM_THRESHOLD_", None)
    threads = str(max(1, (os.cpu_count() or 1) // 2))
    assert len(seen) == 2
    for env in seen:
        assert env == {"MALLOC_TRIM_THRESHOLD_": None, "NUMBA_NUM_THREADS": threads, "threads": int(threads),
                       "profile": False}  # fmt: skip
    # distributed's default cluster (the module's) does tune malloc: the case the tasks remedy
    assert all(e["MALLOC_TRIM_THRESHOLD_"] == "65536" for e in client.run(worker_environ).values())


UNTUNE_CHECK = """
import resource, sys
import numpy as np
from extrinsplat.grouping.distributed import _untune_malloc
if sys.argv[1] == "untune":
    assert _untune_malloc()
faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(200):  # a 4 MiB array, written, freed: mapped afresh each time when malloc is tuned
    a = np.empty(1 << 20, np.float32)
    a[:] = 1.0
    del a
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_tasks_untune_malloc_in_a_tuned_worker():
    """In a process started with MALLOC_TRIM_THRESHOLD_ (distributed's worker default), large
    arrays are mapped and faulted in afresh at every allocation; the tasks' _untune_malloc gives
    glibc back its large thresholds, and the faults go."""
    import subprocess

    def faults(*args, tuned=True):
        env = {k: v for k, v in os.environ.items() if k != "MALLOC_TRIM_THRESHOLD_"}
        if tuned:
            env["MALLOC_TRIM_THRESHOLD_"] = "65536"
        out = subprocess.run([sys.executable, "-c", UNTUNE_CHECK, *args], env=env, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        return int(out.stdout.split()[-1])

    tuned, untuned, plain = faults("keep"), faults("untune"), faults("keep", tuned=False)
    assert tuned > 200 * 100  # hundreds of page faults a 4 MiB array, every time
    assert untuned < 200 * 50 and plain < 200 * 50
    code = "from extrinsplat.grouping.distributed import _untune_malloc; print(_untune_malloc())"
    env = {k: v for k, v in os.environ.items() if k != "MALLOC_TRIM_THRESHOLD_"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.split()[-1] == "False"  # an untuned process is left alone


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


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """Two tiny INRIA scene folders a and b (1,125 Gaussians, 6 views at 64x48, label folders,
    a's nouns.json) and the ONNX files of a tiny SAM model."""
    pytest.importorskip("onnxruntime")
    from helpers import SAM_DECODER, make_sam_decoder, make_sam_encoder, write_inria_scene

    root = tmp_path_factory.mktemp("scenes")
    write_inria_scene(root, source="src_a", output="a", seed=0)
    write_inria_scene(root, source="src_b", output="b", seed=1, nouns=False)
    sam = (make_sam_encoder(root / "enc.onnx"), make_sam_decoder(root / "dec.onnx", **SAM_DECODER))
    return root, sam


def sam_options(root: Path, sam) -> list:
    files = ["--sam-encoder", sam[0], "--sam-decoder", sam[1], "--points-per-side", 4]
    return [*files, "--hypotheses", root / "nouns.json", "--allow-missing", "--quiet"]


@pytest.fixture(scope="module")
def plain_builds(scenes):
    """The plain (no cluster) SAM builds of a and b: {name: folder}."""
    from helpers import run_cli

    root, sam = scenes
    out = {name: root / "plain" / name for name in ("a", "b")}
    for name, folder in out.items():
        assert run_cli("build", root / name, "--out", folder, *sam_options(root, sam)) == 0
    return out


def assert_same_build(got: Path, expected: Path, folders=BUILD_FOLDERS):
    """The two build folders hold the same label images, groups, key views and index."""
    from extrinsplat.grouping import load_groups

    for name in folders:
        files = sorted(p.relative_to(expected) for p in (expected / name).rglob("*") if p.is_file())
        assert files == sorted(p.relative_to(got) for p in (got / name).rglob("*") if p.is_file()), name
        assert files, name
        for f in files:
            assert (got / f).read_bytes() == (expected / f).read_bytes(), f
    assert_identical(load_groups(got / "groups.npz"), load_groups(expected / "groups.npz"))
    with np.load(got / "index.npz") as a, np.load(expected / "index.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for key in b.files:
            assert a[key].tobytes() == b[key].tobytes(), key


def test_build_cli_on_a_dask_scheduler(client, scenes, tmp_path):
    """`extrinsplat build --dask ADDRESS` with a label folder: the groups and key views of the
    plain build, bit for bit (the workers read the label PNGs and the photos)."""
    from helpers import run_cli

    root, _ = scenes
    common = ["--masks", root / "src_a" / "object_mask", "--hypotheses", root / "nouns.json", "--quiet"]
    assert run_cli("build", root / "a", "--out", tmp_path / "plain", *common) == 0
    address = client.scheduler.address
    assert run_cli("build", root / "a", "--out", tmp_path / "dask", "--dask", address, *common) == 0
    assert_same_build(tmp_path / "dask", tmp_path / "plain", folders=("keyviews",))


def test_batch_build_over_one_cluster(client, scenes, plain_builds, tmp_path):
    """`extrinsplat build a b --out OUT --dask ADDRESS` with SAM masks: OUT/a and OUT/b are the
    plain builds of a and b (SAM label images, associated masks, groups, key views, index)."""
    from helpers import run_cli

    root, sam = scenes
    out = tmp_path / "batch"
    args = ["build", root / "a", root / "b", "--out", out, "--dask", client.scheduler.address, *sam_options(root, sam)]
    assert run_cli(*args) == 0
    assert sorted(p.name for p in out.iterdir()) == ["a", "b"]
    for name, plain in plain_builds.items():
        assert_same_build(out / name, plain)
    manifest = json.loads((out / "a" / "manifest.json").read_text())
    assert set(manifest["stages"]) >= {"sam", "association", "groups", "keyviews", "index"}
    from extrinsplat.build.mask_stages import worker_sam

    loads = client.run(lambda: worker_sam.cache_info()._asdict())  # the workers made the SAM masks
    assert sum(c["hits"] + c["misses"] for c in loads.values()) == 12  # 6 views of each scene
    assert all(c["misses"] <= 1 for c in loads.values())  # the model loaded once per worker


def test_sam_models_load_once_per_process(scenes):
    """sam_spec names a model by its files and options; worker_sam loads each once, with the
    labels of the model it names."""
    import cv2

    from extrinsplat.build.mask_stages import sam_spec, worker_sam
    from extrinsplat.masks.auto import AutoMaskSettings, generate_label_images
    from extrinsplat.masks.sam import load_sam

    root, sam = scenes
    model = load_sam(*sam, threads=1)
    spec = sam_spec(model)
    assert spec[:2] == sam_spec(sam)[:2] == tuple(str(p) for p in sam)
    assert spec[3] == ("CPUExecutionProvider",) and spec[4] == 1 and sam_spec(sam)[3:] == (None, None)
    assert worker_sam(*spec) is worker_sam(*spec) is not model
    image = np.ascontiguousarray(cv2.imread(str(sorted((root / "src_a" / "images").iterdir())[0]))[..., ::-1])
    settings = AutoMaskSettings(points_per_side=4)
    np.testing.assert_array_equal(
        generate_label_images(worker_sam(*spec), image, settings), generate_label_images(model, image, settings)
    )


def test_map_unordered(client):
    """Every item's result, in any order, the shared arguments sent once; a task's error raised."""
    import operator

    from extrinsplat.build.cluster import map_unordered

    assert sorted(map_unordered(client, operator.add, [1, 2, 3], shared=(10,))) == [11, 12, 13]
    assert list(map_unordered(client, operator.add, [], shared=(10,))) == []
    with pytest.raises(ZeroDivisionError):
        list(map_unordered(client, operator.truediv, [1, 0], shared=(1,)))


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


class ForgetsSceneOnce:
    """Label images from an array; the first task to read view `v` has the scheduler forget the
    scattered scene (as when a worker dies with its last replica), once."""

    def __init__(self, masks: np.ndarray, v: int, flag: Path):
        self.masks, self.v, self.flag = masks, v, str(flag)

    def __call__(self, v, camera):
        if v == self.v:
            try:
                os.close(os.open(self.flag, os.O_CREAT | os.O_EXCL))
            except FileExistsError:
                pass
            else:
                from distributed import Future, get_client, get_worker

                scene = [k for k in get_worker().data if str(k).startswith("Gaussians-")]
                get_client().cancel([Future(k) for k in scene], force=True)
        return self.masks[v]


def test_a_lost_scene_starts_the_call_again(client, scene, masks, reference, tmp_path, monkeypatch):
    """Scattered data cannot be recomputed: when it is lost, the call starts again, scatter
    included, with the same result (and without the new start, the call fails)."""
    import extrinsplat.grouping.distributed as dist

    with monkeypatch.context() as m:
        m.setattr(dist, "SHARED_DATA_RETRIES", 0)
        with pytest.raises(dist._SharedDataLost):
            group_objects_dask(client, scene.gaussians, scene.cameras, ForgetsSceneOnce(masks, 5, tmp_path / "once"))
    flag = tmp_path / "forgotten"
    seen = []
    groups = group_objects_dask(
        client, scene.gaussians, scene.cameras, ForgetsSceneOnce(masks, 5, flag), chunks=8,
        progress=lambda done, total: seen.append(done),
    )  # fmt: skip
    assert flag.exists()
    assert_identical(groups, reference)
    assert seen[-1] == 8
