"""SAM-family segmentation through onnxruntime, from user-supplied ONNX files.

The segmenter of ExtrinSplat's data preparation (CVPR 2026, Sec. 3.2): SAM gives object masks at
three granularities from point prompts; `extrinsplat.masks.auto` builds the label images on it.

Three export layouts are understood; the layout is read from the decoder's input names:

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
``"sam_hf"`` HuggingFace transformers' SamModel as exported for transformers.js (the Xenova and
            onnx-community SAM and SlimSAM repositories: onnx/vision_encoder.onnx and
            onnx/prompt_encoder_mask_decoder.onnx). Encoder input pixel_values (1,3,1024,1024),
            outputs image_embeddings and image_positional_embeddings (1,256,64,64); decoder
            inputs input_points (1,P,N,2) float32, input_labels (1,P,N) int64, image_embeddings,
            image_positional_embeddings (P prompts of N points each); outputs iou_scores (1,P,3)
            and pred_masks (1,P,3,256,256), the three multimask outputs as low-res logits.
            Preprocessing, coordinates and mask post-processing as for ``"sam"`` (the SAM
            processor's). The prompt encoder pads point prompts itself and knows labels 1, 0,
            -1 (not a point) and -10 (ignored padding) only: no boxes (they need an
            ``input_boxes`` input this export lacks) and no mask input.

Images, prompts and masks cross between the original image and the model's input frame in
`extrinsplat.masks.sam_frame` (coordinates in project pixels, pixel centres at +0.5; mask logits
mapped back to the image from the low-resolution output), which `SamOnnx` builds on.

Example::

    model = SamOnnx.from_pretrained("Xenova/slimsam-77-uniform")  # Hub id or folder (extrinsplat.hub)
    model = SamOnnx("sam_vit_b.encoder.onnx", "sam_vit_b.decoder.onnx")
    emb = model.embed(rgb)                                  # (H, W, 3) uint8 RGB
    masks, scores = model.segment(emb, box=(120, 40, 300, 260))
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from extrinsplat.hub import HubError, resolve_layout
from extrinsplat.masks.sam_frame import ImageEmbedding, SamFrame, SamModelError, prompt_arrays

SAM_DECODER_INPUTS = (
    "image_embeddings",
    "point_coords",
    "point_labels",
    "mask_input",
    "has_mask_input",
    "orig_im_size",
)
SAM2_DECODER_INPUTS = (
    "image_embed",
    "high_res_feats_0",
    "high_res_feats_1",
    "point_coords",
    "point_labels",
    "mask_input",
    "has_mask_input",
)
SAM2_OPTIONAL_INPUTS = ("orig_im_size",)
SAM_HF_DECODER_INPUTS = ("image_embeddings", "image_positional_embeddings", "input_points", "input_labels")
SAM_HF_FEATURES = ("image_embeddings", "image_positional_embeddings")
# Model files by Hub id or folder (extrinsplat.hub), tried in this order: the transformers.js
# layout of the Xenova / onnx-community repositories, then flat folders of either kind.
SAM_LAYOUTS = (
    ("onnx/vision_encoder.onnx", "onnx/prompt_encoder_mask_decoder.onnx"),
    ("vision_encoder.onnx", "prompt_encoder_mask_decoder.onnx"),
    ("encoder.onnx", "decoder.onnx"),
)
SAM2_FEATURES = ("image_embed", "high_res_feats_0", "high_res_feats_1")
_ONNX_DTYPES = {
    "tensor(float)": np.float32,
    "tensor(double)": np.float64,
    "tensor(float16)": np.float16,
    "tensor(int64)": np.int64,
    "tensor(int32)": np.int32,
}


@dataclass(frozen=True)
class MaskPrediction:
    """Masks for one prompt, best first.

    Attributes
    ----------
    masks : numpy.ndarray
        (M, H, W) bool at the original image size (logits > 0).
    scores : numpy.ndarray
        (M,) float32 predicted IoU.
    low_res : numpy.ndarray
        (M, h, w) float32 low-resolution logits (usable as the next call's mask_input).
    """

    masks: np.ndarray
    scores: np.ndarray
    low_res: np.ndarray


def _session(path, providers, threads):
    # onnxruntime is imported on first use: it is heavy, and only needed once a model is loaded.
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
    if set(SAM_HF_DECODER_INPUTS) == names:
        return "sam_hf"
    if set(SAM2_DECODER_INPUTS) <= names <= set(SAM2_DECODER_INPUTS) | set(SAM2_OPTIONAL_INPUTS):
        return "sam2"
    if {"batched_point_coords", "batched_point_labels"} & names:
        raise SamModelError(
            f"{decoder_path}: this is EfficientSAM's own decoder layout (batched_point_coords); "
            "export EfficientSAM with the SAM decoder layout (image_embeddings, point_coords, ...) instead"
        )
    if "input_points" in names:
        missing, unexpected = sorted(set(SAM_HF_DECODER_INPUTS) - names), sorted(names - set(SAM_HF_DECODER_INPUTS))
        raise SamModelError(
            f"{decoder_path}: not a transformers.js SAM decoder export: missing inputs {missing}, unexpected inputs "
            f"{unexpected} (expected {list(SAM_HF_DECODER_INPUTS)}; box prompts through input_boxes are not supported)"
        )
    expected = SAM2_DECODER_INPUTS if "image_embed" in names else SAM_DECODER_INPUTS
    family = "SAM 2" if expected is SAM2_DECODER_INPUTS else "SAM"
    missing = sorted(set(expected) - names)
    unexpected = sorted(
        names - set(expected) - (set(SAM2_OPTIONAL_INPUTS) if expected is SAM2_DECODER_INPUTS else set())
    )
    raise SamModelError(
        f"{decoder_path}: not a {family} decoder export: missing inputs {missing}, unexpected inputs {unexpected} "
        f"(expected {list(expected)})"
    )


class SamOnnx(SamFrame):
    """A SAM-family encoder + decoder pair of ONNX files (see the module docstring).

    Parameters
    ----------
    encoder_path, decoder_path : str or os.PathLike
        The two ONNX files.
    providers : list of str, optional
        onnxruntime execution providers; default ``["CPUExecutionProvider"]``.
    threads : int, optional
        onnxruntime intra-op threads; default onnxruntime's.

    Raises
    ------
    FileNotFoundError
        For a missing file.
    SamModelError
        For files onnxruntime cannot load, or that do not fit the SAM / SAM 2 / transformers.js
        layouts or each other.
    """

    def __init__(self, encoder_path, decoder_path, *, providers=None, threads: int | None = None):
        self.encoder_path, self.decoder_path = Path(encoder_path), Path(decoder_path)
        self.encoder = _session(encoder_path, providers, threads)
        self.decoder = _session(decoder_path, providers, threads)
        self._dec_inputs = {i.name: i for i in self.decoder.get_inputs()}
        self.layout = _layout_of(self.decoder_path, set(self._dec_inputs))
        self._check_outputs()
        self._check_encoder()

    @classmethod
    def from_pretrained(
        cls,
        repo_id_or_path,
        revision: str | None = None,
        *,
        variant: str | None = None,
        cache_dir=None,
        token=None,
        providers=None,
        threads: int | None = None,
    ) -> SamOnnx:
        """A model from a Hugging Face Hub repository or a local folder (see `sam_files`).

        Parameters
        ----------
        repo_id_or_path : str or os.PathLike
            A Hub id such as ``"Xenova/slimsam-77-uniform"`` or ``"Xenova/sam-vit-base"``, or a
            folder holding one of the `SAM_LAYOUTS` (or exactly one ``*encoder*.onnx`` and one
            ``*decoder*.onnx``).
        revision : str, optional
            Branch, tag or commit on the Hub (default main).
        variant : str, optional
            A transformers.js weight variant: ``"quantized"`` reads
            onnx/vision_encoder_quantized.onnx and so on (default the fp32 files).
        cache_dir, token
            As for `extrinsplat.hub.resolve_files`.
        providers, threads
            As for `SamOnnx`.

        Returns
        -------
        SamOnnx
            The model; its layout is read from the files.

        Raises
        ------
        extrinsplat.hub.HubError
            A FileNotFoundError: the files cannot be had (the message names the manual route).
        SamModelError
            For files that do not fit a SAM layout.
        """
        encoder, decoder = sam_files(
            repo_id_or_path, revision=revision, variant=variant, cache_dir=cache_dir, token=token
        )
        return cls(encoder, decoder, providers=providers, threads=threads)

    # -- reading the files ----------------------------------------------------------------
    def _check_outputs(self) -> None:
        outputs = {o.name: o for o in self.decoder.get_outputs()}
        self._iou_output = "iou_predictions"
        if self.layout == "sam_hf":
            self._check_hf_outputs(outputs)
            return
        if "iou_predictions" not in outputs:
            raise SamModelError(
                f"{self.decoder_path}: decoder has no 'iou_predictions' output (outputs: {sorted(outputs)})"
            )
        self._mask_output = "low_res_masks" if "low_res_masks" in outputs else "masks"
        if self._mask_output not in outputs:
            raise SamModelError(
                f"{self.decoder_path}: decoder has neither 'low_res_masks' nor 'masks' output "
                f"(outputs: {sorted(outputs)})"
            )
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

    def _check_hf_outputs(self, outputs: dict) -> None:
        """The transformers.js layout: iou_scores (1,P,3), pred_masks (1,P,3,h,w), prompts (1,P,N,2)."""
        missing = [n for n in ("iou_scores", "pred_masks") if n not in outputs]
        if missing:
            raise SamModelError(
                f"{self.decoder_path}: transformers.js SAM decoder lacks outputs {missing} (outputs: {sorted(outputs)})"
            )
        self._iou_output, self._mask_output = "iou_scores", "pred_masks"
        iou, masks = outputs["iou_scores"].shape, outputs["pred_masks"].shape
        if len(iou) != 3 or len(masks) != 5:
            raise SamModelError(
                f"{self.decoder_path}: iou_scores must be (1, prompts, masks) and pred_masks "
                f"(1, prompts, masks, h, w), got shapes {iou} and {masks}"
            )
        self.n_masks = _dim(iou[-1])
        self.low_res_size = _dim(masks[-1]) or 256
        points, labels = self._dec_inputs["input_points"], self._dec_inputs["input_labels"]
        if len(points.shape) != 4 or len(labels.shape) != 3:
            raise SamModelError(
                f"{self.decoder_path}: input_points must be (1, prompts, points, 2) and input_labels "
                f"(1, prompts, points), got shapes {points.shape} and {labels.shape}"
            )
        self.max_batch = _dim(points.shape[1])  # prompts per call (SAM's point batch)
        self.fixed_points = _dim(points.shape[2])

    def _check_encoder(self) -> None:
        inputs, outputs = self.encoder.get_inputs(), [o.name for o in self.encoder.get_outputs()]
        if len(inputs) != 1:
            raise SamModelError(
                f"{self.encoder_path}: an encoder takes one image input, this one takes {[i.name for i in inputs]}"
            )
        shape = inputs[0].shape
        self._enc_input, self._enc_rank = inputs[0].name, len(shape)
        if self._enc_rank == 4 and _dim(shape[1]) not in (3, None):
            raise SamModelError(f"{self.encoder_path}: image input {self._enc_input!r} must be (1,3,S,S), got {shape}")
        if self._enc_rank not in (3, 4) or (self._enc_rank == 3 and self.layout in ("sam2", "sam_hf")):
            raise SamModelError(
                f"{self.encoder_path}: unsupported image input shape {shape} for a {self.layout} encoder"
            )
        self.input_size = (_dim(shape[2]) if self._enc_rank == 4 else None) or 1024
        if self.layout == "sam2":
            missing = [n for n in SAM2_FEATURES if n not in outputs]
            if missing:
                raise SamModelError(f"{self.encoder_path}: SAM 2 encoder lacks outputs {missing} (has {outputs})")
            self._features = {n: n for n in SAM2_FEATURES}
        elif self.layout == "sam_hf":
            missing = [n for n in SAM_HF_FEATURES if n not in outputs]
            if missing:
                raise SamModelError(
                    f"{self.encoder_path}: transformers.js SAM encoder lacks outputs {missing} (has {outputs})"
                )
            self._features = {n: n for n in SAM_HF_FEATURES}
        elif "image_embeddings" in outputs:
            self._features = {"image_embeddings": "image_embeddings"}
        elif len(outputs) == 1:
            self._features = {"image_embeddings": outputs[0]}
        else:
            raise SamModelError(
                f"{self.encoder_path}: SAM encoder needs one output (the image embeddings), has {outputs}"
            )
        enc_shapes = {o.name: o.shape for o in self.encoder.get_outputs()}
        for dec_name, enc_name in self._features.items():
            a, b = enc_shapes[enc_name], self._dec_inputs[dec_name].shape
            if len(a) != len(b) or any(_dim(x) and _dim(y) and x != y for x, y in zip(a, b)):
                raise SamModelError(
                    f"{self.encoder_path} / {self.decoder_path}: encoder output {enc_name!r} has shape {a}, "
                    f"the decoder's input {dec_name!r} expects {b}: these files do not belong together"
                )

    # -- encoder ----------------------------------------------------------------------------
    def embed(self, image: np.ndarray) -> ImageEmbedding:
        """Run the encoder once on an image.

        Parameters
        ----------
        image : numpy.ndarray
            (H, W, 3) RGB, uint8 or float in [0, 1].

        Returns
        -------
        ImageEmbedding
            Ready for any number of decoder calls.

        Raises
        ------
        SamModelError
            For an image that is not RGB, or an encoder that fails on it.
        """
        x, resized = self.preprocess(image)
        names = list(self._features.values())
        try:
            values = self.encoder.run(names, {self._enc_input: x})
        except Exception as error:
            raise SamModelError(
                f"{self.encoder_path}: encoder failed on an input of shape {x.shape}: {error}"
            ) from None
        by_name = dict(zip(names, values))
        features = {dec: by_name[enc] for dec, enc in self._features.items()}
        return ImageEmbedding(features, tuple(np.asarray(image).shape[:2]), resized)

    # -- decoder ----------------------------------------------------------------------------
    def _decoder_feed(self, emb: ImageEmbedding, coords: np.ndarray, labels: np.ndarray, mask_input) -> dict:
        b = coords.shape[0]
        feed = dict(emb.features)
        if self.layout == "sam_hf":  # the B prompts are SAM's point batch of one image
            feed["input_points"] = coords[None].astype(np.float32)
            feed["input_labels"] = labels[None].astype(np.int64)
            return feed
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
        # SAM's official export takes one has_mask_input flag per call
        if _dim((self._dec_inputs["has_mask_input"].shape or [None])[0]) == 1:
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
                raise SamModelError(
                    f"{self.decoder_path}: the decoder takes exactly {self.fixed_points} points, the prompt has {n}"
                )
            pad = self.fixed_points - n
            ignored = -10.0 if self.layout == "sam_hf" else -1.0  # transformers' padding label; SAM's 'not a point'
            coords = np.concatenate([coords, np.zeros((coords.shape[0], pad, 2))], 1)
            labels = np.concatenate([labels, np.full((labels.shape[0], pad), ignored)], 1)
        return coords, labels

    def predict_low_res(self, emb: ImageEmbedding, points: np.ndarray, labels: np.ndarray, mask_input=None):
        """Decode B prompts at once.

        Parameters
        ----------
        emb : ImageEmbedding
            The image's embedding.
        points : numpy.ndarray
            (B, N, 2) float (x, y) in project pixels.
        labels : numpy.ndarray
            (B, N) labels: 1 foreground, 0 background, 2 / 3 box corners.
        mask_input : numpy.ndarray, optional
            Low-res logits (1, 1, h, w) or (B, 1, h, w) of a previous prediction.

        Returns
        -------
        logits : numpy.ndarray
            (B, M, h, w) float32 low-res logits, all M mask outputs in the decoder's order.
        iou : numpy.ndarray
            (B, M) float32 predicted IoU.

        Raises
        ------
        SamModelError
            For prompts of the wrong shape, or a decoder that fails or answers unexpected shapes.
        """
        points, labels = np.asarray(points, np.float64), np.asarray(labels, np.float64)
        if points.ndim != 3 or points.shape[-1] != 2 or labels.shape != points.shape[:2]:
            raise SamModelError(
                f"prompts must be points (B,N,2) and labels (B,N), got {points.shape} and {labels.shape}"
            )
        if points.shape[1] == 0:
            raise SamModelError("a prompt needs at least one point or a box")
        if self.layout == "sam_hf" and ((labels >= 2).any() or mask_input is not None):
            raise SamModelError(
                f"{self.decoder_path}: this transformers.js SAM export takes point prompts only "
                "(no box, no mask input); use an official SAM export (--sam-encoder/--sam-decoder) for those"
            )
        coords, labels = self._model_prompts(emb, points, labels)
        step = self.max_batch or len(coords)
        if mask_input is not None and _dim(self._dec_inputs["mask_input"].shape[0]) == 1:
            step = 1
        logits, ious = [], []
        for start in range(0, len(coords), step):
            feed = self._decoder_feed(emb, coords[start : start + step], labels[start : start + step], mask_input)
            try:
                low, iou = self.decoder.run([self._mask_output, self._iou_output], feed)
            except Exception as error:
                raise SamModelError(f"{self.decoder_path}: decoder failed: {error}") from None
            if self.layout == "sam_hf":  # (1, B, M, h, w) and (1, B, M): one image
                low, iou = np.asarray(low)[0], np.asarray(iou)[0]
            logits.append(np.asarray(low, np.float32))
            ious.append(np.asarray(iou, np.float32))
        logits, ious = np.concatenate(logits), np.concatenate(ious)
        if logits.ndim != 4 or ious.shape != logits.shape[:2]:
            raise SamModelError(
                f"{self.decoder_path}: decoder outputs have shapes {logits.shape} (masks) "
                f"and {ious.shape} ({self._iou_output})"
            )
        return logits, ious

    def multimask_slice(self, n_outputs: int) -> slice:
        """Which of the decoder's M outputs are the three multimask outputs.

        Parameters
        ----------
        n_outputs : int
            M, the decoder's masks per prompt.

        Returns
        -------
        slice
            1:4 for SAM (token 0 is the single-mask output), 0:3 for SAM 2.

        Raises
        ------
        SamModelError
            When the decoder has no three multimask outputs.
        """
        if n_outputs == 4:
            return slice(1, 4)
        if n_outputs == 3:
            return slice(0, 3)
        raise SamModelError(
            f"{self.decoder_path}: the decoder gives {n_outputs} mask per prompt; three granularities need the "
            "multimask outputs (export SAM without --return-single-mask, SAM 2 with multimask output)"
        )

    def segment(
        self,
        image_or_embedding,
        *,
        box=None,
        points=None,
        point_labels=None,
        multimask: bool | None = None,
        mask_input=None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Masks for one prompt, best score first.

        Parameters
        ----------
        image_or_embedding : numpy.ndarray or ImageEmbedding
            An (H, W, 3) RGB image or the embedding of one (embed once, prompt often).
        box : array_like, optional
            (x0, y0, x1, y1) pixel edges.
        points : array_like, optional
            (N, 2) float (x, y) in pixels.
        point_labels : array_like, optional
            (N,) 1 = on the object, 0 = not (default all 1).
        multimask : bool, optional
            Three candidate masks (SAM's advice for a single point; default when the prompt is
            one point and no box) or one.
        mask_input : numpy.ndarray, optional
            Low-res logits of a previous prediction, to refine it.

        Returns
        -------
        masks : numpy.ndarray
            (M, H, W) bool.
        scores : numpy.ndarray
            (M,) float32 predicted IoU.

        Raises
        ------
        SamModelError
            For an invalid prompt or image, or a model that fails.
        """
        p = self.predict(
            image_or_embedding,
            box=box,
            points=points,
            point_labels=point_labels,
            multimask=multimask,
            mask_input=mask_input,
        )
        return p.masks, p.scores

    def predict(
        self,
        image_or_embedding,
        *,
        box=None,
        points=None,
        point_labels=None,
        multimask: bool | None = None,
        mask_input=None,
    ) -> MaskPrediction:
        """As `segment`, also returning the low-resolution logits (for refinement via mask_input).

        Parameters
        ----------
        image_or_embedding, box, points, point_labels, multimask, mask_input
            As for `segment`.

        Returns
        -------
        MaskPrediction
            Masks, scores and low-res logits, best score first.

        Raises
        ------
        SamModelError
            For an invalid prompt or image, or a model that fails.
        """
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
        elif len(iou) > 1:  # SAM 2's and transformers.js' multimask exports: the best of three
            best = int(np.argmax(np.nan_to_num(np.asarray(iou, np.float64), nan=-np.inf)))  # NaN ranks last
            low, iou = low[best : best + 1], iou[best : best + 1]
        order = np.argsort(-iou, kind="stable")
        low, iou = low[order], iou[order]
        return MaskPrediction(self.upscale(low, emb) > 0.0, iou.astype(np.float32), low)


def load_sam(encoder_path, decoder_path, **options) -> SamOnnx:
    """Load a SAM-family model: ``SamOnnx(encoder_path, decoder_path, **options)``.

    Parameters
    ----------
    encoder_path, decoder_path : str or os.PathLike
        The two ONNX files.
    **options
        ``providers`` and ``threads``, as for `SamOnnx`.

    Returns
    -------
    SamOnnx
        The model.

    Raises
    ------
    FileNotFoundError, SamModelError
        As for `SamOnnx`.
    """
    return SamOnnx(encoder_path, decoder_path, **options)


def sam_files(
    source, *, revision: str | None = None, variant: str | None = None, cache_dir=None, token=None
) -> tuple[Path, Path]:
    """The encoder and decoder ONNX files of a SAM-family model in a Hub repository or a folder.

    The first of `SAM_LAYOUTS` that the source holds wins (the transformers.js layout
    onnx/vision_encoder.onnx + onnx/prompt_encoder_mask_decoder.onnx first). A local folder
    with none of them may hold exactly one ``*encoder*.onnx`` and one ``*decoder*.onnx`` (at
    its top or in onnx/), e.g. an official export's ``sam_vit_b.encoder.onnx`` and
    ``sam_vit_b.decoder.onnx``. Files are downloaded into, and later read from, the Hub cache
    (see extrinsplat.hub).

    Parameters
    ----------
    source : str or os.PathLike
        A Hub repository id ``owner/name`` or a folder.
    revision : str, optional
        Branch, tag or commit on the Hub (default main).
    variant : str, optional
        A weight variant: ``"quantized"`` reads ``vision_encoder_quantized.onnx`` and so on.
    cache_dir, token
        As for `extrinsplat.hub.resolve_files`.

    Returns
    -------
    encoder, decoder : pathlib.Path
        The two local files.

    Raises
    ------
    extrinsplat.hub.HubError
        A FileNotFoundError: no layout is there, or the Hub cannot give the files (the message
        names the manual route: download the files into a folder and pass the folder).
    """
    layouts = [tuple(_variant_name(name, variant) for name in pair) for pair in SAM_LAYOUTS]
    try:
        paths = resolve_layout(source, layouts, revision=revision, cache_dir=cache_dir, token=token)
    except HubError as error:
        local = Path(source).expanduser()
        pair = _named_pair(local) if local.is_dir() and error.missing and variant is None else None
        if pair is None:
            raise
        return pair
    encoder, decoder = paths.values()  # in the layout's order
    return encoder, decoder


def _variant_name(name: str, variant: str | None) -> str:
    """onnx/vision_encoder.onnx -> onnx/vision_encoder_<variant>.onnx, as transformers.js names its dtypes."""
    return name if not variant else name[: -len(".onnx")] + f"_{variant}.onnx"


def _named_pair(folder: Path) -> tuple[Path, Path] | None:
    """The one *encoder*.onnx and one *decoder*.onnx of a folder (or its onnx/), or None."""
    files = sorted([*folder.glob("*.onnx"), *folder.glob("onnx/*.onnx")])
    decoders = [f for f in files if "decoder" in f.name.lower()]
    encoders = [f for f in files if "encoder" in f.name.lower() and f not in decoders]
    return (encoders[0], decoders[0]) if len(encoders) == 1 and len(decoders) == 1 else None


def segment(model: SamOnnx, image_or_embedding, *, box=None, points=None, point_labels=None, multimask=None):
    """Masks for one box and/or points prompt: ``model.segment(...)``.

    Parameters
    ----------
    model : SamOnnx
        The model.
    image_or_embedding, box, points, point_labels, multimask
        As for `SamOnnx.segment`.

    Returns
    -------
    masks : numpy.ndarray
        (M, H, W) bool, best first.
    scores : numpy.ndarray
        (M,) float32 predicted IoU.

    Raises
    ------
    SamModelError
        For an invalid prompt or image, or a model that fails.
    """
    return model.segment(image_or_embedding, box=box, points=points, point_labels=point_labels, multimask=multimask)
