"""Vision-language models over HTTP, and an on-disk cache of their answers.

The VLM of ExtrinSplat (CVPR 2026), Sec. 3.4: the framework is VLM-agnostic (the paper uses
Gemini 2.5 Pro); any client here, or anything with ``describe``, can name the objects.

A VLM is anything with ``describe(images, prompt) -> str``; images are (H,W,3) uint8 RGB arrays
or PNG/JPEG bytes. Three clients speak the public HTTP APIs with ``requests``:

- :class:`OpenAICompatibleVLM`: ``POST {base}/chat/completions`` with base64 data-URL image parts
  (OpenAI, vLLM, Ollama's ``/v1``, llama.cpp server, LM Studio, Gemini's OpenAI endpoint);
- :class:`GeminiVLM`: Gemini's native ``POST {base}/models/{model}:generateContent`` with
  ``inline_data`` parts and the ``x-goog-api-key`` header;
- :class:`OllamaVLM`: Ollama's native ``POST {base}/api/chat`` with a list of base64 images.

Every client sends through the bounded transport of `extrinsplat.semantics.http`: connect/read
timeouts on each socket operation and a deadline on the whole request (the two together, kept
while headers and body arrive, however slowly), bounded retries with exponential backoff and
jitter on connection errors, timeouts, 408, 429 and 5xx, honouring ``Retry-After`` (seconds or an
HTTP date), no redirects, and at most `MAX_RESPONSE_BYTES`. Other 4xx answers (bad key, unknown
model) raise :class:`VLMError` at once, with the status and the server's own message; so does an
answer that is not valid UTF-8 JSON (naming the server and the byte). The API key never appears
in ``repr``, log records or exception messages: it is scrubbed from every text that leaves a
client. Answers are cached on disk by `extrinsplat.semantics.cache`.

Environment variables (arguments win over them):

``EXTRINSPLAT_VLM_API``      ``openai`` (OpenAI-compatible, the default), ``gemini`` or ``ollama``
``EXTRINSPLAT_VLM_URL``      base URL (defaults: ``https://api.openai.com/v1``,
                             ``https://generativelanguage.googleapis.com/v1beta``,
                             ``http://localhost:11434``)
``EXTRINSPLAT_VLM_MODEL``    model name (required to configure a VLM from the environment)
``EXTRINSPLAT_VLM_API_KEY``  API key; falls back to ``OPENAI_API_KEY`` only when the URL is
                             api.openai.com, and to ``GEMINI_API_KEY`` / ``GOOGLE_API_KEY`` only
                             when it is generativelanguage.googleapis.com, so that a provider's
                             key is never sent to another server.
"""

from __future__ import annotations

import abc
import base64
import io
import json
import logging
import os
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable
from urllib.parse import urlsplit

import numpy as np
import requests
from PIL import Image as PILImage

from extrinsplat.semantics.http import (
    BodyTooLong,
    HTTPTransport,
    NotUTF8Error,
    RequestFailed,
    RetryPolicy,
    checked_key,
    json_body,
    server_message,
    status_hint,
)

log = logging.getLogger("extrinsplat.vlm")

Image = np.ndarray | bytes

ENV_API = "EXTRINSPLAT_VLM_API"
ENV_URL = "EXTRINSPLAT_VLM_URL"
ENV_MODEL = "EXTRINSPLAT_VLM_MODEL"
ENV_KEY = "EXTRINSPLAT_VLM_API_KEY"

OPENAI_URL = "https://api.openai.com/v1"
GEMINI_URL = "https://generativelanguage.googleapis.com/v1beta"
OLLAMA_URL = "http://localhost:11434"

# Provider keys that may be used as a fallback, only for the provider's own host.
_FALLBACK_KEYS = {
    "api.openai.com": ("OPENAI_API_KEY",),
    "generativelanguage.googleapis.com": ("GEMINI_API_KEY", "GOOGLE_API_KEY"),
}
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_JPEG_MAGIC = b"\xff\xd8\xff"


@runtime_checkable
class VLM(Protocol):
    """Anything that answers a text prompt about a few images."""

    def describe(self, images: Sequence[Image], prompt: str) -> str:
        """The model's answer to `prompt` about `images` ((H, W, 3) uint8 RGB arrays or PNG / JPEG bytes)."""
        ...


