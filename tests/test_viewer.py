"""The web viewer: its state without a browser, and in headless Chromium a typed query and a drawn box
whose highlighted pixels must fall where the known selection projects."""

from __future__ import annotations

import io
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

import extrinsplat as xs
from extrinsplat.build.demo import run_demo
from extrinsplat.index import load_index
from extrinsplat.viewer import open_state, parse_nouns
from extrinsplat.viewer.frames import browser_camera, camera_pose, nearest_camera, screen_to_view

CHROMIUM = os.environ.get("EXTRINSPLAT_CHROMIUM", "/usr/bin/chromium")
FLAGS = [
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
VIEWPORT = (1280, 640)  # wide: the demo scene in the middle, the panel on the right
SHOTS = os.environ.get("EXTRINSPLAT_VIEWER_SHOTS")  # a folder: keep the screenshots (docs/images)


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("viewer") / "demo"
    run_demo(out, n_views=6, gaussians_per_object=400, width=160, height=120, vlm=False, log=lambda s: None)
    return out


# -- without a browser ---------------------------------------------------------------------


def test_parse_nouns():
    assert parse_nouns(" mug, coffee cup,,mug ,cup") == ["mug", "coffee cup", "cup"]


def test_camera_round_trip(demo_dir):
    state = open_state(demo_dir)
    cam = state.cameras[2]
    position, wxyz, fov = camera_pose(cam)
    back = browser_camera(position, wxyz, fov, cam.width, cam.height)
    np.testing.assert_allclose(back.viewmat, cam.viewmat, atol=1e-9)
    np.testing.assert_allclose(back.K, cam.K, atol=1e-9)
    assert nearest_camera(state.cameras, position, wxyz) == 2
    # the same pose on a canvas twice the size: a drawn point lands on the same photo pixel
    big = browser_camera(position, wxyz, fov, 2 * cam.width, 2 * cam.height)
    xy = np.array([[0.25, 0.5], [0.75, 0.1]])
    np.testing.assert_allclose(screen_to_view(big, cam, xy, state.gaussians.means), xy * [cam.width, cam.height])


def test_state_query_preview_export(demo_dir, tmp_path):
    state = open_state(demo_dir)
    answer = state.run_query("mug")
    truth = xs.query(state.index, "mug", state.encoder)
    assert answer.matched and [r[0] for r in answer.rows] == list(truth.object_ids)
    np.testing.assert_array_equal(state.selection, truth.gaussians)
    v0, lit = state.display()
    assert len(lit) == len(state.gaussians)
    state.set_mode("isolate")
    assert len(state.display()[1]) == truth.gaussians.size and state.display()[0] > v0
    state.set_mode("hide")
    assert len(state.display()[1]) == len(state.gaussians) - truth.gaussians.size
    with pytest.raises(ValueError, match="mode"):
        state.set_mode("explode")
    path = state.export("selection", tmp_path / "sel.ply")
    assert len(xs.load_ply(path)) == truth.gaussians.size
    assert state.remove_selection() == truth.gaussians.size
    assert len(xs.load_ply(state.export("scene"))) == len(state.gaussians) - truth.gaussians.size
    assert (demo_dir / "exports" / "scene_1.ply").is_file()
    state.undo_removals()
    assert len(state.edited()) == len(state.gaussians)
    none = state.run_query("giraffe")
    assert not none.matched and state.selection.size == 0
    assert "nothing matches" in none.markdown() and "closest:" in none.markdown() and len(none.rows) == 3
    oid = state.index.object_ids[0]
    assert state.select_object(oid).title.startswith(oid)
    np.testing.assert_array_equal(state.selection, state.index.gaussians(0))
    assert [r[0] for r in state.object_rows()] == list(state.index.object_ids)


def test_prompted_object_is_saved_and_searchable(tmp_path, demo_dir):
    out = tmp_path / "copy"
    shutil.copytree(demo_dir, out)
    state = open_state(out)
    n_objects = len(state.index)
    truth = xs.query(state.index, "mug", state.encoder)
    cam = state.cameras[0]
    box = _projected_box(state.gaussians.subset(truth.gaussians), cam, pad=0.15)
    result = state.prompt(0, box=box)
    assert _covers(state.gaussians, result.gaussians, truth.gaussians, box, cam)
    oid = state.add_pending(["thermos", "flask"])
    index = load_index(out / "index.npz")
    assert index.object_ids[-1] == oid and index.nouns[-1] == ("thermos", "flask") and len(index) == n_objects + 1
    np.testing.assert_array_equal(index.gaussians(oid), result.gaussians)
    assert (out / "prompted" / oid / f"{cam.name}.png").is_file() and (out / "prompted" / "objects.json").is_file()
    assert oid in open_state(out).run_query("thermos").markdown()
    with pytest.raises(ValueError, match="draw a box"):
        state.add_pending(["x"])


# -- in a browser --------------------------------------------------------------------------


def _projected_box(g, cam, pad=0.0):
    """(x0, y0, x1, y1) pixels of the selection's silhouette (alpha >= 0.5) in `cam`, padded."""
    mask = xs.render(g, cam).alpha >= 0.5
    ys, xs_ = np.nonzero(mask)
    w, h = xs_.max() - xs_.min() + 1, ys.max() - ys.min() + 1
    return (
        max(0.0, xs_.min() - pad * w),
        max(0.0, ys.min() - pad * h),
        min(cam.width, xs_.max() + 1 + pad * w),
        min(cam.height, ys.max() + 1 + pad * h),
    )


def _covers(g, found, truth, box, cam) -> bool:
    """Whether a prompted selection holds >= 90 % of the true Gaussians and its silhouette lies >= 80 % in the box."""
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    silhouette = xs.render(g.subset(found), cam).alpha >= 0.5
    held = np.intersect1d(found, truth).size >= 0.9 * truth.size
    return bool(held and silhouette[y0:y1, x0:x1].sum() >= 0.8 * silhouette.sum())


def _wait(predicate, timeout: float, what: str):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture
def browser_page(demo_dir, tmp_path):
    """(viewer server, Playwright page) on a copy of the demo folder; both closed afterwards."""
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium, or set EXTRINSPLAT_CHROMIUM)")
    pytest.importorskip("viser", reason="the viewer extra is not installed (pip install 'extrinsplat[viewer]')")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    from extrinsplat.viewer.server import ViewerServer

    out = tmp_path / "index"
    shutil.copytree(demo_dir, out)
    server = ViewerServer(open_state(out), port=0, render="server")
    try:
        with sync_api.sync_playwright() as p:
            context = p.chromium.launch_persistent_context(
                str(tmp_path / "profile"),
                executable_path=CHROMIUM,
                args=FLAGS,
                viewport={"width": VIEWPORT[0], "height": VIEWPORT[1]},
            )
            try:
                page = context.new_page()
                page.set_default_timeout(20_000)
                page.goto(server.url)
                yield server, page
            finally:
                context.close()
    finally:
        server.stop()


