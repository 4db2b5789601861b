"""Tests of group_objects: exact agreement with the naive per-object reference, the V_o and
neutral-point rules on crafted scenes, the ObjectGroups interface, and clear errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

import extrinsplat.grouping.accumulate as accumulate
import extrinsplat.grouping.decide as decide
import extrinsplat.grouping.group as grouping
from extrinsplat import Camera, Gaussians, group_objects
from extrinsplat.grouping import binary_entropy, neutral_mask
from extrinsplat.raster import prepare_labels
from extrinsplat.testing.naive import group_objects_reference, groups_from_statistics, object_statistics_reference
from extrinsplat.testing.synthetic import Degradations, make_scene, render_all_label_images


@pytest.fixture(scope="module")
def scene():
    """About 1,600 Gaussians, 3 levels, 6 views at 56x42."""
    return make_scene(
        n_objects=4, gaussians_per_object=300, n_views=6, width=56, height=42, seed=3, levels=3, floor_gaussians=400
    )


@pytest.fixture(scope="module")
def degraded_masks(scene):
    """Masks with jittered boundaries, objects dropped from some views, splits and merges."""
    d = Degradations(boundary_jitter_px=1, drop_prob=0.25, split_prob=0.2, merge_prob=0.2)
    return np.stack(list(render_all_label_images(scene, degrade=d, seed=5)))


@pytest.fixture(scope="module")
def degraded_statistics(scene, degraded_masks):
    """W1, W0 and entropy of every object by the naive reference (computed once)."""
    return object_statistics_reference(scene.gaussians, scene.cameras, degraded_masks)


def assert_same_groups(groups, reference):
    assert len(groups) == len(reference)
    for o, (level, label, ids) in enumerate(reference):
        assert (groups.levels[o], groups.labels[o]) == (level, label)
        np.testing.assert_array_equal(groups.gaussians(o), ids, err_msg=groups.object_ids[o])


@pytest.mark.parametrize("neutral", ["both", "off", "entropy", "opacity"])
def test_matches_reference_on_degraded_masks(scene, degraded_masks, degraded_statistics, neutral):
    g, cams = scene.gaussians, scene.cameras
    # Some objects must be missing from some views, or the V_o rule is not exercised.
    views_with = [(degraded_masks[:, lv] == k).any(axis=(1, 2)).sum() for lv in range(3) for k in range(1, 8)]
    assert any(0 < n < len(cams) for n in views_with)
    groups = group_objects(g, cams, degraded_masks, neutral=neutral, tau_h=0.8, tau_alpha=0.15)
    reference = groups_from_statistics(degraded_statistics, g.opacities, neutral=neutral, tau_h=0.8, tau_alpha=0.15)
    assert_same_groups(groups, reference)
    if neutral == "both":
        assert groups.diagnostics["neutral_removed"].sum() > 0  # the neutral rule did something


@pytest.mark.parametrize("neutral", ["both", "entropy"])
def test_diagnostics_match_reference_statistics(scene, degraded_masks, degraded_statistics, neutral):
    """Per object: |F_o|, |F_o & C_o| and the candidates W1 > 0 as the reference counts them, and
    each member's margin (W1 - W0) / (W1 + W0) and entropy (float32) from the reference's W1, W0
    and entropy, in the order of members.indices."""
    g = scene.gaussians
    groups = group_objects(g, scene.cameras, degraded_masks, neutral=neutral, tau_h=0.8, tau_alpha=0.15)
    d = groups.diagnostics
    assert len(groups) == len(degraded_statistics)
    for o, (_level, _label, w1, w0, h) in enumerate(degraded_statistics):
        foreground = w1 > w0
        neutral_points = foreground & neutral_mask(h, g.opacities, 0.8, 0.15, neutral)
        assert d["foreground"][o] == foreground.sum(), groups.object_ids[o]
        assert d["neutral_removed"][o] == neutral_points.sum(), groups.object_ids[o]
        assert d["candidates"][o] == (w1 > 0).sum(), groups.object_ids[o]
        at = slice(groups.members.indptr[o], groups.members.indptr[o + 1])
        ids = groups.members.indices[at]
        margin = (w1[ids] - w0[ids]) / (w1[ids] + w0[ids])  # members have W1 > 0
        np.testing.assert_allclose(d["member_margin"][at], margin, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(d["member_entropy"][at], h[ids], rtol=1e-6, atol=1e-7)
    assert d["member_margin"].dtype == d["member_entropy"].dtype == np.float32
    assert (d["member_margin"] > 0).all() and (d["member_margin"] <= 1).all()


def test_matches_reference_on_a_view_subset_and_clean_masks(scene):
    masks = np.stack(list(render_all_label_images(scene)))
    groups = group_objects(scene.gaussians, scene.cameras, masks, views=2)
    assert_same_groups(groups, group_objects_reference(scene.gaussians, scene.cameras, masks, views=2))
    np.testing.assert_array_equal(groups.diagnostics["views_used"], [0, 2, 4])
    assert set(groups.view_areas.indices.tolist()) <= {0, 2, 4}


@pytest.mark.parametrize("mode", decide.NEUTRAL_MODES)
def test_compiled_decisions_match_binary_entropy_and_neutral_mask(mode):
    """_entropy and _is_neutral (per candidate, inside the compiled passes) against the NumPy
    helpers the reference uses, with ties: no valid view, p = 0 and 1, opacity = tau_alpha."""
    rng = np.random.default_rng(7)
    m = 2000
    n_valid = rng.integers(0, 6, m).astype(np.uint16)
    inside = np.minimum(rng.integers(0, 6, m), n_valid).astype(np.uint16)
    opacity = rng.choice(np.array([0.05, 0.1, 0.1000001, 0.5], np.float32), m)
    code = decide.NEUTRAL_CODES[mode]
    h = np.array([decide._entropy(inside[i], n_valid[i]) for i in range(m)])
    neutral = np.array([decide._is_neutral(h[i], opacity[i], 0.9, np.float32(0.1), code) for i in range(m)])
    expect_h = binary_entropy(np.where(n_valid > 0, inside / np.maximum(n_valid, 1), 0.0))
    np.testing.assert_array_equal(h, expect_h)  # bit for bit: one definition of H
    np.testing.assert_array_equal(neutral, neutral_mask(expect_h, opacity, 0.9, 0.1, mode))


def test_pool_without_address_space_for_its_reservation(scene, degraded_masks, monkeypatch):
    """Where the system refuses the reserved arrays (MemoryError), the pool starts at its own
    size and grows by realloc: the same groups."""
    full = group_objects(scene.gaussians, scene.cameras, degraded_masks)
    monkeypatch.setattr(accumulate, "SLOTS_PER_LEVEL", 1)
    original, refused = accumulate._Accumulator._new_arrays, []

    def new_arrays(self, size):
        if size > 2 * self.end:  # the reservation, not the plain pool
            refused.append(size)
            raise MemoryError
        return original(self, size)

    monkeypatch.setattr(accumulate._Accumulator, "_new_arrays", new_arrays)
    chained = group_objects(scene.gaussians, scene.cameras, degraded_masks)
    assert refused
    assert (chained.members != full.members).nnz == 0
    np.testing.assert_array_equal(chained.diagnostics["member_margin"], full.diagnostics["member_margin"])


@pytest.mark.parametrize("reserve", [1, accumulate.POOL_RESERVE])
def test_moved_blocks_give_the_same_groups(scene, degraded_masks, monkeypatch, reserve):
    """With one slot per level to start with, most Gaussians are moved to larger blocks, some
    several times, and the pool is compacted and grown, within its reserved arrays or (reserve
    1) beyond them: the groups must not change."""
    full = group_objects(scene.gaussians, scene.cameras, degraded_masks)
    monkeypatch.setattr(accumulate, "SLOTS_PER_LEVEL", 1)
    monkeypatch.setattr(accumulate, "POOL_RESERVE", reserve)
    grows, beyond = [], []
    original, original_use = accumulate._Accumulator._make_room, accumulate._Accumulator._use
    monkeypatch.setattr(accumulate._Accumulator, "_make_room", lambda self, *a: (grows.append(a), original(self, *a)))
    monkeypatch.setattr(
        accumulate._Accumulator,
        "_use",
        lambda self, size: (beyond.append(size > self.reserved[0].size), original_use(self, size)),
    )
    chained = group_objects(scene.gaussians, scene.cameras, degraded_masks)
    assert len(grows) >= 1
    assert any(beyond) == (reserve == 1)  # the reserved arrays were enlarged only when too short
    assert (chained.members != full.members).nnz == 0
    for key in ("neutral_removed", "candidates", "member_margin", "member_entropy"):
        np.testing.assert_array_equal(chained.diagnostics[key], full.diagnostics[key])


def test_member_diagnostics_follow_the_members(scene, degraded_masks):
    groups = group_objects(scene.gaussians, scene.cameras, degraded_masks)
    d = groups.diagnostics
    assert d["member_margin"].shape == d["member_entropy"].shape == (groups.members.nnz,)
    assert (d["member_margin"] > 0).all() and (d["member_margin"] <= 1 + 1e-5).all()  # members are in F_o
    faint = scene.gaussians.opacities[groups.members.indices] <= 0.1
    assert (d["member_entropy"][faint] <= 0.9).all()  # a faint member is not neutral
    assert (d["member_entropy"][~faint] > 0.9).any()  # an opaque one may be


def test_parts_and_wholes_share_gaussians(scene):
    masks = np.stack(list(render_all_label_images(scene)))
    groups = group_objects(scene.gaussians, scene.cameras, masks)
    per_gaussian = np.bincount(groups.members.indices, minlength=len(scene.gaussians))
    assert per_gaussian.max() >= 2  # a Gaussian in a part and in its whole
    whole = groups.index_of("L0_1")
    truth = scene.members(0, 1)
    found = groups.gaussians(whole)
    assert len(np.intersect1d(found, truth)) / len(np.union1d(found, truth)) > 0.7


def test_views_and_key_views_follow_mask_areas(scene, degraded_masks):
    groups = group_objects(scene.gaussians, scene.cameras, degraded_masks)
    for o in range(len(groups)):
        level, label = groups.levels[o], groups.labels[o]
        areas = (degraded_masks[:, level] == label).sum(axis=(1, 2))
        views, got = groups.views(o)
        np.testing.assert_array_equal(np.sort(views), np.flatnonzero(areas))
        np.testing.assert_array_equal(got, areas[views])
        assert np.all(np.diff(got) <= 0)
        np.testing.assert_array_equal(groups.key_views(o, 2), views[:2])
    assert groups.view_names == tuple(c.name for c in scene.cameras)
    assert groups.object_ids[0] == f"L{groups.levels[0]}_{groups.labels[0]}"
    with pytest.raises(KeyError, match="L9_9"):
        groups.index_of("L9_9")


def one_gaussian(opacity=0.9, mean=(0.0, 0.0, 0.0), scale=0.05) -> Gaussians:
    return Gaussians(
        means=np.array([mean], np.float32),
        quats=np.array([[1, 0, 0, 0]], np.float32),
        scales=np.full((1, 3), scale, np.float32),
        opacities=np.array([opacity], np.float32),
        sh=np.zeros((1, 1, 3), np.float32),
    )


def two_views(near_distance=1.0, far_distance=3.0):
    """A far view and a near view of the origin (the near one gives it much more weight)."""
    far = Camera.look_at((0, -far_distance, 0), (0, 0, 0), width=32, height=32, fov_x_deg=60, name="far")
    near = Camera.look_at((0, -near_distance, 0), (0, 0, 0), width=32, height=32, fov_x_deg=60, name="near")
    return [far, near]


def test_views_without_the_object_do_not_count_against_it():
    """W0 sums only over V_o: a view where the object's mask is empty adds nothing to it."""
    g, cams = one_gaussian(), two_views()
    in_far = np.zeros((1, 32, 32), np.int32)
    in_far[0, 12:20, 12:20] = 1  # the object's mask covers the Gaussian in the far view only
    masks = [in_far, np.zeros((1, 32, 32), np.int32)]
    groups = group_objects(g, cams, masks)
    assert len(groups) == 1 and groups.gaussians(0).tolist() == [0]
    # Had the near view (mask empty there, much more weight) counted, W0 would exceed W1.
    masks_with_other = [in_far, np.where(np.ones((1, 32, 32)), 2, 0).astype(np.int32)]
    assert group_objects(g, cams, masks_with_other).gaussians(0).tolist() == [0]


