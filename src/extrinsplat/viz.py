"""Pictures for people: label images in distinct colours, overlays, side-by-side sheets."""

from __future__ import annotations

import numpy as np


def label_colors(labels: np.ndarray) -> np.ndarray:
    """(H, W) integer labels -> (H, W, 3) float32 colours; 0 is black, every other id gets a
    fixed bright colour (the same id has the same colour in every view and every run)."""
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
    """Colourised labels blended over an image (H, W, 3) in [0, 1]; label 0 leaves it as is."""
    colours = label_colors(labels)
    blend = np.where((labels > 0)[..., None], opacity, 0.0)
    return np.clip(rgb, 0, 1) * (1 - blend) + colours * blend


def side_by_side(images: list[np.ndarray], gap: int = 4) -> np.ndarray:
    """Images (H, W, 3) of one height, left to right with white gaps."""
    h = images[0].shape[0]
    spacer = np.ones((h, gap, 3), np.float32)
    parts = []
    for k, img in enumerate(images):
        if img.shape[0] != h:
            raise ValueError("side_by_side: images must share one height")
        parts += [img] if k == 0 else [spacer, img]
    return np.concatenate(parts, axis=1)


def stack_rows(rows: list[np.ndarray], gap: int = 4) -> np.ndarray:
    """Rows (H, W, 3) of one width, top to bottom with white gaps."""
    w = rows[0].shape[1]
    spacer = np.ones((gap, w, 3), np.float32)
    parts = []
    for k, row in enumerate(rows):
        parts += [row] if k == 0 else [spacer, row]
    return np.concatenate(parts, axis=0)
