"""Masks: label image I/O, SAM-family ONNX automatic masks, 3D-aware association, prompted selection.

from extrinsplat.masks import load_label_folders, SamOnnx, generate_label_images, associate_masks
"""

from extrinsplat.io.labels import LabelFormatError, LabelSource, load_label_folders, read_label_image, save_label_images
from extrinsplat.masks.association import AssociatedMasks, adjusted_rand_index, associate_masks, proximity_order
from extrinsplat.masks.auto import AutoMaskSettings, generate_label_images
from extrinsplat.masks.prompted import (
    PromptedSelection,
    PromptRound,
    grabcut_segment,
    sam_segmenter,
    select_by_prompt,
    selection_alpha,
)
from extrinsplat.masks.sam import SamOnnx, load_sam, segment
from extrinsplat.masks.sam_frame import SamModelError

__all__ = [
    "AssociatedMasks", "adjusted_rand_index", "associate_masks", "proximity_order",
    "AutoMaskSettings", "generate_label_images",
    "LabelFormatError", "LabelSource", "load_label_folders", "read_label_image", "save_label_images",
    "SamModelError", "SamOnnx", "load_sam", "segment",
    "PromptedSelection", "PromptRound", "grabcut_segment", "sam_segmenter", "select_by_prompt", "selection_alpha",
]  # fmt: skip