def test_mask_that_misses_the_centre_fails_backward_matching():
    g, cams = one_gaussian(), two_views()
    ring = np.zeros((1, 32, 32), np.int32)
    ring[0, :4, :] = 1  # far from the Gaussian
    groups = group_objects(g, cams, [ring, ring])
    assert groups.gaussians(0).size == 0 and groups.diagnostics["candidates"][0] == 0


def test_neutral_point_is_a_transparent_centre_that_flips():
    """Centre inside the mask in one view and outside in the other: entropy 1 bit > 0.9; a faint
    Gaussian is dropped, an opaque one kept, and 'off' keeps both."""
    cams = two_views()
    masks = []
    for _cam in cams:  # mask = left half in one view, the half just left of the centre in the other
        m = np.zeros((1, 32, 32), np.int32)
        m[0, :, :16] = 1
        masks.append(m)
    masks[1][0, :, 15:17] = 1  # the near view: centre (pixel 16) inside
    masks[0][0, :, 15:17] = 0  # the far view: centre outside
    for opacity, kept in ((0.05, False), (0.5, True)):
        g = one_gaussian(opacity=opacity, mean=(0.0, 0.0, 0.0), scale=0.3)
        both = group_objects(g, cams, masks, tau_h=0.9, tau_alpha=0.1)
        off = group_objects(g, cams, masks, neutral="off")
        assert off.gaussians(0).tolist() == [0]  # W1 > W0 without the neutral rule
        assert (both.gaussians(0).tolist() == [0]) == kept
        assert both.diagnostics["neutral_removed"][0] == (0 if kept else 1)


