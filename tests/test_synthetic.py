"""Tests of the procedural scenes: geometry, labels, cameras, label images and degradations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_dilation
from scipy.spatial import cKDTree

from extrinsplat.raster import render_labels
from extrinsplat.testing.synthetic import (
    KINDS,
    Degradations,
    degrade_label_images,
    make_room,
    make_scene,
    orbit_cameras,
    render_all_label_images,
    render_label_images,
)


@pytest.fixture(scope="module")
def scene():
    return make_scene(n_objects=6, gaussians_per_object=1500, n_views=12, width=128, height=96, seed=1, levels=3)


@pytest.fixture(scope="module")
def small():
    """About 300 Gaussians, the size the other tests of the library use."""
    return make_scene(n_objects=6, gaussians_per_object=40, n_views=8, width=64, height=48, seed=2)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations of unit quaternions (n, 4) w, x, y, z."""
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def fraction_in_view(cam, points) -> float:
    uv, z = cam.project(points)
    inside = (z > 0.2) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    return float(inside.mean())


# -- generation ---------------------------------------------------------------------------


def test_same_seed_same_scene_other_seed_other_scene():
    a, b, c = (make_scene(gaussians_per_object=200, n_views=4, seed=s) for s in (5, 5, 6))
    for name in ("means", "quats", "scales", "opacities", "sh"):
        assert np.array_equal(getattr(a.gaussians, name), getattr(b.gaussians, name))
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.boundary, b.boundary)
    assert all(np.array_equal(x.viewmat, y.viewmat) for x, y in zip(a.cameras, b.cameras))
    assert not np.allclose(a.gaussians.means, c.gaussians.means)


def test_sizes_and_dtypes(small):
    g = small.gaussians
    assert len(g) == 6 * 40 + 6 * 40 // 4  # objects plus the floor
    assert small.labels.shape == (2, len(g)) and small.labels.dtype == np.int32
    assert small.boundary.shape == (len(g),) and small.boundary.dtype == bool
    assert g.sh.shape == (len(g), 1, 3)
    assert np.allclose(np.linalg.norm(g.quats, axis=1), 1, atol=1e-5)
    assert np.all(g.scales > 0) and np.all((g.opacities > 0) & (g.opacities < 1))
    colour = 0.28209479 * g.sh[:, 0] + 0.5
    assert np.all((colour >= -1e-5) & (colour <= 1 + 1e-5))
    assert len(make_scene(gaussians_per_object=40, sh_degree=1, n_views=1).gaussians.sh[0]) == 4


def test_default_kinds_and_names(small):
    assert list(small.object_names.values()) == list(KINDS[:6])
    assert {"mug body", "mug handle", "table top", "table leg", "bear nose", "car wheel", "car window"} <= set(
        small.part_names.values()
    )
    assert list(small.part_names.values()).count("table leg") == 4


def test_labels_are_consistent(scene):
    objects, parts, subparts = scene.labels
    assert set(np.unique(objects)) == set(range(0, 7))
    assert set(scene.object_names) == set(range(1, 7))
    assert set(np.unique(parts)) - {0} == set(scene.part_names) == set(scene.part_to_object)
    assert set(np.unique(subparts)) - {0} == set(scene.names[2]) == set(scene.parents[2])
    assert np.array_equal(objects == 0, parts == 0) and np.array_equal(parts == 0, subparts == 0)
    part_owner = np.array([0] + [scene.part_to_object[p] for p in sorted(scene.part_names)])
    assert np.array_equal(part_owner[parts], objects)
    sub_owner = np.array([0] + [scene.parents[2][s] for s in sorted(scene.names[2])])
    assert np.array_equal(sub_owner[subparts], parts)
    assert all(scene.names[2][s].startswith(scene.part_names[p]) for s, p in scene.parents[2].items())
    assert np.array_equal(scene.members(0, 3), np.flatnonzero(objects == 3))


