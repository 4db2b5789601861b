"""An on-disk cache of VLM answers, one small JSON file per (model, prompt, images).

The answers of ExtrinSplat's VLM (CVPR 2026, Sec. 3.4), kept so that a build that stopped half way
asks only for what is missing. Entries are read within a budget (`MAX_ENTRY_BYTES`, regular files
only: see `extrinsplat.io.files.read_bounded`); an entry that cannot be read is a missing one.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from extrinsplat.io.files import read_bounded, write_atomically
from extrinsplat.semantics.vlm import VLM, Image

log = logging.getLogger("extrinsplat.vlm")

MAX_ENTRY_BYTES = 64 << 20
"""The largest cache entry read, bytes (an entry holds one prompt and one answer; answers are kilobytes)."""


def image_digest(image: Image) -> bytes:
    """SHA-256 of an image as the cache sees it.

    The pixels (with shape) of an array, the bytes of encoded data; for arrays independent of
    the PNG / JPEG encoder version.

    Parameters
    ----------
    image : numpy.ndarray or bytes
        An array or encoded bytes.

    Returns
    -------
    bytes
        The 32-byte digest.
    """
    if isinstance(image, (bytes, bytearray, memoryview)):
        return hashlib.sha256(b"bytes:" + bytes(image)).digest()
    array = np.ascontiguousarray(np.asarray(image))
    header = f"array:{array.dtype.str}:{array.shape}:".encode()
    return hashlib.sha256(header + array.tobytes()).digest()


def vlm_name(vlm: Any) -> str:
    """The model part of a cache key.

    Parameters
    ----------
    vlm : object
        The client.

    Returns
    -------
    str
        Its `model` attribute, else its class name.
    """
    model = getattr(vlm, "model", None)
    return model if isinstance(model, str) and model else type(vlm).__name__


class VLMCache:
    """Answers on disk, one small JSON file per (model, prompt, images).

    Entries are written atomically (temporary file, fsync, rename): a run that stops half way
    leaves only whole entries, and the next run asks only for what is missing. The key is a
    SHA-256 over the model name, the prompt and each image's digest; no API key or header is
    ever stored. An unreadable entry is reported in the log and treated as missing (it is
    rewritten by the next answer).

    Parameters
    ----------
    directory : str or os.PathLike
        The cache's folder, created if needed.
    """

    VERSION = 1

    def __init__(self, directory: str | os.PathLike):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)

    def __repr__(self) -> str:
        return f"VLMCache({str(self.directory)!r})"

    @staticmethod
    def key(model: str, prompt: str, images: Sequence[Image]) -> str:
        """The cache key of a request.

        Parameters
        ----------
        model : str
            The model name (`vlm_name`).
        prompt : str
            The prompt.
        images : sequence of numpy.ndarray or bytes
            The images.

        Returns
        -------
        str
            64 hex digits.
        """
        h = hashlib.sha256()
        for field in (f"v{VLMCache.VERSION}", model, prompt):
            encoded = field.encode("utf-8")
            h.update(len(encoded).to_bytes(8, "little") + encoded)  # length-prefixed: no ambiguity
        for image in images:
            h.update(image_digest(image))
        return h.hexdigest()

    def path(self, key: str) -> Path:
        """The entry file of a key: ``<directory>/<key[:2]>/<key>.json``."""
        return self.directory / key[:2] / f"{key}.json"

    def get(self, key: str) -> str | None:
        """The stored answer of a key, or None when there is no readable entry.

        The entry is read only when it is a regular file of at most `MAX_ENTRY_BYTES` (a FIFO,
        a device or a huge file is refused unread); anything unreadable is logged and missing.

        Parameters
        ----------
        key : str
            The cache key (`VLMCache.key`).

        Returns
        -------
        str or None
            The answer.
        """
        path = self.path(key)
        try:
            entry = json.loads(read_bounded(path, MAX_ENTRY_BYTES, "VLM cache entry").decode("utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
            log.warning(f"{path}: unreadable cache entry ignored ({type(exc).__name__}: {exc})")
            return None
        if not isinstance(entry, dict) or entry.get("key") != key or not isinstance(entry.get("answer"), str):
            log.warning(f"{path}: cache entry of an unexpected shape ignored")
            return None
        return entry["answer"]

    def put(self, key: str, model: str, prompt: str, answer: str) -> Path:
        """Store an answer atomically, replacing any entry of the key.

        Parameters
        ----------
        key : str
            The cache key (`VLMCache.key`).
        model, prompt : str
            Stored with the answer, for people reading the file.
        answer : str
            The answer.

        Returns
        -------
        pathlib.Path
            The entry file.
        """
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        entry = {"version": self.VERSION, "key": key, "model": model, "prompt": prompt, "answer": answer}
        data = json.dumps(entry, ensure_ascii=False, indent=1).encode("utf-8")
        return write_atomically(path, lambda f: f.write(data), overwrite=True)

    def __len__(self) -> int:
        return sum(1 for _ in self.directory.glob("??/*.json"))


def describe_cached(
    vlm: VLM, images: Sequence[Image], prompt: str, cache: VLMCache | None, accept: Callable[[str], bool] | None = None
) -> tuple[str, bool]:
    """Ask a VLM through a cache.

    Parameters
    ----------
    vlm : VLM
        The client.
    images : sequence of numpy.ndarray or bytes
        The images.
    prompt : str
        The prompt.
    cache : VLMCache or None
        The cache; None: this is ``vlm.describe``.
    accept : callable, optional
        A new answer is stored only if ``accept(answer)`` is true (default: always), so that an
        unusable answer is asked again by the next run.

    Returns
    -------
    answer : str
        The answer.
    from_cache : bool
        Whether it came from the cache.

    Raises
    ------
    VLMError
        When the request fails for good.
    """
    if cache is None:
        return vlm.describe(images, prompt), False
    model = vlm_name(vlm)
    key = cache.key(model, prompt, images)
    answer = cache.get(key)
    if answer is not None:
        return answer, True
    answer = vlm.describe(images, prompt)
    if accept is None or accept(answer):
        cache.put(key, model, prompt, answer)
    return answer, False
