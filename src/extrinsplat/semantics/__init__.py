"""Semantics: VLM hypotheses for object groups, key views with a green outline, text encoders.

from extrinsplat.semantics import MiniLMEncoder, ask_hypotheses, key_view_images, vlm_from_env
"""

from extrinsplat.semantics.cache import VLMCache
from extrinsplat.semantics.encoders import ClipTextEncoder, EncoderError, MiniLMEncoder, TextEncoder
from extrinsplat.semantics.hypotheses import (
    DEFAULT_PROMPT,
    HypothesisError,
    ask_hypotheses,
    load_hypotheses,
    parse_nouns,
    save_hypotheses,
)
from extrinsplat.semantics.keyviews import key_view_images
from extrinsplat.semantics.vlm import VLM, GeminiVLM, OllamaVLM, OpenAICompatibleVLM, VLMError, vlm_from_env

__all__ = [
    "ClipTextEncoder", "EncoderError", "MiniLMEncoder", "TextEncoder",
    "DEFAULT_PROMPT", "HypothesisError", "ask_hypotheses", "load_hypotheses", "parse_nouns", "save_hypotheses",
    "key_view_images",
    "VLM", "GeminiVLM", "OllamaVLM", "OpenAICompatibleVLM", "VLMCache", "VLMError", "vlm_from_env",
]  # fmt: skip
