"""Synthetic scenes: objects placed on a floor, Gaussians sampled on their surfaces, true labels.

Gaussians are sampled on the part surfaces, flat along the surface, with log-normal sizes, mostly
opaque (0.6-0.99), with per-part colours in the SH DC term. A fraction of faint Gaussians
(opacity <= 0.1) float just off the surfaces, where they make the silhouettes, and between
touching parts: the "boundary" (neutral) points the grouping must handle.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from math import pi

import numpy as np
from scipy.spatial import cKDTree

from extrinsplat._checks import is_whole
from extrinsplat.io.gaussians import SH_C0, Gaussians
from extrinsplat.testing.synthetic.cameras import band_cameras, framing_cameras
from extrinsplat.testing.synthetic.objects import KINDS, _build_objects
from extrinsplat.testing.synthetic.shapes import Disk, Rect, _at, _footprint_radius, _Part, _Pose, _rot

SPLAT_PER_SPACING = 0.8  # median tangential sigma / mean distance between neighbouring centres
GAP = 0.25  # free space between object footprints, as a fraction of the smaller footprint radius


# -- placement ----------------------------------------------------------------------------


def _place(radii: np.ndarray, rng, aspect: float = 1.0, tries: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Non-overlapping disc centres (n, 2) for discs of `radii` (n,) in a rectangle about the origin.

    Discs are placed largest first, by random tries; the rectangle grows by 10 % until all fit.
    Returns (centres, half sizes (2,) of the rectangle used).
    """
    gap = GAP * radii
    side = np.sqrt(np.sum(pi * (radii + gap) ** 2) / 0.45)  # start at 45 % packing
    while True:
        half = 0.5 * side * np.array([np.sqrt(aspect), 1 / np.sqrt(aspect)])
        centres = np.full((len(radii), 2), np.inf)
        for i in np.argsort(-radii):
            room = np.maximum(half - radii[i], 0.0)
            cand = rng.uniform(-room, room, (tries, 2))
            dist = np.linalg.norm(cand[:, None] - centres[None], axis=2)
            ok = np.all(dist >= radii[i] + radii + np.minimum(gap[i], gap), axis=1)
            if not ok.any():
                break
            centres[i] = cand[np.argmax(ok)]
        else:
            return centres, half
        side *= 1.1


def _arrange(objects: list[list[_Part]], rng, aspect: float = 1.0) -> tuple[list[list[_Part]], np.ndarray]:
    """The objects turned by a random yaw and set apart on the floor.

    Returns (objects in world coordinates, half sizes (2,) of the rectangle they occupy).
    """
    radii = np.array([_footprint_radius(parts) for parts in objects])
    centres, half = _place(radii, rng, aspect)
    placed = []
    for parts, (x, y) in zip(objects, centres):
        pose = _Pose(_rot("z", rng.uniform(0, 360)), np.array([x, y, 0.0]))
        placed.append([p.placed(pose) for p in parts])
    return placed, half


# -- sampling Gaussians -------------------------------------------------------------------


@dataclass
class _Samples:
    """Per-Gaussian geometry before it becomes Gaussians (all arrays have n rows)."""

    points: np.ndarray  # (n, 3) world
    normals: np.ndarray  # (n, 3) unit outward surface normals
    spacing: np.ndarray  # (n,) mean distance between neighbouring centres on that surface, m
    color: np.ndarray  # (n, 3) RGB in [0, 1]
    object_id: np.ndarray  # (n,) 0 = background
    part_id: np.ndarray  # (n,) 0 = background
    facet: np.ndarray  # (n,) facet index of the part's shape
    boundary: np.ndarray  # (n,) bool

    def __len__(self):
        return len(self.points)

    def take(self, index) -> _Samples:
        """The samples at `index` (an index array or slice)."""
        return _Samples(*(getattr(self, f.name)[index] for f in fields(self)))

    @staticmethod
    def concat(items: list[_Samples]) -> _Samples:
        """All samples of `items`, one after the other."""
        return _Samples(*(np.concatenate([getattr(s, f.name) for s in items]) for f in fields(_Samples)))


