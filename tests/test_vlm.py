"""The VLM clients against a real HTTP server on 127.0.0.1 that speaks each protocol as its
public documentation gives it (request shape checked, images decoded), and that can be told
to be slow, to fail with 429/5xx, to drop the connection, to refuse a key or a model, or to
answer garbage. Retry delays go through an injected sleep, so no test waits on a backoff."""

from __future__ import annotations

import base64
import email.utils
import io
import json
import logging
import re
import threading
import time
import traceback
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest
from PIL import Image

from extrinsplat.semantics.cache import VLMCache, describe_cached
from extrinsplat.semantics.http import retry_after_seconds
from extrinsplat.semantics.hypotheses import ask_hypotheses
from extrinsplat.semantics.vlm import (
    GeminiVLM,
    OllamaVLM,
    OpenAICompatibleVLM,
    RetryPolicy,
    VLMError,
    encode_image,
    vlm_from_env,
)

KEY = "sk-test-SECRET-0123456789abcdef"
MODEL = "tiny-vl:1b"
ANSWER = "teacup/cup/mug/tableware/container"


def decode_png_or_jpeg(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


class Protocol:
    """Checks one API's request as documented and shapes its answers and errors."""

    name = ""

    def path(self, model):  # the URL path the client must POST to
        raise NotImplementedError

    def check_key(self, headers) -> bool:
        raise NotImplementedError

    def images_and_prompt(self, body) -> tuple[list[bytes], str]:
        raise NotImplementedError

    def ok(self, model, text) -> dict:
        raise NotImplementedError

    def error(self, status, message) -> dict:
        return {"error": {"message": message, "type": "invalid_request_error", "code": status}}


class OpenAIProtocol(Protocol):
    name = "openai"

    def path(self, model):
        return "/v1/chat/completions"

    def check_key(self, headers):
        return headers.get("Authorization") == f"Bearer {KEY}"

    def images_and_prompt(self, body):
        assert isinstance(body["model"], str) and body["stream"] is False
        (message,) = body["messages"]
        assert message["role"] == "user"
        texts = [p["text"] for p in message["content"] if p["type"] == "text"]
        images = []
        for part in message["content"]:
            assert part["type"] in ("text", "image_url")
            if part["type"] == "image_url":
                match = re.fullmatch(r"data:(image/(?:png|jpeg));base64,(.+)", part["image_url"]["url"], re.S)
                assert match, part["image_url"]["url"][:40]
                images.append(base64.b64decode(match.group(2), validate=True))
        assert len(texts) == 1
        return images, texts[0]

    def ok(self, model, text):
        return {
            "id": "chatcmpl-1",
            "object": "chat.completion",
            "created": 0,
            "model": model,
            "choices": [{"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": "stop"}],
            "usage": {"prompt_tokens": 10, "completion_tokens": 5, "total_tokens": 15},
        }


class GeminiProtocol(Protocol):
    name = "gemini"

    def path(self, model):
        return f"/v1beta/models/{model}:generateContent"

    def check_key(self, headers):
        return headers.get("x-goog-api-key") == KEY

    def images_and_prompt(self, body):
        (content,) = body["contents"]
        assert content["role"] == "user"
        images, texts = [], []
        for part in content["parts"]:
            inline = part.get("inline_data") or part.get("inlineData")
            if inline is not None:
                mime = inline.get("mime_type") or inline.get("mimeType")
                assert mime in ("image/png", "image/jpeg")
                images.append(base64.b64decode(inline["data"], validate=True))
            else:
                texts.append(part["text"])
        assert len(texts) == 1
        return images, texts[0]

    def ok(self, model, text):
        return {
            "candidates": [
                {"content": {"parts": [{"text": text}], "role": "model"}, "finishReason": "STOP", "index": 0}
            ],
            "usageMetadata": {"promptTokenCount": 10, "candidatesTokenCount": 5},
            "modelVersion": model,
        }

    def error(self, status, message):
        names = {
            400: "INVALID_ARGUMENT",
            401: "UNAUTHENTICATED",
            404: "NOT_FOUND",
            429: "RESOURCE_EXHAUSTED",
            500: "INTERNAL",
            503: "UNAVAILABLE",
        }
        return {"error": {"code": status, "message": message, "status": names.get(status, "UNKNOWN")}}


class OllamaProtocol(Protocol):
    name = "ollama"

    def path(self, model):
        return "/api/chat"

    def check_key(self, headers):
        return True  # Ollama itself has no keys

    def images_and_prompt(self, body):
        assert body["stream"] is False
        (message,) = body["messages"]
        assert message["role"] == "user" and isinstance(message["content"], str)
        return [base64.b64decode(i, validate=True) for i in message["images"]], message["content"]

    def ok(self, model, text):
        return {
            "model": model,
            "created_at": "2024-01-01T00:00:00Z",
            "message": {"role": "assistant", "content": text},
            "done": True,
            "done_reason": "stop",
        }

    def error(self, status, message):
        return {"error": message}


PROTOCOLS = {"openai": OpenAIProtocol(), "gemini": GeminiProtocol(), "ollama": OllamaProtocol()}


class FakeVLMServer:
    """ThreadingHTTPServer on 127.0.0.1. `script` is a list of behaviours used by the next
    requests in turn (then "ok"): "ok", ("slow", s), ("status", code, {headers}, message),
    "drop", ("garbage", body), ("json", obj). `answer(images, prompt)` makes the text."""

    def __init__(self, protocol: str, key_required: bool = True):
        self.protocol = PROTOCOLS[protocol]
        self.key_required = key_required and protocol != "ollama"
        self.script: list = []
        self.requests: list[dict] = []
        self.answer = lambda images, prompt: ANSWER
        self.delay_s = 0.0
        self.lock = threading.Lock()
        self.in_flight = 0
        self.max_in_flight = 0
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_POST(self):
                server.handle(self)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
        self.thread.start()

    @property
    def url(self):
        host, port = self.httpd.server_address
        base = f"http://{host}:{port}"
        return {"openai": base + "/v1", "gemini": base + "/v1beta", "ollama": base}[self.protocol.name]

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()

    def send(self, handler, status, obj=None, headers=None, raw=None):
        data = raw if raw is not None else json.dumps(obj).encode()
        try:
            handler.send_response(status)
            handler.send_header("Content-Type", "application/json" if raw is None else "text/html")
            handler.send_header("Content-Length", str(len(data)))
            for name, value in (headers or {}).items():
                handler.send_header(name, value)
            handler.end_headers()
            handler.wfile.write(data)
        except OSError:  # the client gave up (read timeout)
            pass

    def handle(self, handler):
        body = json.loads(handler.rfile.read(int(handler.headers["Content-Length"])))
        with self.lock:
            behaviour = self.script.pop(0) if self.script else "ok"
            self.in_flight += 1
            self.max_in_flight = max(self.max_in_flight, self.in_flight)
        try:
            record = {"path": handler.path, "headers": dict(handler.headers), "body": body, "behaviour": behaviour}
            with self.lock:
                self.requests.append(record)
            if self.delay_s:
                time.sleep(self.delay_s)
            if behaviour == "drop":
                handler.close_connection = True
                return
            if isinstance(behaviour, tuple) and behaviour[0] == "slow":
                time.sleep(behaviour[1])
                behaviour = "ok"
            if isinstance(behaviour, tuple) and behaviour[0] == "status":
                _, code, headers, message = behaviour
                return self.send(handler, code, self.protocol.error(code, message), headers)
            if isinstance(behaviour, tuple) and behaviour[0] == "garbage":
                return self.send(handler, 200, raw=behaviour[1])
            if isinstance(behaviour, tuple) and behaviour[0] == "json":
                return self.send(handler, 200, behaviour[1])
            expected = self.protocol.path(body.get("model", MODEL) if self.protocol.name != "gemini" else MODEL)
            if handler.path != expected:
                return self.send(handler, 404, self.protocol.error(404, f"no route {handler.path}"))
            if self.key_required and not self.protocol.check_key(handler.headers):
                given = handler.headers.get("Authorization") or handler.headers.get("x-goog-api-key") or ""
                return self.send(handler, 401, self.protocol.error(401, f"Incorrect API key provided: {given}"))
            if self.protocol.name != "gemini" and body["model"] != MODEL:
                return self.send(handler, 404, self.protocol.error(404, f"model '{body['model']}' not found"))
            images, prompt = self.protocol.images_and_prompt(body)
            record["images"] = [decode_png_or_jpeg(i) for i in images]
            record["raw_images"] = images
            record["prompt"] = prompt
            self.send(handler, 200, self.protocol.ok(MODEL, self.answer(record["images"], prompt)))
        finally:
            with self.lock:
                self.in_flight -= 1


CLIENTS = {"openai": OpenAICompatibleVLM, "gemini": GeminiVLM, "ollama": OllamaVLM}


@pytest.fixture(params=sorted(PROTOCOLS))
def server(request):
    s = FakeVLMServer(request.param)
    yield s
    s.close()


class Sleeps(list):
    """An injected sleep that records the delays instead of waiting."""

    def __call__(self, seconds):
        self.append(seconds)


def client_for(server, sleeps=None, **kwargs):
    kwargs.setdefault("retry", RetryPolicy(max_retries=3, backoff_base_s=0.01, backoff_max_s=0.05))
    kwargs.setdefault("read_timeout_s", 5.0)
    kwargs.setdefault("connect_timeout_s", 2.0)
    kwargs.setdefault("api_key", KEY)
    cls = CLIENTS[server.protocol.name]
    return cls(MODEL, server.url, sleep=sleeps if sleeps is not None else Sleeps(), seed=0, **kwargs)


def images_for_test():
    rng = np.random.default_rng(3)
    array = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    png = encode_image(rng.integers(0, 256, (10, 12, 3), dtype=np.uint8), "png")[1]
    jpeg = encode_image(np.full((16, 16, 3), 200, np.uint8), "jpeg")[1]
    return array, png, jpeg


# --- the protocols ---------------------------------------------------------------------------


def test_each_protocol_sends_the_documented_request_and_images_arrive_intact(server):
    array, png, jpeg = images_for_test()
    vlm = client_for(server)
    assert vlm.describe([array, png, jpeg], "name the object") == ANSWER
    (request,) = server.requests
    assert request["prompt"] == "name the object"
    decoded = request["images"]
    assert len(decoded) == 3
    np.testing.assert_array_equal(decoded[0], array)  # arrays travel as lossless PNG
    np.testing.assert_array_equal(decoded[1], decode_png_or_jpeg(png))
    assert request["raw_images"][1] == png and request["raw_images"][2] == jpeg  # bytes pass through
    body = request["body"]
    if server.protocol.name == "openai":
        assert body["model"] == MODEL and body["temperature"] == 0.0 and "max_tokens" not in body
    elif server.protocol.name == "gemini":
        assert body["generationConfig"] == {"temperature": 0.0}
        assert request["path"] == f"/v1beta/models/{MODEL}:generateContent"
        assert KEY not in request["path"]  # the key travels in a header, never in the URL
    else:
        assert body["model"] == MODEL and body["options"] == {"temperature": 0.0}


def test_max_tokens_and_jpeg_encoding_are_sent_in_each_protocols_terms(server):
    vlm = client_for(server, max_tokens=64, image_format="jpeg", temperature=None)
    vlm.describe([np.zeros((8, 8, 3), np.uint8)], "p")
    body = server.requests[0]["body"]
    assert server.requests[0]["raw_images"][0].startswith(b"\xff\xd8\xff")
    if server.protocol.name == "openai":
        assert body["max_tokens"] == 64 and "temperature" not in body
    elif server.protocol.name == "gemini":
        assert body["generationConfig"] == {"maxOutputTokens": 64}
    else:
        assert body["options"] == {"num_predict": 64}


def test_bad_images_are_refused_before_any_request(server):
    vlm = client_for(server)
    with pytest.raises(ValueError, match="neither PNG nor JPEG"):
        vlm.describe([b"GIF89a..."], "p")
    with pytest.raises(ValueError, match=r"\(H,W,3\) uint8"):
        vlm.describe([np.zeros((4, 4), np.uint8)], "p")
    assert server.requests == []


# --- retries -------------------------------------------------------------------------------------


def test_429_with_retry_after_seconds_is_honoured(server):
    sleeps = Sleeps()
    server.script = [("status", 429, {"Retry-After": "7"}, "rate limit reached")]
    assert client_for(server, sleeps).describe([np.zeros((4, 4, 3), np.uint8)], "p") == ANSWER
    assert len(server.requests) == 2
    assert sleeps == [7.0]  # the server's wait, not the (much shorter) backoff


def test_retry_after_as_http_date():
    now = 1_700_000_000.0
    date = email.utils.formatdate(now + 30, usegmt=True)
    assert retry_after_seconds(date, now=now) == pytest.approx(30.0)
    assert retry_after_seconds("12", now=now) == 12.0
    assert retry_after_seconds(email.utils.formatdate(now - 30, usegmt=True), now=now) == 0.0
    assert retry_after_seconds("soon", now=now) is None
    assert retry_after_seconds(None) is None


def test_429_with_an_http_date_waits_until_then(server):
    sleeps = Sleeps()
    date = email.utils.formatdate(time.time() + 20, usegmt=True)
    server.script = [("status", 429, {"Retry-After": date}, "slow down")]
    client_for(server, sleeps).describe([np.zeros((4, 4, 3), np.uint8)], "p")
    assert len(sleeps) == 1 and 15.0 < sleeps[0] <= 20.0


def test_a_retry_after_beyond_the_limit_is_a_clear_error_not_an_hour_of_waiting(server):
    sleeps = Sleeps()
    server.script = [("status", 429, {"Retry-After": "3600"}, "daily quota exceeded")]
    with pytest.raises(
        VLMError, match=r"asks to wait 3600 s.*daily quota exceeded|daily quota exceeded.*asks to wait 3600 s"
    ):
        client_for(server, sleeps).describe([np.zeros((4, 4, 3), np.uint8)], "p")
    assert sleeps == [] and len(server.requests) == 1


def test_5xx_are_retried_with_growing_jittered_backoff(server):
    sleeps = Sleeps()
    server.script = [
        ("status", 500, {}, "internal"),
        ("status", 503, {}, "overloaded"),
        ("status", 502, {}, "bad gateway"),
    ]
    vlm = client_for(server, sleeps, retry=RetryPolicy(max_retries=3, backoff_base_s=0.01, backoff_max_s=1.0))
    assert vlm.describe([np.zeros((4, 4, 3), np.uint8)], "p") == ANSWER
    assert len(server.requests) == 4
    for i, delay in enumerate(sleeps):  # d = 0.01 * 2**i, drawn in [d/2, d]
        assert 0.005 * 2**i <= delay <= 0.01 * 2**i
    assert len(set(sleeps)) == 3


def test_persistent_5xx_gives_up_after_the_bounded_retries_with_the_servers_message(server):
    sleeps = Sleeps()
    server.script = [("status", 500, {}, "model crashed")] * 10
    with pytest.raises(VLMError, match="gave up after 4 attempts.*HTTP 500.*model crashed") as info:
        client_for(server, sleeps).describe([np.zeros((4, 4, 3), np.uint8)], "p")
    assert info.value.status == 500 and not info.value.fatal
    assert len(server.requests) == 4 and len(sleeps) == 3


def test_dropped_connections_are_retried_then_reported(server):
    sleeps = Sleeps()
    server.script = ["drop", "drop"]
    assert client_for(server, sleeps).describe([np.zeros((4, 4, 3), np.uint8)], "p") == ANSWER
    assert len(server.requests) == 3
    server.script = ["drop"] * 10
    server.requests.clear()
    with pytest.raises(VLMError, match="gave up after 4 attempts.*ConnectionError") as info:
        client_for(server, sleeps).describe([np.zeros((4, 4, 3), np.uint8)], "p")
    assert info.value.status is None and len(server.requests) == 4


def test_a_slow_server_hits_the_read_timeout_and_the_retry_gets_the_answer(server):
    server.script = [("slow", 1.0)]
    vlm = client_for(server, read_timeout_s=0.2)
    assert vlm.describe([np.zeros((4, 4, 3), np.uint8)], "p") == ANSWER
    assert len(server.requests) == 2
    server.script = [("slow", 1.0)] * 3
    with pytest.raises(VLMError, match="read timeout"):
        client_for(server, read_timeout_s=0.2, retry=RetryPolicy(max_retries=1, backoff_base_s=0.0)).describe(
            [np.zeros((4, 4, 3), np.uint8)], "p"
        )


def test_nothing_listening_is_a_connection_error_after_retries():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sleeps = Sleeps()
    vlm = OllamaVLM(
        MODEL,
        f"http://127.0.0.1:{port}",
        retry=RetryPolicy(max_retries=2, backoff_base_s=0.01),
        sleep=sleeps,
        connect_timeout_s=1.0,
    )
    with pytest.raises(
        VLMError, match="gave up after 3 attempts.*ConnectionError .connection refused.; is the server running"
    ) as info:
        vlm.describe([np.zeros((4, 4, 3), np.uint8)], "p")
    assert len(sleeps) == 2
    assert info.value.fatal  # never reached: every other object would fail alike, so a build stops at once


# --- errors retrying cannot fix ------------------------------------------------------------


@pytest.mark.parametrize("protocol", ["openai", "gemini"])
def test_a_wrong_key_is_a_fatal_error_at_once_and_the_key_never_shows(protocol, caplog):
    server = FakeVLMServer(protocol)
    try:
        wrong = "sk-wrong-KEY-that-must-not-leak-42"
        vlm = client_for(server, api_key=wrong)
        with caplog.at_level(logging.DEBUG):
            with pytest.raises(VLMError, match="HTTP 401, the API key is missing or was refused") as info:
                vlm.describe([np.zeros((4, 4, 3), np.uint8)], "p")
        assert info.value.fatal and info.value.status == 401 and len(server.requests) == 1
        # the server echoed the key in its message: it is scrubbed everywhere
        text = "".join(traceback.format_exception(info.type, info.value, info.tb))
        assert "Incorrect API key provided" in str(info.value)
        assert wrong not in text and wrong not in repr(info.value) and wrong not in repr(vlm)
        assert wrong not in caplog.text
        assert "api_key='***'" in repr(vlm)
    finally:
        server.close()


def test_retry_logs_never_carry_the_key(caplog):
    server = FakeVLMServer("openai")
    try:
        server.script = [("status", 503, {}, f"overloaded, key {KEY}")]
        with caplog.at_level(logging.DEBUG):
            client_for(server).describe([np.zeros((4, 4, 3), np.uint8)], "p")
        assert "retry 1/3" in caplog.text and KEY not in caplog.text and "***" in caplog.text
    finally:
        server.close()


def test_a_missing_key_is_refused_clearly():
    server = FakeVLMServer("openai")
    try:
        with pytest.raises(VLMError, match="401, the API key is missing"):
            client_for(server, api_key="").describe([np.zeros((4, 4, 3), np.uint8)], "p")
        assert "Authorization" not in server.requests[0]["headers"]
    finally:
        server.close()


def test_an_unknown_model_names_the_model_and_the_servers_message(server):
    cls = CLIENTS[server.protocol.name]
    vlm = cls("no-such-model", server.url, api_key=KEY, sleep=Sleeps())
    with pytest.raises(VLMError, match="'no-such-model'.*HTTP 404, unknown model or wrong base URL") as info:
        vlm.describe([np.zeros((4, 4, 3), np.uint8)], "p")
    assert info.value.fatal and len(server.requests) == 1


def test_gemini_bad_key_answered_with_400_is_fatal():
    server = FakeVLMServer("gemini")
    try:
        server.script = [("status", 400, {}, "API key not valid. Please pass a valid API key.")]
        with pytest.raises(VLMError, match="API key not valid.*INVALID_ARGUMENT") as info:
            client_for(server).describe([np.zeros((4, 4, 3), np.uint8)], "p")
        assert info.value.fatal and info.value.status == 400
    finally:
        server.close()


def test_garbage_answers_are_clear_errors_not_retried(server):
    vlm = client_for(server)
    server.script = [("garbage", b"<html><body>502 proxy error</body></html>")]
    with pytest.raises(VLMError, match="not JSON.*proxy error"):
        vlm.describe([np.zeros((4, 4, 3), np.uint8)], "p")
    server.script = [("json", {"unexpected": [1, 2]})]
    with pytest.raises(VLMError, match="unexpected shape|no candidate"):
        vlm.describe([np.zeros((4, 4, 3), np.uint8)], "p")
    server.script = [("json", server.protocol.ok(MODEL, "   "))]
    with pytest.raises(VLMError, match="no text"):
        vlm.describe([np.zeros((4, 4, 3), np.uint8)], "p")
    assert len(server.requests) == 3


def test_gemini_blocked_prompt_and_thought_parts():
    server = FakeVLMServer("gemini")
    try:
        vlm = client_for(server)
        server.script = [("json", {"promptFeedback": {"blockReason": "SAFETY"}})]
        with pytest.raises(VLMError, match="blocked: SAFETY"):
            vlm.describe([np.zeros((4, 4, 3), np.uint8)], "p")
        parts = [{"text": "thinking about it", "thought": True}, {"text": "cup/mug"}]
        server.script = [("json", {"candidates": [{"content": {"parts": parts, "role": "model"}}]})]
        assert vlm.describe([np.zeros((4, 4, 3), np.uint8)], "p") == "cup/mug"
    finally:
        server.close()


def test_openai_refusal_and_content_parts():
    server = FakeVLMServer("openai")
    try:
        vlm = client_for(server)
        message = {"role": "assistant", "content": None, "refusal": "I can't help with that."}
        server.script = [("json", {"choices": [{"index": 0, "message": message}]})]
        with pytest.raises(VLMError, match="refused: I can't help"):
            vlm.describe([np.zeros((4, 4, 3), np.uint8)], "p")
        message = {"role": "assistant", "content": [{"type": "text", "text": "cup/"}, {"type": "text", "text": "mug"}]}
        server.script = [("json", {"choices": [{"index": 0, "message": message}]})]
        assert vlm.describe([np.zeros((4, 4, 3), np.uint8)], "p") == "cup/mug"
    finally:
        server.close()


# --- configuration -----------------------------------------------------------------------------


ENV_NAMES = [
    "EXTRINSPLAT_VLM_API",
    "EXTRINSPLAT_VLM_URL",
    "EXTRINSPLAT_VLM_MODEL",
    "EXTRINSPLAT_VLM_API_KEY",
    "OPENAI_API_KEY",
    "GEMINI_API_KEY",
    "GOOGLE_API_KEY",
]


@pytest.fixture
def clean_env(monkeypatch):
    for name in ENV_NAMES:
        monkeypatch.delenv(name, raising=False)
    return monkeypatch


def test_vlm_from_env(clean_env):
    assert vlm_from_env() is None
    clean_env.setenv("OPENAI_API_KEY", KEY)
    assert vlm_from_env() is None  # a provider key alone switches nothing on
    clean_env.setenv("EXTRINSPLAT_VLM_MODEL", "gpt-4o-mini")
    vlm = vlm_from_env()
    assert isinstance(vlm, OpenAICompatibleVLM) and vlm.base_url == "https://api.openai.com/v1" and vlm.has_api_key
    assert KEY not in repr(vlm)
    clean_env.setenv("EXTRINSPLAT_VLM_URL", "http://localhost:8000/v1")
    assert not vlm_from_env().has_api_key  # the OpenAI key is never sent to another server
    clean_env.setenv("EXTRINSPLAT_VLM_API_KEY", "local-key")
    assert vlm_from_env().has_api_key
    clean_env.setenv("EXTRINSPLAT_VLM_API", "ollama")
    clean_env.delenv("EXTRINSPLAT_VLM_URL")
    vlm = vlm_from_env(read_timeout_s=12.0)
    assert isinstance(vlm, OllamaVLM) and vlm.base_url == "http://localhost:11434" and vlm.timeout[1] == 12.0
    clean_env.setenv("EXTRINSPLAT_VLM_API", "gemini")
    clean_env.delenv("EXTRINSPLAT_VLM_API_KEY")
    clean_env.setenv("GEMINI_API_KEY", KEY)
    vlm = vlm_from_env()
    assert (
        isinstance(vlm, GeminiVLM)
        and vlm.has_api_key
        and vlm.endpoint().endswith("/models/gpt-4o-mini:generateContent")
    )
    clean_env.setenv("EXTRINSPLAT_VLM_API", "claude")
    with pytest.raises(ValueError, match="EXTRINSPLAT_VLM_API='claude'"):
        vlm_from_env()
    clean_env.setenv("EXTRINSPLAT_VLM_API", "openai")
    clean_env.delenv("EXTRINSPLAT_VLM_MODEL")
    with pytest.raises(ValueError, match="EXTRINSPLAT_VLM_MODEL is not set"):
        vlm_from_env()


def test_constructor_arguments(clean_env):
    with pytest.raises(ValueError, match="model"):
        OllamaVLM("")
    with pytest.raises(ValueError, match="http"):
        OllamaVLM("m", "localhost:11434")
    with pytest.raises(TypeError, match="cannot be pickled"):
        import pickle

        pickle.dumps(OpenAICompatibleVLM("m", api_key=KEY))
    assert GeminiVLM("models/gemini-2.0-flash").model == "gemini-2.0-flash"


# --- cache, concurrency, resuming ------------------------------------------------------------------


def test_cache_answers_without_asking_and_holds_no_key(server, tmp_path):
    cache = VLMCache(tmp_path / "cache")
    vlm = client_for(server)
    images = [np.full((6, 6, 3), 9, np.uint8)]
    assert describe_cached(vlm, images, "p", cache) == (ANSWER, False)
    assert describe_cached(vlm, images, "p", cache) == (ANSWER, True)
    assert len(server.requests) == 1 and len(cache) == 1
    describe_cached(vlm, images, "another prompt", cache)
    describe_cached(vlm, [np.full((6, 6, 3), 10, np.uint8)], "p", cache)
    assert len(server.requests) == 3 and len(cache) == 3
    for path in (tmp_path / "cache").rglob("*"):
        if path.is_file():
            assert KEY.encode() not in path.read_bytes()
    assert not list((tmp_path / "cache").rglob("*.tmp"))


def test_many_objects_at_once_respect_the_concurrency_limit_and_resume_from_the_cache(tmp_path):
    server = FakeVLMServer("ollama")
    try:
        server.delay_s = 0.1
        ids = [f"L0_{i}" for i in range(1, 10)]
        views = {i: [np.full((8, 8, 3), k, np.uint8)] for k, i in enumerate(ids)}
        server.answer = lambda images, prompt: f"thing{int(images[0][0, 0, 0])}/object"
        # the first run dies for a third of the objects: the server drops them for good
        server.script = ["ok", "ok", "ok"] + ["drop"] * 12
        vlm = client_for(server, retry=RetryPolicy(max_retries=1, backoff_base_s=0.0))
        hyps, failures = ask_hypotheses(ids, vlm, views, cache=tmp_path / "c", max_workers=3)
        assert server.max_in_flight <= 3
        assert len(hyps) + len(failures) == 9 and len(failures) >= 1
        assert all("ConnectionError" in f.error for f in failures)
        asked_first = len(server.requests)
        server.script, server.delay_s, server.max_in_flight = [], 0.0, 0
        hyps2, failures2 = ask_hypotheses(ids, vlm, views, cache=tmp_path / "c", max_workers=3)
        assert failures2 == []
        assert len(server.requests) - asked_first == len(failures)  # only the missing ones were asked
        assert list(hyps2) == ids
        assert all(hyps2[i] == [f"thing{k}", "object"] for k, i in enumerate(ids))
        assert {i: hyps2[i] for i in hyps} == hyps
    finally:
        server.close()


def test_concurrent_requests_do_overlap():
    server = FakeVLMServer("openai")
    try:
        server.delay_s = 0.2
        ids = [f"L0_{i}" for i in range(6)]
        views = {i: [np.full((4, 4, 3), k, np.uint8)] for k, i in enumerate(ids)}
        hyps, failures = ask_hypotheses(ids, client_for(server), views, max_workers=3)
        assert failures == [] and len(hyps) == 6
        assert 2 <= server.max_in_flight <= 3
    finally:
        server.close()


def test_a_fatal_error_stops_the_run_instead_of_failing_every_object():
    server = FakeVLMServer("openai")
    try:
        ids = [f"L0_{i}" for i in range(20)]
        views = {i: [np.full((4, 4, 3), k, np.uint8)] for k, i in enumerate(ids)}
        with pytest.raises(VLMError, match="401") as info:
            ask_hypotheses(ids, client_for(server, api_key="bad-key-123"), views, max_workers=2)
        assert "bad-key-123" not in str(info.value)
        assert len(server.requests) < 20
    finally:
        server.close()


# --- hostile servers and damaged keys ----------------------------------------------------------


def test_a_key_with_control_characters_is_refused_without_showing_it(server):
    for bad in (KEY + "\r\nX-Injected: 1", "sk two words"):
        with pytest.raises(ValueError, match="spaces or control characters") as info:
            client_for(server, api_key=bad)
        assert KEY not in str(info.value) and "two words" not in str(info.value)
    # a pasted trailing newline is only whitespace around it: taken away
    assert client_for(server, api_key=KEY + "\n").describe([np.zeros((4, 4, 3), np.uint8)], "p") == ANSWER


def test_redirects_are_not_followed_and_say_where_to(server):
    server.script = [("status", 307, {"Location": "http://elsewhere.invalid/v1/chat"}, "moved")]
    with pytest.raises(VLMError, match="redirects to 'http://elsewhere.invalid/v1/chat'; give that URL") as info:
        client_for(server).describe([np.zeros((4, 4, 3), np.uint8)], "p")
    assert info.value.fatal and len(server.requests) == 1


def test_an_endless_answer_is_cut_at_the_size_limit(server, monkeypatch):
    import extrinsplat.semantics.vlm as vlm_module

    monkeypatch.setattr(vlm_module, "MAX_RESPONSE_BYTES", 1000)
    server.script = [("garbage", b"x" * 5000)]
    with pytest.raises(VLMError, match="longer than") as info:
        client_for(server).describe([np.zeros((4, 4, 3), np.uint8)], "p")
    assert info.value.fatal


def test_over_deep_json_answers_are_clear_errors(server):
    server.script = [("garbage", b"[" * 100000 + b"]" * 100000)]
    with pytest.raises(VLMError, match="not JSON"):
        client_for(server).describe([np.zeros((4, 4, 3), np.uint8)], "p")


def test_retry_after_dates_without_a_zone_are_gmt(monkeypatch):
    monkeypatch.setenv("TZ", "America/New_York")  # local time 5 hours off GMT: not what the date means
    time.tzset()
    now = 1_700_000_000.0
    stamp = time.gmtime(now + 30)
    asctime = time.strftime("%a %b %d %H:%M:%S %Y", stamp)  # the third HTTP date form: no zone, GMT
    try:
        assert retry_after_seconds(asctime, now=now) == pytest.approx(30.0)
        assert retry_after_seconds(
            email.utils.formatdate(now + 30).replace("+0000", "-0000"), now=now
        ) == pytest.approx(30.0)
    finally:
        monkeypatch.undo()
        time.tzset()


def test_retry_policy_values_are_checked():
    for bad in (
        dict(max_retries=-1),
        dict(max_retries=1.5),
        dict(backoff_base_s=float("nan")),
        dict(max_retry_after_s=-1),
    ):
        with pytest.raises(ValueError):
            RetryPolicy(**bad)


class TrickleServer:
    """A server on 127.0.0.1 that answers every connection one byte every `interval_s`: the status
    line and headers at once and then the body (``headers_first``), or everything from the first
    byte on. Each byte comes well within any read timeout; only a deadline on the whole answer ends it."""

    def __init__(self, headers_first: bool = True, interval_s: float = 0.5):
        import socket

        body = json.dumps({"choices": [{"message": {"content": ANSWER}}]}).encode() * 20
        head = f"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {len(body)}\r\n\r\n".encode()
        self.head, self.body = (head, body) if headers_first else (b"", head + body)
        self.interval_s = interval_s
        self.stop = threading.Event()
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}/v1"
        self.thread = threading.Thread(target=self.serve, daemon=True)
        self.thread.start()

    def serve(self):
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except OSError:
                continue
            threading.Thread(target=self.trickle, args=(conn,), daemon=True).start()

    def trickle(self, conn):
        with conn:
            try:
                conn.settimeout(1.0)
                conn.recv(1 << 20)  # the request (its first part is enough)
                conn.sendall(self.head)
                for i in range(len(self.body)):
                    if self.stop.wait(self.interval_s):
                        return
                    conn.sendall(self.body[i : i + 1])
            except OSError:  # the client gave up and closed the connection
                pass

    def close(self):
        self.stop.set()
        self.sock.close()
        self.thread.join(2.0)


