"""Readers under hard inputs: FIFOs, /dev/zero behind a link, files past their budget, npz bombs, huge PLY
counts, and a small seeded, bounded fuzz of every reader (a few seconds). The VLM cache reads leniently:
an entry it cannot read is missing (None), never an error and never a stall."""

from __future__ import annotations

import io
import json
import os
import random
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest

from extrinsplat.build.manifest import read_json_object
from extrinsplat.evaluation.lerf import load_lerf_annotation
from extrinsplat.grouping.groups import load_groups
from extrinsplat.index import load_index
from extrinsplat.io import files
from extrinsplat.io.cameras import load_gs_cameras_json, load_transforms_json
from extrinsplat.io.files import DamagedNpzError, read_bounded, read_npz
from extrinsplat.io.labels import label_file_shape, read_label_image
from extrinsplat.io.ply import PlyFormatError, load_ply, save_ply
from extrinsplat.semantics.cache import VLMCache
from extrinsplat.semantics.hypotheses import load_hypotheses
from helpers import random_gaussians

CACHE_KEY = "ab" + "0" * 62


class _OneEntryCache(VLMCache):
    """A VLM cache whose only entry is the file given."""

    def __init__(self, entry: Path):
        self.directory, self.entry = entry.parent, entry

    def path(self, key):
        return self.entry


def _read_cache_entry(path):
    answer = _OneEntryCache(Path(path)).get(CACHE_KEY)
    assert answer is None or isinstance(answer, str)
    return answer


READERS = {
    "cameras.json": load_gs_cameras_json,
    "transforms.json": load_transforms_json,
    "label image": read_label_image,
    "label header": label_file_shape,
    "index": load_index,
    "groups": load_groups,
    "build json": read_json_object,
    "ply": load_ply,
    "hypotheses": load_hypotheses,
    "lerf labels": load_lerf_annotation,
    "vlm cache entry": _read_cache_entry,
}
LENIENT = {"vlm cache entry"}  # an unreadable entry is a missing one: None, logged
SUFFIX = {"label image": ".png", "label header": ".npy", "index": ".npz", "groups": ".npz", "ply": ".ply"}


def _finishes(fn, seconds=5.0):
    """fn() in a thread: its exception (or None); fails when it blocks past `seconds`."""
    box = {}

    def target():
        try:
            fn()
        except BaseException as e:  # noqa: BLE001 - handed to the test
            box["error"] = e

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), "the reader blocked"
    return box.get("error")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
@pytest.mark.parametrize("what", sorted(READERS))
def test_every_reader_refuses_a_fifo_without_blocking(tmp_path, what):
    path = tmp_path / f"x{SUFFIX.get(what, '.json')}"
    os.mkfifo(path)
    error = _finishes(lambda: READERS[what](Path(path)))
    if what in LENIENT:
        assert error is None, error
    else:
        assert isinstance(error, (ValueError, OSError)), error


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="no /dev/zero")
@pytest.mark.parametrize("what", sorted(READERS))
def test_every_reader_refuses_dev_zero_behind_a_link(tmp_path, what):
    path = tmp_path / f"x{SUFFIX.get(what, '.json')}"
    path.symlink_to("/dev/zero")
    error = _finishes(lambda: READERS[what](Path(path)))
    if what in LENIENT:
        assert error is None, error
    else:
        assert isinstance(error, (ValueError, OSError)) and not isinstance(error, MemoryError), error


def test_a_file_past_its_budget_is_refused_unread(tmp_path):
    path = tmp_path / "cameras.json"
    with open(path, "wb") as f:
        f.truncate(8 << 30)  # sparse: 8 GB that take no disk
    with pytest.raises(ValueError, match="more than a camera file may hold"):
        load_gs_cameras_json(path)
    with pytest.raises(ValueError, match="refused unread"):
        read_bounded(path, 1 << 20, "thing")
    with pytest.raises(ValueError):
        read_label_image(path.rename(tmp_path / "big.png"))
    path = tmp_path / "big.png"
    with pytest.raises(ValueError, match="refused unread"):
        load_lerf_annotation(path.rename(tmp_path / "frame_00001.json"))
    assert _read_cache_entry(tmp_path / "frame_00001.json") is None


def _npz_with_junk(path: Path, junk_bytes: int, members: dict) -> None:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, array in members.items():
            buf = io.BytesIO()
            np.save(buf, array)
            zf.writestr(f"{name}.npy", buf.getvalue())
        with zf.open("junk.npy", "w") as f:
            header = io.BytesIO()
            np.lib.format.write_array_header_1_0(
                header, {"descr": "|u1", "fortran_order": False, "shape": (junk_bytes,)}
            )
            f.write(header.getvalue())
            zero = bytes(1 << 20)
            for _ in range(junk_bytes >> 20):
                f.write(zero)