def _shot(page, name: str | None = None) -> np.ndarray:
    data = page.screenshot()
    if SHOTS and name:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        Path(SHOTS, name).write_bytes(data)
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).astype(np.int32)


def _frame_of(server, version: int) -> None:
    """Wait until every browser has been sent the frame of its camera and the state's `version` (or later)."""
    _wait(lambda: server.state.version >= version and server.frames_current(), 20, f"a frame of version {version}")


def _highlight_score(before, after, expected, panel_x):
    """(precision, recall, count) of the pixels that stayed bright (highlighted) against the expected mask.

    Highlighted: changed, and kept >= 45 % of their brightness (the rest keep 30 %, see
    viewer.state.DIM); only the view left of the panel counts.
    """
    b, a = before.sum(2), after.sum(2)
    region = np.zeros(b.shape, bool)
    region[:, : int(panel_x)] = True
    lit = region & (np.abs(after - before).sum(2) > 12) & (a >= 0.45 * b) & (b > 90)
    near = ndimage.binary_dilation(expected, iterations=4)
    inside = region & expected & (b > 90)
    precision = (lit & near).sum() / max(lit.sum(), 1)
    recall = (lit & expected).sum() / max(inside.sum(), 1)
    return precision, recall, int(lit.sum())


def _expected_mask(server, client, ids) -> np.ndarray:
    cam = client.camera
    full = browser_camera(cam.position, cam.wxyz, cam.fov, VIEWPORT[0], VIEWPORT[1])
    return xs.render(server.state.gaussians.subset(ids), full).alpha >= 0.5, full


def _check_highlight(page, server, before, expected, panel_x, name, min_precision=0.9, min_recall=0.5):
    def good():
        after = _shot(page)
        p, r, n = _highlight_score(before, after, expected, panel_x)
        return (p, r, n) if p >= min_precision and r >= min_recall and n > 150 else None

    try:
        score = _wait(good, 15, "the highlight in the screenshot")
    except AssertionError:
        p, r, n = _highlight_score(before, _shot(page, f"failed_{name}"), expected, panel_x)
        raise AssertionError(f"{name}: precision {p:.2f}, recall {r:.2f}, {n} highlighted pixels") from None
    _shot(page, name)
    return score


