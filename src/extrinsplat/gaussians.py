"""Gaussians: the trained 3DGS scene as plain NumPy arrays, and INRIA PLY I/O.

Conventions (see docs/concepts.md):
  means      (N, 3) float32  world positions
  quats      (N, 4) float32  rotation quaternions w, x, y, z, unit length
  scales     (N, 3) float32  linear standard deviations along the local axes (the PLY stores log)
  opacities  (N,)   float32  in (0, 1) (the PLY stores logits)
  sh         (N, K, 3) float32, K = (degree + 1)^2; sh[:, 0] is the DC term
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SH_COUNTS = {1: 0, 4: 1, 9: 2, 16: 3}  # number of SH coefficients -> degree


@dataclass(frozen=True, eq=False)
class Gaussians:
    """A set of 3D Gaussians. Arrays are stored C-contiguous float32; see the module docstring."""

    means: np.ndarray
    quats: np.ndarray
    scales: np.ndarray
    opacities: np.ndarray
    sh: np.ndarray

    def __post_init__(self) -> None:
        for name in ("means", "quats", "scales", "opacities", "sh"):
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), dtype=np.float32))
        n = self.means.shape[0] if self.means.ndim == 2 else -1
        expected = {
            "means": (n, 3),
            "quats": (n, 4),
            "scales": (n, 3),
            "opacities": (n,),
        }
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(
                    f"Gaussians.{name} must have shape {shape} (N = {n}), got {getattr(self, name).shape}"
                )
        if self.sh.ndim != 3 or self.sh.shape[0] != n or self.sh.shape[2] != 3 or self.sh.shape[1] not in SH_COUNTS:
            raise ValueError(
                f"Gaussians.sh must have shape (N, K, 3) with N = {n} and K in 1, 4, 9, 16; got {self.sh.shape}"
            )

    def __len__(self) -> int:
        return self.means.shape[0]

    @property
    def sh_degree(self) -> int:
        """Spherical-harmonics degree (0..3)."""
        return SH_COUNTS[self.sh.shape[1]]

    def subset(self, index) -> "Gaussians":
        """The Gaussians selected by `index` (an index array or a boolean mask), in that order."""
        index = np.asarray(index)
        if index.dtype == bool and index.shape != (len(self),):
            raise ValueError(f"boolean mask must have shape ({len(self)},), got {index.shape}")
        return Gaussians(
            self.means[index], self.quats[index], self.scales[index], self.opacities[index], self.sh[index]
        )

    def replace(self, **arrays) -> "Gaussians":
        """A copy with some arrays replaced, e.g. g.replace(means=new_means)."""
        fields = {name: getattr(self, name) for name in ("means", "quats", "scales", "opacities", "sh")}
        unknown = set(arrays) - set(fields)
        if unknown:
            raise TypeError(f"unknown Gaussians fields: {sorted(unknown)}")
        fields.update(arrays)
        return Gaussians(**fields)


def concatenate(parts: list[Gaussians]) -> Gaussians:
    """Join several Gaussian sets (SH degrees are padded with zeros to the largest)."""
    if not parts:
        raise ValueError("concatenate needs at least one Gaussians")
    k = max(p.sh.shape[1] for p in parts)
    sh = [np.pad(p.sh, ((0, 0), (0, k - p.sh.shape[1]), (0, 0))) for p in parts]
    return Gaussians(
        np.concatenate([p.means for p in parts]),
        np.concatenate([p.quats for p in parts]),
        np.concatenate([p.scales for p in parts]),
        np.concatenate([p.opacities for p in parts]),
        np.concatenate(sh),
    )
