"""The pinhole camera every stage uses, its size limits, and resizing.

Conventions (see docs/concepts.md):
  viewmat (4, 4) float64  world -> camera, OpenCV axes (x right, y down, z forward)
  K       (3, 3) float64  intrinsics in pixels; pixel (row i, col j) is centred at u = j + 0.5, v = i + 0.5
  width, height  int      image size in pixels
  name    str             image file stem
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

# The largest image side accepted (pixels): larger sizes in a camera file are damage, and the
# rasterizer would try to allocate them.
MAX_IMAGE_SIDE = 1 << 16
MAX_PIXELS = 1 << 28  # 16384 x 16384

# File suffixes taken as images when camera files name images without their extension.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".JPG", ".JPEG", ".PNG", ".tif", ".tiff", ".bmp", ".webp", ".exr")


class CameraFormatError(ValueError):
    """A camera file is missing, malformed, or uses a camera model this library cannot use."""


@dataclass(frozen=True, eq=False)
class Camera:
    """One pinhole view in OpenCV axes.

    Parameters
    ----------
    viewmat : array_like, shape (4, 4)
        World -> camera transform (x right, y down, z forward), stored as float64; finite.
    K : array_like, shape (3, 3)
        Intrinsics in pixels, stored as float64; finite, with positive focal lengths. Pixel
        (row i, col j) is centred at u = j + 0.5, v = i + 0.5.
    width, height : int
        Image size in pixels: whole numbers in 1..MAX_IMAGE_SIDE, at most MAX_PIXELS in all.
    name : str, optional
        Image file stem, e.g. ``"frame_0001"`` for ``images/frame_0001.jpg``; no NUL or other
        control characters.
    image_path : str or None, optional
        Path of the image file when it is known; not compared.

    Raises
    ------
    ValueError
        Wrong shapes, non-finite values, a size that is not whole or out of range, a focal
        length that is not positive, or a name with NUL or control characters; the message
        names the camera.
    """

    viewmat: np.ndarray
    K: np.ndarray
    width: int
    height: int
    name: str = ""
    image_path: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or any(ord(ch) < 32 or ord(ch) == 127 for ch in self.name):
            # the name becomes part of file names (renders, key views): NUL cuts a path short
            raise ValueError(f"Camera {self.name!r}: a name must be text without NUL or control characters")
        viewmat = np.array(self.viewmat, dtype=np.float64)
        K = np.array(self.K, dtype=np.float64)
        if viewmat.shape != (4, 4) or K.shape != (3, 3):
            raise ValueError(f"Camera {self.name!r}: viewmat must be 4x4 and K 3x3, got {viewmat.shape}, {K.shape}")
        if not (np.isfinite(viewmat).all() and np.isfinite(K).all()):
            raise ValueError(f"Camera {self.name!r}: viewmat and K must be finite")
        if int(self.width) != self.width or int(self.height) != self.height:
            raise ValueError(
                f"Camera {self.name!r}: width and height must be whole pixels, got {self.width}x{self.height}"
            )
        if not (0 < int(self.width) <= MAX_IMAGE_SIDE and 0 < int(self.height) <= MAX_IMAGE_SIDE):
            raise ValueError(
                f"Camera {self.name!r}: width and height must be in 1..{MAX_IMAGE_SIDE} pixels, "
                f"got {self.width}x{self.height}"
            )
        if int(self.width) * int(self.height) > MAX_PIXELS:
            raise ValueError(f"Camera {self.name!r}: {self.width}x{self.height} is more than {MAX_PIXELS:,} pixels")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"Camera {self.name!r}: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
        object.__setattr__(self, "viewmat", viewmat)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # -- derived quantities -------------------------------------------------------------
    @property
    def R(self) -> np.ndarray:
        """(3, 3) float64 world -> camera rotation (a view of `viewmat`)."""
        return self.viewmat[:3, :3]

    @property
    def t(self) -> np.ndarray:
        """(3,) float64 world -> camera translation, in world units (a view of `viewmat`)."""
        return self.viewmat[:3, 3]

    @property
    def center(self) -> np.ndarray:
        """(3,) float64 camera centre in world coordinates: -Rᵀ t."""
        return -self.R.T @ self.t

    @property
    def fx(self) -> float:
        """Horizontal focal length in pixels, K[0, 0]."""
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        """Vertical focal length in pixels, K[1, 1]."""
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        """Principal point u in pixels, K[0, 2]."""
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        """Principal point v in pixels, K[1, 2]."""
        return float(self.K[1, 2])

    # -- constructors and transforms ----------------------------------------------------
    def scaled(self, width: int, height: int) -> Camera:
        """The same view at another image size.

        Parameters
        ----------
        width, height : int
            The new image size in pixels.

        Returns
        -------
        Camera
            Same pose, name and image path; the rows of K scaled by width / self.width and
            height / self.height (so the principal point keeps its relative position).

        Raises
        ------
        ValueError
            The new size is not a valid camera size.
        """
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0] *= sx
        K[1] *= sy
        return Camera(self.viewmat, K, width, height, self.name, self.image_path)

    @classmethod
    def look_at(
        cls,
        eye,
        target,
        up=(0.0, 0.0, 1.0),
        *,
        width: int = 640,
        height: int = 480,
        fov_x_deg: float = 60.0,
        name: str = "",
    ) -> Camera:
        """A camera at `eye` looking at `target`, with `up` pointing up in the image.

        Parameters
        ----------
        eye, target : array_like, shape (3,)
            Camera centre and the point it looks at, world coordinates.
        up : array_like, shape (3,), optional
            World direction that appears up in the image (image y points down). Default +z.
        width, height : int, optional
            Image size in pixels.
        fov_x_deg : float, optional
            Horizontal field of view in degrees; fx = fy = width / (2 tan(fov_x / 2)).
        name : str, optional
            Camera name.

        Returns
        -------
        Camera
            With the principal point at the image centre (width / 2, height / 2).

        Raises
        ------
        ValueError
            `eye` and `target` coincide, or `up` is parallel to the viewing direction.
        """
        eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
        forward = target - eye
        if np.linalg.norm(forward) == 0:
            raise ValueError("look_at: eye and target coincide")
        z = forward / np.linalg.norm(forward)
        x = np.cross(z, up)
        if np.linalg.norm(x) < 1e-9:
            raise ValueError("look_at: up is parallel to the viewing direction")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)  # points down in the image
        R = np.stack([x, y, z])
        viewmat = np.eye(4)
        viewmat[:3, :3] = R
        viewmat[:3, 3] = -R @ eye
        f = 0.5 * width / np.tan(np.radians(fov_x_deg) / 2)
        K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
        return cls(viewmat, K, width, height, name)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points into the image.

        Parameters
        ----------
        points : array_like, shape (M, 3)
            World coordinates.

        Returns
        -------
        uv : ndarray, shape (M, 2), float64
            Pixel coordinates (u, v); inf or NaN for points at depth 0.
        z : ndarray, shape (M,), float64
            Depth along the optical axis, world units (negative behind the camera).
        """
        points = np.asarray(points, dtype=np.float64)
        cam = points @ self.R.T + self.t
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * cam[:, 0] / z + self.cx
            v = self.fy * cam[:, 1] / z + self.cy
        return np.stack([u, v], axis=1), z


def scale_cameras(cameras: Sequence[Camera], factor_or_size) -> list[Camera]:
    """Cameras at another image size.

    Parameters
    ----------
    cameras : sequence of Camera
        The cameras to resize.
    factor_or_size : float or (int, int)
        A factor (e.g. 0.25: each size becomes max(1, round(size * factor)), as 3DGS does for
        ``-r 4``), or a (width, height) in pixels applied to every camera.

    Returns
    -------
    list of Camera
        In the same order; intrinsics scaled per axis with the actual size ratio (see
        `Camera.scaled`).

    Raises
    ------
    ValueError
        The factor is not positive, or a resulting size is not a valid camera size.
    """
    if isinstance(factor_or_size, (tuple, list)):
        width, height = (int(v) for v in factor_or_size)
        return [c.scaled(width, height) for c in cameras]
    factor = float(factor_or_size)
    if not factor > 0:
        raise ValueError(f"scale_cameras: factor must be positive, got {factor_or_size!r}")
    return [c.scaled(max(1, round(c.width * factor)), max(1, round(c.height * factor))) for c in cameras]