class VLMError(RuntimeError):
    """A VLM request that failed for good.

    Parameters
    ----------
    message : str
        What happened (never the API key).
    status : int, optional
        The HTTP status; None when there was no answer.
    fatal : bool, optional
        True when every other request would fail the same way (bad key, unknown model, wrong
        URL), so a caller describing many objects should stop.
    """

    def __init__(self, message: str, status: int | None = None, fatal: bool = False):
        super().__init__(message)
        self.status = status
        self.fatal = fatal


# ---------------------------------------------------------------------------------------------
# Images


def encode_image(image: Image, fmt: str = "png", jpeg_quality: int = 92) -> tuple[str, bytes]:
    """Encode an image as PNG or JPEG; PNG / JPEG bytes pass through as they are.

    Parameters
    ----------
    image : numpy.ndarray or bytes
        An (H, W, 3) uint8 RGB array, or PNG / JPEG bytes.
    fmt : {"png", "jpeg"}, optional
        The format of an encoded array.
    jpeg_quality : int, optional
        JPEG quality, 1..95.

    Returns
    -------
    mime : str
        "image/png" or "image/jpeg".
    data : bytes
        The encoded image.

    Raises
    ------
    ValueError
        For bytes that are neither PNG nor JPEG, an array that is not (H, W, 3) uint8, or an
        unknown format.
    """
    if isinstance(image, (bytes, bytearray, memoryview)):
        data = bytes(image)
        if data.startswith(_PNG_MAGIC):
            return "image/png", data
        if data.startswith(_JPEG_MAGIC):
            return "image/jpeg", data
        raise ValueError("image bytes are neither PNG nor JPEG (checked the file signature)")
    array = np.asarray(image)
    if array.dtype != np.uint8 or array.ndim != 3 or array.shape[2] != 3 or array.size == 0:
        raise ValueError(f"an image must be a non-empty (H,W,3) uint8 RGB array, got {array.dtype} {array.shape}")
    buffer = io.BytesIO()
    pil = PILImage.fromarray(np.ascontiguousarray(array))
    if fmt == "png":
        pil.save(buffer, format="PNG", compress_level=1)  # fast: an image is sent once, size matters less
        return "image/png", buffer.getvalue()
    if fmt == "jpeg":
        # 4:4:4 chroma keeps thin outlines green
        pil.save(buffer, format="JPEG", quality=jpeg_quality, subsampling=0)
        return "image/jpeg", buffer.getvalue()
    raise ValueError(f"image format must be 'png' or 'jpeg', got {fmt!r}")


# ---------------------------------------------------------------------------------------------
# Environment


def _host(url: str) -> str:
    return (urlsplit(url).hostname or "").lower()


def api_key_from_env(base_url: str) -> str | None:
    """The API key the environment gives for a server.

    EXTRINSPLAT_VLM_API_KEY, else the provider's own variable when `base_url` is that provider's
    host (OPENAI_API_KEY for api.openai.com, GEMINI_API_KEY / GOOGLE_API_KEY for
    generativelanguage.googleapis.com).

    Parameters
    ----------
    base_url : str
        The server's base URL.

    Returns
    -------
    str or None
        The key, or None.
    """
    key = os.environ.get(ENV_KEY)
    if key:
        return key
    for name in _FALLBACK_KEYS.get(_host(base_url), ()):
        if os.environ.get(name):
            return os.environ[name]
    return None


def vlm_from_env(**kwargs: Any) -> HTTPVLM | None:
    """The client the environment describes (see the module docstring).

    Parameters
    ----------
    **kwargs
        Passed to the client (timeouts, retries, ...).

    Returns
    -------
    HTTPVLM or None
        The client; None when none of EXTRINSPLAT_VLM_API / _URL / _MODEL is set (a provider
        key alone does not switch a paid service on).

    Raises
    ------
    ValueError
        For an unknown API name or a missing model.
    """
    api = os.environ.get(ENV_API, "").strip().lower()
    url = os.environ.get(ENV_URL, "").strip()
    model = os.environ.get(ENV_MODEL, "").strip()
    if not (api or url or model):
        return None
    api = api or "openai"
    if api not in CLIENTS:
        raise ValueError(f"{ENV_API}={api!r}: expected one of {', '.join(sorted(CLIENTS))}")
    if not model:
        raise ValueError(f"{ENV_MODEL} is not set: name the model to ask (e.g. qwen2.5vl:7b, gpt-4o-mini)")
    return CLIENTS[api](model=model, base_url=url or None, **kwargs)


# ---------------------------------------------------------------------------------------------
# HTTP clients