@pytest.mark.parametrize("headers_first", [True, False], ids=["body", "status-line"])
def test_a_trickling_server_is_cut_at_the_read_deadline(headers_first):
    # the deadline of a request is its connect and read timeouts together (see the module docstring)
    server = TrickleServer(headers_first)
    vlm = OpenAICompatibleVLM(
        MODEL,
        server.url,
        api_key=None,
        connect_timeout_s=0.5,
        read_timeout_s=1.0,
        retry=RetryPolicy(max_retries=0),
        sleep=Sleeps(),
    )
    box = {}

    def ask():
        start = time.monotonic()
        try:
            vlm.describe([np.zeros((4, 4, 3), np.uint8)], "p")
        except VLMError as exc:
            box["error"] = exc
        box["elapsed"] = time.monotonic() - start

    try:
        thread = threading.Thread(target=ask, daemon=True)
        thread.start()
        thread.join(6.0)
        assert not thread.is_alive(), "a server sending a byte every 0.5 s held the request past its deadline"
    finally:
        server.close()
    assert box["elapsed"] < 1.5 + 0.5 + 0.5  # the deadline, one trickle interval, and slack
    assert "read timeout" in str(box.get("error")) and "127.0.0.1" in str(box["error"])


@pytest.mark.parametrize("where", ["start", "middle"])
def test_an_answer_that_is_not_utf8_is_refused_naming_the_server_and_the_byte(server, where):
    text = ANSWER.replace("/", "/\udcff/", 1) if where == "middle" else "\udcff" + ANSWER
    data = json.dumps(server.protocol.ok(MODEL, text), ensure_ascii=False).encode("utf-8", "surrogateescape")
    offset = data.index(b"\xff")
    server.script = [("garbage", data)]
    with pytest.raises(VLMError, match=rf"not valid UTF-8 .*byte {offset}\b") as info:
        client_for(server).describe([np.zeros((4, 4, 3), np.uint8)], "p")
    assert server.url in str(info.value) and "\ufffd" not in str(info.value)
    assert len(server.requests) == 1  # the same answer would come again: not retried