def test_binary_entropy_and_neutral_modes():
    np.testing.assert_allclose(binary_entropy(np.array([0.0, 0.5, 1.0, 0.25])), [0, 1, 0, 0.8112781], rtol=1e-6)
    h, a = np.array([0.95, 0.95, 0.5, 0.5]), np.array([0.05, 0.5, 0.05, 0.5])
    assert neutral_mask(h, a, 0.9, 0.1, "both").tolist() == [True, False, False, False]
    assert neutral_mask(h, a, 0.9, 0.1, "entropy").tolist() == [True, True, False, False]
    assert neutral_mask(h, a, 0.9, 0.1, "opacity").tolist() == [True, False, True, False]
    assert not neutral_mask(h, a, 0.9, 0.1, "off").any()


def test_empty_masks_give_no_objects():
    g, cams = one_gaussian(), two_views()
    groups = group_objects(g, cams, np.zeros((2, 1, 32, 32), np.int32))
    assert len(groups) == 0 and groups.members.shape == (0, 1) and groups.object_ids == ()


def test_callable_masks_and_progress(scene):
    masks = np.stack(list(render_all_label_images(scene)))
    seen = []
    a = group_objects(
        scene.gaussians, scene.cameras, lambda v, cam: masks[v], progress=lambda i, n: seen.append((i, n))
    )
    b = group_objects(scene.gaussians, scene.cameras, list(masks))
    assert (a.members != b.members).nnz == 0
    assert seen[-1] == (len(scene.cameras), len(scene.cameras))