def test_instances_share_a_name_and_nothing_else():
    s = make_scene(n_objects=3, kinds=["mug"], gaussians_per_object=300, n_views=2)
    assert s.object_names == {1: "mug", 2: "mug", 3: "mug"}
    assert [s.part_names[p] for p in sorted(s.part_names)] == ["mug body", "mug handle"] * 3
    assert len(set(s.part_to_object.values())) == 3
    with pytest.raises(ValueError, match="unknown object kind"):
        make_scene(kinds=["spaceship"])


def test_scale_and_opacity_spreads(scene):
    g, core = scene.gaussians, ~scene.boundary
    log_size = np.log(g.scales[core].max(axis=1))
    assert 0.3 < log_size.std() < 1.5  # log-normal spread, not one size
    flatness = g.scales[core].min(axis=1) / g.scales[core].max(axis=1)
    assert np.median(flatness) < 0.2  # flat along the surface
    assert np.all((g.opacities[core] >= 0.6) & (g.opacities[core] < 1))
    assert 0.7 < np.median(g.opacities[core]) < 0.95


def test_boundary_gaussians_are_faint_and_on_objects(scene):
    g, b = scene.gaussians, scene.boundary
    n_object = np.count_nonzero(scene.labels[0] > 0)
    assert b.sum() == pytest.approx(0.05 * n_object, rel=0.05)
    assert np.all(g.opacities[b] <= 0.1)
    assert np.all(scene.labels[0][b] > 0)  # they belong to an object
    # some sit between two parts: core Gaussians of two different parts close by
    core = ~b & (scene.labels[0] > 0)
    near = cKDTree(g.means[core]).query(g.means[b], k=6)[1]
    n_parts_near = [len(set(row)) for row in scene.labels[1][core][near]]
    assert np.mean(np.array(n_parts_near) >= 2) > 0.2


def test_surface_gaussians_lie_flat_on_the_floor(scene):
    g = scene.gaussians
    floor = scene.labels[0] == 0
    assert np.allclose(g.means[floor, 2], 0, atol=1e-6)
    normal = quat_to_matrix(g.quats[floor])[:, :, 2]  # local z axis, the thin one
    assert np.allclose(np.abs(normal[:, 2]), 1, atol=1e-5)
    assert np.all(g.scales[floor, 2] < g.scales[floor, :2].min(axis=1))


def test_objects_stand_on_the_floor_apart(scene):
    g, core = scene.gaussians, ~scene.boundary
    for k in scene.object_names:
        z = g.means[core & (scene.labels[0] == k), 2]
        assert -1e-6 < z.min() < 0.05
    for k in scene.object_names:  # footprints do not overlap: no other object below or above
        mine, others = core & (scene.labels[0] == k), core & (scene.labels[0] > 0) & (scene.labels[0] != k)
        distance, _ = cKDTree(g.means[others, :2]).query(g.means[mine, :2])
        assert distance.min() > 0.02


def test_small_scenes_work(small):
    assert set(np.unique(small.labels[0])) == set(range(7))
    with pytest.raises(ValueError, match="too few"):
        make_scene(kinds=["bookshelf"], n_objects=1, gaussians_per_object=10)


# -- cameras ------------------------------------------------------------------------------


def test_cameras_see_the_scene(scene):
    assert len(scene.cameras) == 12
    assert len({round(c.center[2], 6) for c in scene.cameras}) == 3  # several heights
    seen = [fraction_in_view(c, scene.gaussians.means) for c in scene.cameras]
    assert min(seen) > 0.8
    objects = scene.gaussians.means[scene.labels[0] > 0]
    assert min(fraction_in_view(c, objects) for c in scene.cameras) > 0.99
    for cam in scene.cameras:
        uv, _ = cam.project(scene.center[None])
        assert np.allclose(uv[0], [cam.width / 2, cam.height / 2], atol=1e-6)


