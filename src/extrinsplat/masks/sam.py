"""SAM-family segmentation through onnxruntime, from user-supplied ONNX files.

Two export layouts are understood; the layout is read from the decoder's input names:

``"sam"``   Segment Anything's official decoder export (``scripts/export_onnx_model.py``), also
            used by MobileSAM and by EfficientSAM exports to the SAM decoder layout.
            Decoder inputs: image_embeddings (1,256,64,64), point_coords (1,N,2), point_labels
            (1,N), mask_input (1,1,256,256), has_mask_input (1,), orig_im_size (2,); outputs:
            masks, iou_predictions (1,M), low_res_masks (1,M,256,256), M = 4 (token 0 = the
            single-mask output, 1..3 = the three multimask outputs) or 1 when exported with
            ``--return-single-mask``. Encoder: one input, either (1,3,1024,1024) normalised and
            padded by us, or (h,w,3) resized RGB with the normalisation inside (samexporter's
            ``--use-preprocess``); one output, the image embeddings.
            Preprocessing: resize the longest side to 1024 (PIL bilinear, as SAM's
            ResizeLongestSide), normalise with ImageNet mean/std on 0..255, pad bottom-right
            with zeros to 1024x1024.
``"sam2"``  SAM 2's common export (samexporter, ONNX-SAM2): encoder input image (1,3,1024,1024),
            outputs high_res_feats_0 (1,32,256,256), high_res_feats_1 (1,64,128,128),
            image_embed (1,256,64,64); decoder inputs image_embed, high_res_feats_0,
            high_res_feats_1, point_coords (B,N,2), point_labels (B,N), mask_input
            (B,1,256,256), has_mask_input (B,) [, orig_im_size]; outputs masks (B,3,256,256)
            and iou_predictions (B,3). Preprocessing: resize to 1024x1024 ignoring the aspect
            ratio, ImageNet mean/std on [0, 1]; coordinates scaled by 1024/W and 1024/H.

Coordinates given to this module follow the project convention: (x, y) in pixels of the
original image, pixel (row i, col j) centred at (j + 0.5, i + 0.5); boxes are (x0, y0, x1, y1)
pixel edges. SAM's models take pixel-index coordinates (they add 0.5 themselves), so a point
(x, y) becomes ((x - 0.5) * sx, (y - 0.5) * sy) in the model frame, with (sx, sy) the resize
factors; a box becomes its two corner pixel centres (labels 2 and 3).

Mask logits are always mapped back to the original image by us, from the low-resolution
output: SAM's official export freezes its own crop to the aspect ratio of the dummy image it was
traced with, so its full-size ``masks`` output is wrong for other aspect ratios. SAM: bilinear
to 1024x1024, crop the unpadded (h', w'), bilinear to (H, W); SAM 2: bilinear to (H, W).

    model = SamOnnx("sam_vit_b.encoder.onnx", "sam_vit_b.decoder.onnx")
    emb = model.embed(rgb)                                  # (H, W, 3) uint8 RGB
    masks, scores = model.segment(emb, box=(120, 40, 300, 260))
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SAM_DECODER_INPUTS = ("image_embeddings", "point_coords", "point_labels", "mask_input", "has_mask_input", "orig_im_size")
SAM2_DECODER_INPUTS = (
    "image_embed", "high_res_feats_0", "high_res_feats_1",
    "point_coords", "point_labels", "mask_input", "has_mask_input",
)  # fmt: skip
SAM2_OPTIONAL_INPUTS = ("orig_im_size",)
SAM2_FEATURES = ("image_embed", "high_res_feats_0", "high_res_feats_1")
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
_ONNX_DTYPES = {
    "tensor(float)": np.float32, "tensor(double)": np.float64, "tensor(float16)": np.float16,
    "tensor(int64)": np.int64, "tensor(int32)": np.int32,
}  # fmt: skip


class SamModelError(ValueError):
    """An ONNX file that does not fit the SAM / SAM 2 export layouts, or a bad prompt."""


@dataclass(frozen=True)
class ImageEmbedding:
    """The encoder's output for one image, ready for any number of decoder calls.

    features    decoder input name -> array (the image embeddings, and SAM 2's high-res features)
    image_size  (H, W) of the original image in pixels
    resized     (h', w'): the image's size inside the model's square input frame
    """

    features: dict
    image_size: tuple[int, int]
    resized: tuple[int, int]


@dataclass(frozen=True)
class MaskPrediction:
    """Masks for one prompt, best first.

    masks      (M, H, W) bool at the original image size (logits > 0)
    scores     (M,) float32 predicted IoU
    low_res    (M, h, w) float32 low-resolution logits (usable as the next call's mask_input)
    """

    masks: np.ndarray
    scores: np.ndarray
    low_res: np.ndarray


def _session(path, providers, threads):
    import onnxruntime as ort

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such ONNX file")
    options = ort.SessionOptions()
    if threads:
        options.intra_op_num_threads = int(threads)
    options.log_severity_level = 3
    try:
        return ort.InferenceSession(os.fspath(path), options, providers=providers or ["CPUExecutionProvider"])
    except Exception as error:  # onnxruntime raises its own exception types
        raise SamModelError(f"{path}: onnxruntime cannot load it: {error}") from None


def _dim(d):
    """A declared dimension as int, or None when symbolic/unknown."""
    return d if isinstance(d, int) and d > 0 else None


def _layout_of(decoder_path, names: set[str]) -> str:
    """'sam' or 'sam2' from the decoder's input names, or a SamModelError naming what differs."""
    if set(SAM_DECODER_INPUTS) == names:
        return "sam"
    if set(SAM2_DECODER_INPUTS) <= names <= set(SAM2_DECODER_INPUTS) | set(SAM2_OPTIONAL_INPUTS):
        return "sam2"
    if {"batched_point_coords", "batched_point_labels"} & names:
        raise SamModelError(
            f"{decoder_path}: this is EfficientSAM's own decoder layout (batched_point_coords); "
            "export EfficientSAM with the SAM decoder layout (image_embeddings, point_coords, ...) instead"
        )
    expected = SAM2_DECODER_INPUTS if "image_embed" in names else SAM_DECODER_INPUTS
    family = "SAM 2" if expected is SAM2_DECODER_INPUTS else "SAM"
    missing = sorted(set(expected) - names)
    unexpected = sorted(names - set(expected) - (set(SAM2_OPTIONAL_INPUTS) if expected is SAM2_DECODER_INPUTS else set()))
    raise SamModelError(
        f"{decoder_path}: not a {family} decoder export: missing inputs {missing}, unexpected inputs {unexpected} "
        f"(expected {list(expected)})"
    )


class SamOnnx:
    """A SAM-family encoder + decoder pair of ONNX files (see the module docstring)."""

    def __init__(self, encoder_path, decoder_path, *, providers=None, threads: int | None = None):
        self.encoder_path, self.decoder_path = Path(encoder_path), Path(decoder_path)
        self.encoder = _session(encoder_path, providers, threads)
        self.decoder = _session(decoder_path, providers, threads)
        self._dec_inputs = {i.name: i for i in self.decoder.get_inputs()}
        self.layout = _layout_of(self.decoder_path, set(self._dec_inputs))
        self._check_outputs()
        self._check_encoder()

    # -- reading the files ----------------------------------------------------------------
    def _check_outputs(self) -> None:
        outputs = {o.name: o for o in self.decoder.get_outputs()}
        if "iou_predictions" not in outputs:
            raise SamModelError(f"{self.decoder_path}: decoder has no 'iou_predictions' output (outputs: {sorted(outputs)})")
        self._mask_output = "low_res_masks" if "low_res_masks" in outputs else "masks"
        if self._mask_output not in outputs:
            raise SamModelError(f"{self.decoder_path}: decoder has neither 'low_res_masks' nor 'masks' output (outputs: {sorted(outputs)})")
        shape = outputs["iou_predictions"].shape
        self.n_masks = _dim(shape[-1]) if len(shape) == 2 else None  # masks per prompt: 1, 3 or 4
        mask_shape = self._dec_inputs["mask_input"].shape
        if len(mask_shape) != 4:
            raise SamModelError(f"{self.decoder_path}: mask_input must have 4 dimensions, got shape {mask_shape}")
        self.low_res_size = _dim(mask_shape[2]) or 256
        pc = self._dec_inputs["point_coords"].shape
        if len(pc) != 3:
            raise SamModelError(f"{self.decoder_path}: point_coords must be (batch, points, 2), got shape {pc}")
        self.max_batch = _dim(pc[0])  # None: any number of prompts per call
        self.fixed_points = _dim(pc[1])  # None: any number of points per prompt

    def _check_encoder(self) -> None:
        inputs, outputs = self.encoder.get_inputs(), [o.name for o in self.encoder.get_outputs()]
        if len(inputs) != 1:
            raise SamModelError(f"{self.encoder_path}: an encoder takes one image input, this one takes {[i.name for i in inputs]}")
        shape = inputs[0].shape
        self._enc_input, self._enc_rank = inputs[0].name, len(shape)
        if self._enc_rank == 4 and _dim(shape[1]) not in (3, None):
            raise SamModelError(f"{self.encoder_path}: image input {self._enc_input!r} must be (1,3,S,S), got {shape}")
        if self._enc_rank not in (3, 4) or (self._enc_rank == 3 and self.layout == "sam2"):
            raise SamModelError(f"{self.encoder_path}: unsupported image input shape {shape} for a {self.layout} encoder")
        self.input_size = (_dim(shape[2]) if self._enc_rank == 4 else None) or 1024
        if self.layout == "sam2":
            missing = [n for n in SAM2_FEATURES if n not in outputs]
            if missing:
                raise SamModelError(f"{self.encoder_path}: SAM 2 encoder lacks outputs {missing} (has {outputs})")
            self._features = {n: n for n in SAM2_FEATURES}
        elif "image_embeddings" in outputs:
            self._features = {"image_embeddings": "image_embeddings"}
        elif len(outputs) == 1:
            self._features = {"image_embeddings": outputs[0]}
        else:
            raise SamModelError(f"{self.encoder_path}: SAM encoder needs one output (the image embeddings), has {outputs}")
        enc_shapes = {o.name: o.shape for o in self.encoder.get_outputs()}
        for dec_name, enc_name in self._features.items():
            a, b = enc_shapes[enc_name], self._dec_inputs[dec_name].shape
            if len(a) != len(b) or any(_dim(x) and _dim(y) and x != y for x, y in zip(a, b)):
                raise SamModelError(
                    f"{self.encoder_path} / {self.decoder_path}: encoder output {enc_name!r} has shape {a}, "
                    f"the decoder's input {dec_name!r} expects {b}: these files do not belong together"
                )

    # -- frames -----------------------------------------------------------------------------
    def resized_size(self, height: int, width: int) -> tuple[int, int]:
        """(h', w') of an (height, width) image inside the model's square input frame."""
        s = self.input_size
        if self.layout == "sam2":
            return s, s
        scale = s / max(height, width)
        return int(height * scale + 0.5), int(width * scale + 0.5)  # as SAM's ResizeLongestSide

    def to_model_coords(self, xy: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
        """(..., 2) points in project pixel coordinates -> the model's input frame (pixel indices)."""
        h, w = image_size
        rh, rw = self.resized_size(h, w)
        xy = np.asarray(xy, np.float64)
        return np.stack([(xy[..., 0] - 0.5) * (rw / w), (xy[..., 1] - 0.5) * (rh / h)], -1)

    def low_res_extent(self, low_res_shape: tuple[int, int], embedding: ImageEmbedding) -> tuple[int, int]:
        """(rows, cols) of a low-res mask of shape (h, w) that cover the image (not the padding)."""
        lh, lw = low_res_shape
        if self.layout != "sam" or (lh, lw) == embedding.image_size:
            return lh, lw
        rh, rw = embedding.resized
        s = self.input_size
        return min(lh, -(-rh * lh // s)), min(lw, -(-rw * lw // s))

    def upscale(self, low_res: np.ndarray, embedding: ImageEmbedding) -> np.ndarray:
        """(..., h, w) mask logits from the decoder -> (..., H, W) float32 at the original size.

        Bilinear with half-pixel centres, as PyTorch's interpolate(align_corners=False); SAM's
        resize-crop-resize is applied as one exact separable linear map per axis."""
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
        """The linear map of upscale() as sparse float32 CSR matrices (my (H, rows), mx (W, cols)):
        logits (H, W) = my @ low[:rows, :cols] @ mx.T, computed along x first. Every row is a
        convex combination (non-negative weights summing to 1, up to float32 rounding) of a few
        consecutive low-res samples. The identity when the low-res shape is the image's."""
        if tuple(low_shape) == tuple(embedding.image_size):
            from scipy import sparse

            h, w = low_shape
            return sparse.identity(h, np.float32, format="csr"), sparse.identity(w, np.float32, format="csr")
        return self._upscale_maps(tuple(low_shape), embedding)

    def _upscale_maps(self, low_shape: tuple[int, int], embedding: ImageEmbedding):
        """Sparse (H, rows) and (W, cols) matrices mapping low-res logits to the image."""
        key = (low_shape, embedding.image_size, embedding.resized)
        cache = self.__dict__.setdefault("_maps", {})
        if key not in cache:
            (lh, lw), (H, W), (rh, rw) = low_shape, embedding.image_size, embedding.resized
            if self.layout == "sam":  # to the S x S frame, crop the unpadded (rh, rw), to (H, W)
                s = self.input_size
                my = bilinear_matrix(H, rh) @ bilinear_matrix(s, lh)[:rh]
                mx = bilinear_matrix(W, rw) @ bilinear_matrix(s, lw)[:rw]
            else:
                my, mx = bilinear_matrix(H, lh), bilinear_matrix(W, lw)
            rows = int(my.indices.max()) + 1 if my.nnz else lh  # low-res rows that reach the image
            cols = int(mx.indices.max()) + 1 if mx.nnz else lw
            cache.clear()
            cache[key] = (my.tocsc()[:, :rows].tocsr().astype(np.float32), mx.tocsc()[:, :cols].tocsr().astype(np.float32))
        return cache[key]

    # -- encoder ----------------------------------------------------------------------------
    def preprocess(self, image: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
        """(H, W, 3) RGB uint8 (or float in [0, 1]) -> (the encoder's input array, (h', w'))."""
        from PIL import Image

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

    def embed(self, image: np.ndarray) -> ImageEmbedding:
        """Run the encoder once on an (H, W, 3) RGB image."""
        x, resized = self.preprocess(image)
        names = list(self._features.values())
        try:
            values = self.encoder.run(names, {self._enc_input: x})
        except Exception as error:
            raise SamModelError(f"{self.encoder_path}: encoder failed on an input of shape {x.shape}: {error}") from None
        by_name = dict(zip(names, values))
        features = {dec: by_name[enc] for dec, enc in self._features.items()}
        return ImageEmbedding(features, tuple(np.asarray(image).shape[:2]), resized)

    # -- decoder ----------------------------------------------------------------------------
    def _decoder_feed(self, emb: ImageEmbedding, coords: np.ndarray, labels: np.ndarray, mask_input) -> dict:
        b = coords.shape[0]
        feed = dict(emb.features)
        feed["point_coords"] = coords.astype(np.float32)
        feed["point_labels"] = labels.astype(np.float32)
        s = self.low_res_size
        if mask_input is None:
            feed["mask_input"] = np.zeros((b, 1, s, s), np.float32)
            feed["has_mask_input"] = np.zeros(b, np.float32)
        else:
            m = np.asarray(mask_input, np.float32).reshape(-1, 1, s, s)
            feed["mask_input"] = np.broadcast_to(m, (b, 1, s, s)).copy()
            feed["has_mask_input"] = np.ones(b, np.float32)
        if _dim((self._dec_inputs["has_mask_input"].shape or [None])[0]) == 1:  # SAM's official export: one flag per call
            feed["has_mask_input"] = feed["has_mask_input"][:1]
        if "orig_im_size" in self._dec_inputs:
            dtype = _ONNX_DTYPES.get(self._dec_inputs["orig_im_size"].type, np.float32)
            feed["orig_im_size"] = np.array(emb.image_size, dtype)
        return feed

    def _model_prompts(self, emb: ImageEmbedding, points: np.ndarray, labels: np.ndarray):
        """(B,N,2) project-pixel points and (B,N) labels -> the decoder's point_coords/labels."""
        coords = self.to_model_coords(points, emb.image_size)
        labels = np.asarray(labels, np.float64)
        if self.layout == "sam" and not (labels >= 2).any():
            # SAM's prompt encoder pads point-only prompts with a 'not a point' (label -1).
            b = coords.shape[0]
            coords = np.concatenate([coords, np.zeros((b, 1, 2))], 1)
            labels = np.concatenate([labels, -np.ones((b, 1))], 1)
        if self.fixed_points is not None:
            n = coords.shape[1]
            if n > self.fixed_points:
                raise SamModelError(f"{self.decoder_path}: the decoder takes exactly {self.fixed_points} points, the prompt has {n}")
            pad = self.fixed_points - n
            coords = np.concatenate([coords, np.zeros((coords.shape[0], pad, 2))], 1)
            labels = np.concatenate([labels, -np.ones((labels.shape[0], pad))], 1)
        return coords, labels

    def predict_low_res(self, emb: ImageEmbedding, points: np.ndarray, labels: np.ndarray, mask_input=None):
        """Decode B prompts at once: points (B,N,2) in project pixels, labels (B,N) (1 foreground,
        0 background, 2/3 box corners) -> (low-res logits (B,M,h,w) float32, iou (B,M) float32),
        all M mask outputs of the decoder in its own order."""
        points, labels = np.asarray(points, np.float64), np.asarray(labels, np.float64)
        if points.ndim != 3 or points.shape[-1] != 2 or labels.shape != points.shape[:2]:
            raise SamModelError(f"prompts must be points (B,N,2) and labels (B,N), got {points.shape} and {labels.shape}")
        if points.shape[1] == 0:
            raise SamModelError("a prompt needs at least one point or a box")
        coords, labels = self._model_prompts(emb, points, labels)
        step = self.max_batch or len(coords)
        if mask_input is not None and _dim(self._dec_inputs["mask_input"].shape[0]) == 1:
            step = 1
        logits, ious = [], []
        for start in range(0, len(coords), step):
            feed = self._decoder_feed(emb, coords[start : start + step], labels[start : start + step], mask_input)
            try:
                low, iou = self.decoder.run([self._mask_output, "iou_predictions"], feed)
            except Exception as error:
                raise SamModelError(f"{self.decoder_path}: decoder failed: {error}") from None
            logits.append(np.asarray(low, np.float32))
            ious.append(np.asarray(iou, np.float32))
        logits, ious = np.concatenate(logits), np.concatenate(ious)
        if logits.ndim != 4 or ious.shape != logits.shape[:2]:
            raise SamModelError(f"{self.decoder_path}: decoder outputs have shapes {logits.shape} (masks) and {ious.shape} (iou_predictions)")
        return logits, ious

    def multimask_slice(self, n_outputs: int) -> slice:
        """Which of the decoder's M outputs are the three multimask outputs."""
        if n_outputs == 4:
            return slice(1, 4)
        if n_outputs == 3:
            return slice(0, 3)
        raise SamModelError(
            f"{self.decoder_path}: the decoder gives {n_outputs} mask per prompt; three granularities need the "
            "multimask outputs (export SAM without --return-single-mask, SAM 2 with multimask output)"
        )

    def segment(self, image_or_embedding, *, box=None, points=None, point_labels=None, multimask: bool | None = None,
                mask_input=None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Masks for one prompt: (masks (M,H,W) bool, scores (M,) float32), best score first.

        image_or_embedding: an (H,W,3) RGB image or the ImageEmbedding of one (embed once, prompt often).
        box: (x0, y0, x1, y1) pixel edges; points: (N,2) (x, y) pixels; point_labels: (N,) 1 = on
        the object, 0 = not (default all 1). multimask: three candidate masks (SAM's advice for a
        single point; default when the prompt is one point and no box) or one."""
        p = self.predict(image_or_embedding, box=box, points=points, point_labels=point_labels,
                         multimask=multimask, mask_input=mask_input)  # fmt: skip
        return p.masks, p.scores

    def predict(self, image_or_embedding, *, box=None, points=None, point_labels=None, multimask: bool | None = None,
                mask_input=None) -> MaskPrediction:  # fmt: skip
        """As segment(), also returning the low-resolution logits (for refinement via mask_input)."""
        emb = image_or_embedding if isinstance(image_or_embedding, ImageEmbedding) else self.embed(image_or_embedding)
        xy, lab = prompt_arrays(box=box, points=points, point_labels=point_labels)
        if multimask is None:
            multimask = box is None and len(xy) == 1
        low, iou = self.predict_low_res(emb, xy[None], lab[None], mask_input)
        low, iou = low[0], iou[0]
        if multimask and len(iou) > 1:
            keep = self.multimask_slice(len(iou))
            low, iou = low[keep], iou[keep]
        elif len(iou) == 4:  # SAM: token 0 is the single-mask output
            low, iou = low[:1], iou[:1]
        elif len(iou) > 1:  # SAM 2's multimask export: the best of three
            best = int(np.argmax(np.nan_to_num(np.asarray(iou, np.float64), nan=-np.inf)))  # NaN ranks last
            low, iou = low[best : best + 1], iou[best : best + 1]
        order = np.argsort(-iou, kind="stable")
        low, iou = low[order], iou[order]
        return MaskPrediction(self.upscale(low, emb) > 0.0, iou.astype(np.float32), low)


def prompt_arrays(*, box=None, points=None, point_labels=None) -> tuple[np.ndarray, np.ndarray]:
    """A box and/or points -> ((N,2) float64 pixel points, (N,) labels) as SAM takes them: the
    box as its top-left and bottom-right pixel centres with labels 2 and 3, after the points."""
    xy, lab = [], []
    if points is not None:
        p = np.asarray(points, np.float64).reshape(-1, 2)
        labels = np.ones(len(p)) if point_labels is None else np.asarray(point_labels, np.float64).reshape(-1)
        if len(labels) != len(p):
            raise SamModelError(f"{len(p)} points but {len(labels)} point labels")
        if not np.isin(labels, (0, 1)).all():
            raise SamModelError(f"point labels must be 1 (object) or 0 (not the object), got {np.unique(labels).tolist()}")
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


def load_sam(encoder_path, decoder_path, **options) -> SamOnnx:
    """SamOnnx(encoder_path, decoder_path, providers=None, threads=None)."""
    return SamOnnx(encoder_path, decoder_path, **options)


def segment(model: SamOnnx, image_or_embedding, *, box=None, points=None, point_labels=None, multimask=None):
    """model.segment(...): (masks (M,H,W) bool, scores (M,)) for one box and/or points prompt."""
    return model.segment(image_or_embedding, box=box, points=points, point_labels=point_labels, multimask=multimask)


def _as_rgb_uint8(image) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] not in (3, 4) or image.shape[0] == 0 or image.shape[1] == 0:
        raise SamModelError(f"image must be (H, W, 3) RGB, got shape {image.shape}")
    image = image[..., :3]
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image)
    if np.issubdtype(image.dtype, np.floating):
        from ..fileio import to_uint8

        return to_uint8(image)
    raise SamModelError(f"image must be uint8 or float in [0, 1], got {image.dtype}")


def bilinear_matrix(n_out: int, n_in: int):
    """Sparse (n_out, n_in) matrix of 1-D bilinear resampling with half-pixel centres (PyTorch's
    align_corners=False, OpenCV's INTER_LINEAR): source coordinate (i + 0.5) n_in / n_out - 0.5,
    clamped to the first and last sample, no antialiasing."""
    from scipy import sparse

    src = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
    src = np.clip(src, 0.0, n_in - 1)
    i0 = np.minimum(np.floor(src).astype(np.int64), n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1)
    w1 = src - i0
    rows = np.repeat(np.arange(n_out), 2)
    cols = np.stack([i0, i1], 1).ravel()
    vals = np.stack([1.0 - w1, w1], 1).ravel()
    return sparse.csr_matrix((vals, (rows, cols)), shape=(n_out, n_in))