def test_view_diagnostics_survive_the_release_of_the_view_totals(scene):
    """seen and view_totals_bytes are taken before the per-view totals are dropped."""
    import extrinsplat as xs

    masks = np.stack(list(render_all_label_images(scene)))
    groups = group_objects(scene.gaussians, scene.cameras, masks)
    seen, n_bytes = np.zeros(len(scene.gaussians), bool), 0
    for cam, labels in zip(scene.cameras, masks):
        visible = xs.contributions(scene.gaussians, cam, labels).visible
        seen |= visible
        n_bytes += int(visible.sum()) * (4 + 4 + 1)  # id int32, total float32, centre-in bool
    assert np.array_equal(groups.diagnostics["seen"], seen)
    assert groups.diagnostics["view_totals_bytes"] == n_bytes > 0


def test_huge_label_ids_give_the_same_groups(scene):
    """Ids near 2^31 at every level (columns beyond int32 in all): the same groups, fast, with
    the ids as given (they are numbered small per view inside)."""
    masks = np.stack(list(render_all_label_images(scene)))
    small = group_objects(scene.gaussians, scene.cameras, masks)
    huge = group_objects(scene.gaussians, scene.cameras, np.where(masks > 0, masks + 2_000_000_000, 0))
    assert (huge.members != small.members).nnz == 0
    np.testing.assert_array_equal(huge.levels, small.levels)
    np.testing.assert_array_equal(huge.labels, small.labels + 2_000_000_000)
    assert (huge.view_areas != small.view_areas).nnz == 0
    for key in ("neutral_removed", "candidates", "member_margin", "member_entropy"):
        np.testing.assert_array_equal(huge.diagnostics[key], small.diagnostics[key])