def test_orbit_cameras():
    cams = orbit_cameras([1.0, 2.0, 0.5], [3.0, 2.0], [1.0, 2.5], 6, width=80, height=60, fov_x_deg=50)
    assert [c.name for c in cams] == [f"view_{i:03d}" for i in range(6)]
    assert all((c.width, c.height) == (80, 60) for c in cams)
    for i, c in enumerate(cams):
        assert np.hypot(*(c.center[:2] - [1.0, 2.0])) == pytest.approx([3.0, 2.0][i % 2])
        assert c.center[2] == pytest.approx([1.0, 2.5][i % 2])
        uv, z = c.project(np.array([[1.0, 2.0, 0.5]]))
        assert z[0] > 0 and np.allclose(uv[0], [40, 30])
    assert cams[0].fx == pytest.approx(40 / np.tan(np.radians(25)))


# -- the benchmark room -------------------------------------------------------------------


def test_room():
    room = make_room(n_gaussians=20_000, n_views=30, width=160, height=120)
    g = room.gaussians
    assert len(g) == 20_000 and room.labels.shape == (3, 20_000)
    assert len(room.object_names) == 131 and set(np.unique(room.labels[0])) == set(range(132))
    assert np.median(g.scales.max(axis=1)) / room.extent == pytest.approx(0.002, rel=0.02)
    assert np.all(g.opacities[room.boundary] <= 0.1)
    lo, hi = g.means.min(axis=0), g.means.max(axis=0)
    assert room.extent == pytest.approx(np.max(hi - lo), rel=0.01)
    assert len(room.cameras) == 30
    objects = g.means[room.labels[0] > 0]
    o_lo, o_hi = objects.min(axis=0), objects.max(axis=0)
    for cam in room.cameras:  # in the free band between the objects and the walls, looking in
        x, y, _ = cam.center
        assert np.all((cam.center > lo) & (cam.center < hi))
        assert min(x - lo[0], hi[0] - x, y - lo[1], hi[1] - y) == pytest.approx(0.4, abs=0.02)
        assert not (o_lo[0] < x < o_hi[0] and o_lo[1] < y < o_hi[1])
        assert fraction_in_view(cam, g.means) > 0.15
    gaps = np.linalg.norm(np.diff([c.center[:2] for c in room.cameras], axis=0), axis=1)
    assert gaps.max() < 1.5 * np.median(gaps)  # evenly spaced along the band (corners cut short)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(n_objects=0), "n_objects"),
        (dict(gaussians_per_object=2.5e3), "gaussians_per_object"),
        (dict(n_views=-1), "n_views"),
        (dict(width=0), "width"),
        (dict(floor_gaussians=-10), "floor_gaussians"),
        (dict(boundary_fraction=1.0), "boundary_fraction"),
        (dict(object_size=-1.0), "object_size"),
        (dict(fov_x_deg=180), "fov_x_deg"),
        (dict(kinds=[]), "kinds"),
        (dict(levels=4), "levels"),
    ],
)
def test_scene_arguments_are_checked_first(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_scene(**kwargs)


def test_kinds_may_be_any_iterable():
    scene = make_scene(n_objects=2, kinds=(k for k in ["mug", "lamp"]), gaussians_per_object=60, n_views=1)
    assert sorted(scene.object_names.values()) == ["lamp", "mug"]


def test_room_arguments_are_checked_first():
    with pytest.raises(ValueError, match="n_objects"):
        make_room(n_objects=0)
    with pytest.raises(ValueError, match="splat_size"):
        make_room(splat_size=0.0)


# -- label images -------------------------------------------------------------------------


def test_label_images_show_the_objects(scene):
    cam = scene.cameras[0]
    images = render_label_images(scene, cam)
    assert images.shape == (3, cam.height, cam.width) and images.dtype == np.int32
    seen = set()
    for cam in scene.cameras[:4]:
        images = render_label_images(scene, cam)
        present = set(np.unique(images[0])) - {0}
        assert len(present) >= 5
        seen |= present
        both = (images[0] > 0) & (images[1] > 0)
        owner = np.vectorize(scene.part_to_object.get)(images[1][both])
        assert np.mean(owner == images[0][both]) > 0.95  # parts lie inside their objects
    assert seen == set(scene.object_names)


def test_coverage_threshold(scene):
    cam = scene.cameras[3]
    raw = render_labels(scene.gaussians, cam, scene.labels)
    counts = []
    for coverage in (0.0, 0.5, 0.9):
        images = render_label_images(scene, cam, coverage=coverage)
        assert np.all(raw.weights[images > 0] >= coverage)
        assert np.array_equal(images[images > 0], raw.labels[images > 0])
        counts.append(np.count_nonzero(images))
    assert counts[0] > counts[1] > counts[2] > 0


def test_degradations_are_off_by_default(scene):
    cam = scene.cameras[2]
    clean = render_label_images(scene, cam)
    assert np.array_equal(render_label_images(scene, cam, degrade=Degradations(), rng=4), clean)


def test_all_views_lazily_and_reproducibly(small):
    views = render_all_label_images(small, degrade=Degradations(drop_prob=0.3, boundary_jitter_px=1), seed=3)
    assert len(views) == len(small.cameras)
    backwards = [views[i] for i in reversed(range(len(views)))][::-1]
    forwards = list(views)
    assert all(np.array_equal(a, b) for a, b in zip(forwards, backwards))
    assert forwards[0].shape == (2, 48, 64)
    assert np.array_equal(views[-1], forwards[-1])
    other = render_all_label_images(small, degrade=Degradations(drop_prob=0.3, boundary_jitter_px=1), seed=4)
    assert not all(np.array_equal(a, b) for a, b in zip(forwards, other))


def test_degrading_needs_a_seed_per_view(small):
    with pytest.raises(ValueError, match="rng"):
        render_label_images(small, small.cameras[0], degrade=Degradations(drop_prob=0.5))


def test_label_images_slice(small):
    views = render_all_label_images(small)
    assert [v.shape for v in views[1:3]] == [views[1].shape, views[2].shape]
    assert np.array_equal(views[::3][1], views[3])


# -- degradations on hand-made label images -----------------------------------------------


@pytest.mark.parametrize(
    "kwargs", [dict(drop_prob=1.5), dict(merge_prob=-1.0), dict(boundary_jitter_px=-2), dict(levels=(-1,))]
)
def test_degradations_are_checked(kwargs):
    with pytest.raises(ValueError):
        Degradations(**kwargs)


def test_degraded_level_beyond_the_images():
    with pytest.raises(ValueError, match="level"):
        degrade_label_images(blocks(), Degradations(drop_prob=0.5, levels=(2,)), MAX_IDS, 0)


def test_dropped_views():
    img = blocks()
    assert not degrade_label_images(img, Degradations(drop_view_prob=1.0), MAX_IDS, 0).any()
    kept = [degrade_label_images(img, Degradations(drop_view_prob=0.5), MAX_IDS, seed).any() for seed in range(40)]
    assert 5 < sum(kept) < 35
    for seed in range(10):  # a view is either intact or empty
        out = degrade_label_images(img, Degradations(drop_view_prob=0.5), MAX_IDS, seed)
        assert np.array_equal(out, img) or not out.any()
    only_first = degrade_label_images(img, Degradations(drop_view_prob=1.0, levels=(0,)), MAX_IDS, 0)
    assert not only_first[0].any() and np.array_equal(only_first[1], img[1])


def blocks() -> np.ndarray:
    """(2, 60, 80) label images: four rectangles at level 0, each cut in two parts at level 1."""
    img = np.zeros((2, 60, 80), np.int32)
    for k, (r, c) in enumerate([(5, 5), (5, 45), (35, 5), (35, 45)], start=1):
        img[0, r : r + 20, c : c + 30] = k
        img[1, r : r + 20, c : c + 15] = 2 * k - 1
        img[1, r : r + 20, c + 15 : c + 30] = 2 * k
    return img


MAX_IDS = (4, 8)


def test_boundary_jitter_moves_only_boundaries():
    img = blocks()
    out = degrade_label_images(img, Degradations(boundary_jitter_px=2), MAX_IDS, 0)
    changed = out != img
    assert changed.any()
    for level in range(2):  # every change is within 2 pixels of a boundary of that level
        edges = np.zeros(img.shape[1:], bool)
        edges[:, 1:] |= img[level, :, 1:] != img[level, :, :-1]
        edges[1:] |= img[level, 1:] != img[level, :-1]
        assert not np.any(changed[level] & ~binary_dilation(edges, iterations=3))
    assert set(np.unique(out[0])) == set(np.unique(img[0]))  # ids unchanged


def test_dropped_masks():
    img = blocks()
    assert not degrade_label_images(img, Degradations(drop_prob=1.0), MAX_IDS, 0).any()
    out = degrade_label_images(img, Degradations(drop_prob=0.5), MAX_IDS, 1)
    for level in range(2):
        kept = set(np.unique(out[level])) - {0}
        assert 0 < len(kept) < len(set(np.unique(img[level])) - {0})
        for k in kept:  # kept masks are intact
            assert np.array_equal(out[level] == k, img[level] == k)


def test_id_switch():
    img = blocks()
    out = degrade_label_images(img, Degradations(switch_prob=1.0, levels=(0,)), MAX_IDS, 0)
    assert np.array_equal(out[1], img[1])
    changed = out[0] != img[0]
    pairs = set(zip(img[0][changed].tolist(), out[0][changed].tolist()))
    assert len(pairs) == 2
    (a, b), (c, d) = sorted(pairs)
    assert (a, b) == (d, c)  # a became b and b became a
    assert np.array_equal(out[0] == b, img[0] == a) and np.array_equal(out[0] == a, img[0] == b)


def test_split_object():
    img = blocks()
    out = degrade_label_images(img, Degradations(split_prob=1.0, levels=(0,)), MAX_IDS, 0)
    new = set(np.unique(out[0])) - set(np.unique(img[0]))
    assert len(new) == 1
    split_off = new.pop()
    k = split_off - MAX_IDS[0]
    assert 1 <= k <= 4
    assert np.array_equal((out[0] == k) | (out[0] == split_off), img[0] == k)
    assert 0.3 < np.count_nonzero(out[0] == split_off) / np.count_nonzero(img[0] == k) < 0.7
    assert np.array_equal(out[0][img[0] != k], img[0][img[0] != k])


def test_merged_objects():
    img = blocks()
    out = degrade_label_images(img, Degradations(merge_prob=1.0, levels=(0,)), MAX_IDS, 0)
    gone = set(np.unique(img[0])) - set(np.unique(out[0]))
    assert len(gone) == 1
    b = gone.pop()
    a = int(np.unique(out[0][img[0] == b])[0])
    assert a != 0 and np.array_equal(out[0] == a, (img[0] == a) | (img[0] == b))
    centres = {k: np.argwhere(img[0] == k).mean(axis=0) for k in range(1, 5)}
    distance = {k: np.linalg.norm(centres[k] - centres[a]) for k in centres if k != a}
    assert b == min(distance, key=distance.get)  # the nearest one


def test_degradations_are_seeded():
    img = blocks()
    d = Degradations(boundary_jitter_px=2, drop_prob=0.3, split_prob=0.5, merge_prob=0.5, switch_prob=0.5)
    runs = [degrade_label_images(img, d, MAX_IDS, seed) for seed in (7, 7, 8)]
    assert np.array_equal(runs[0], runs[1]) and not np.array_equal(runs[0], runs[2])
    assert np.array_equal(img, blocks())  # the input is left alone


def test_degraded_render_keeps_the_truth(scene):
    truth = scene.labels.copy()
    cam = scene.cameras[1]
    clean = render_label_images(scene, cam)
    out = render_label_images(scene, cam, degrade=Degradations(drop_prob=1.0, levels=(1,)), rng=0)
    assert not out[1].any() and np.array_equal(out[0], clean[0]) and np.array_equal(out[2], clean[2])
    assert np.array_equal(scene.labels, truth)
