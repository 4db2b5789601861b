"""The parametric surfaces synthetic objects are made of, their poses, and labelled parts.

Each shape lives in its own frame and gives: area() in m^2, bounds() -> (lo (3,), hi (3,)),
sample(n, rng) -> points (n, 3), outward unit normals (n, 3), facet index (n,) into `facets`
(the sub-parts of level 2: a box's upper face, lower face and sides, ...). World z is up, metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import hypot, pi

import numpy as np

# -- parametric surfaces ------------------------------------------------------------------


def _rejection(rng, n, propose, accept):
    """Draw n samples from propose(m) -> (m, ...), each kept with probability accept(samples) -> (m,)."""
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
        """Surface area, m^2."""
        return float(self._face_areas().sum())

    def bounds(self):
        """Axis-aligned box (lo (3,), hi (3,)) around the shape in its own frame, metres."""
        half = np.asarray(self.size, dtype=float) / 2
        return -half, half

    def sample(self, n, rng):
        """Sample n points uniformly on the surface: (points (n, 3), outward unit normals (n, 3), facet (n,) int)."""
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
    """Truncated cone around +z with optional flat caps (a cylinder when r0 == r1).

    Its radius is r0 at z = 0 and r1 at z = height, metres.
    """

    r0: float
    r1: float
    height: float
    bottom: bool = True
    top: bool = True
    facets = ("side", "top cap", "bottom cap")

    def _areas(self):
        slant = hypot(self.height, self.r1 - self.r0)
        return np.array([pi * (self.r0 + self.r1) * slant, pi * self.r1**2 * self.top, pi * self.r0**2 * self.bottom])

    def area(self):
        """Surface area, m^2."""
        return float(self._areas().sum())

    def bounds(self):
        """Axis-aligned box (lo (3,), hi (3,)) around the shape in its own frame, metres."""
        r = max(self.r0, self.r1)
        return np.array([-r, -r, 0.0]), np.array([r, r, self.height])

    def sample(self, n, rng):
        """Sample n points uniformly on the surface: (points (n, 3), outward unit normals (n, 3), facet (n,) int)."""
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
        """Surface area, m^2."""
        a, b, c = self.radii
        p = 1.6075  # Knud Thomsen's approximation, within 1.1 %
        return float(4 * pi * (((a * b) ** p + (a * c) ** p + (b * c) ** p) / 3) ** (1 / p))

    def bounds(self):
        """Axis-aligned box (lo (3,), hi (3,)) around the shape in its own frame, metres."""
        r = np.asarray(self.radii, dtype=float)
        return -r, r

    def sample(self, n, rng):
        """Sample n points uniformly on the surface: (points (n, 3), outward unit normals (n, 3), facet (n,) int)."""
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
    """Tube of radius r around the circle of radius R in the xy-plane (metres).

    It spans the angles `arc` (radians from +x).
    """

    R: float
    r: float
    arc: tuple = (0.0, 2 * pi)
    facets = ("outer side", "inner side")

    def area(self):
        """Surface area, m^2."""
        return float((self.arc[1] - self.arc[0]) * self.R * 2 * pi * self.r)

    def bounds(self):
        """Axis-aligned box (lo (3,), hi (3,)) around the shape in its own frame, metres."""
        e = self.R + self.r
        return np.array([-e, -e, -self.r]), np.array([e, e, self.r])

    def sample(self, n, rng):
        """Sample n points uniformly on the surface: (points (n, 3), outward unit normals (n, 3), facet (n,) int)."""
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
        """Surface area, m^2."""
        return float(self.size[0] * self.size[1])

    def bounds(self):
        """Axis-aligned box (lo (3,), hi (3,)) around the shape in its own frame, metres."""
        half = np.array([self.size[0] / 2, self.size[1] / 2, 0.0])
        return -half, half

    def sample(self, n, rng):
        """Sample n points uniformly on the surface: (points (n, 3), outward unit normals (n, 3), facet (n,) int)."""
        points = np.zeros((n, 3))
        points[:, :2] = (rng.random((n, 2)) - 0.5) * np.asarray(self.size, dtype=float)
        return points, np.tile([0.0, 0.0, 1.0], (n, 1)), np.zeros(n, dtype=np.int64)


@dataclass(frozen=True)
class Disk:
    """Flat disk of `radius` metres in the xy-plane centred at the origin, facing +z."""

    radius: float
    facets = ("surface",)

    def area(self):
        """Surface area, m^2."""
        return float(pi * self.radius**2)

    def bounds(self):
        """Axis-aligned box (lo (3,), hi (3,)) around the shape in its own frame, metres."""
        return np.array([-self.radius, -self.radius, 0.0]), np.array([self.radius, self.radius, 0.0])

    def sample(self, n, rng):
        """Sample n points uniformly on the surface: (points (n, 3), outward unit normals (n, 3), facet (n,) int)."""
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

    def __matmul__(self, inner: _Pose) -> _Pose:
        """The transform `self` after `inner`."""
        return _Pose(self.R @ inner.R, self.points(inner.t[None])[0], self.scale * inner.scale)

    def points(self, p):
        """Points p (n, 3) transformed."""
        return self.scale * p @ self.R.T + self.t

    def vectors(self, v):
        """Directions v (n, 3) turned (not scaled or moved)."""
        return v @ self.R.T


def _at(x=0.0, y=0.0, z=0.0, R=None) -> _Pose:
    """The pose placing a part's origin at (x, y, z), turned by R (3, 3) when given."""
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
        """Surface area in the world, m^2."""
        return self.shape.area() * self.pose.scale**2

    def placed(self, pose: _Pose) -> _Part:
        """The same part moved by `pose` (applied after its own)."""
        return _Part(self.name, self.shape, self.color, pose @ self.pose, self.tile)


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
