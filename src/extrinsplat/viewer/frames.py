"""Cameras between the browser and the scene.

The viewer's camera as a `Camera`, training cameras as poses, the nearest training camera, and
a rectangle drawn on the screen carried into a photo.

The browser's camera (viser) is a pose in the world, camera-to-world rotation `wxyz` and centre
`position`, in OpenCV axes (x right, y down, z forward), with a vertical field of view `fov`
(radians) and no principal-point offset: the `Camera` of a (W, H) canvas has
fy = fx = (H / 2) / tan(fov / 2), cx = W / 2, cy = H / 2.
"""

from __future__ import annotations

import numpy as np

from extrinsplat.edit import rotation_matrix
from extrinsplat.io.cameras import Camera

__all__ = ["browser_camera", "camera_pose", "nearest_camera", "screen_to_view", "wxyz_from_matrix"]


def wxyz_from_matrix(r: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion w, x, y, z of a (3, 3) rotation matrix (Shepperd's method)."""
    r = np.asarray(r, np.float64)
    t = np.trace(r)
    k = int(np.argmax([t, r[0, 0], r[1, 1], r[2, 2]]))
    if k == 0:
        s = 2 * np.sqrt(1 + t)
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif k == 1:
        s = 2 * np.sqrt(1 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif k == 2:
        s = 2 * np.sqrt(1 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2 * np.sqrt(1 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def browser_camera(position, wxyz, fov: float, width: int, height: int, name: str = "browser") -> Camera:
    """The `Camera` of the browser's view.

    Parameters
    ----------
    position : array_like
        (3,) camera centre in world units.
    wxyz : array_like
        (4,) camera-to-world rotation, OpenCV axes.
    fov : float
        Vertical field of view, radians, in (0, pi).
    width, height : int
        Image size in pixels.
    name : str, optional
        The camera's name.

    Returns
    -------
    Camera
        World -> camera viewmat and pinhole intrinsics with the principal point at the centre.
    """
    r = rotation_matrix(np.asarray(wxyz, np.float64))  # camera -> world
    viewmat = np.eye(4)
    viewmat[:3, :3] = r.T
    viewmat[:3, 3] = -r.T @ np.asarray(position, np.float64)
    f = 0.5 * height / np.tan(0.5 * float(fov))
    k = np.array([[f, 0, 0.5 * width], [0, f, 0.5 * height], [0, 0, 1.0]])
    return Camera(viewmat, k, int(width), int(height), name)


def camera_pose(cam: Camera) -> tuple[np.ndarray, np.ndarray, float]:
    """A training camera as the browser's pose.

    Parameters
    ----------
    cam : Camera
        The camera.

    Returns
    -------
    position : numpy.ndarray
        (3,) float64 centre.
    wxyz : numpy.ndarray
        (4,) float64 camera-to-world rotation.
    fov : float
        Vertical field of view, radians, 2 atan(H / (2 fy)).
    """
    return cam.center.copy(), wxyz_from_matrix(cam.R.T), float(2 * np.arctan(0.5 * cam.height / cam.K[1, 1]))


def nearest_camera(cameras, position, wxyz) -> int:
    """The training camera closest to a pose.

    The cost is the distance over the cameras' spread plus (1 - cos) of the angle between the
    viewing directions.

    Parameters
    ----------
    cameras : sequence of Camera
        V >= 1 cameras.
    position : array_like
        (3,) centre of the pose.
    wxyz : array_like
        (4,) camera-to-world rotation of the pose, OpenCV axes.

    Returns
    -------
    int
        The camera's index.
    """
    centers = np.array([c.center for c in cameras])
    forward = np.array([c.R[2] for c in cameras])  # third row of world -> camera: the optical axis
    spread = max(float(np.linalg.norm(centers - centers.mean(0), axis=1).mean()), 1e-9)
    axis = rotation_matrix(np.asarray(wxyz, np.float64))[:, 2]
    cost = np.linalg.norm(centers - np.asarray(position, np.float64), axis=1) / spread + (1 - forward @ axis)
    return int(np.argmin(cost))


def screen_to_view(src: Camera, dst: Camera, xy: np.ndarray, means: np.ndarray) -> np.ndarray:
    """Points drawn on the browser's canvas, in the pixels of a training camera.

    Each point's ray is cut at the scene's depth there (the median depth along the view axis of
    the Gaussian centres that project within the points' bounding box, or of all in front when
    none do) and the 3D point projected into `dst`; when both cameras share their centre the
    depth does not matter and the map is exact.

    Parameters
    ----------
    src : Camera
        The browser's camera (`browser_camera`).
    dst : Camera
        The training camera.
    xy : numpy.ndarray
        (n, 2) points in [0, 1] of the canvas width and height (x right, y down).
    means : numpy.ndarray
        (N, 3) Gaussian centres, world units.

    Returns
    -------
    numpy.ndarray
        (n, 2) float64 pixel positions (x, y) in `dst`.
    """
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    px = xy * [src.width, src.height]
    cam_pts = means @ src.R.T + src.t
    z = cam_pts[:, 2]
    front = z > 1e-6
    uv = cam_pts[front, :2] / z[front, None] * [src.K[0, 0], src.K[1, 1]] + [src.K[0, 2], src.K[1, 2]]
    lo, hi = px.min(0), px.max(0)
    pad = 0.02 * max(src.width, src.height)
    inside = np.all((uv >= lo - pad) & (uv <= hi + pad), axis=1)
    depths = z[front][inside] if inside.any() else z[front]
    depth = float(np.median(depths)) if depths.size else 1.0
    rays = np.column_stack(
        [(px[:, 0] - src.K[0, 2]) / src.K[0, 0], (px[:, 1] - src.K[1, 2]) / src.K[1, 1], np.ones(len(px))]
    )
    world = (rays * depth - src.t) @ src.R  # camera -> world: R^T (p - t)
    p = world @ dst.R.T + dst.t
    return p[:, :2] / np.maximum(p[:, 2:], 1e-9) * [dst.K[0, 0], dst.K[1, 1]] + [dst.K[0, 2], dst.K[1, 2]]