def test_mask_areas_of_large_ids():
    labels = np.zeros((2, 6, 7), np.int32)
    labels[0, :2], labels[1, 3:], labels[1, 0, 0] = 7, 2_000_000_000, 3
    keys, areas = grouping.mask_areas(labels)
    np.testing.assert_array_equal(keys, [7, (1 << 32) | 3, (1 << 32) | 2_000_000_000])
    np.testing.assert_array_equal(areas, [14, 1, 21])


def test_mask_areas_compiled_count_matches_bincount():
    rng = np.random.default_rng(3)
    labels = rng.integers(0, 9, (3, 37, 23)).astype(np.int32)
    labels[1] = 0  # a level without objects
    labels[2, :, :5] = 40
    cam = Camera.look_at((0, 0, -3), (0, 0, 0), up=(0, -1, 0), width=23, height=37, fov_x_deg=50.0)
    prepared, level_offsets, originals = prepare_labels(labels, cam)
    assert originals is None
    keys, areas = grouping.mask_areas(prepared, level_offsets)
    expected_keys, expected_areas = grouping.mask_areas(prepared)
    np.testing.assert_array_equal(keys, expected_keys)
    np.testing.assert_array_equal(areas, expected_areas)
    assert areas.sum() == (labels > 0).sum()


def test_clear_errors(scene):
    g, cams = scene.gaussians, scene.cameras
    good = np.zeros((len(cams), 2, cams[0].height, cams[0].width), np.int32)
    with pytest.raises(ValueError, match="masks has 2 views but there are 6 cameras"):
        group_objects(g, cams, good[:2])
    bad = list(good)
    bad[3] = np.zeros((2, 10, 10), np.int32)
    with pytest.raises(ValueError, match=rf"view 3 \({cams[3].name!r}\) must have shape"):
        group_objects(g, cams, bad)
    bad[3] = np.zeros((3, cams[0].height, cams[0].width), np.int32)
    with pytest.raises(ValueError, match="3 levels, the first view had 2"):
        group_objects(g, cams, bad)
    bad[3] = np.zeros((2, cams[0].height, cams[0].width), np.float32)
    with pytest.raises(ValueError, match="integer label images"):
        group_objects(g, cams, bad)
    with pytest.raises(ValueError, match="neutral must be one of"):
        group_objects(g, cams, good, neutral="entropy+opacity")
    with pytest.raises(ValueError, match="indices must be in 0..5"):
        group_objects(g, cams, good, views=[0, 6])
    with pytest.raises(ValueError, match="appears twice"):
        group_objects(g, cams, good, views=[1, 1])
    with pytest.raises(ValueError, match="stride must be >= 1"):
        group_objects(g, cams, good, views=0)
    for bad_tau in (dict(tau_h=-1.0), dict(tau_h=float("nan")), dict(tau_alpha=5.0), dict(tau_alpha=-0.5)):
        with pytest.raises(ValueError, match=rf"{next(iter(bad_tau))} must be in \[0, 1\]"):
            group_objects(g, cams, good, **bad_tau)


