"""Cameras: pinhole views in OpenCV axes, and readers for COLMAP, 3DGS cameras.json and
nerfstudio transforms.json.

Conventions (see docs/concepts.md):
  viewmat (4, 4) float64  world -> camera, OpenCV axes (x right, y down, z forward)
  K       (3, 3) float64  intrinsics in pixels; pixel (row i, col j) is centred at u = j + 0.5, v = i + 0.5
  width, height  int      image size in pixels
  name    str             image file stem
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Camera:
    """One pinhole view. See the module docstring for the conventions."""

    viewmat: np.ndarray
    K: np.ndarray
    width: int
    height: int
    name: str = ""
    image_path: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        viewmat = np.array(self.viewmat, dtype=np.float64)
        K = np.array(self.K, dtype=np.float64)
        if viewmat.shape != (4, 4) or K.shape != (3, 3):
            raise ValueError(f"Camera {self.name!r}: viewmat must be 4x4 and K 3x3, got {viewmat.shape}, {K.shape}")
        if not (np.isfinite(viewmat).all() and np.isfinite(K).all()):
            raise ValueError(f"Camera {self.name!r}: viewmat and K must be finite")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"Camera {self.name!r}: width and height must be positive, got {self.width}x{self.height}")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"Camera {self.name!r}: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
        object.__setattr__(self, "viewmat", viewmat)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # -- derived quantities -------------------------------------------------------------
    @property
    def R(self) -> np.ndarray:
        """(3, 3) world -> camera rotation."""
        return self.viewmat[:3, :3]

    @property
    def t(self) -> np.ndarray:
        """(3,) world -> camera translation."""
        return self.viewmat[:3, 3]

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates."""
        return -self.R.T @ self.t

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    # -- constructors and transforms ----------------------------------------------------
    def scaled(self, width: int, height: int) -> "Camera":
        """The same view at another image size (intrinsics scaled per axis)."""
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
    ) -> "Camera":
        """A camera at `eye` looking at `target`, with `up` pointing up in the image (y down)."""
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
        """Project world points (M, 3) -> (pixel coords (M, 2) as (u, v), depth z (M,))."""
        points = np.asarray(points, dtype=np.float64)
        cam = points @ self.R.T + self.t
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * cam[:, 0] / z + self.cx
            v = self.fy * cam[:, 1] / z + self.cy
        return np.stack([u, v], axis=1), z