@pytest.mark.slow
def test_browser_query_and_drawn_box(browser_page):
    server, page = browser_page
    state = server.state
    query_box, nouns_box = page.locator("input:visible").nth(0), page.locator("input:visible").nth(1)
    query_box.wait_for()
    client = _wait(lambda: next(iter(server.clients().values()), None), 20, "the browser to connect")
    _wait(lambda: client.camera.image_width == VIEWPORT[0], 20, "the browser's camera")
    _frame_of(server, state.version)
    time.sleep(0.3)  # the browser paints the frame it was sent
    before = _shot(page, "viewer_start.png")
    panel_x = query_box.bounding_box()["x"] - 140  # the panel's left edge: its labels sit left of the inputs
    truth = xs.query(state.index, "mug", state.encoder)
    expected, full = _expected_mask(server, client, truth.gaussians)
    assert expected[:, : int(panel_x)].sum() > 300, "the mug should be in view, left of the panel"

    # a typed query: the answer in the panel, the selection highlighted where it projects
    query_box.fill("mug")
    query_box.press("Enter")
    _wait(lambda: state.answer.title.startswith("'mug'"), 10, "the query's answer")
    page.get_by_text("mug handle").first.wait_for()
    _frame_of(server, state.version)
    _check_highlight(page, server, before, expected, panel_x, "viewer_query.png")

    query_box.fill("giraffe")
    query_box.press("Enter")
    page.get_by_text("nothing matches").first.wait_for()
    page.get_by_text("closest:").first.wait_for()

    # a box drawn with Shift + drag around the mug: the prompted selection, highlighted there too
    page.get_by_role("button", name="Clear selection").click()
    x0, y0, x1, y1 = _projected_box(state.gaussians.subset(truth.gaussians), full, pad=0.15)
    page.keyboard.down("Shift")
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move((x0 + x1) / 2, (y0 + y1) / 2, steps=4)
    page.mouse.move(x1, y1, steps=4)
    page.mouse.up()
    page.keyboard.up("Shift")
    _wait(lambda: state.pending is not None, 40, "the prompted selection")
    picked = state.pending[0].gaussians
    assert _covers(state.gaussians, picked, truth.gaussians, (x0, y0, x1, y1), full)
    expected, _ = _expected_mask(server, client, picked)
    _frame_of(server, state.version)
    _check_highlight(page, server, before, expected, panel_x, "viewer_box.png")

    # named and added: saved to the folder, and found by a query
    nouns_box.fill("thermos, travel mug")
    nouns_box.press("Enter")
    page.get_by_role("button", name="Add object").click()
    _wait(lambda: state.pending is None, 10, "the new object")
    oid = state.index.object_ids[-1]
    saved = load_index(state.out_dir / "index.npz")
    assert saved.object_ids[-1] == oid and saved.nouns[-1] == ("thermos", "travel mug")
    query_box.fill("thermos")
    query_box.press("Enter")
    page.get_by_text(f"{oid}: thermos").first.wait_for()
    _frame_of(server, state.version)
    expected, _ = _expected_mask(server, client, state.selection)
    _check_highlight(page, server, before, expected, panel_x, "viewer_new_object.png")


def test_cli_select_starts_an_index_folder(demo_dir, tmp_path, capsys):
    from extrinsplat.build.pipeline import open_built
    from extrinsplat.cli.app import main

    out = tmp_path / "new_index"
    state = open_state(demo_dir)
    truth = xs.query(state.index, "mug", state.encoder)
    box = ",".join(f"{v:.1f}" for v in _projected_box(state.gaussians.subset(truth.gaussians), state.cameras[0], 0.15))
    name = state.cameras[0].name
    args = [
        "select",
        str(demo_dir / "scene"),
        "--view",
        name,
        "--box",
        box,
        "--nouns",
        "thermos, flask",
        "--out",
        str(out),
    ]
    assert main([*args, "--rounds", "1"]) == 0
    assert "L0_1: " in capsys.readouterr().out
    built = open_built(out)
    assert built.index.object_ids == ("L0_1",) and len(built.scene.gaussians) == len(state.gaussians)
    assert xs.query(built.index, "thermos", built.encoder).object_ids == ("L0_1",)
    other = ["--out", str(tmp_path / "other"), "--rounds", "1", "--rule", "clean"]
    assert main([*args[:-2], *other, "--min-visible", "0.5", "--behind-tol", "0.1"]) == 0
    assert open_built(tmp_path / "other").index.object_ids == ("L0_1",)
    with pytest.raises(SystemExit):
        main([*args, "--behind-tol", "-1"])
    assert (
        main(["select", str(demo_dir / "scene"), "--view", "nope", "--box", box, "--nouns", "x", "--out", str(out)])
        == 2
    )