# The most a response body may hold (an answer of five nouns is a few hundred bytes).
MAX_RESPONSE_BYTES = 16 << 20


class HTTPVLM(abc.ABC):
    """Shared machinery of the HTTP clients: key handling, timeouts, retries, error messages.

    Subclasses define `endpoint()`, `headers()`, `payload(images, prompt)` and
    `answer_text(body)`. A session per thread, so one client may serve a thread pool.

    Parameters
    ----------
    model : str
        The name the server knows the model by.
    base_url : str, optional
        Default EXTRINSPLAT_VLM_URL, else the client's `default_url`.
    api_key : str, optional
        Default `api_key_from_env` (base_url).
    connect_timeout_s, read_timeout_s : float, optional
        Timeouts of each socket operation, in seconds; a request (headers and body) ends by
        their sum from its start, however slowly a server sends.
    retry : RetryPolicy, optional
        Default ``RetryPolicy()``.
    temperature : float or None, optional
        Sampling temperature; None: not sent.
    max_tokens : int or None, optional
        Answer length limit; None: not sent.
    image_format : {"png", "jpeg"}, optional
        How arrays are encoded.
    sleep : callable, optional
        ``sleep(seconds)`` between retries (tests replace it).
    seed : int, optional
        Seed of the jitter.

    Raises
    ------
    ValueError
        For an empty model, an unknown image format, a base URL that is not http(s), or a key
        holding spaces or control characters.
    """

    api = ""
    default_url = ""

    def __init__(
        self,
        model: str,
        base_url: str | None = None,
        api_key: str | None = None,
        *,
        connect_timeout_s: float = 10.0,
        read_timeout_s: float = 300.0,
        retry: RetryPolicy | None = None,
        temperature: float | None = 0.0,
        max_tokens: int | None = None,
        image_format: str = "png",
        sleep: Callable[[float], None] = time.sleep,
        seed: int | None = None,
    ):
        if not model or not isinstance(model, str):
            raise ValueError("model must be a non-empty string (the name the server knows it by)")
        if image_format not in ("png", "jpeg"):
            raise ValueError(f"image_format must be 'png' or 'jpeg', got {image_format!r}")
        self.model = model
        self.base_url = (base_url or os.environ.get(ENV_URL) or self.default_url).rstrip("/")
        if urlsplit(self.base_url).scheme not in ("http", "https"):
            raise ValueError(f"base URL must start with http:// or https://, got {self.base_url!r}")
        self._api_key = checked_key(api_key if api_key is not None else api_key_from_env(self.base_url))
        self.temperature = temperature
        self.max_tokens = max_tokens
        self.image_format = image_format
        timeout = (float(connect_timeout_s), float(read_timeout_s))
        label = f"{type(self).__name__} {self.model!r}"
        self._http = HTTPTransport(self.base_url, timeout, retry or RetryPolicy(), sleep, seed, label, self._scrub)

    @property
    def timeout(self) -> tuple[float, float]:
        """The (connect, read) timeouts of each socket operation, in seconds; their sum is a request's deadline."""
        return self._http.timeout

    @property
    def retry(self) -> RetryPolicy:
        """The retry policy."""
        return self._http.retry

    # -- what subclasses provide --------------------------------------------------------------

    @abc.abstractmethod
    def endpoint(self) -> str:
        """The URL the request is posted to."""

    @abc.abstractmethod
    def headers(self) -> dict[str, str]:
        """HTTP headers of the request (the API key goes here, never into the URL)."""

    @abc.abstractmethod
    def payload(self, images: Sequence[Image], prompt: str) -> dict:
        """The JSON body asking the model about `images` with `prompt`."""

    @abc.abstractmethod
    def answer_text(self, body: Any) -> str:
        """The model's answer text from the decoded JSON response body."""

    # -- public ---------------------------------------------------------------------------------

    @property
    def has_api_key(self) -> bool:
        """Whether the client has an API key (the key itself is never shown)."""
        return bool(self._api_key)

    def __repr__(self) -> str:
        key = "'***'" if self._api_key else "None"
        return f"{type(self).__name__}(model={self.model!r}, base_url={self.base_url!r}, api_key={key})"

    def __getstate__(self):  # no pickling of a live key
        raise TypeError(f"{type(self).__name__} holds an API key and cannot be pickled")

    def describe(self, images: Sequence[Image], prompt: str) -> str:
        """The model's answer to a prompt about images.

        Parameters
        ----------
        images : sequence of numpy.ndarray or bytes
            (H, W, 3) uint8 RGB arrays or PNG / JPEG bytes (one image alone is taken too).
        prompt : str
            The text prompt, not empty.

        Returns
        -------
        str
            The answer text.

        Raises
        ------
        VLMError
            When the request fails for good (after the retries, or at once on a 4xx that
            retrying cannot fix).
        ValueError
            For an empty prompt or an image that cannot be encoded.
        """
        if isinstance(images, (bytes, np.ndarray)):
            images = [images]
        if not isinstance(prompt, str) or not prompt.strip():
            raise ValueError("prompt must be a non-empty string")
        payload = self.payload(list(images), prompt)
        response = self._post(payload)
        try:
            body = json_body(response)
        except NotUTF8Error as exc:  # refused: replacement characters would pass as nouns
            raise self._error(
                f"answered HTTP {response.status_code} with a body that is {exc}; JSON must be UTF-8",
                response.status_code,
            ) from None
        except (ValueError, RecursionError):
            raise self._error(
                f"answered HTTP {response.status_code} with a body that is not JSON: {server_message(response, 120)}",
                response.status_code,
            ) from None
        try:
            text = self.answer_text(body)
        except (KeyError, IndexError, TypeError, AttributeError) as exc:
            raise self._error(
                f"answer has an unexpected shape ({type(exc).__name__}: {exc}): {server_message(response, 200)}",
                response.status_code,
            ) from None
        if not isinstance(text, str) or not text.strip():
            raise self._error("answered with no text", response.status_code)
        return text

    # -- internals --------------------------------------------------------------------------------

    def models_url(self) -> str:
        """The URL listing the server's models (GET), which `check` reads."""
        return f"{self.base_url}/models"

    def model_names(self, body: Any) -> list[str] | None:
        """The model names of the models listing (OpenAI's ``data[].id``); None when not such a listing."""
        return _listed_names(body, "data", "id")

    def knows(self, names: list[str]) -> bool:
        """Whether the model is among the listed `names`."""
        return self.model in names

    def check(self, timeout_s: float = 10.0) -> None:
        """Check, with one cheap GET, that the server answers and knows the model.

        Made before a build's heavy stages, so that a wrong URL, key or model name fails in
        seconds. A server that offers no models listing (404, 405, or another body) passes: it
        answered.

        Parameters
        ----------
        timeout_s : float, optional
            The most seconds the check may take (connect and read), in seconds.

        Raises
        ------
        VLMError
            Fatal: the server cannot be reached, refuses the key (401, 403), or lists its models
            and this one is not among them.
        """
        try:
            response = self._http.get(self.models_url(), self.headers(), timeout_s, MAX_RESPONSE_BYTES)
        except (requests.RequestException, BodyTooLong) as exc:
            raise self._error(
                f"the server does not answer at {self.base_url} ({type(exc).__name__}); is it running, and is the "
                "base URL right?",
                fatal=True,
            ) from None
        status = response.status_code
        if status in (401, 403):
            raise self._error(f"HTTP {status}, {status_hint(status)}: {server_message(response)}", status, True)
        if status == 404 and self.models_url().endswith(f"/models/{self.model}"):  # Gemini: no such model
            raise self._error(f"HTTP 404: the server does not know the model {self.model!r}", status, True)
        if not 200 <= status < 300:
            return  # reachable; it lists no models here
        try:
            names = self.model_names(json_body(response))
        except (ValueError, RecursionError):
            return
        if names is not None and not self.knows(names):
            shown = ", ".join(sorted(names)[:8]) + (", ..." if len(names) > 8 else "")
            raise self._error(
                f"the server does not know the model {self.model!r} (it lists: {shown or 'none'}); check its name",
                fatal=True,
            )

    def _scrub(self, text: str) -> str:
        return text.replace(self._api_key, "***") if self._api_key else text

    def _error(self, message: str, status: int | None = None, fatal: bool = False) -> VLMError:
        return VLMError(
            self._scrub(f"{type(self).__name__} {self.model!r} at {self.endpoint()}: {message}"), status, fatal
        )

    def _post(self, payload: dict) -> requests.Response:
        """POST with the retry policy; the successful (2xx) response, or VLMError."""
        headers = {"Content-Type": "application/json", **self.headers()}
        try:
            return self._http.post(self.endpoint(), json.dumps(payload).encode(), headers, MAX_RESPONSE_BYTES)
        except RequestFailed as exc:
            raise self._error(str(exc), exc.status, exc.fatal) from None


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


