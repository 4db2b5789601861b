"""Model files by Hub id (extrinsplat.hub), against a local server that speaks the Hub's file protocol.

The server (helpers.FakeHub, through the `hub` fixture of conftest.py), on 127.0.0.1 in a thread,
answers HEAD and GET on /{repo}/resolve/{revision}/{file} with the headers huggingface_hub needs
(ETag, X-Repo-Commit, Content-Length); HF_ENDPOINT points at it and HF_HOME lies in tmp_path. No
test needs the internet.
"""

from __future__ import annotations

import pytest

from extrinsplat.hub import HubError, resolve_files, resolve_layout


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


def test_layouts_pass_on_only_when_files_are_missing(hub, tmp_path, monkeypatch):
    hub.add("org/model", {"b/enc.onnx": b"E", "b/dec.onnx": b"D"})
    layouts = [("a/enc.onnx", "a/dec.onnx"), ("b/enc.onnx", "b/dec.onnx")]
    assert sorted(resolve_layout("org/model", layouts)) == ["b/dec.onnx", "b/enc.onnx"]
    hub.requests.clear()
    with pytest.raises(HubError, match="no such repository") as info:  # not another layout's problem
        resolve_layout("org/other", layouts)
    assert not info.value.missing and "none of the known" not in str(info.value)
    assert {path.split("/resolve/")[1].split("/", 1)[1] for _, path in hub.requests} == {"a/enc.onnx"}
    with pytest.raises(HubError, match="no revision 'v9'"):
        resolve_layout("org/model", layouts, revision="v9")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")  # offline, the layout in the cache is found
    assert sorted(resolve_layout("org/model", layouts)) == ["b/dec.onnx", "b/enc.onnx"]
    with pytest.raises(HubError, match="none of the known file layouts.*offline") as info:
        resolve_layout("org/model", [("a/enc.onnx",)])
    assert info.value.missing
    folder = tmp_path / "m"
    folder.mkdir()
    with pytest.raises(HubError, match="missing model files a/enc.onnx") as info:
        resolve_files(folder, ["a/enc.onnx"])
    assert info.value.missing
