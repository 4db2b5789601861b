"""Label images of synthetic scenes, rendered from the true labels, clean or degraded.

Each pixel gets the label whose Gaussians have the largest weight T*alpha there; `Degradations`
adds the errors a real mask generator makes (jittered boundaries, dropped, split, merged and
switched masks, views without masks).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from extrinsplat.io.cameras import Camera
from extrinsplat.raster import render_labels
from extrinsplat.testing.synthetic.scene import SyntheticScene, _check_counts


@dataclass(frozen=True)
class Degradations:
    """Mask errors to simulate, per view and level; all off by default.

    Applied in this order: jitter, drop, split, merge, switch, then the dropped view.

    Parameters
    ----------
    boundary_jitter_px : int, default 0
        Each label region is dilated (into unlabelled pixels) or eroded by a random 0..this many
        pixels.
    drop_prob : float, default 0.0
        Probability that a label's mask is missing from a view.
    split_prob : float, default 0.0
        Probability per view that one label is cut in two across its principal axis; the far
        half gets id label + the level's largest id in the scene.
    merge_prob : float, default 0.0
        Probability per view that a label takes over the nearest other label (by centroid) in
        that view.
    switch_prob : float, default 0.0
        Probability per view that two labels swap ids.
    drop_view_prob : float, default 0.0
        Probability that a view has no masks at all (every degraded level 0), as when the mask
        generator failed on that image; drawn once per view.
    levels : tuple of int, optional
        The levels to degrade (None: all).

    Raises
    ------
    ValueError
        When a probability is outside [0, 1], or the jitter or a level is not a non-negative
        integer.
    """

    boundary_jitter_px: int = 0
    drop_prob: float = 0.0
    split_prob: float = 0.0
    merge_prob: float = 0.0
    switch_prob: float = 0.0
    drop_view_prob: float = 0.0
    levels: tuple | None = None

    def __post_init__(self):
        _check_counts(boundary_jitter_px=(self.boundary_jitter_px, 0))
        for name in ("drop_prob", "split_prob", "merge_prob", "switch_prob", "drop_view_prob"):
            value = getattr(self, name)
            if not 0 <= value <= 1:
                raise ValueError(f"Degradations.{name} must be a probability in [0, 1], got {value!r}")
        if self.levels is not None:
            object.__setattr__(self, "levels", tuple(self.levels))
            for level in self.levels:
                _check_counts(levels=(level, 0))


def render_label_images(
    scene: SyntheticScene, cam: Camera, coverage: float = 0.5, degrade: Degradations | None = None, rng=None
) -> np.ndarray:
    """Label images of one view, rendered from the true labels.

    Each pixel gets the label whose Gaussians sum the largest forward weight T*alpha there
    (ExtrinSplat, CVPR 2026, Sec. 3.3, Eq. (2)), or 0 when that weight is below `coverage`.

    Parameters
    ----------
    scene : SyntheticScene
        The scene; scene.labels stays the truth.
    cam : Camera
        The view.
    coverage : float, default 0.5
        Smallest weight a pixel's label needs.
    degrade : Degradations, optional
        Mask errors to add, drawn from `rng`.
    rng : numpy.random.Generator or int, optional
        Required with `degrade`: one default seed for every view would degrade all views alike
        (`render_all_label_images` seeds view i with (seed, i)).

    Returns
    -------
    (L, H, W) int32 array
        One label image per level.

    Raises
    ------
    ValueError
        When `degrade` is given without `rng`, or names a level the scene lacks.
    """
    result = render_labels(scene.gaussians, cam, scene.labels)
    labels = np.where(result.weights >= coverage, result.labels, 0).astype(np.int32)
    if degrade is None:
        return labels
    return degrade_label_images(labels, degrade, scene.labels.max(axis=1), rng)


def degrade_label_images(labels: np.ndarray, degrade: Degradations, max_ids, rng) -> np.ndarray:
    """A degraded copy of label images (see `Degradations`).

    Parameters
    ----------
    labels : (L, H, W) int array
        Label images of one view.
    degrade : Degradations
        The errors to add.
    max_ids : (L,) array_like of int
        The largest id of each level in the scene (split-off halves are numbered above it).
    rng : numpy.random.Generator or int
        The errors' random source, one per view.

    Returns
    -------
    (L, H, W) array
        The degraded images, of the dtype of `labels`.

    Raises
    ------
    ValueError
        When `rng` is None or `degrade.levels` names a level beyond those given.
    """
    if rng is None:
        raise ValueError("degrading label images needs rng (a Generator or a seed, one per view)")
    rng = np.random.default_rng(rng)
    levels = range(labels.shape[0]) if degrade.levels is None else degrade.levels
    if any(level >= labels.shape[0] for level in levels):
        raise ValueError(f"Degradations.levels {tuple(levels)} names a level beyond the {labels.shape[0]} given")
    out = labels.copy()
    for level in levels:
        out[level] = _degrade_level(out[level], degrade, rng, int(max_ids[level]))
    if degrade.drop_view_prob > 0 and rng.random() < degrade.drop_view_prob:
        out[list(levels)] = 0
    return out


def _degrade_level(img: np.ndarray, d: Degradations, rng, max_id: int) -> np.ndarray:
    """One degraded label image (H, W); see Degradations."""
    img = _jitter_boundaries(img, d.boundary_jitter_px, rng) if d.boundary_jitter_px > 0 else img.copy()
    present = np.unique(img[img > 0])
    if d.drop_prob > 0 and present.size:
        dropped = present[rng.random(present.size) < d.drop_prob]
        img[np.isin(img, dropped)] = 0
        present = np.setdiff1d(present, dropped)
    if d.split_prob > 0 and present.size and rng.random() < d.split_prob:
        k = rng.choice(present)
        img[_far_half(img == k)] = k + max_id
    if d.merge_prob > 0 and present.size >= 2 and rng.random() < d.merge_prob:
        a = rng.choice(present)
        others = present[present != a]
        centroids = np.array(ndimage.center_of_mass(np.ones_like(img), img, [a, *others]))
        b = others[np.argmin(np.linalg.norm(centroids[1:] - centroids[0], axis=1))]
        img[img == b] = a
        present = present[present != b]
    if d.switch_prob > 0 and present.size >= 2 and rng.random() < d.switch_prob:
        a, b = rng.choice(present, size=2, replace=False)
        img = np.where(img == a, b, np.where(img == b, a, img)).astype(img.dtype)
    return img


def _far_half(mask: np.ndarray) -> np.ndarray:
    """The pixels of `mask` (H, W) bool on the positive side of its principal axis' normal."""
    rows, cols = np.nonzero(mask)
    coords = np.stack([rows, cols], axis=1).astype(float)
    coords -= coords.mean(axis=0)
    _, vectors = np.linalg.eigh(coords.T @ coords + 1e-9 * np.eye(2))
    side = coords @ vectors[:, 1] > 0  # eigh sorts ascending: the last one is the principal axis
    half = np.zeros_like(mask)
    half[rows[side], cols[side]] = True
    return half


