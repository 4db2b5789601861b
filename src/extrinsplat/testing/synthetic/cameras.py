"""Cameras of the synthetic scenes: orbits around a point, and a band of cameras along a room's walls."""

from __future__ import annotations

from math import pi

import numpy as np

from extrinsplat.io.cameras import Camera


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
    """Cameras on horizontal circles around a point, all looking at it, z up.

    Parameters
    ----------
    center : (3,) array_like
        The point looked at, metres.
    radius, heights : float or sequence of float
        Ring radius and camera z (metres), scalars or equal-length sequences, one entry per ring.
    n : int
        Number of cameras; view i is on ring i % rings at azimuth phase_deg + 360 i / n degrees
        (from +x, counter-clockwise).
    width, height : int, default 256, 192
        Image size, pixels.
    fov_x_deg : float, default 60.0
        Horizontal field of view, degrees.
    phase_deg : float, default 0.0
        Azimuth of view 0, degrees.

    Returns
    -------
    list of Camera
        The n cameras, named view_000, view_001, ...
    """
    center = np.asarray(center, dtype=float)
    radius, heights = np.broadcast_arrays(np.atleast_1d(radius).astype(float), np.atleast_1d(heights).astype(float))
    cams = []
    for i in range(n):
        a, ring = np.radians(phase_deg) + 2 * pi * i / n, i % len(radius)
        eye = [center[0] + radius[ring] * np.cos(a), center[1] + radius[ring] * np.sin(a), heights[ring]]
        cams.append(Camera.look_at(eye, center, width=width, height=height, fov_x_deg=fov_x_deg, name=f"view_{i:03d}"))
    return cams


def framing_cameras(centre, radius: float, n: int, width: int, height: int, fov_x_deg: float) -> list[Camera]:
    """Orbit cameras on three rings far enough from a point that a sphere around it fits every view.

    Parameters
    ----------
    centre : (3,) array
        The sphere's centre, looked at, metres.
    radius : float
        The sphere's radius, metres.
    n : int
        Number of cameras, on rings 15, 35 and 55 degrees above the horizon in turn.
    width, height : int
        Image size, pixels.
    fov_x_deg : float
        Horizontal field of view, degrees.

    Returns
    -------
    list of Camera
        The n cameras (see `orbit_cameras`).
    """
    half_fov = np.arctan(np.tan(np.radians(fov_x_deg) / 2) * min(1.0, height / width))
    distance = 1.05 * radius / np.sin(half_fov)
    elevation = np.radians([15.0, 35.0, 55.0])
    return orbit_cameras(
        centre,
        distance * np.cos(elevation),
        centre[2] + distance * np.sin(elevation),
        n,
        width=width,
        height=height,
        fov_x_deg=fov_x_deg,
    )


def band_cameras(
    ax: float, ay: float, heights, n: int, centre, *, width: int, height: int, fov_x_deg: float
) -> list[Camera]:
    """Cameras evenly spaced along a rectangle, all looking at one point (a room's camera band).

    Parameters
    ----------
    ax, ay : float
        Half sizes of the rectangle [-ax, ax] x [-ay, ay], metres.
    heights : sequence of float
        Camera z (metres), taken in turn: camera i at heights[i % len(heights)].
    n : int
        Number of cameras, evenly spaced by arc length counter-clockwise from (ax, 0).
    centre : (3,) array
        The point looked at, metres.
    width, height : int
        Image size, pixels.
    fov_x_deg : float
        Horizontal field of view, degrees.

    Returns
    -------
    list of Camera
        The n cameras, named view_000, view_001, ...
    """
    eyes = _along_rectangle(ax, ay, heights, n)
    return [
        Camera.look_at(eye, centre, width=width, height=height, fov_x_deg=fov_x_deg, name=f"view_{i:03d}")
        for i, eye in enumerate(eyes)
    ]


def _along_rectangle(ax: float, ay: float, heights, n: int) -> np.ndarray:
    """The n points (n, 3) evenly spaced by arc length along the rectangle [-ax, ax] x [-ay, ay].

    They run counter-clockwise from (ax, 0), as azimuth 0 does; point i is at height
    heights[i % len(heights)].
    """
    corners = np.array([[ax, 0], [ax, ay], [-ax, ay], [-ax, -ay], [ax, -ay], [ax, 0]], dtype=float)
    ends = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(corners, axis=0), axis=1))])
    s = ends[-1] * np.arange(n) / max(n, 1)
    xy = np.stack([np.interp(s, ends, corners[:, 0]), np.interp(s, ends, corners[:, 1])], axis=1)
    z = np.asarray(heights, dtype=float)[np.arange(n) % len(heights)]
    return np.column_stack([xy, z])
