"""The input frame of SAM-family models: images, prompts and masks between the original image and the model.

Part of the segmenter of ExtrinSplat's data preparation (CVPR 2026, Sec. 3.2); `extrinsplat.masks.sam`
runs the ONNX files and describes the export layouts. Every layout has a square input frame of
side S (1024): SAM's and transformers.js' resize the longest side to S, keeping the aspect ratio,
and pad bottom-right with zeros; SAM 2's resizes to S x S, ignoring it. Both normalise with
ImageNet's mean and standard deviation (inside the encoder for samexporter's --use-preprocess).

Coordinates given to this module follow the project convention: (x, y) in pixels of the
original image, pixel (row i, col j) centred at (j + 0.5, i + 0.5); boxes are (x0, y0, x1, y1)
pixel edges. SAM's models take pixel-index coordinates (they add 0.5 themselves), so a point
(x, y) becomes ((x - 0.5) * sx, (y - 0.5) * sy) in the model frame, with (sx, sy) the resize
factors; a box becomes its two corner pixel centres (labels 2 and 3).

Mask logits are always mapped back to the original image by us, from the low-resolution
output: SAM's official export freezes its own crop to the aspect ratio of the dummy image it was
traced with, so its full-size ``masks`` output is wrong for other aspect ratios. SAM: bilinear
to S x S, crop the unpadded (h', w'), bilinear to (H, W); SAM 2: bilinear to (H, W).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image
from scipy import sparse

from extrinsplat.io.files import to_uint8

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


class SamModelError(ValueError):
    """An ONNX file that does not fit the SAM / SAM 2 / transformers.js export layouts, or a bad prompt."""


@dataclass(frozen=True)
class ImageEmbedding:
    """The encoder's output for one image, ready for any number of decoder calls.

    Attributes
    ----------
    features : dict of str to numpy.ndarray
        Decoder input name -> float32 array (the image embeddings, and SAM 2's high-res features).
    image_size : tuple of int
        (H, W) of the original image, in pixels.
    resized : tuple of int
        (h', w'): the image's size inside the model's square input frame, in pixels.
    """

    features: dict
    image_size: tuple[int, int]
    resized: tuple[int, int]


class SamFrame:
    """Preprocessing, prompt coordinates and mask upscaling of a SAM-family model's input frame.

    The base of `extrinsplat.masks.sam.SamOnnx`, which reads the attributes below from its ONNX
    files.

    Attributes
    ----------
    layout : str
        ``"sam"``, ``"sam2"`` or ``"sam_hf"``: SAM 2 resizes to the square frame, the others keep
        the aspect ratio and pad.
    input_size : int
        S, the side of the square frame, in pixels.
    _enc_rank : int
        3 when the encoder takes the resized (h', w', 3) RGB and normalises and pads itself, 4
        when it takes the (1, 3, S, S) normalised, padded image.
    """

    layout: str
    input_size: int
    _enc_rank: int

    def resized_size(self, height: int, width: int) -> tuple[int, int]:
        """The size of an image inside the model's square input frame.

        Parameters
        ----------
        height, width : int
            Image size, in pixels.

        Returns
        -------
        tuple of int
            (h', w'), in pixels.
        """
        s = self.input_size
        if self.layout == "sam2":
            return s, s
        scale = s / max(height, width)
        return int(height * scale + 0.5), int(width * scale + 0.5)  # as SAM's ResizeLongestSide

    def to_model_coords(self, xy: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
        """Map points from project pixel coordinates to the model's input frame.

        Parameters
        ----------
        xy : numpy.ndarray
            (..., 2) float (x, y) in pixels, pixel centres at index + 0.5.
        image_size : tuple of int
            (H, W) of the image.

        Returns
        -------
        numpy.ndarray
            (..., 2) float64 coordinates in the model frame (pixel indices).
        """
        h, w = image_size
        rh, rw = self.resized_size(h, w)
        xy = np.asarray(xy, np.float64)
        return np.stack([(xy[..., 0] - 0.5) * (rw / w), (xy[..., 1] - 0.5) * (rh / h)], -1)

    def low_res_extent(self, low_res_shape: tuple[int, int], embedding: ImageEmbedding) -> tuple[int, int]:
        """The part of a low-res mask that covers the image (not the padding).

        Parameters
        ----------
        low_res_shape : tuple of int
            (h, w) of the decoder's low-res masks.
        embedding : ImageEmbedding
            The image's embedding.

        Returns
        -------
        tuple of int
            (rows, cols) of the low-res mask that cover the image.
        """
        lh, lw = low_res_shape
        if self.layout == "sam2" or (lh, lw) == embedding.image_size:
            return lh, lw
        rh, rw = embedding.resized
        s = self.input_size
        return min(lh, -(-rh * lh // s)), min(lw, -(-rw * lw // s))

    def upscale(self, low_res: np.ndarray, embedding: ImageEmbedding) -> np.ndarray:
        """Map the decoder's mask logits to the original image size.

        Bilinear with half-pixel centres, as PyTorch's interpolate(align_corners=False); SAM's
        resize-crop-resize is applied as one exact separable linear map per axis.

        Parameters
        ----------
        low_res : numpy.ndarray
            (..., h, w) float mask logits from the decoder.
        embedding : ImageEmbedding
            The image's embedding.

        Returns
        -------
        numpy.ndarray
            (..., H, W) float32 logits.
        """
        low_res = np.asarray(low_res, np.float32)
        lead, (lh, lw) = low_res.shape[:-2], low_res.shape[-2:]
        H, W = embedding.image_size
        if (lh, lw) == (H, W):
            return low_res
        my, mx = self._upscale_maps((lh, lw), embedding)
        rows, cols = my.shape[1], mx.shape[1]
        stack = low_res.reshape(-1, lh, lw)[:, :rows, :cols]
        tmp = (mx @ stack.reshape(-1, cols).T).T.reshape(len(stack), rows, W)  # along x: (n, rows, W)
        out = np.empty((len(stack), H, W), np.float32)
        for k in range(len(stack)):
            out[k] = my @ tmp[k]  # along y
        return out.reshape(*lead, H, W)

    def upscale_maps(self, low_shape: tuple[int, int], embedding: ImageEmbedding):
        """The linear map of `upscale` as sparse matrices.

        logits (H, W) = my @ low[:rows, :cols] @ mx.T, computed along x first. Every row is a
        convex combination (non-negative weights summing to 1, up to float32 rounding) of a few
        consecutive low-res samples.

        Parameters
        ----------
        low_shape : tuple of int
            (h, w) of the low-res logits.
        embedding : ImageEmbedding
            The image's embedding.

        Returns
        -------
        my, mx : scipy.sparse.csr_matrix
            (H, rows) and (W, cols) float32; the identity when the low-res shape is the image's.
        """
        if tuple(low_shape) == tuple(embedding.image_size):
            h, w = low_shape
            return sparse.identity(h, np.float32, format="csr"), sparse.identity(w, np.float32, format="csr")
        return self._upscale_maps(tuple(low_shape), embedding)

    def _upscale_maps(self, low_shape: tuple[int, int], embedding: ImageEmbedding):
        """Sparse (H, rows) and (W, cols) matrices mapping low-res logits to the image."""
        key = (low_shape, embedding.image_size, embedding.resized)
        cache = self.__dict__.setdefault("_maps", {})
        if key not in cache:
            (lh, lw), (H, W), (rh, rw) = low_shape, embedding.image_size, embedding.resized
            if self.layout != "sam2":  # to the S x S frame, crop the unpadded (rh, rw), to (H, W)
                s = self.input_size
                my = bilinear_matrix(H, rh) @ bilinear_matrix(s, lh)[:rh]
                mx = bilinear_matrix(W, rw) @ bilinear_matrix(s, lw)[:rw]
            else:
                my, mx = bilinear_matrix(H, lh), bilinear_matrix(W, lw)
            rows = int(my.indices.max()) + 1 if my.nnz else lh  # low-res rows that reach the image
            cols = int(mx.indices.max()) + 1 if mx.nnz else lw
            cache.clear()
            cache[key] = (
                my.tocsc()[:, :rows].tocsr().astype(np.float32),
                mx.tocsc()[:, :cols].tocsr().astype(np.float32),
            )
        return cache[key]

    def preprocess(self, image: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
        """The encoder's input for an image.

        Parameters
        ----------
        image : numpy.ndarray
            (H, W, 3) RGB, uint8 or float in [0, 1].

        Returns
        -------
        x : numpy.ndarray
            float32 encoder input, (1, 3, S, S) or (h', w', 3) for an encoder that normalises.
        resized : tuple of int
            (h', w'), the image's size inside the model frame.

        Raises
        ------
        SamModelError
            For an image that is not RGB.
        """
        image = _as_rgb_uint8(image)
        h, w = image.shape[:2]
        rh, rw = self.resized_size(h, w)
        resized = np.asarray(Image.fromarray(image).resize((rw, rh), Image.BILINEAR), np.float32)
        if self._enc_rank == 3:  # normalisation and padding are inside the model
            return resized, (rh, rw)
        x = (resized / 255.0 - IMAGENET_MEAN) / IMAGENET_STD  # = (x - 123.675...) / 58.395... on 0..255
        s = self.input_size
        padded = np.zeros((s, s, 3), np.float32)
        padded[:rh, :rw] = x
        return np.ascontiguousarray(padded.transpose(2, 0, 1)[None]), (rh, rw)


def prompt_arrays(*, box=None, points=None, point_labels=None) -> tuple[np.ndarray, np.ndarray]:
    """A box and/or points as SAM takes them.

    The box becomes its top-left and bottom-right pixel centres with labels 2 and 3, after the
    points.

    Parameters
    ----------
    box : array_like, optional
        (x0, y0, x1, y1) pixel edges.
    points : array_like, optional
        (N, 2) float (x, y) in pixels.
    point_labels : array_like, optional
        (N,) 1 = on the object, 0 = not (default all 1).

    Returns
    -------
    xy : numpy.ndarray
        (N', 2) float64 points in pixels.
    labels : numpy.ndarray
        (N',) float64 labels.

    Raises
    ------
    SamModelError
        For no prompt, mismatched or invalid labels, an empty box or non-finite coordinates.
    """
    xy, lab = [], []
    if points is not None:
        p = np.asarray(points, np.float64).reshape(-1, 2)
        labels = np.ones(len(p)) if point_labels is None else np.asarray(point_labels, np.float64).reshape(-1)
        if len(labels) != len(p):
            raise SamModelError(f"{len(p)} points but {len(labels)} point labels")
        if not np.isin(labels, (0, 1)).all():
            raise SamModelError(
                f"point labels must be 1 (object) or 0 (not the object), got {np.unique(labels).tolist()}"
            )
        xy.append(p)
        lab.append(labels)
    if box is not None:
        x0, y0, x1, y1 = (float(v) for v in np.asarray(box, np.float64).reshape(4))
        if not (x1 > x0 and y1 > y0):
            raise SamModelError(f"box must be (x0, y0, x1, y1) with x1 > x0 and y1 > y0, got {(x0, y0, x1, y1)}")
        xy.append(np.array([[x0 + 0.5, y0 + 0.5], [max(x1 - 0.5, x0 + 0.5), max(y1 - 0.5, y0 + 0.5)]]))
        lab.append(np.array([2.0, 3.0]))
    if not xy:
        raise SamModelError("a prompt needs a box or at least one point")
    xy, lab = np.concatenate(xy), np.concatenate(lab)
    if not np.isfinite(xy).all():
        raise SamModelError("prompt coordinates must be finite")
    return xy, lab


def _as_rgb_uint8(image) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] not in (3, 4) or image.shape[0] == 0 or image.shape[1] == 0:
        raise SamModelError(f"image must be (H, W, 3) RGB, got shape {image.shape}")
    image = image[..., :3]
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image)
    if np.issubdtype(image.dtype, np.floating):
        return to_uint8(image)
    raise SamModelError(f"image must be uint8 or float in [0, 1], got {image.dtype}")


def bilinear_matrix(n_out: int, n_in: int):
    """The matrix of 1-D bilinear resampling with half-pixel centres.

    As PyTorch's align_corners=False and OpenCV's INTER_LINEAR: source coordinate
    (i + 0.5) n_in / n_out - 0.5, clamped to the first and last sample, no antialiasing.

    Parameters
    ----------
    n_out, n_in : int
        Output and input sample counts.

    Returns
    -------
    scipy.sparse.csr_matrix
        (n_out, n_in) float64, two entries per row.
    """
    src = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
    src = np.clip(src, 0.0, n_in - 1)
    i0 = np.minimum(np.floor(src).astype(np.int64), n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1)
    w1 = src - i0
    rows = np.repeat(np.arange(n_out), 2)
    cols = np.stack([i0, i1], 1).ravel()
    vals = np.stack([1.0 - w1, w1], 1).ravel()
    return sparse.csr_matrix((vals, (rows, cols)), shape=(n_out, n_in))