def _disk(r: int) -> np.ndarray:
    y, x = np.ogrid[-r : r + 1, -r : r + 1]
    return x * x + y * y <= r * r


def _jitter_boundaries(img: np.ndarray, max_px: int, rng) -> np.ndarray:
    """Each label region of img (H, W) dilated into unlabelled pixels or eroded.

    The radius is random in -max_px..max_px pixels, drawn per label.
    """
    out = img.copy()
    for k, box in enumerate(ndimage.find_objects(img), start=1):
        r = int(rng.integers(-max_px, max_px + 1)) if box is not None else 0
        if r == 0:
            continue
        box = tuple(slice(max(s.start - abs(r), 0), s.stop + abs(r)) for s in box)
        mask, region = img[box] == k, out[box]
        if r > 0:
            region[ndimage.binary_dilation(mask, _disk(r)) & (region == 0)] = k
        else:
            shrunk = ndimage.binary_erosion(mask, _disk(-r), border_value=1)
            region[mask & ~shrunk & (region == k)] = 0
    return out


@dataclass(frozen=True)
class LabelImages(Sequence):
    """Lazy label images of every camera of a scene.

    ``images[i]`` is the (L, H, W) int32 `render_label_images` of camera i, rendered on access,
    with view i's degradations drawn from the seed (seed, i) whatever the access order.

    Parameters
    ----------
    scene : SyntheticScene
        The scene and its cameras.
    coverage : float, default 0.5
        As for `render_label_images`.
    degrade : Degradations, optional
        Mask errors to add.
    seed : int, default 0
        Seed of the degradations.
    """

    scene: SyntheticScene
    coverage: float = 0.5
    degrade: Degradations | None = None
    seed: int = 0

    def __len__(self) -> int:
        return len(self.scene.cameras)

    def __getitem__(self, i: int | slice) -> np.ndarray | list[np.ndarray]:
        if isinstance(i, slice):
            return [self[j] for j in range(len(self))[i]]
        i = range(len(self))[i]
        rng = np.random.default_rng([self.seed, i])
        return render_label_images(self.scene, self.scene.cameras[i], self.coverage, self.degrade, rng)


def render_all_label_images(
    scene: SyntheticScene, coverage: float = 0.5, degrade: Degradations | None = None, seed: int = 0
) -> LabelImages:
    """Label images of all scene.cameras, as a lazy sequence.

    Parameters
    ----------
    scene : SyntheticScene
        The scene and its cameras.
    coverage : float, default 0.5
        As for `render_label_images`.
    degrade : Degradations, optional
        Mask errors to add; view i's are drawn from the seed (seed, i).
    seed : int, default 0
        Seed of the degradations.

    Returns
    -------
    LabelImages
        images[i] -> (L, H, W) int32; ``np.stack(list(images))`` gives a (V, L, H, W) array for
        small scenes.
    """
    return LabelImages(scene, coverage, degrade, seed)