class OpenAICompatibleVLM(HTTPVLM):
    """OpenAI chat completions: ``POST {base_url}/chat/completions``.

    A user message whose content is a text part and one ``image_url`` part per image (a base64
    data URL). Works with OpenAI, vLLM, Ollama (``http://localhost:11434/v1``), llama.cpp
    server, LM Studio (``http://localhost:1234/v1``) and Gemini's ``.../v1beta/openai``. The key
    is sent as ``Authorization: Bearer``, and only when there is one (local servers need none).

    Parameters
    ----------
    model, base_url, api_key
        As for `HTTPVLM`.
    image_detail : str, optional
        OpenAI's "low" / "high" / "auto"; None: not sent.
    **kwargs
        The other options of `HTTPVLM`.
    """

    api = "openai"
    default_url = OPENAI_URL

    def __init__(
        self,
        model: str,
        base_url: str | None = None,
        api_key: str | None = None,
        *,
        image_detail: str | None = None,
        **kwargs: Any,
    ):
        super().__init__(model, base_url, api_key, **kwargs)
        self.image_detail = image_detail  # "low" / "high" / "auto" for OpenAI; None: not sent

    def endpoint(self) -> str:
        """``{base_url}/chat/completions``."""
        return f"{self.base_url}/chat/completions"

    def headers(self) -> dict[str, str]:
        """``Authorization: Bearer`` with the key, when there is one."""
        return {"Authorization": f"Bearer {self._api_key}"} if self._api_key else {}

    def payload(self, images: Sequence[Image], prompt: str) -> dict:
        """A chat completion with one user message: the prompt, then one data-URL part per image.

        Parameters
        ----------
        images : sequence of numpy.ndarray or bytes
            (H, W, 3) uint8 RGB arrays or PNG / JPEG bytes.
        prompt : str
            The text prompt.

        Returns
        -------
        dict
            The JSON body.
        """
        content: list[dict] = [{"type": "text", "text": prompt}]
        for image in images:
            mime, data = encode_image(image, self.image_format)
            part = {"url": f"data:{mime};base64,{_b64(data)}"}
            if self.image_detail:
                part["detail"] = self.image_detail
            content.append({"type": "image_url", "image_url": part})
        body: dict = {"model": self.model, "messages": [{"role": "user", "content": content}], "stream": False}
        if self.temperature is not None:
            body["temperature"] = self.temperature
        if self.max_tokens is not None:
            body["max_tokens"] = self.max_tokens
        return body

    def answer_text(self, body: Any) -> str:
        """The first choice's message content (VLMError for a refusal)."""
        message = body["choices"][0]["message"]
        if message.get("refusal"):
            raise VLMError(self._scrub(f"{self.model!r} refused: {message['refusal']}"))
        content = message["content"]
        if isinstance(content, list):  # some servers answer with content parts
            content = "".join(part.get("text", "") for part in content if isinstance(part, dict))
        return content


