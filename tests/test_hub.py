"""Model files by Hub id (extrinsplat.hub), against a local server that speaks the Hub's file protocol.

The server, on 127.0.0.1 in a thread, answers HEAD and GET on /{repo}/resolve/{revision}/{file}
with the headers huggingface_hub needs (ETag, X-Repo-Commit, Content-Length); HF_ENDPOINT
points at it and HF_HOME lies in tmp_path. No test needs the internet.
"""

from __future__ import annotations

import hashlib
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import unquote

import pytest

from extrinsplat.hub import HubError, resolve_files, resolve_layout

COMMITS = {"main": "a" * 40, "v1": "b" * 40}


class FakeHub:
    """Files by (repo, commit, path); `requests` records (method, path) of every request."""

    def __init__(self):
        self.files: dict[tuple[str, str, str], bytes] = {}
        self.requests: list[tuple[str, str]] = []
        hub = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def _answer(self, body: bool):
                hub.requests.append((self.command, self.path))
                parts = unquote(self.path.split("?")[0]).lstrip("/").split("/")
                if len(parts) < 5 or parts[2] != "resolve":
                    return self._error(404, "RepoNotFound")
                repo, revision, name = "/".join(parts[:2]), parts[3], "/".join(parts[4:])
                commit = COMMITS.get(revision, revision)
                if not any(r == repo for r, _, _ in hub.files):
                    return self._error(404, "RepoNotFound")
                if commit not in COMMITS.values():
                    return self._error(404, "RevisionNotFound")
                data = hub.files.get((repo, commit, name))
                if data is None:
                    return self._error(404, "EntryNotFound")
                self.send_response(200)
                self.send_header("ETag", '"' + hashlib.sha1(data).hexdigest() + '"')
                self.send_header("X-Repo-Commit", commit)
                self.send_header("Content-Length", str(len(data)))
                self.send_header("Content-Type", "application/octet-stream")
                self.end_headers()
                if body:
                    self.wfile.write(data)

            def _error(self, status: int, code: str):
                self.send_response(status)
                self.send_header("X-Error-Code", code)
                self.send_header("Content-Length", "0")
                self.end_headers()

            def do_HEAD(self):
                self._answer(body=False)

            def do_GET(self):
                self._answer(body=True)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def add(self, repo: str, files: dict[str, bytes], revision: str = "main") -> None:
        for name, data in files.items():
            self.files[(repo, COMMITS[revision], name)] = data

    def stop(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def hub(tmp_path, monkeypatch):
    """A FakeHub, with HF_ENDPOINT at it and the Hub cache under tmp_path."""
    fake = FakeHub()
    monkeypatch.setenv("HF_ENDPOINT", fake.url)
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    for name in ("HF_HUB_CACHE", "HF_HUB_OFFLINE", "HF_TOKEN", "TRANSFORMERS_OFFLINE"):
        monkeypatch.delenv(name, raising=False)
    yield fake
    fake.stop()


def test_files_come_from_the_hub_and_then_from_its_cache(hub, tmp_path, monkeypatch):
    hub.add("org/model", {"onnx/a.onnx": b"AAA", "tokenizer.json": b"{}"})
    paths = resolve_files("org/model", ["onnx/a.onnx", "tokenizer.json"])
    assert paths["onnx/a.onnx"].read_bytes() == b"AAA"
    assert str(tmp_path / "hf") in str(paths["onnx/a.onnx"])  # HF_HOME, read at the call
    assert any(m == "GET" for m, _ in hub.requests)
    hub.stop()  # nothing listens now: offline mode reads the cache
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    again = resolve_files("org/model", ["onnx/a.onnx", "tokenizer.json"])
    assert again == paths


def test_revisions_are_pinned(hub):
    hub.add("org/model", {"w.bin": b"new"})
    hub.add("org/model", {"w.bin": b"old"}, revision="v1")
    assert resolve_files("org/model", ["w.bin"])["w.bin"].read_bytes() == b"new"
    assert resolve_files("org/model", ["w.bin"], revision="v1")["w.bin"].read_bytes() == b"old"
    assert resolve_files("org/model", ["w.bin"], revision="b" * 40)["w.bin"].read_bytes() == b"old"
    with pytest.raises(HubError, match="no revision 'v9'"):
        resolve_files("org/model", ["w.bin"], revision="v9")


def test_errors_name_the_manual_route(hub, monkeypatch):
    hub.add("org/model", {"a.onnx": b"A"})
    with pytest.raises(HubError, match="no file missing.onnx"):
        resolve_files("org/model", ["missing.onnx"])
    with pytest.raises(HubError, match="no such repository.*pass that folder"):
        resolve_files("org/other", ["a.onnx"])
    hub.requests.clear()
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(HubError, match="offline.*not in the cache.*into a folder.*pass that folder") as info:
        resolve_files("org/model", ["a.onnx"])
    assert isinstance(info.value, FileNotFoundError)
    assert not hub.requests  # offline: nothing asked
    with pytest.raises(HubError, match="neither a folder nor a Hub repository id"):
        resolve_files("no-such-folder", ["a.onnx"])


def test_a_local_folder_is_used_as_it_is(tmp_path, hub):
    (tmp_path / "m" / "onnx").mkdir(parents=True)
    (tmp_path / "m" / "onnx" / "a.onnx").write_bytes(b"A")
    assert resolve_files(tmp_path / "m", ["onnx/a.onnx"]) == {"onnx/a.onnx": tmp_path / "m" / "onnx" / "a.onnx"}
    with pytest.raises(HubError, match="missing model files onnx/b.onnx"):
        resolve_files(tmp_path / "m", ["onnx/a.onnx", "onnx/b.onnx"])
    assert not hub.requests


def test_the_first_complete_layout_wins(hub):
    hub.add("org/model", {"onnx/vision_encoder.onnx": b"E", "onnx/prompt_encoder_mask_decoder.onnx": b"D"})
    layouts = [("encoder.onnx", "decoder.onnx"), ("onnx/vision_encoder.onnx", "onnx/prompt_encoder_mask_decoder.onnx")]
    paths = resolve_layout("org/model", layouts)
    assert sorted(paths) == ["onnx/prompt_encoder_mask_decoder.onnx", "onnx/vision_encoder.onnx"]
    with pytest.raises(HubError, match="none of the known file layouts"):
        resolve_layout("org/model", [("x.onnx",)])
