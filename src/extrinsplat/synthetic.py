"""Procedural 3DGS scenes with known per-Gaussian labels, for tests, benchmarks and the demo.

A scene is a set of objects built from simple parametric parts (boxes, cylinders and cones,
ellipsoids, tori, flat patches) standing on a floor at z = 0 (world z is up, metres). Gaussians
are sampled on the part surfaces, flat along the surface, with log-normal sizes, mostly opaque
(0.6-0.99), with per-part colours in the SH DC term. A fraction of faint Gaussians
(opacity <= 0.1) float just off the surfaces, where they make the silhouettes, and between
touching parts: the "boundary" (neutral) points the grouping must handle.

Every Gaussian carries its true label at each level, ``labels (L, N) int32``: level 0 = whole
objects 1..n_objects, level 1 = parts with globally unique ids, level 2 (optional) = sub-parts
(a face or side of a part); 0 = floor and walls. Masks rendered from these labels, clean or
with realistic degradations, have a known answer::

    scene = make_scene(n_objects=6, gaussians_per_object=2000, seed=0)
    masks = render_label_images(scene, scene.cameras[0])             # (L, H, W) int32
    views = render_all_label_images(scene, degrade=Degradations(drop_prob=0.1))
    masks_of_view_3 = views[3]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from math import hypot, pi

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ._checks import is_whole
from .cameras import Camera
from .gaussians import Gaussians
from .raster import render_labels

SH_C0 = 0.28209479177387814  # colour = SH_C0 * sh_dc + 0.5
SPLAT_PER_SPACING = 0.8  # median tangential sigma / mean distance between neighbouring centres
GAP = 0.25  # free space between object footprints, as a fraction of the smaller footprint radius


# -- parametric surfaces ------------------------------------------------------------------
# Each shape lives in its own frame and gives: area() in m^2, bounds() -> (lo (3,), hi (3,)),
# sample(n, rng) -> points (n, 3), outward unit normals (n, 3), facet index (n,) into `facets`.


def _rejection(rng, n, propose, accept):
    """n samples from propose(m) -> (m, ...) each kept with probability accept(samples) -> (m,)."""
    kept, have = [propose(0)], 0
    while have < n:
        m = 2 * (n - have) + 16
        s = propose(m)
        s = s[rng.random(m) < accept(s)]
        kept.append(s)
        have += len(s)
    return np.concatenate(kept)[:n]


def _normalize(v):
    """Rows of v (n, 3) scaled to unit length."""
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@dataclass(frozen=True)
class Box:
    """Axis-aligned box of `size` (3,) metres centred at the origin."""

    size: tuple
    facets = ("upper face", "lower face", "sides")

    def _face_areas(self):
        sx, sy, sz = self.size
        return np.array([sy * sz, sy * sz, sx * sz, sx * sz, sx * sy, sx * sy])

    def area(self):
        return float(self._face_areas().sum())

    def bounds(self):
        half = np.asarray(self.size, dtype=float) / 2
        return -half, half

    def sample(self, n, rng):
        size = np.asarray(self.size, dtype=float)
        areas = self._face_areas()
        face = rng.choice(6, size=n, p=areas / areas.sum())  # +x, -x, +y, -y, +z, -z
        axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
        rows = np.arange(n)
        points = (rng.random((n, 3)) - 0.5) * size
        points[rows, axis] = sign * size[axis] / 2
        normals = np.zeros((n, 3))
        normals[rows, axis] = sign
        facet = np.where(axis == 2, np.where(sign > 0, 0, 1), 2)
        return points, normals, facet


@dataclass(frozen=True)
class Frustum:
    """Truncated cone around +z, radius r0 at z = 0 and r1 at z = height (a cylinder when equal),
    with optional flat caps."""

    r0: float
    r1: float
    height: float
    bottom: bool = True
    top: bool = True
    facets = ("side", "top cap", "bottom cap")

    def _areas(self):
        slant = hypot(self.height, self.r1 - self.r0)
        return np.array(
            [pi * (self.r0 + self.r1) * slant, pi * self.r1**2 * self.top, pi * self.r0**2 * self.bottom]
        )

    def area(self):
        return float(self._areas().sum())

    def bounds(self):
        r = max(self.r0, self.r1)
        return np.array([-r, -r, 0.0]), np.array([r, r, self.height])

    def sample(self, n, rng):
        r0, r1, h = self.r0, self.r1, self.height
        areas = self._areas()
        facet = rng.choice(3, size=n, p=areas / areas.sum())
        phi, u = rng.uniform(0, 2 * pi, n), rng.random(n)
        # on the side the circumference grows linearly, so t has a density proportional to r(t)
        t = u if r0 == r1 else (np.sqrt(r0**2 + u * (r1**2 - r0**2)) - r0) / (r1 - r0)
        side = facet == 0
        r = np.where(side, r0 + (r1 - r0) * t, np.where(facet == 1, r1, r0) * np.sqrt(u))
        z = np.where(side, t * h, np.where(facet == 1, h, 0.0))
        points = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
        side_normals = _normalize(np.stack([h * np.cos(phi), h * np.sin(phi), np.full(n, r0 - r1)], axis=1))
        cap_normals = np.zeros((n, 3))
        cap_normals[:, 2] = np.where(facet == 1, 1.0, -1.0)
        return points, np.where(side[:, None], side_normals, cap_normals), facet


@dataclass(frozen=True)
class Ellipsoid:
    """Ellipsoid with semi-axes `radii` (3,) metres centred at the origin."""

    radii: tuple
    facets = ("upper half", "lower half")

    def area(self):
        a, b, c = self.radii
        p = 1.6075  # Knud Thomsen's approximation, within 1.1 %
        return float(4 * pi * (((a * b) ** p + (a * c) ** p + (b * c) ** p) / 3) ** (1 / p))

    def bounds(self):
        r = np.asarray(self.radii, dtype=float)
        return -r, r

    def sample(self, n, rng):
        a, b, c = self.radii

        def stretch(d):  # area scale of the map d -> radii * d at the unit direction d
            return np.sqrt((b * c * d[:, 0]) ** 2 + (a * c * d[:, 1]) ** 2 + (a * b * d[:, 2]) ** 2)

        d = _rejection(
            rng, n, lambda m: _normalize(rng.normal(size=(m, 3))), lambda d: stretch(d) / max(b * c, a * c, a * b)
        )
        radii = np.asarray(self.radii, dtype=float)
        points = d * radii
        return points, _normalize(d / radii), (points[:, 2] < 0).astype(np.int64)


@dataclass(frozen=True)
class Torus:
    """Tube of radius r around the circle of radius R in the xy-plane, over the angles `arc`
    (radians from +x)."""

    R: float
    r: float
    arc: tuple = (0.0, 2 * pi)
    facets = ("outer side", "inner side")

    def area(self):
        return float((self.arc[1] - self.arc[0]) * self.R * 2 * pi * self.r)

    def bounds(self):
        e = self.R + self.r
        return np.array([-e, -e, -self.r]), np.array([e, e, self.r])

    def sample(self, n, rng):
        R, r = self.R, self.r
        v = _rejection(rng, n, lambda m: rng.uniform(0, 2 * pi, m), lambda v: (R + r * np.cos(v)) / (R + r))
        u = rng.uniform(*self.arc, n)
        normals = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], axis=1)
        centre = np.stack([R * np.cos(u), R * np.sin(u), np.zeros(n)], axis=1)
        return centre + r * normals, normals, (np.cos(v) < 0).astype(np.int64)


@dataclass(frozen=True)
class Rect:
    """Flat rectangle of `size` (2,) metres in the xy-plane centred at the origin, facing +z."""

    size: tuple
    facets = ("surface",)

    def area(self):
        return float(self.size[0] * self.size[1])

    def bounds(self):
        half = np.array([self.size[0] / 2, self.size[1] / 2, 0.0])
        return -half, half

    def sample(self, n, rng):
        points = np.zeros((n, 3))
        points[:, :2] = (rng.random((n, 2)) - 0.5) * np.asarray(self.size, dtype=float)
        return points, np.tile([0.0, 0.0, 1.0], (n, 1)), np.zeros(n, dtype=np.int64)


@dataclass(frozen=True)
class Disk:
    """Flat disk of `radius` metres in the xy-plane centred at the origin, facing +z."""

    radius: float
    facets = ("surface",)

    def area(self):
        return float(pi * self.radius**2)

    def bounds(self):
        return np.array([-self.radius, -self.radius, 0.0]), np.array([self.radius, self.radius, 0.0])

    def sample(self, n, rng):
        r, phi = self.radius * np.sqrt(rng.random(n)), rng.uniform(0, 2 * pi, n)
        points = np.stack([r * np.cos(phi), r * np.sin(phi), np.zeros(n)], axis=1)
        return points, np.tile([0.0, 0.0, 1.0], (n, 1)), np.zeros(n, dtype=np.int64)


# -- poses and parts ----------------------------------------------------------------------


def _rot(axis: str, degrees: float) -> np.ndarray:
    """(3, 3) rotation by `degrees` about the world axis "x", "y" or "z"."""
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


@dataclass(frozen=True)
class _Pose:
    """Similarity transform x -> scale * R @ x + t."""

    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: float = 1.0

    def __matmul__(self, inner: "_Pose") -> "_Pose":
        """The transform `self` after `inner`."""
        return _Pose(self.R @ inner.R, self.points(inner.t[None])[0], self.scale * inner.scale)

    def points(self, p):
        return self.scale * p @ self.R.T + self.t

    def vectors(self, v):
        return v @ self.R.T


def _at(x=0.0, y=0.0, z=0.0, R=None) -> _Pose:
    return _Pose(np.eye(3) if R is None else R, np.array([x, y, z], dtype=float))


@dataclass(frozen=True)
class _Part:
    """One labelled surface: a shape at `pose`, with an RGB colour in [0, 1]."""

    name: str
    shape: object
    color: np.ndarray
    pose: _Pose = field(default_factory=_Pose)
    tile: float = 0.0  # > 0: a checkerboard of this tile size (metres), alternate tiles 20 % darker

    def area(self) -> float:
        return self.shape.area() * self.pose.scale**2

    def placed(self, pose: _Pose) -> "_Part":
        return _Part(self.name, self.shape, self.color, pose @ self.pose, self.tile)


# -- object catalogue ---------------------------------------------------------------------
# Each builder returns the parts of one object in its own frame: standing on z = 0, centred on
# the z axis, front towards -y. Part names repeat inside an object (four "table leg"s).

_PALETTE = {
    "wood": [(0.55, 0.38, 0.22), (0.68, 0.5, 0.32), (0.42, 0.28, 0.16)],
    "bright": [(0.85, 0.2, 0.2), (0.2, 0.45, 0.85), (0.95, 0.75, 0.2), (0.25, 0.7, 0.35), (0.9, 0.9, 0.88)],
    "dark": [(0.12, 0.12, 0.14), (0.25, 0.25, 0.28)],
    "fabric": [(0.35, 0.4, 0.6), (0.6, 0.3, 0.3), (0.45, 0.55, 0.4), (0.7, 0.65, 0.55)],
    "fur": [(0.6, 0.42, 0.25), (0.78, 0.62, 0.42), (0.5, 0.35, 0.3)],
}


def _color(rng, palette: str) -> np.ndarray:
    """A colour of the palette, jittered by up to 0.05 per channel."""
    options = _PALETTE[palette]
    return np.clip(np.array(options[rng.integers(len(options))]) + rng.uniform(-0.05, 0.05, 3), 0, 1)


def _mug(rng):
    r, h = rng.uniform(0.035, 0.045), rng.uniform(0.09, 0.11)
    c = _color(rng, "bright")
    return [
        _Part("mug body", Frustum(r, r, h), c),
        _Part("mug handle", Torus(0.28 * h, 0.07 * h, (-pi / 2, pi / 2)), c * 0.85, _at(r, 0, h / 2, _rot("x", 90))),
    ]


def _table(rng):
    w, d, h = rng.uniform(0.9, 1.4), rng.uniform(0.6, 0.8), rng.uniform(0.7, 0.76)
    c, leg = _color(rng, "wood"), Box((0.05, 0.05, h - 0.04))
    legs = [
        _Part("table leg", leg, c * 0.9, _at(sx * (w / 2 - 0.06), sy * (d / 2 - 0.06), (h - 0.04) / 2))
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    return [_Part("table top", Box((w, d, 0.04)), c, _at(z=h - 0.02)), *legs]


def _chair(rng):
    s = rng.uniform(0.42, 0.5)
    c, seat = _color(rng, "wood"), _color(rng, "fabric")
    legs = [
        _Part("chair leg", Box((0.04, 0.04, 0.42)), c, _at(sx * (s / 2 - 0.03), sy * (s / 2 - 0.03), 0.21))
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    return [
        _Part("chair seat", Box((s, s, 0.05)), seat, _at(z=0.445)),
        _Part("chair back", Box((s, 0.04, 0.45)), c, _at(0, s / 2 - 0.02, 0.695)),
        *legs,
    ]


def _lamp(rng):
    h = rng.uniform(1.2, 1.5)
    metal, shade = _color(rng, "dark"), _color(rng, "fabric") * 0.5 + 0.45
    return [
        _Part("lamp base", Frustum(0.13, 0.12, 0.03), metal),
        _Part("lamp pole", Frustum(0.012, 0.012, h - 0.2, bottom=False, top=False), metal, _at(z=0.03)),
        _Part("lamp shade", Frustum(0.22, 0.13, 0.26, bottom=False, top=False), shade, _at(z=h - 0.23)),
        _Part("lamp bulb", Ellipsoid((0.04, 0.04, 0.05)), np.array([1.0, 0.95, 0.75]), _at(z=h - 0.15)),
    ]


def _teddy_bear(rng):
    fur, dark = _color(rng, "fur"), _color(rng, "dark")
    head = 0.36

    def side(name, radii, x, y, z, color, R):  # a mirrored pair at +-x
        return [_Part(name, Ellipsoid(radii), color, _at(sx * x, y, z, R if sx > 0 else R.T)) for sx in (-1, 1)]

    return [
        _Part("bear body", Ellipsoid((0.12, 0.1, 0.14)), fur, _at(z=0.16)),
        _Part("bear head", Ellipsoid((0.09, 0.085, 0.085)), fur, _at(z=head)),
        _Part("bear nose", Ellipsoid((0.025, 0.02, 0.018)), dark, _at(0, -0.082, head - 0.01)),
        *side("bear ear", (0.035, 0.015, 0.035), 0.06, 0.0, head + 0.07, fur * 0.8, np.eye(3)),
        *side("bear eye", (0.012, 0.008, 0.012), 0.03, -0.075, head + 0.025, dark, np.eye(3)),
        *side("bear arm", (0.04, 0.04, 0.09), 0.12, -0.02, 0.2, fur, _rot("y", 25)),
        *side("bear leg", (0.045, 0.09, 0.045), 0.07, -0.08, 0.045, fur, np.eye(3)),
    ]


def _car(rng):
    paint, glass, tyre = _color(rng, "bright"), np.array([0.3, 0.4, 0.5]), _color(rng, "dark")
    wheels = [
        _Part("car wheel", Frustum(0.05, 0.05, 0.04), tyre, _at(x, y + 0.02, 0.05, _rot("x", 90)))
        for x in (-0.16, 0.16)
        for y in (-0.12, 0.12)
    ]
    return [
        _Part("car body", Box((0.5, 0.22, 0.1)), paint, _at(z=0.1)),
        _Part("car cabin", Box((0.26, 0.2, 0.09)), paint * 0.9, _at(0.02, 0, 0.195)),
        _Part("car window", Box((0.2, 0.004, 0.06)), glass, _at(0.02, -0.102, 0.195)),
        _Part("car window", Box((0.2, 0.004, 0.06)), glass, _at(0.02, 0.102, 0.195)),
        _Part("car window", Box((0.004, 0.17, 0.06)), glass, _at(-0.112, 0, 0.195)),
        *wheels,
    ]


def _bookshelf(rng):
    w, d, h, t = rng.uniform(0.7, 1.0), 0.3, rng.uniform(1.4, 1.9), 0.02
    c = _color(rng, "wood")
    shelf_z = np.linspace(t / 2, h - t / 2, 4)
    parts = [
        *(_Part("bookshelf side", Box((t, d, h)), c, _at(sx * (w - t) / 2, 0, h / 2)) for sx in (-1, 1)),
        *(_Part("bookshelf shelf", Box((w - 2 * t, d, t)), c, _at(z=z)) for z in shelf_z),
        _Part("bookshelf back", Box((w, 0.01, h)), c * 0.8, _at(0, d / 2 + 0.005, h / 2)),
    ]
    for z0, z1 in zip(shelf_z[:-1], shelf_z[1:]):
        x = -w / 2 + t + 0.03
        for _ in range(3):
            bw, bh = rng.uniform(0.03, 0.06), rng.uniform(0.6, 0.85) * (z1 - z0 - t)
            standing = _at(x + bw / 2, 0.04, z0 + t / 2 + bh / 2)
            parts.append(_Part("book", Box((bw, 0.2, bh)), _color(rng, "bright"), standing))
            x += bw + rng.uniform(0.0, 0.12)
    return parts


def _plant_pot(rng):
    pot, leaf = _color(rng, "bright") * 0.6 + 0.3, np.array([0.2, 0.55, 0.2]) + rng.uniform(-0.05, 0.05, 3)
    blade, tilted = Ellipsoid((0.12, 0.04, 0.008)), _at(0.1, 0, 0.43, _rot("y", -20))
    leaves = [
        _Part("plant leaf", blade, leaf, _Pose(_rot("z", yaw)) @ tilted)
        for yaw in 90 * np.arange(4) + rng.uniform(-20, 20, 4)
    ]
    return [
        _Part("pot", Frustum(0.1, 0.14, 0.22, top=False), pot),
        _Part("soil", Disk(0.13), np.array([0.25, 0.17, 0.1]), _at(z=0.2)),
        _Part("plant stem", Frustum(0.01, 0.008, 0.25, bottom=False, top=False), leaf * 0.7, _at(z=0.2)),
        *leaves,
    ]


def _bottle(rng):
    glass, label = np.array([0.2, 0.5, 0.3]) + rng.uniform(-0.1, 0.1, 3), _color(rng, "bright")
    return [
        _Part("bottle body", Frustum(0.04, 0.04, 0.2), glass),
        _Part("bottle neck", Frustum(0.04, 0.015, 0.07, bottom=False, top=False), glass, _at(z=0.2)),
        _Part("bottle cap", Frustum(0.017, 0.017, 0.025), _color(rng, "dark"), _at(z=0.265)),
        _Part("bottle label", Frustum(0.0405, 0.0405, 0.08, bottom=False, top=False), label, _at(z=0.06)),
    ]


def _sofa(rng):
    w, d = rng.uniform(1.6, 2.2), 0.85
    c = _color(rng, "fabric")
    cushion = Box(((w - 0.4) / 2 - 0.01, d - 0.25, 0.12))
    return [
        _Part("sofa base", Box((w, d, 0.4)), c * 0.85, _at(z=0.2)),
        _Part("sofa back", Box((w, 0.2, 0.45)), c, _at(0, d / 2 - 0.1, 0.625)),
        *(_Part("sofa arm", Box((0.2, d - 0.2, 0.22)), c, _at(sx * (w / 2 - 0.1), -0.1, 0.51)) for sx in (-1, 1)),
        *(_Part("sofa cushion", cushion, c * 1.1, _at(sx * (w - 0.4) / 4, -0.1, 0.46)) for sx in (-1, 1)),
    ]


def _monitor(rng):
    frame = _color(rng, "dark")
    return [
        _Part("monitor base", Box((0.25, 0.18, 0.02)), frame, _at(z=0.01)),
        _Part("monitor stand", Box((0.05, 0.03, 0.38)), frame, _at(0, 0.03, 0.21)),
        _Part("monitor frame", Box((0.56, 0.03, 0.34)), frame, _at(z=0.47)),
        _Part("monitor screen", Box((0.52, 0.004, 0.3)), np.array([0.1, 0.2, 0.45]), _at(0, -0.017, 0.47)),
    ]


_BUILDERS = {
    "mug": _mug,
    "table": _table,
    "chair": _chair,
    "lamp": _lamp,
    "teddy bear": _teddy_bear,
    "car": _car,
    "bookshelf": _bookshelf,
    "plant pot": _plant_pot,
    "bottle": _bottle,
    "sofa": _sofa,
    "monitor": _monitor,
}
KINDS = tuple(_BUILDERS)  # object kinds, in the order make_scene uses by default


def _bounds(parts: list[_Part]) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned (lo (3,), hi (3,)) box around the parts, from their shapes' boxes."""
    corners = []
    for p in parts:
        lo, hi = p.shape.bounds()
        box = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        corners.append(p.pose.points(box))
    corners = np.concatenate(corners)
    return corners.min(axis=0), corners.max(axis=0)