class GeminiVLM(HTTPVLM):
    """Gemini's native API: ``POST {base_url}/models/{model}:generateContent``.

    One user content whose parts are the images (``inline_data`` with ``mime_type`` and base64
    ``data``) and then the text; the key in the ``x-goog-api-key`` header (never in the URL).

    Parameters
    ----------
    model : str
        The model, with or without the ``models/`` prefix.
    base_url, api_key, **kwargs
        As for `HTTPVLM`.
    """

    api = "gemini"
    default_url = GEMINI_URL

    def __init__(self, model: str, base_url: str | None = None, api_key: str | None = None, **kwargs: Any):
        super().__init__(model.removeprefix("models/"), base_url, api_key, **kwargs)

    def endpoint(self) -> str:
        """``{base_url}/models/{model}:generateContent``."""
        return f"{self.base_url}/models/{self.model}:generateContent"

    def models_url(self) -> str:
        """``{base_url}/models/{model}``: 200 when the model exists, 404 otherwise."""
        return f"{self.base_url}/models/{self.model}"

    def model_names(self, body: Any) -> list[str] | None:
        """Gemini answers for the one model asked: its name when the body names it."""
        name = body.get("name") if isinstance(body, dict) else None
        return [str(name).removeprefix("models/")] if name else None

    def headers(self) -> dict[str, str]:
        """``x-goog-api-key`` with the key, when there is one."""
        return {"x-goog-api-key": self._api_key} if self._api_key else {}

    def payload(self, images: Sequence[Image], prompt: str) -> dict:
        """One user content: the images as ``inline_data`` parts, then the prompt.

        Parameters
        ----------
        images : sequence of numpy.ndarray or bytes
            (H, W, 3) uint8 RGB arrays or PNG / JPEG bytes.
        prompt : str
            The text prompt.

        Returns
        -------
        dict
            The JSON body.
        """
        parts: list[dict] = []
        for image in images:
            mime, data = encode_image(image, self.image_format)
            parts.append({"inline_data": {"mime_type": mime, "data": _b64(data)}})
        parts.append({"text": prompt})
        body: dict = {"contents": [{"role": "user", "parts": parts}]}
        config = {}
        if self.temperature is not None:
            config["temperature"] = self.temperature
        if self.max_tokens is not None:
            config["maxOutputTokens"] = self.max_tokens
        if config:
            body["generationConfig"] = config
        return body

    def answer_text(self, body: Any) -> str:
        """The first candidate's text parts, without thoughts (VLMError for none)."""
        candidates = body.get("candidates") or []
        if not candidates:
            reason = (body.get("promptFeedback") or {}).get("blockReason")
            raise VLMError(
                self._scrub(f"{self.model!r} gave no candidate" + (f" (blocked: {reason})" if reason else ""))
            )
        candidate = candidates[0]
        parts = (candidate.get("content") or {}).get("parts") or []
        text = "".join(p.get("text", "") for p in parts if isinstance(p, dict) and not p.get("thought"))
        if not text.strip():
            raise VLMError(
                self._scrub(f"{self.model!r} answered no text (finishReason {candidate.get('finishReason')})")
            )
        return text