def test_a_scene_without_gaussians_has_empty_groups(scene, degraded_masks):
    empty = scene.gaussians.subset(np.zeros(0, np.int64))
    groups = group_objects(empty, scene.cameras, degraded_masks)
    assert groups.members.shape == (len(groups), 0) and len(groups) > 0 and not groups.sizes().any()


def test_save_and_load_round_trip(scene, degraded_masks, tmp_path):
    from extrinsplat.grouping import GroupsFormatError, load_groups

    groups = group_objects(scene.gaussians, scene.cameras, degraded_masks)
    path = groups.save(tmp_path / "groups.npz")
    back = load_groups(path)
    assert (back.members != groups.members).nnz == 0 and (back.view_areas != groups.view_areas).nnz == 0
    assert back.object_ids == groups.object_ids and back.view_names == groups.view_names
    np.testing.assert_array_equal(back.diagnostics["member_margin"], groups.diagnostics["member_margin"])
    assert back.diagnostics["neutral"] == "both" and back.diagnostics["tau_h"] == 0.9
    with pytest.raises(FileExistsError):
        groups.save(path)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(GroupsFormatError, match="bad.npz: not a readable groups file"):
        load_groups(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(2))
    with pytest.raises(GroupsFormatError, match="not an extrinsplat groups file"):
        load_groups(tmp_path / "other.npz")
    with np.load(path) as z:
        good = {k: z[k] for k in z.files}
    np.savez(tmp_path / "future.npz", format=good["format"], version=np.array(99))
    with pytest.raises(GroupsFormatError, match="version 99 is newer"):
        load_groups(tmp_path / "future.npz")
    damaged = {
        "no_version": ({k: v for k, v in good.items() if k != "version"}, "no version number"),
        "text_version": ({**good, "version": np.array("x")}, "no version number"),
        "pair_version": ({**good, "version": np.array([1, 2])}, "no version number"),
        "no_labels": ({k: v for k, v in good.items() if k != "labels"}, "no labels"),
        "short_labels": ({**good, "labels": good["labels"][:2]}, "levels,.*labels"),
        "short_margins": (
            {**good, "diag_member_margin": good["diag_member_margin"][:3]},
            "diagnostic 'member_margin' has shape",
        ),
        "ids_past_n": ({**good, "n_gaussians": np.array(3)}, "damaged groups file"),
        "negative_version": ({**good, "version": np.array(-3)}, "version -3"),
        "wrapping_level": ({**good, "levels": good["levels"].astype(np.int64) + 2**32}, "levels must be 0..255"),
        "label_zero": ({**good, "labels": good["labels"] * 0}, "labels 1..2"),
        "same_object_twice": (
            {**good, "labels": np.ones_like(good["labels"]), "levels": np.zeros_like(good["levels"])},
            "appears twice",
        ),
        "nan_area": (
            {**good, "areas_data": np.where(np.arange(good["areas_data"].size) == 0, np.nan, good["areas_data"])},
            "mask areas",
        ),
        "falling_indptr": (
            {**good, "members_indptr": good["members_indptr"][::-1].copy()},
            "members_indptr does not start at 0",
        ),
        "unsorted_ids": (
            {**good, "members_indices": _reverse_rows(good["members_indptr"], good["members_indices"])},
            "not sorted and distinct",
        ),
    }
    for name, (arrays, message) in damaged.items():
        np.savez(tmp_path / f"{name}.npz", **arrays)
        with pytest.raises(GroupsFormatError, match=f"{name}.npz: .*{message}"):
            load_groups(tmp_path / f"{name}.npz")


