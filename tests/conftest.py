"""Shared test fixtures.

Real data lives outside the project, in ../shared/data (override with EXTRINSPLAT_DATA);
tests that need it skip with a clear reason when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("EXTRINSPLAT_DATA", REPO.parent / "shared" / "data"))


def data_path(*parts: str) -> Path:
    """Path to a file of the real data set, or skip the test when it is absent."""
    path = DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real data not available: {path} (set EXTRINSPLAT_DATA to the shared data folder)")
    return path


@pytest.fixture
def shared_data():
    """Callable: shared_data('splats', 'biker.ply') -> Path, skipping when absent."""
    return data_path


@pytest.fixture(autouse=True)
def no_vlm_from_the_environment(monkeypatch):
    """No test asks a VLM that the person running the tests has configured (the demo and the
    build ask one when EXTRINSPLAT_VLM_* is set); tests that need these variables set them."""
    for name in ("EXTRINSPLAT_VLM_API", "EXTRINSPLAT_VLM_URL", "EXTRINSPLAT_VLM_MODEL"):
        monkeypatch.delenv(name, raising=False)


@pytest.fixture(scope="session")
def minilm():
    """The real MiniLM encoder (skips without onnxruntime or tokenizers), made once."""
    pytest.importorskip("onnxruntime")
    pytest.importorskip("tokenizers")
    from extrinsplat.semantics.encoders import MiniLMEncoder

    return MiniLMEncoder()


@pytest.fixture
def hub(tmp_path, monkeypatch):
    """A local server that speaks the Hugging Face Hub's file protocol (helpers.FakeHub), with
    HF_ENDPOINT at it and the Hub cache under tmp_path (HF_HOME); stopped after the test."""
    from helpers import FakeHub  # imported here: conftest stays cheap to import

    fake = FakeHub()
    monkeypatch.setenv("HF_ENDPOINT", fake.url)
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    for name in ("HF_HUB_CACHE", "HF_HUB_OFFLINE", "HF_TOKEN", "TRANSFORMERS_OFFLINE"):
        monkeypatch.delenv(name, raising=False)
    yield fake
    fake.stop()
