"""Gaussians: the trained 3DGS scene as plain NumPy arrays, and the opacity and scale encodings.

Conventions (see docs/concepts.md):
  means      (N, 3) float32  world positions
  quats      (N, 4) float32  rotation quaternions w, x, y, z, unit length
  scales     (N, 3) float32  linear standard deviations along the local axes (a PLY stores log)
  opacities  (N,)   float32  in (0, 1) (a PLY stores logits)
  sh         (N, K, 3) float32, K = (degree + 1)^2; sh[:, 0] is the DC term

The conversions between the stored encodings (logits, log-scales) and these values are exact
in one direction: opacity_from_logit and scale_from_log compute sigmoid and exp in float64 and
round to float32; logit_from_opacity and log_from_scale do not compute logit or log but search
the float32 numbers for the smallest one that maps nearest to the value, so a value that came
from a float32 encoding gets one back that maps to it bit for bit. INRIA PLY reading and writing
is extrinsplat.io.ply.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SH_COUNTS = {1: 0, 4: 1, 9: 2, 16: 3}  # number of SH coefficients -> degree
# The degree-0 real SH basis constant, 1 / (2 sqrt(pi)): colour = 0.5 + SH_C0 * sh[:, 0] (INRIA 3DGS).
SH_C0 = 0.28209479177387814

_LOGIT_RANGE = (-120.0, 120.0)  # sigmoid rounds to exactly 0.0 / 1.0 in float32 at these ends
_LOG_SCALE_RANGE = (-120.0, 89.0)  # exp rounds to 0.0 at the low end, overflows at the high end


@dataclass(frozen=True, eq=False)
class Gaussians:
    """A set of N 3D Gaussians, stored as read-only C-contiguous float32 arrays.

    Frozen: edits make new Gaussians (`replace`, `subset`, extrinsplat.edit), so the values
    checked here stay those used. An argument that already is contiguous float32 is shared.

    Parameters
    ----------
    means : array_like, shape (N, 3)
        World positions, world units.
    quats : array_like, shape (N, 4)
        Rotation quaternions w, x, y, z; not zero (unit length expected, not enforced).
    scales : array_like, shape (N, 3)
        Linear standard deviations along the local axes, world units, >= 0.
    opacities : array_like, shape (N,)
        Opacities in [0, 1] (not logits).
    sh : array_like, shape (N, K, 3)
        Spherical-harmonics coefficients per colour channel, K = (degree + 1)^2 in 1, 4, 9, 16;
        ``sh[:, 0]`` is the DC term.

    Raises
    ------
    ValueError
        Wrong shapes, NaN/inf values, negative scales, opacities outside [0, 1], or zero
        quaternions.
    """

    means: np.ndarray
    quats: np.ndarray
    scales: np.ndarray
    opacities: np.ndarray
    sh: np.ndarray

    def __post_init__(self) -> None:
        for name in ("means", "quats", "scales", "opacities", "sh"):
            # Read-only views: values are checked once, here, and caches (the GPU's uploaded
            # copy) may key on the arrays.
            array = np.ascontiguousarray(getattr(self, name), dtype=np.float32).view()
            array.setflags(write=False)
            object.__setattr__(self, name, array)
        n = self.means.shape[0] if self.means.ndim == 2 else -1
        expected = {
            "means": (n, 3),
            "quats": (n, 4),
            "scales": (n, 3),
            "opacities": (n,),
        }
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"Gaussians.{name} must have shape {shape} (N = {n}), got {getattr(self, name).shape}")
        if self.sh.ndim != 3 or self.sh.shape[0] != n or self.sh.shape[2] != 3 or self.sh.shape[1] not in SH_COUNTS:
            raise ValueError(
                f"Gaussians.sh must have shape (N, K, 3) with N = {n} and K in 1, 4, 9, 16; got {self.sh.shape}"
            )
        self._check_values()

    def _check_values(self) -> None:
        """Raise ValueError for values the rasterizer would turn into silent garbage.

        Those are NaN/inf, negative scales, opacities outside [0, 1] and zero quaternions; a PLY
        cannot hold them either.
        """
        for name in ("means", "quats", "scales", "opacities", "sh"):
            bad = int(np.count_nonzero(~np.isfinite(getattr(self, name))))
            if bad:
                raise ValueError(f"Gaussians.{name} has {bad} NaN/inf values")
        if len(self) == 0:
            return
        if self.scales.min() < 0:
            raise ValueError(f"Gaussians.scales must be >= 0 (linear, not log), got min {self.scales.min():g}")
        if self.opacities.min() < 0 or self.opacities.max() > 1:
            raise ValueError(
                "Gaussians.opacities must be in [0, 1] (not logits), got "
                f"[{self.opacities.min():g}, {self.opacities.max():g}]"
            )
        zero = int(np.count_nonzero(~np.any(self.quats, axis=1)))
        if zero:
            raise ValueError(f"Gaussians.quats has {zero} zero quaternions")

    def __len__(self) -> int:
        return self.means.shape[0]

    @property
    def sh_degree(self) -> int:
        """Spherical-harmonics degree (0..3)."""
        return SH_COUNTS[self.sh.shape[1]]

    def subset(self, index) -> Gaussians:
        """The Gaussians selected by `index`, in that order.

        Parameters
        ----------
        index : array_like
            Integer indices (M,) or a boolean mask (N,).

        Returns
        -------
        Gaussians
            M Gaussians (or as many as the mask selects).

        Raises
        ------
        ValueError
            A boolean mask whose shape is not (N,).
        IndexError
            An index out of range.
        """
        index = np.asarray(index)
        if index.dtype == bool and index.shape != (len(self),):
            raise ValueError(f"boolean mask must have shape ({len(self)},), got {index.shape}")
        return Gaussians(
            self.means[index], self.quats[index], self.scales[index], self.opacities[index], self.sh[index]
        )

    def replace(self, **arrays) -> Gaussians:
        """A copy with some arrays replaced, e.g. ``g.replace(means=new_means)``.

        Parameters
        ----------
        **arrays : array_like
            New values for any of means, quats, scales, opacities, sh (shapes as for the
            constructor).

        Returns
        -------
        Gaussians
            Checked again, as by the constructor.

        Raises
        ------
        TypeError
            A name that is not a Gaussians field.
        ValueError
            The new arrays fail the constructor's checks.
        """
        fields = {name: getattr(self, name) for name in ("means", "quats", "scales", "opacities", "sh")}
        unknown = set(arrays) - set(fields)
        if unknown:
            raise TypeError(f"unknown Gaussians fields: {sorted(unknown)}")
        fields.update(arrays)
        return Gaussians(**fields)


def concatenate(parts: list[Gaussians]) -> Gaussians:
    """Join several Gaussian sets, in order.

    Parameters
    ----------
    parts : list of Gaussians
        At least one set.

    Returns
    -------
    Gaussians
        All Gaussians of `parts`; SH coefficients padded with zeros to the largest degree.

    Raises
    ------
    ValueError
        `parts` is empty.
    """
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


def opacity_from_logit(logits: np.ndarray) -> np.ndarray:
    """Opacities from logits: the sigmoid, computed in float64 and rounded to float32.

    Numerically stable for any finite logit, without warnings. After rounding to float32,
    logits above 17.33 give exactly 1.0 and logits below about -104 give exactly 0.0.

    Parameters
    ----------
    logits : array_like
        Any shape; taken as float32 first.

    Returns
    -------
    ndarray, float32
        Same shape, in [0, 1].
    """
    x = np.asarray(logits, dtype=np.float32).astype(np.float64)
    e = np.exp(-np.abs(x))  # in (0, 1]: never overflows
    return np.where(x >= 0, 1.0 / (1.0 + e), e / (1.0 + e)).astype(np.float32)


def scale_from_log(log_scales: np.ndarray) -> np.ndarray:
    """Linear scales from natural-log scales: exp, computed in float64 and rounded to float32.

    Parameters
    ----------
    log_scales : array_like
        Any shape; taken as float32 first.

    Returns
    -------
    ndarray, float32
        Same shape, >= 0; inf where a log-scale is above about 88.72 (float32 overflows).
    """
    x = np.asarray(log_scales, dtype=np.float32).astype(np.float64)
    with np.errstate(over="ignore"):
        return np.exp(x).astype(np.float32)


def logit_from_opacity(opacities: np.ndarray) -> np.ndarray:
    """Float32 logits that `opacity_from_logit` maps to `opacities`, or nearest to them.

    Among the float32 logits giving the nearest opacity it returns the smallest, so the result
    depends only on that opacity.

    Parameters
    ----------
    opacities : array_like
        Any shape, in [0, 1]; taken as float32 first.

    Returns
    -------
    ndarray, float32
        Same shape, finite, in [-120, 120]: 1.0 gives about 17.33, 0.0 gives -120.
    """
    return _float32_preimage(opacity_from_logit, opacities, *_LOGIT_RANGE)


def log_from_scale(scales: np.ndarray) -> np.ndarray:
    """Float32 log-scales that `scale_from_log` maps to `scales`, or nearest to them.

    Like `logit_from_opacity`: the smallest float32 among those giving the nearest scale.

    Parameters
    ----------
    scales : array_like
        Any shape, finite and >= 0; taken as float32 first.

    Returns
    -------
    ndarray, float32
        Same shape, in [-120, 89]: 0.0 gives -120.
    """
    return _float32_preimage(scale_from_log, scales, *_LOG_SCALE_RANGE)


def _float32_to_key(x: np.ndarray) -> np.ndarray:
    """Map float32 values to int64 keys in the same order (consecutive floats, consecutive keys)."""
    bits = np.asarray(x, dtype=np.float32).view(np.int32).astype(np.int64)
    return np.where(bits >= 0, bits, -(bits & 0x7FFFFFFF))


def _key_to_float32(key: np.ndarray) -> np.ndarray:
    """Inverse of _float32_to_key (key 0 gives +0.0)."""
    bits = np.where(key >= 0, key, (-key) | 0x80000000)
    return bits.astype(np.uint32).view(np.float32)


def _smallest_key_reaching(forward, target: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Per target: the key of the smallest float32 x in [lo, hi] with forward(x) >= target.

    `forward` must be non-decreasing and forward(hi) >= every target (bisection on keys).
    """
    klo = np.full(target.shape, _float32_to_key(np.float32(lo)), dtype=np.int64)
    khi = np.full(target.shape, _float32_to_key(np.float32(hi)), dtype=np.int64)
    while np.any(klo < khi):
        mid = (klo + khi) // 2
        reached = forward(_key_to_float32(mid)) >= target
        khi = np.where(reached, mid, khi)
        klo = np.where(reached, klo, mid + 1)
    return klo


def _float32_preimage(forward, values, lo: float, hi: float) -> np.ndarray:
    """Per value: the smallest float32 x in [lo, hi] whose forward(x) is nearest the value.

    forward: float32 array -> float32 array, non-decreasing, forward(hi) >= every value.
    """
    target = np.asarray(values, dtype=np.float32).reshape(-1)
    above = _smallest_key_reaching(forward, target, lo, hi)
    below = np.maximum(above - 1, _float32_to_key(np.float32(lo)))
    err_above = np.abs(forward(_key_to_float32(above)).astype(np.float64) - target)
    err_below = np.abs(forward(_key_to_float32(below)).astype(np.float64) - target)
    key = np.where(err_below < err_above, below, above)
    # `below` is the nearest but perhaps not the smallest x giving its value: search again.
    redo = err_below < err_above
    if np.any(redo):
        reached = forward(_key_to_float32(key[redo]))
        key[redo] = _smallest_key_reaching(forward, reached, lo, hi)
    return _key_to_float32(key).reshape(np.shape(values))