def _reverse_rows(indptr, indices):
    """indices with each CSR row's ids in reverse order."""
    out = indices.copy()
    for a, b in zip(indptr[:-1], indptr[1:]):
        out[a:b] = indices[a:b][::-1]
    return out


def test_diagnostics_that_would_need_a_pickle_are_refused(scene, degraded_masks, tmp_path):
    groups = group_objects(scene.gaussians, scene.cameras, degraded_masks)
    odd = dataclasses.replace(groups, diagnostics={**groups.diagnostics, "note": {"a": 1}})
    with pytest.raises(ValueError, match="diagnostic 'note' is not numbers or strings"):
        odd.save(tmp_path / "odd.npz")
    assert not (tmp_path / "odd.npz").exists()


def test_objects_by_row_or_id(scene, degraded_masks):
    groups = group_objects(scene.gaussians, scene.cameras, degraded_masks)
    last = len(groups) - 1
    np.testing.assert_array_equal(groups.gaussians(-1), groups.gaussians(last))
    np.testing.assert_array_equal(groups.gaussians(groups.object_ids[2]), groups.gaussians(2))
    np.testing.assert_array_equal(groups.key_views(-1, 2), groups.key_views(last, 2))
    with pytest.raises(IndexError, match=f"object row {len(groups)} out of range"):
        groups.gaussians(len(groups))
    with pytest.raises(KeyError, match="no object 'L9_9'"):
        groups.views("L9_9")
    with pytest.raises(TypeError, match="row number or an id"):
        groups.gaussians(1.0)
    for n in (0, -1, 2.5):
        with pytest.raises(ValueError, match="n must be a whole number"):
            groups.key_views(0, n)
    assert groups != dataclasses.replace(groups) and groups == groups and len({groups}) == 1  # by identity


def test_members_of_any_sparse_layout_are_made_canonical(scene, degraded_masks):
    groups = group_objects(scene.gaussians, scene.cameras, degraded_masks)
    m = groups.members
    row0 = m.indices[m.indptr[0] : m.indptr[1]]
    absent = np.setdiff1d(np.arange(m.shape[1]), row0)[0]
    first = np.r_[row0[::-1], row0[:1], [absent]]  # row 0 unsorted, one id twice, a stored False
    messy = sp.csr_matrix(
        (
            np.r_[np.ones(first.size - 1, bool), [False], m.data[m.indptr[1] :]],
            np.r_[first, m.indices[m.indptr[1] :]],
            np.r_[0, m.indptr[1:] + 2],
        ),
        shape=m.shape,
    )
    assert not messy.has_canonical_format
    for given in (m.tocsc(), messy):
        again = dataclasses.replace(groups, members=given)
        assert (again.members != m).nnz == 0 and again.members.has_canonical_format
        np.testing.assert_array_equal(again.sizes(), groups.sizes())
    with pytest.raises(ValueError, match="member rows but levels"):
        dataclasses.replace(groups, levels=groups.levels[:-1])


@pytest.mark.parametrize(
    "views, error, message",
    [
        (2.0, TypeError, "views must be None, a whole-number stride"),
        ("2", TypeError, "views must be None"),
        (True, TypeError, "views must be None"),
        ([0, 1.7], TypeError, "whole-number view indices"),
        ([], ValueError, "views is empty"),
    ],
)
def test_views_must_be_a_stride_or_indices(scene, views, error, message):
    masks = np.zeros((len(scene.cameras), 2, scene.cameras[0].height, scene.cameras[0].width), np.int32)
    with pytest.raises(error, match=message):
        group_objects(scene.gaussians, scene.cameras, masks, views=views)


def test_masks_given_as_a_path_or_a_mapping(scene, tmp_path):
    cams = scene.cameras
    with pytest.raises(TypeError, match="masks is a path"):
        group_objects(scene.gaussians, cams, str(tmp_path))
    masks = {f"view{v}": np.zeros((2, cams[0].height, cams[0].width), np.int32) for v in range(len(cams))}
    with pytest.raises(ValueError, match="mapping must have the view indices"):
        group_objects(scene.gaussians, cams, masks)


