"""Pictures for people: label images in distinct colours, overlays, side-by-side sheets."""

from __future__ import annotations

import numpy as np


def label_colors(labels: np.ndarray) -> np.ndarray:
    """Colour a label image, one fixed bright colour per id.

    Hues follow the golden ratio, so an id has the same colour in every view and every run.

    Parameters
    ----------
    labels : numpy.ndarray
        (H, W) integer label image; 0 is no object.

    Returns
    -------
    numpy.ndarray
        (H, W, 3) float32 RGB in [0, 1]; label 0 is black.
    """
    labels = np.asarray(labels, np.int64)
    ids = np.unique(labels)
    # Golden-ratio hues, full saturation, brightness varied a little between neighbours.
    hue = (ids * 0.6180339887) % 1.0
    value = 0.75 + 0.25 * ((ids * 7) % 3) / 2
    palette = _hsv_to_rgb(hue, np.full_like(hue, 0.85), value)
    palette[ids == 0] = 0.0
    return palette[np.searchsorted(ids, labels)].astype(np.float32)


def _hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectorised HSV -> RGB, all in [0, 1]; returns (n, 3)."""
    i = np.floor(h * 6).astype(int) % 6
    f = h * 6 - np.floor(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    table = np.stack([np.stack(c, -1) for c in [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)]])
    return table[i, np.arange(len(h))]


def overlay_labels(rgb: np.ndarray, labels: np.ndarray, opacity: float = 0.55) -> np.ndarray:
    """Blend colourised labels over an image.

    Parameters
    ----------
    rgb : numpy.ndarray
        (H, W, 3) float image in [0, 1] (values outside are clipped).
    labels : numpy.ndarray
        (H, W) integer label image; label 0 leaves the pixel as it is.
    opacity : float, optional
        Weight of the label colour in [0, 1] where a label is present.

    Returns
    -------
    numpy.ndarray
        (H, W, 3) float image in [0, 1].
    """
    colours = label_colors(labels)
    blend = np.where((labels > 0)[..., None], opacity, 0.0)
    return np.clip(rgb, 0, 1) * (1 - blend) + colours * blend


def side_by_side(images: list[np.ndarray], gap: int = 4) -> np.ndarray:
    """Place images of one height left to right, with white gaps.

    Parameters
    ----------
    images : list of numpy.ndarray
        (H, W_i, 3) float images in [0, 1], all of height H.
    gap : int, optional
        Width of the white gap between neighbours, in pixels.

    Returns
    -------
    numpy.ndarray
        (H, sum W_i + gap * (n - 1), 3) image.

    Raises
    ------
    ValueError
        If the images differ in height.
    """
    h = images[0].shape[0]
    spacer = np.ones((h, gap, 3), np.float32)
    parts = []
    for k, img in enumerate(images):
        if img.shape[0] != h:
            raise ValueError("side_by_side: images must share one height")
        parts += [img] if k == 0 else [spacer, img]
    return np.concatenate(parts, axis=1)


def stack_rows(rows: list[np.ndarray], gap: int = 4) -> np.ndarray:
    """Stack images of one width top to bottom, with white gaps.

    Parameters
    ----------
    rows : list of numpy.ndarray
        (H_i, W, 3) float images in [0, 1], all of width W.
    gap : int, optional
        Height of the white gap between neighbours, in pixels.

    Returns
    -------
    numpy.ndarray
        (sum H_i + gap * (n - 1), W, 3) image.
    """
    w = rows[0].shape[1]
    spacer = np.ones((gap, w, 3), np.float32)
    parts = []
    for k, row in enumerate(rows):
        parts += [row] if k == 0 else [spacer, row]
    return np.concatenate(parts, axis=0)