@pytest.mark.parametrize("reader", [load_index, load_groups])
def test_unknown_npz_members_are_skipped_unread(tmp_path, monkeypatch, reader):
    path = tmp_path / "x.npz"
    _npz_with_junk(path, 64 << 20, {"format": np.array("not this"), "version": np.array(1)})
    assert path.stat().st_size < 1 << 20
    read = []
    real = files._read_member
    monkeypatch.setattr(files, "_read_member", lambda zf, info, n: read.append(info.filename) or real(zf, info, n))
    with pytest.raises(ValueError):
        reader(path)
    assert "junk.npy" not in read and "format.npy" in read


def test_npz_members_are_capped_in_total(tmp_path):
    path = tmp_path / "x.npz"
    np.savez_compressed(path, a=np.zeros(1 << 20, np.uint8), b=np.zeros(1 << 20, np.uint8))
    assert set(read_npz(path)) == {"a", "b"}
    with pytest.raises(DamagedNpzError, match="together"):
        read_npz(path, max_bytes=(3 << 20) // 2)
    assert set(read_npz(path, members={"a"}, max_bytes=(3 << 20) // 2)) == {"a"}


def test_a_ply_count_past_int64_or_the_file_size_is_refused(tmp_path):
    path = tmp_path / "x.ply"
    save_ply(path, random_gaussians(3))
    data = path.read_bytes()
    for count in (b"9223372036854775808", b"1000000"):
        bad = tmp_path / f"bad{len(count)}.ply"
        bad.write_bytes(data.replace(b"element vertex 3", b"element vertex " + count, 1))
        with pytest.raises(PlyFormatError, match="more than a file"):
            load_ply(bad)


# -- a seeded, bounded fuzz --------------------------------------------------------------------------


def _seeds(tmp_path: Path) -> dict[str, Path]:
    """One valid small file per reader."""
    from extrinsplat.io.cameras import Camera, save_gs_cameras_json
    from extrinsplat.io.files import save_png

    cams = [Camera(np.eye(4), np.diag([20.0, 20.0, 1.0]), 16, 12, f"v{i}") for i in range(2)]
    out = {"cameras.json": save_gs_cameras_json(tmp_path / "cameras.json", cams)}
    frames = [{"file_path": "images/a.png", "transform_matrix": np.eye(4).tolist()}]
    t = dict(fl_x=20.0, fl_y=20.0, cx=8.0, cy=6.0, w=16, h=12, frames=frames)
    (tmp_path / "transforms.json").write_text(json.dumps(t))
    out["transforms.json"] = tmp_path / "transforms.json"
    out["label image"] = save_png(tmp_path / "l.png", np.arange(12 * 16, dtype=np.uint8).reshape(12, 16))
    np.save(tmp_path / "l.npy", np.ones((2, 12, 16), np.int32))
    out["label header"] = tmp_path / "l.npy"
    np.savez(tmp_path / "i.npz", format=np.array("x"), version=np.array(1), meta=np.zeros(3, np.uint8))
    out["index"] = out["groups"] = tmp_path / "i.npz"
    (tmp_path / "m.json").write_text(json.dumps({"format": "extrinsplat.build", "stages": {}}))
    out["build json"] = tmp_path / "m.json"
    save_ply(tmp_path / "g.ply", random_gaussians(4))
    out["ply"] = tmp_path / "g.ply"
    (tmp_path / "h.json").write_text(json.dumps({"L0_1": ["cup", "mug"], "L0_2": ["chair"]}))
    out["hypotheses"] = tmp_path / "h.json"
    info = {"name": "frame_00001.jpg", "width": 16, "height": 12}
    objects = [{"category": "cup", "segmentation": [[1, 1], [9, 1], [9, 8], [1, 8]]}]
    (tmp_path / "frame_00001.json").write_text(json.dumps({"info": info, "objects": objects}))
    out["lerf labels"] = tmp_path / "frame_00001.json"
    cache = VLMCache(tmp_path / "cache")
    out["vlm cache entry"] = cache.put(CACHE_KEY, "tiny-vl", "name it", "cup/mug/teacup")
    assert _read_cache_entry(out["vlm cache entry"]) == "cup/mug/teacup"
    return out


def _mutate(data: bytes, rng: random.Random) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(4)
        i = rng.randrange(max(1, len(b)))
        if op == 0 and b:
            b[i] = rng.randrange(256)
        elif op == 1:
            del b[i:]
        elif op == 2:
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
        else:
            b[i:i] = rng.choice([b"9223372036854775808", b"-1", b"1e309", b"\x00", b"\xff\xfe", b"[[[[[[[["])
    return bytes(b)


def test_seeded_fuzz_of_every_reader_raises_only_documented_errors(tmp_path):
    rng = random.Random(26)
    seeds = _seeds(tmp_path)
    for what, seed_path in sorted(seeds.items()):
        data = seed_path.read_bytes()
        for k in range(25):
            path = tmp_path / f"fuzz_{k}{seed_path.suffix}"
            if what == "label header":
                path = tmp_path / f"fuzz_{k}.npy"
            path.write_bytes(_mutate(data, rng))
            try:
                READERS[what](path)
            except (ValueError, OSError):  # the readers' documented errors (format errors are ValueErrors)
                pass
            path.unlink()