@pytest.mark.parametrize(
    "n, widest_gap, leading", [(1, 0, 0), (7, 2, 0), (300, 0, 0), (5000, 3, 0), (5000, 3, 40000), (20000, 40, 0)]
)
def test_parallel_compaction_matches_the_serial_one(n, widest_gap, leading):
    """The pool's compaction in parallel waves gives the serial compaction's pool, byte for
    byte: no gaps (nothing moves), narrow and wide ones, a wide hole first (every block moves
    far), empty blocks, blocks in shuffled order."""
    rng = np.random.default_rng(n + leading)
    capacity = rng.integers(0, 9, n).astype(np.int32)
    n_used = (capacity * rng.random(n)).astype(np.int32)
    order = rng.permutation(n).astype(np.int64)  # the blocks' order in the pool
    extent = capacity[order] + rng.integers(0, widest_gap + 1, n)  # each block's room, gap included
    block_start = np.empty(n, np.int64)
    block_start[order] = leading + np.concatenate([[0], np.cumsum(extent)[:-1]])
    size = int(leading + extent.sum() + 1)
    pools = [(rng.integers(0, 99, size).astype(np.int32), rng.random(size), rng.integers(0, 9, size).astype(np.uint16))]
    pools.append(tuple(a.copy() for a in pools[0]))
    starts = [block_start.copy(), block_start.copy()]
    end_serial = accumulate._compact_in_place_serial(order, *pools[0], starts[0], capacity, n_used)
    end_parallel = accumulate._compact_in_place(order, *pools[1], starts[1], capacity, n_used, 64)
    assert end_serial == end_parallel == capacity.sum()
    np.testing.assert_array_equal(starts[1], starts[0])
    for serial, parallel in zip(*pools):
        np.testing.assert_array_equal(parallel, serial)


def _one_gaussian(opacity, scale=0.15):
    return Gaussians(
        means=np.zeros((1, 3), np.float32),
        quats=np.float32([[1, 0, 0, 0]]),
        scales=np.full((1, 3), scale, np.float32),
        opacities=np.float32([opacity]),
        sh=np.zeros((1, 1, 3), np.float32),
    )


def test_thresholds_equal_to_realised_values_decide_as_the_reference():
    """tau_h equal to a realised entropy (p = 19/81, where NumPy's log2 and libm's differ in the
    last bit) and tau_alpha a NumPy float64 equal to a float32 opacity: the same decisions."""
    from extrinsplat.testing.synthetic import orbit_cameras

    n_views, n_inside, w = 81, 19, 32
    cams = orbit_cameras((0, 0, 0), 2.0, 0.5, n_views, width=w, height=w)
    masks = np.ones((n_views, 1, w, w), np.int32)
    masks[n_inside:, 0, 14:18, 14:18] = 0  # a hole under the centre in 62 views
    g = _one_gaussian(0.05)
    tau_h = float(binary_entropy(np.array([n_inside / n_views]))[0])
    for mode in ("entropy", "both"):
        ref = group_objects_reference(g, cams, masks, tau_h=tau_h, tau_alpha=0.1, neutral=mode)[0][2]
        assert (
            ref.tolist()
            == group_objects(g, cams, masks, tau_h=tau_h, tau_alpha=0.1, neutral=mode).gaussians(0).tolist()
        )
    g = _one_gaussian(0.1, scale=0.05)
    for tau_alpha in (np.linspace(0, 0.2, 3)[1], 0.1, np.float32(0.1)):  # np.float64(0.1), a float, a float32
        ref = group_objects_reference(g, cams[:1], masks[:1], tau_alpha=tau_alpha, neutral="opacity")[0][2]
        fast = group_objects(g, cams[:1], masks[:1], tau_alpha=tau_alpha, neutral="opacity").gaussians(0)
        assert ref.tolist() == fast.tolist() == []  # opacity float32(0.1) <= 0.1 in float32: neutral
