"""The object catalogue of the synthetic scenes: one recipe of parts per kind, and their colours.

Each recipe draws its sizes and colours from `rng` and returns the parts of one object in its own
frame: standing on z = 0, centred on the z axis, front towards -y. Part names repeat inside an
object (four "table leg"s).
"""

from __future__ import annotations

from math import pi

import numpy as np

from extrinsplat.testing.synthetic.shapes import Box, Disk, Ellipsoid, Frustum, Torus, _at, _bounds, _Part, _Pose, _rot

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