def _sample_part(part: _Part, n: int, object_id: int, part_id: int, rng) -> _Samples:
    """Sample n Gaussian centres uniformly on one part's surface, in world coordinates."""
    points, normals, facet = part.shape.sample(n, rng)
    points, normals = part.pose.points(points), part.pose.vectors(normals)
    color = np.tile(part.color, (n, 1))
    if part.tile > 0:
        odd = (np.floor(points[:, 0] / part.tile) + np.floor(points[:, 1] / part.tile)) % 2 == 1
        color[odd] *= 0.8
    spacing = np.full(n, np.sqrt(part.area() / max(n, 1)))
    ids = np.full(n, object_id), np.full(n, part_id)
    return _Samples(points, normals, spacing, color, *ids, facet, np.zeros(n, dtype=bool))


def _boundary_samples(core: _Samples, n: int, rng) -> _Samples:
    """Sample n faint Gaussians around one object, copied from its surface samples (labels included).

    Up to half lie midway between neighbouring samples of two different parts, the rest are
    pushed off the surface along the normal by 0.5-2.5 spacings, where they make the silhouette
    fuzzy.
    """
    if n == 0:
        return core.take(slice(0, 0))
    k = min(8, len(core))
    cand = rng.integers(0, len(core), size=4 * n)
    _, nn = cKDTree(core.points).query(core.points[cand], k=k)
    nn = nn.reshape(len(cand), k)
    other = core.part_id[nn] != core.part_id[cand][:, None]
    seam = np.flatnonzero(other.any(axis=1))[: n // 2]
    partner = nn[seam, np.argmax(other[seam], axis=1)]
    halo = rng.integers(0, len(core), size=n - len(seam))
    lift = core.spacing[halo] * rng.uniform(0.5, 2.5, len(halo))
    source = np.concatenate([cand[seam], halo])
    out = core.take(source)
    out.points = np.concatenate(
        [(core.points[cand[seam]] + core.points[partner]) / 2, core.points[halo] + core.normals[halo] * lift[:, None]]
    )
    out.points += rng.normal(scale=0.3, size=(n, 3)) * out.spacing[:, None]
    out.boundary = np.ones(n, dtype=bool)
    return out


def _allocate(total: int, weights, minimum: int = 1) -> np.ndarray:
    """Integer counts (k,) >= minimum summing to `total`, proportional to `weights` (k,)."""
    weights = np.asarray(weights, dtype=float)
    spare = total - minimum * len(weights)
    if spare < 0:
        raise ValueError(f"{total} Gaussians cannot give {len(weights)} surfaces {minimum} each")
    share = spare * weights / weights.sum()
    counts = np.floor(share).astype(np.int64)
    counts[np.argsort(counts - share)[: spare - counts.sum()]] += 1  # largest remainders
    return counts + minimum


def _sample_object(parts: list[_Part], n: int, object_id: int, first_part_id: int, boundary_fraction: float, rng):
    """Sample n Gaussians of one object: its surfaces by area, plus the boundary share.

    Part ids count from first_part_id.
    """
    n_boundary = int(round(boundary_fraction * n))
    try:
        counts = _allocate(n - n_boundary, [p.area() for p in parts], minimum=min(8, max(1, n // (4 * len(parts)))))
    except ValueError:
        raise ValueError(f"{n} Gaussians are too few for an object of {len(parts)} parts") from None
    core = _Samples.concat(
        [_sample_part(p, c, object_id, first_part_id + i, rng) for i, (p, c) in enumerate(zip(parts, counts))]
    )
    return _Samples.concat([core, _boundary_samples(core, n_boundary, rng)])


# -- from samples to Gaussians ------------------------------------------------------------


def _surface_quats(normals: np.ndarray, rng) -> np.ndarray:
    """(n, 4) w,x,y,z quaternions whose local z axis is the normal, turned randomly about it."""
    w, x, y = 1 + normals[:, 2], -normals[:, 1], normals[:, 0]  # shortest arc from +z to the normal
    align = np.stack([w, x, y], axis=1)
    norm = np.linalg.norm(align, axis=1, keepdims=True)
    flipped = norm[:, 0] < 1e-8  # normal = -z: half a turn about x
    align = np.where(flipped[:, None], [0.0, 1.0, 0.0], align / np.where(flipped[:, None], 1.0, norm))
    half = rng.uniform(0, pi, len(normals))
    c, s = np.cos(half), np.sin(half)
    w, x, y = align.T
    return np.stack([w * c, x * c + y * s, y * c - x * s, w * s], axis=1)  # align * (twist about z)


def _gaussians(s: _Samples, sh_degree: int, rng) -> Gaussians:
    """Gaussians at the samples.

    Surface ones are flat (sigma along the normal ~10 % of the others) and opaque (0.6-0.99),
    boundary ones rounder, larger, randomly turned and faint (0.01-0.095); tangential sigmas are
    log-normal around SPLAT_PER_SPACING spacings.
    """
    n, core = len(s), ~s.boundary
    base = s.spacing * SPLAT_PER_SPACING * np.exp(rng.normal(0, 0.35, n)) * np.where(core, 1.0, 1.5)
    second = np.exp(-np.abs(rng.normal(0, 0.35, n)))
    third = np.where(core, 0.1 * np.exp(rng.normal(0, 0.3, n)), 0.6)
    scales = base[:, None] * np.stack([np.ones(n), second, third], axis=1)
    random_quats = _normalize4(rng.normal(size=(n, 4)))
    quats = np.where(core[:, None], _surface_quats(s.normals, rng), random_quats)
    opacities = np.where(core, np.minimum(0.6 + 0.4 * rng.beta(2.0, 1.0, n), 0.99), rng.uniform(0.01, 0.095, n))
    color = np.clip(s.color + rng.normal(0, 0.03, (n, 3)), 0.0, 1.0)
    sh = np.zeros((n, (sh_degree + 1) ** 2, 3))
    sh[:, 0] = (color - 0.5) / SH_C0
    sh[:, 1:] = rng.normal(0, 0.05, sh[:, 1:].shape)  # a little view-dependent sheen
    return Gaussians(s.points, quats, scales, opacities, sh)


def _normalize4(q):
    """Rows of q (n, 4) scaled to unit length."""
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _level_tables(objects: list[list[_Part]], names: list[str], s: _Samples, levels: int):
    """Labels (levels, n) int32, names per level and parent maps per level (level l id -> level l-1 id)."""
    parts = [p for obj in objects for p in obj]
    labels = [s.object_id, s.part_id]
    level_names = [dict(enumerate(names, start=1)), {i: p.name for i, p in enumerate(parts, start=1)}]
    owner = np.repeat(np.arange(1, len(objects) + 1), [len(o) for o in objects])
    parents = [{}, {i: int(o) for i, o in enumerate(owner, start=1)}]
    if levels == 3:
        sub_id, sub_names, sub_parents = _sub_parts(parts, s)
        labels.append(sub_id)
        level_names.append(sub_names)
        parents.append(sub_parents)
    return np.stack(labels[:levels]).astype(np.int32), level_names[:levels], parents[:levels]


def _sub_parts(parts: list[_Part], s: _Samples):
    """Sub-part ids (n,), names and parent parts.

    One sub-part per (part, facet) pair that has Gaussians, named "<part> <facet>"
    ("table top side") unless the shape has a single facet.
    """
    key = s.part_id * 3 + s.facet  # shapes have at most 3 facets
    on_part = s.part_id > 0
    keys = np.unique(key[on_part])
    sub_id = np.zeros(len(s), dtype=np.int64)
    sub_id[on_part] = np.searchsorted(keys, key[on_part]) + 1
    names, parents = {}, {}
    for i, k in enumerate(keys.tolist(), start=1):
        part, facets = parts[k // 3 - 1], parts[k // 3 - 1].shape.facets
        names[i] = part.name if len(facets) == 1 else f"{part.name} {facets[k % 3]}"
        parents[i] = k // 3
    return sub_id, names, parents


# -- scenes -------------------------------------------------------------------------------


@dataclass(eq=False)
class SyntheticScene:
    """A procedural scene with known labels.

    Attributes
    ----------
    gaussians : Gaussians
        The scene, N Gaussians.
    labels : (L, N) int32
        Level 0 objects 1..n_objects, level 1 parts (ids unique over the scene), level 2
        sub-parts when present; 0 = floor, walls.
    names : list of dict of int to str
        Per level {id: name}; names repeat across instances ("mug" twice, "table leg" x4).
    parents : list of dict of int to int
        Per level: parents[l][id] = the level l-1 id containing it (parents[0] is empty).
    cameras : list of Camera
        Cameras looking at the scene.
    boundary : (N,) bool
        The faint boundary Gaussians (opacity <= 0.1).
    extent : float
        Metres: the largest side of the axis-aligned box around the Gaussian centres
        (`make_scene`), or of the room (`make_room`).
    center : (3,) float
        The point the cameras look at, metres.
    """

    gaussians: Gaussians
    labels: np.ndarray
    names: list
    parents: list
    cameras: list
    boundary: np.ndarray
    extent: float
    center: np.ndarray

    @property
    def n_levels(self) -> int:
        """L, the number of label levels."""
        return self.labels.shape[0]

    @property
    def object_names(self) -> dict[int, str]:
        """{object id: kind} (level 0)."""
        return self.names[0]

    @property
    def part_names(self) -> dict[int, str]:
        """{part id: name} (level 1)."""
        return self.names[1]

    @property
    def part_to_object(self) -> dict[int, int]:
        """{part id: the object id containing it}."""
        return self.parents[1]

    def members(self, level: int, label: int) -> np.ndarray:
        """The Gaussians of one label.

        Parameters
        ----------
        level : int
            The label level.
        label : int
            The id at that level.

        Returns
        -------
        (K,) int64 array
            Sorted indices of the Gaussians with `label` at `level`.
        """
        return np.flatnonzero(self.labels[level] == label)


def _finish(objects, names, samples: _Samples, levels: int, sh_degree: int, rng):
    """Shuffle the samples (a trained splat has no order) and make Gaussians, labels, names, parents."""
    samples = samples.take(rng.permutation(len(samples)))
    labels, level_names, parents = _level_tables(objects, names, samples, levels)
    return _gaussians(samples, sh_degree, rng), labels, level_names, parents, samples.boundary


def _check_counts(**counts) -> None:
    """Each keyword is (value, smallest allowed): an integer of at least that, or ValueError."""
    for name, (value, smallest) in counts.items():
        if not is_whole(value, smallest):
            raise ValueError(f"{name} must be an integer >= {smallest}, got {value!r}")


def _check_common(width, height, levels, sh_degree, boundary_fraction, fov_x_deg) -> None:
    """The checks make_scene and make_room share, made before any sampling."""
    _check_counts(width=(width, 1), height=(height, 1))
    if levels not in (1, 2, 3):
        raise ValueError(f"levels must be 1, 2 or 3, got {levels!r}")
    if sh_degree not in (0, 1, 2, 3):
        raise ValueError(f"sh_degree must be 0..3, got {sh_degree!r}")
    if not 0 <= boundary_fraction < 1:
        raise ValueError(f"boundary_fraction must lie in [0, 1), got {boundary_fraction!r}")
    if not 0 < fov_x_deg < 180:
        raise ValueError(f"fov_x_deg must lie in (0, 180) degrees, got {fov_x_deg!r}")


def _bounding_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre of the axis-aligned box (3,), radius of the sphere around it) holding points (n, 3)."""
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    return centre, float(np.linalg.norm(points - centre, axis=1).max())


def make_scene(
    n_objects: int = 6,
    gaussians_per_object: int = 2000,
    n_views: int = 24,
    width: int = 256,
    height: int = 192,
    seed: int = 0,
    *,
    floor: bool = True,
    floor_gaussians: int | None = None,
    boundary_fraction: float = 0.05,
    sh_degree: int = 0,
    levels: int = 2,
    kinds: Sequence[str] | None = None,
    object_size: float | None = 0.6,
    fov_x_deg: float = 60.0,
) -> SyntheticScene:
    """A floor with `n_objects` objects standing apart on it, seen by `n_views` orbit cameras.

    The cameras stand on three rings (15, 35, 55 degrees above the horizon) far enough that the
    bounding sphere of the objects fits in every view (the floor may reach out of it). Same
    seed, same scene.

    Parameters
    ----------
    n_objects : int, default 6
        Number of objects.
    gaussians_per_object : int, default 2000
        Gaussians per object, boundary ones included.
    n_views : int, default 24
        Number of cameras.
    width, height : int, default 256, 192
        Image size, pixels.
    seed : int, default 0
        Seed of every random draw.
    floor : bool, default True
        Add a floor disk (label 0) under the objects.
    floor_gaussians : int, optional
        Gaussians on the floor; default a quarter of the objects' total.
    boundary_fraction : float, default 0.05
        Share of each object's Gaussians that are faint boundary Gaussians, in [0, 1).
    sh_degree : int, default 0
        Spherical-harmonics degree 0..3 of the colours.
    levels : int, default 2
        1 (objects), 2 (+ parts) or 3 (+ sub-parts).
    kinds : sequence of str, optional
        Object kinds (see KINDS), cycled to n_objects; default KINDS in order (mug, table,
        chair, lamp, teddy bear, car, ...), repeating past 11.
    object_size : float or None, default 0.6
        Each object is scaled so its largest side is this many metres (+-15 %), so that mugs and
        sofas are equally visible; None keeps real-world sizes.
    fov_x_deg : float, default 60.0
        Horizontal field of view of the cameras, degrees.

    Returns
    -------
    SyntheticScene
        The scene, its true labels and cameras.

    Raises
    ------
    ValueError
        When a count, size, level, degree, fraction or kind is invalid, or an object gets too
        few Gaussians for its parts.
    """
    _check_counts(n_objects=(n_objects, 1), gaussians_per_object=(gaussians_per_object, 1), n_views=(n_views, 0))
    if floor_gaussians is not None:
        _check_counts(floor_gaussians=(floor_gaussians, 0))
    _check_common(width, height, levels, sh_degree, boundary_fraction, fov_x_deg)
    if object_size is not None and not (np.isfinite(object_size) and object_size > 0):
        raise ValueError(f"object_size must be a positive number of metres or None, got {object_size!r}")
    kinds = None if kinds is None else list(kinds)
    if kinds is not None and len(kinds) == 0:
        raise ValueError("kinds is empty: give at least one object kind (see KINDS) or None")
    rng = np.random.default_rng(seed)
    pool = list(KINDS if kinds is None else kinds)
    kinds = [pool[i % len(pool)] for i in range(n_objects)]
    objects, half = _arrange(_build_objects(kinds, rng, object_size), rng)
    first_ids = np.cumsum([1] + [len(o) for o in objects])
    samples = [
        _sample_object(parts, gaussians_per_object, i + 1, int(first_ids[i]), boundary_fraction, rng)
        for i, parts in enumerate(objects)
    ]
    if floor:
        n_floor = n_objects * gaussians_per_object // 4 if floor_gaussians is None else floor_gaussians
        disk = Disk(1.1 * float(np.linalg.norm(half)))
        ground = _Part("floor", disk, np.array([0.75, 0.72, 0.66]), tile=0.1 * float(half.max()))
        samples.append(_sample_part(ground, n_floor, 0, 0, rng))
    g, labels, names, parents, boundary = _finish(objects, kinds, _Samples.concat(samples), levels, sh_degree, rng)
    centre, radius = _bounding_sphere(g.means[labels[0] > 0])
    cameras = framing_cameras(centre, radius, n_views, width, height, fov_x_deg)
    extent = float(np.ptp(g.means, axis=0).max())
    return SyntheticScene(g, labels, names, parents, cameras, boundary, extent, centre)


def _walls(hx: float, hy: float, wall_height: float, color) -> list[_Part]:
    """Four walls facing inwards around the rectangle [-hx, hx] x [-hy, hy]."""
    walls = []
    for k, (length, distance) in enumerate([(2 * hx, hy), (2 * hy, hx), (2 * hx, hy), (2 * hy, hx)]):
        facing = _at(0, -distance, wall_height / 2, _rot("x", -90))  # the wall at y = -distance facing +y
        walls.append(_Part("wall", Rect((length, wall_height)), color, _Pose(_rot("z", 90 * k)) @ facing))
    return walls


def make_room(
    n_gaussians: int = 1_000_000,
    n_objects: int = 131,
    n_views: int = 180,
    width: int = 986,
    height: int = 728,
    seed: int = 0,
    *,
    levels: int = 3,
    boundary_fraction: float = 0.05,
    sh_degree: int = 0,
    splat_size: float = 0.002,
    wall_height: float = 2.8,
    fov_x_deg: float = 70.0,
) -> SyntheticScene:
    """A benchmark room: floor and four walls around `n_objects` real-size objects of random kinds.

    The `n_gaussians` are spread by surface area (uniform density). The objects stand in a
    rectangle with a 1.5 m free band between it and the walls; the cameras stand in that band,
    evenly spaced along the rectangle 0.4 m from the walls, at heights 1.4, 1.8 and 2.2 m in
    turn, looking at the room centre.

    Parameters
    ----------
    n_gaussians : int, default 1_000_000
        Gaussians in all (floor, walls and objects).
    n_objects : int, default 131
        Number of objects, of kinds drawn from KINDS.
    n_views : int, default 180
        Number of cameras.
    width, height : int, default 986, 728
        Image size, pixels.
    seed : int, default 0
        Seed of every random draw.
    levels : int, default 3
        1 (objects), 2 (+ parts) or 3 (+ sub-parts).
    boundary_fraction : float, default 0.05
        Share of each object's Gaussians that are faint boundary Gaussians, in [0, 1).
    sh_degree : int, default 0
        Spherical-harmonics degree 0..3 of the colours.
    splat_size : float, default 0.002
        Scales are set so that the median splat size (largest sigma) is this times the extent.
    wall_height : float, default 2.8
        Metres.
    fov_x_deg : float, default 70.0
        Horizontal field of view of the cameras, degrees.

    Returns
    -------
    SyntheticScene
        The room, its true labels and cameras; extent is the room's largest side.

    Raises
    ------
    ValueError
        When a count, size, level, degree or fraction is invalid.
    """
    _check_counts(n_gaussians=(n_gaussians, 1), n_objects=(n_objects, 1), n_views=(n_views, 0))
    _check_common(width, height, levels, sh_degree, boundary_fraction, fov_x_deg)
    if not (np.isfinite(splat_size) and splat_size > 0) or not (np.isfinite(wall_height) and wall_height > 0):
        raise ValueError(f"splat_size and wall_height must be positive, got {splat_size!r} and {wall_height!r}")
    rng = np.random.default_rng(seed)
    kinds = list(rng.choice(KINDS, size=n_objects))
    objects, half = _arrange(_build_objects(kinds, rng, None), rng, aspect=4 / 3)
    hx, hy = half + 1.5  # a free band along the walls for the cameras
    shell = [_Part("floor", Rect((2 * hx, 2 * hy)), np.array([0.6, 0.45, 0.3]), tile=0.5)]
    shell += _walls(hx, hy, wall_height, np.array([0.85, 0.84, 0.8]))
    surfaces = shell + [p for parts in objects for p in parts]
    minimum = max(1, min(8, n_gaussians // (4 * len(surfaces))))
    counts = _allocate(n_gaussians, [p.area() for p in surfaces], minimum)
    object_counts = np.add.reduceat(counts[len(shell) :], np.cumsum([0] + [len(o) for o in objects[:-1]]))
    first_ids = np.cumsum([1] + [len(o) for o in objects])
    samples = [_sample_part(p, c, 0, 0, rng) for p, c in zip(shell, counts)]
    samples += [
        _sample_object(parts, int(object_counts[i]), i + 1, int(first_ids[i]), boundary_fraction, rng)
        for i, parts in enumerate(objects)
    ]
    g, labels, names, parents, boundary = _finish(objects, kinds, _Samples.concat(samples), levels, sh_degree, rng)
    extent = float(max(2 * hx, 2 * hy, wall_height))
    g = g.replace(scales=g.scales * (splat_size * extent / np.median(g.scales.max(axis=1))))
    centre = np.array([0.0, 0.0, 0.5])
    cameras = band_cameras(
        hx - 0.4, hy - 0.4, [1.4, 1.8, 2.2], n_views, centre, width=width, height=height, fov_x_deg=fov_x_deg
    )
    return SyntheticScene(g, labels, names, parents, cameras, boundary, extent, centre)