def _footprint_radius(parts: list[_Part]) -> float:
    """Radius (m) of a vertical cylinder around the z axis holding the parts, whatever the yaw."""
    lo, hi = _bounds(parts)
    return float(np.hypot(*np.maximum(-lo[:2], hi[:2])))


# -- placement ----------------------------------------------------------------------------


def _place(radii: np.ndarray, rng, aspect: float = 1.0, tries: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Non-overlapping disc centres (n, 2) for discs of `radii` (n,) inside a rectangle centred
    at the origin, largest first; returns (centres, half sizes (2,) of the rectangle used)."""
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


def _build_objects(kinds: list[str], rng, object_size: float | None) -> list[list[_Part]]:
    """Parts of each object in its own frame; rescaled to `object_size` (largest side, m) unless None."""
    objects = []
    for kind in kinds:
        if kind not in _BUILDERS:
            raise ValueError(f"unknown object kind {kind!r}; choose from {KINDS}")
        parts = _BUILDERS[kind](rng)
        if object_size is not None:
            lo, hi = _bounds(parts)
            scale = object_size * rng.uniform(0.85, 1.15) / float(np.max(hi - lo))
            parts = [p.placed(_Pose(scale=scale)) for p in parts]
        objects.append(parts)
    return objects


def _arrange(objects: list[list[_Part]], rng, aspect: float = 1.0) -> tuple[list[list[_Part]], np.ndarray]:
    """The objects turned by a random yaw and set apart on the floor; returns (objects in world
    coordinates, half sizes (2,) of the rectangle they occupy)."""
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

    def take(self, index) -> "_Samples":
        return _Samples(*(getattr(self, f.name)[index] for f in fields(self)))

    @staticmethod
    def concat(items: list["_Samples"]) -> "_Samples":
        return _Samples(*(np.concatenate([getattr(s, f.name) for s in items]) for f in fields(_Samples)))


def _sample_part(part: _Part, n: int, object_id: int, part_id: int, rng) -> _Samples:
    """n Gaussian centres uniformly on one part's surface, in world coordinates."""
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
    """n faint Gaussians around one object, copied from its surface samples (labels included):
    up to half midway between neighbouring samples of two different parts, the rest pushed off
    the surface along the normal by 0.5-2.5 spacings, where they make the silhouette fuzzy."""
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
    """n samples of one object (the surfaces by area, plus the boundary share); part ids count
    from first_part_id."""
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
    """Gaussians at the samples: surface ones flat (sigma along the normal ~10 % of the others)
    and opaque (0.6-0.99), boundary ones rounder, larger, randomly turned and faint (0.01-0.095);
    tangential sigmas log-normal around SPLAT_PER_SPACING spacings."""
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
    """Sub-part ids (n,), names and parent parts: one sub-part per (part, facet) pair that has
    Gaussians, named "<part> <facet>" ("table top side") unless the shape has a single facet."""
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

    gaussians  Gaussians, N of them
    labels     (L, N) int32: level 0 objects 1..n_objects, level 1 parts (ids unique over the
               scene), level 2 sub-parts when present; 0 = floor, walls
    names      L dicts {id: name}; names repeat across instances ("mug" twice, "table leg" x4)
    parents    L dicts: parents[l][id] = the level l-1 id containing it (parents[0] is empty)
    cameras    list of Camera looking at the scene
    boundary   (N,) bool: the faint boundary Gaussians (opacity <= 0.1)
    extent     largest side (m) of the axis-aligned box around the Gaussian centres
    center     (3,) the point the orbit cameras look at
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
        return self.labels.shape[0]

    @property
    def object_names(self) -> dict[int, str]:
        return self.names[0]

    @property
    def part_names(self) -> dict[int, str]:
        return self.names[1]

    @property
    def part_to_object(self) -> dict[int, int]:
        return self.parents[1]

    def members(self, level: int, label: int) -> np.ndarray:
        """Indices (sorted) of the Gaussians with `label` at `level`."""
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

    kinds           object kinds (see KINDS), cycled to n_objects; default KINDS in order
                    (mug, table, chair, lamp, teddy bear, car, ...), repeating past 11
    gaussians_per_object  Gaussians per object, boundary ones included
    floor_gaussians Gaussians on the floor disk (label 0); default a quarter of the objects' total
    boundary_fraction  share of each object's Gaussians that are faint boundary Gaussians
    object_size     each object is scaled so its largest side is this many metres (+-15 %), so
                    that mugs and sofas are equally visible; None keeps real-world sizes
    levels          1 (objects), 2 (+ parts) or 3 (+ sub-parts)
    Cameras: three rings (15, 35, 55 degrees above the horizon) far enough that the bounding
    sphere of the objects fits in every view (the floor may reach out of it). Same seed, same scene.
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
    cameras = _framing_cameras(centre, radius, n_views, width, height, fov_x_deg)
    extent = float(np.ptp(g.means, axis=0).max())
    return SyntheticScene(g, labels, names, parents, cameras, boundary, extent, centre)


def _framing_cameras(centre, radius, n, width, height, fov_x_deg) -> list[Camera]:
    """Orbit cameras on three rings far enough from `centre` that a sphere of `radius` fits."""
    half_fov = np.arctan(np.tan(np.radians(fov_x_deg) / 2) * min(1.0, height / width))
    distance = 1.05 * radius / np.sin(half_fov)
    elevation = np.radians([15.0, 35.0, 55.0])
    return orbit_cameras(
        centre, distance * np.cos(elevation), centre[2] + distance * np.sin(elevation), n,
        width=width, height=height, fov_x_deg=fov_x_deg,
    )  # fmt: skip


def orbit_cameras(
    center,
    radius,
    heights,
    n: int,
    *,
    width: int = 256,
    height: int = 192,
    fov_x_deg: float = 60.0,
    phase_deg: float = 0.0,
) -> list[Camera]:
    """n cameras on horizontal circles around `center` (3,), all looking at it, z up.

    radius and heights (camera z, metres) are scalars or equal-length sequences, one entry per
    ring; view i is on ring i % rings at azimuth phase + 360 i / n degrees. Names view_000, ...
    """
    center = np.asarray(center, dtype=float)
    radius, heights = np.broadcast_arrays(np.atleast_1d(radius).astype(float), np.atleast_1d(heights).astype(float))
    cams = []
    for i in range(n):
        a, ring = np.radians(phase_deg) + 2 * pi * i / n, i % len(radius)
        eye = [center[0] + radius[ring] * np.cos(a), center[1] + radius[ring] * np.sin(a), heights[ring]]
        cams.append(Camera.look_at(eye, center, width=width, height=height, fov_x_deg=fov_x_deg, name=f"view_{i:03d}"))
    return cams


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
    """A benchmark room: floor and four walls around `n_objects` real-size objects of random
    kinds, `n_gaussians` in all, spread by surface area (uniform density).

    Scales are set so that the median splat size (largest sigma) is `splat_size` x extent.
    Labels have 3 levels by default (objects, parts, sub-parts). The objects stand in a
    rectangle with a 1.5 m free band between it and the walls; the cameras stand in that band,
    evenly spaced along the rectangle 0.4 m from the walls, at heights 1.4, 1.8 and 2.2 m in
    turn, looking at the room centre.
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
    eyes = _along_rectangle(hx - 0.4, hy - 0.4, [1.4, 1.8, 2.2], n_views)
    cameras = [
        Camera.look_at(eye, centre, width=width, height=height, fov_x_deg=fov_x_deg, name=f"view_{i:03d}")
        for i, eye in enumerate(eyes)
    ]
    return SyntheticScene(g, labels, names, parents, cameras, boundary, extent, centre)


def _along_rectangle(ax: float, ay: float, heights, n: int) -> np.ndarray:
    """n points (n, 3) evenly spaced by arc length along the rectangle [-ax, ax] x [-ay, ay],
    counter-clockwise from (ax, 0) as azimuth 0 is; point i at height heights[i % len(heights)]."""
    corners = np.array([[ax, 0], [ax, ay], [-ax, ay], [-ax, -ay], [ax, -ay], [ax, 0]], dtype=float)
    ends = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(corners, axis=0), axis=1))])
    s = ends[-1] * np.arange(n) / max(n, 1)
    xy = np.stack([np.interp(s, ends, corners[:, 0]), np.interp(s, ends, corners[:, 1])], axis=1)
    z = np.asarray(heights, dtype=float)[np.arange(n) % len(heights)]
    return np.column_stack([xy, z])


# -- label images -------------------------------------------------------------------------


@dataclass(frozen=True)
class Degradations:
    """Mask errors to simulate, per view and level; all off by default.

    boundary_jitter_px  each label region is dilated (into unlabelled pixels) or eroded by a
                        random 0..this many pixels
    drop_prob           probability that a label's mask is missing from a view
    split_prob          probability per view that one label is cut in two across its principal
                        axis; the far half gets id label + the level's largest id in the scene
    merge_prob          probability per view that a label takes over the nearest other label
                        (by centroid) in that view
    switch_prob         probability per view that two labels swap ids
    drop_view_prob      probability that a view has no masks at all (every degraded level 0), as when
                        the mask generator failed on that image; drawn once per view
    levels              the levels to degrade (None = all)
    Applied in this order: jitter, drop, split, merge, switch, then the dropped view.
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
    """Label images (L, H, W) int32 of one view, rendered from the true labels: each pixel gets
    the label whose Gaussians have the largest weight T*alpha there, or 0 when that weight is
    below `coverage`. `degrade` adds mask errors drawn from `rng` (a Generator or a seed), which
    is then required: one default seed for every view would degrade all views alike (see
    render_all_label_images, which seeds view i with (seed, i)). scene.labels stays the truth."""
    result = render_labels(scene.gaussians, cam, scene.labels)
    labels = np.where(result.weights >= coverage, result.labels, 0).astype(np.int32)
    if degrade is None:
        return labels
    return degrade_label_images(labels, degrade, scene.labels.max(axis=1), rng)


def degrade_label_images(labels: np.ndarray, degrade: Degradations, max_ids, rng) -> np.ndarray:
    """A degraded copy of label images (L, H, W); max_ids (L,) = the largest id of each level
    in the scene (split-off halves are numbered above it); rng: a Generator or a seed, one per
    view. See Degradations."""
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
    """Each label region of img (H, W) dilated into unlabelled pixels or eroded, by a random
    radius in -max_px..max_px pixels."""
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
    """Lazy label images of every camera of a scene: images[i] -> (L, H, W) int32, rendered on
    access, with view i's degradations drawn from the seed (seed, i) whatever the access order."""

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
    """Label images of all scene.cameras as a lazy sequence (see LabelImages); np.stack(list(...))
    gives a (V, L, H, W) array for small scenes."""
    return LabelImages(scene, coverage, degrade, seed)