class OllamaVLM(HTTPVLM):
    """Ollama's native API: ``POST {base_url}/api/chat`` with ``stream: false``.

    One user message carrying the prompt and ``images``, a list of base64 strings. No key is
    needed locally; one given (a proxy in front of Ollama) is sent as ``Authorization: Bearer``.
    Parameters as for `HTTPVLM`.
    """

    api = "ollama"
    default_url = OLLAMA_URL

    def endpoint(self) -> str:
        """``{base_url}/api/chat``."""
        return f"{self.base_url}/api/chat"

    def models_url(self) -> str:
        """``{base_url}/api/tags``, the models Ollama has pulled."""
        return f"{self.base_url}/api/tags"

    def model_names(self, body: Any) -> list[str] | None:
        """The ``models[].name`` of Ollama's tags; None when not such a listing."""
        return _listed_names(body, "models", "name")

    def knows(self, names: list[str]) -> bool:
        """Whether the model is pulled: its name, or its name with the implied ``:latest`` tag."""
        return self.model in names or f"{self.model}:latest" in names

    def headers(self) -> dict[str, str]:
        """``Authorization: Bearer`` with the key, when there is one."""
        return {"Authorization": f"Bearer {self._api_key}"} if self._api_key else {}

    def payload(self, images: Sequence[Image], prompt: str) -> dict:
        """One user message with the prompt and the base64 images, not streamed.

        Parameters
        ----------
        images : sequence of numpy.ndarray or bytes
            (H, W, 3) uint8 RGB arrays or PNG / JPEG bytes.
        prompt : str
            The text prompt.

        Returns
        -------
        dict
            The JSON body.
        """
        encoded = [_b64(encode_image(image, self.image_format)[1]) for image in images]
        body: dict = {
            "model": self.model,
            "stream": False,
            "messages": [{"role": "user", "content": prompt, "images": encoded}],
        }
        options = {}
        if self.temperature is not None:
            options["temperature"] = self.temperature
        if self.max_tokens is not None:
            options["num_predict"] = self.max_tokens
        if options:
            body["options"] = options
        return body

    def answer_text(self, body: Any) -> str:
        """The message content."""
        return body["message"]["content"]


def _listed_names(body: Any, list_key: str, name_key: str) -> list[str] | None:
    """The ``body[list_key][].name_key`` of a models listing; None when `body` is not one."""
    entries = body.get(list_key) if isinstance(body, dict) else None
    if not isinstance(entries, list):
        return None
    return [str(m.get(name_key)) for m in entries if isinstance(m, dict) and m.get(name_key) is not None]


#: The HTTP client class of each API name that ``EXTRINSPLAT_VLM_API`` and ``--vlm-api`` accept.
CLIENTS: dict[str, type[HTTPVLM]] = {"openai": OpenAICompatibleVLM, "gemini": GeminiVLM, "ollama": OllamaVLM}
