"""The web viewer: a viser server showing a scene, its training cameras and the panels of `panels`.

Two ways to draw the scene (`render`):

  "splats"  viser's own Gaussian-splat renderer in the browser (WebGL): the Gaussians are sent
            once, and again with new colours or a subset when the selection or its preview
            changes; as fast as the browser's GPU.
  "server"  frames from this project's rasterizer (`extrinsplat.raster.render`, CPU), rendered
            for each browser's camera whenever it moves and shown as the background image: the
            picture is exactly what the library computes, at a rate the CPU allows
            (benchmarks/bench_viewer.py).

viser's browser client ships inside its wheel, so the viewer works offline.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

from extrinsplat.io.files import to_uint8
from extrinsplat.io.gaussians import SH_C0
from extrinsplat.raster import render as rasterize
from extrinsplat.viewer.frames import browser_camera, camera_pose
from extrinsplat.viewer.panels import Panels
from extrinsplat.viewer.state import ViewerState

__all__ = ["RENDER_MODES", "ViewerServer", "free_port", "splat_arrays"]

RENDER_MODES = ("splats", "server")


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on `host` now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def splat_arrays(g) -> dict:
    """Viser's arrays of a scene: centres (N, 3), covariances (N, 3, 3), rgbs (N, 3) and opacities (N, 1).

    The covariance is R S S^T R^T with R the rotation of the unit quaternion and S = diag(scales);
    the colour is the view-independent SH term, C0 sh_dc + 0.5, clipped to [0, 1].

    Parameters
    ----------
    g : Gaussians
        The scene.

    Returns
    -------
    dict
        Keyword arguments of ``scene.add_gaussian_splats`` (float32).
    """
    q = g.quats.astype(np.float64)
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    r = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )
    m = r * g.scales.astype(np.float64)[:, None, :]
    cov = m @ m.transpose(0, 2, 1)
    rgb = np.clip(SH_C0 * g.sh[:, 0].astype(np.float64) + 0.5, 0.0, 1.0)
    return dict(
        centers=g.means.astype(np.float32),
        covariances=cov.astype(np.float32),
        rgbs=rgb.astype(np.float32),
        opacities=g.opacities.astype(np.float32)[:, None],
    )


class _FrameWorker:
    """Renders one browser's view whenever its camera or the scene's display changes (server mode)."""

    def __init__(self, viewer: ViewerServer, client):
        self.viewer, self.client = viewer, client
        self.wake = threading.Event()
        self.done = False
        self.frames = 0
        self.shown_version = -1  # the state's version of the last frame sent
        self.shown = None  # the key of the last frame sent
        self.last_seconds = float("nan")
        self.thread = threading.Thread(target=self._loop, name=f"frames-{client.client_id}", daemon=True)
        self.thread.start()

    def key(self, max_side: int | None = None) -> tuple:
        """(what a frame shows now: the state's version and the camera, the camera)."""
        cam = self.viewer.client_camera(self.client, max_side)
        return (self.viewer.state.version, cam.width, cam.height, cam.viewmat.tobytes(), cam.K.tobytes()), cam

    def current(self) -> bool:
        """Whether the last frame sent is the full-size frame of the present state and camera."""
        return self.shown == self.key()[0]

    def _send(self, cam, g) -> None:
        t0 = time.perf_counter()
        rgb = rasterize(g, cam, background=self.viewer.background).rgb
        self.client.scene.set_background_image(to_uint8(rgb), format="jpeg", jpeg_quality=90)
        self.last_seconds = time.perf_counter() - t0
        self.frames += 1
        self.viewer.frames_shown += 1

    def _loop(self) -> None:
        # Progressive frames: while the camera keeps moving, each frame is rendered at
        # `moving_side` pixels (a quarter of the full frame's pixels at the defaults), so the
        # view follows the mouse; once the camera has rested `settle_s`, one full-size frame.
        last_key, changed_at, preview = None, 0.0, None
        while not self.done:
            self.wake.wait(self.viewer.settle_s if preview is not None else 0.25)
            self.wake.clear()
            if self.done:
                return
            try:
                key, cam = self.key()
                now = time.perf_counter()
                if key != last_key:
                    last_key, changed_at = key, now
                if key == self.shown:
                    continue
                version, g = self.viewer.state.display()
                moving = now - changed_at < self.viewer.settle_s and self.frames > 0
                if moving and self.viewer.moving_side < self.viewer.max_side:
                    if preview != key:
                        self._send(self.key(self.viewer.moving_side)[1], g)
                        preview = key
                    continue
                self._send(cam, g)
                self.shown, self.shown_version, preview = key, version, None
            except Exception:  # noqa: BLE001  (a client that left mid-frame; the next wake tries again)
                if self.done:
                    return
                time.sleep(0.05)


class ViewerServer:
    """A viser server over a `ViewerState`.

    Parameters
    ----------
    state : ViewerState
        The scene, its index and the selection.
    host : str, optional
        Interface to serve on (default loopback only).
    port : int, optional
        TCP port; 0 picks a free one.
    render : str, optional
        "splats" (the browser draws the Gaussians) or "server" (frames of this project's
        rasterizer).
    max_side : int, optional
        Server mode: the longer side of a rendered frame, pixels (the browser scales it up).
    moving_side : int, optional
        Server mode: the longer side of the frames sent while the camera moves; a full
        `max_side` frame follows once it has rested `settle_s` seconds.
    settle_s : float, optional
        Server mode: how long the camera must rest before the full-size frame.
    background : tuple of float, optional
        (3,) RGB background of the server's frames, in [0, 1].

    Raises
    ------
    ValueError
        For an unknown render mode.
    """

    def __init__(
        self,
        state: ViewerState,
        host="127.0.0.1",
        port=0,
        render="splats",
        max_side=640,
        background=(0, 0, 0),
        moving_side=320,
        settle_s=0.15,
    ):
        if render not in RENDER_MODES:
            raise ValueError(f"render must be one of {RENDER_MODES}, got {render!r}")
        import viser  # the optional extra: pip install "extrinsplat[viewer]"

        self.state, self.render_mode, self.max_side = state, render, int(max_side)
        self.moving_side, self.settle_s = min(int(moving_side), self.max_side), float(settle_s)
        self.background = tuple(float(c) for c in background)
        self.frames_shown = 0
        self.host = host
        self.server = viser.ViserServer(host=host, port=int(port) or free_port(host), verbose=False)
        self.port = int(self.server.get_port())
        self._workers: dict[int, _FrameWorker] = {}
        self._shown_version = -1
        self._stop = threading.Event()
        self._client_frusta: dict[int, list] = {}
        self.panels = Panels(self)
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        if render == "splats":
            self._show_splats()
        self._watch = threading.Thread(target=self._watch_loop, name="viewer-watch", daemon=True)
        self._watch.start()

    @property
    def url(self) -> str:
        """The address to open in a browser."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.port}"

    # -- scene ----------------------------------------------------------------------------
    def _frusta(self, client) -> list:
        """The training cameras as frusta in one browser's scene; a click jumps to the camera."""
        cams = self.state.cameras
        if not cams:
            return []
        centers = np.array([c.center for c in cams])
        size = 0.08 * max(float(np.linalg.norm(centers - centers.mean(0), axis=1).mean()), 1e-6)
        handles = []
        for v, cam in enumerate(cams):
            position, wxyz, fov = camera_pose(cam)
            handle = client.scene.add_camera_frustum(
                f"/cameras/{v:04d}",
                fov=fov,
                aspect=cam.width / cam.height,
                scale=size,
                thickness=1.5,
                thickness_units="screen",
                color=(60, 140, 255),
                wxyz=wxyz,
                position=position,
            )
            handle.on_click(lambda event, v=v: self.jump(event.client, v))
            handles.append(handle)
        return handles

    def _show_splats(self) -> None:
        version, g = self.state.display()
        self.server.scene.add_gaussian_splats("/scene", **splat_arrays(g))
        self._shown_version = version

    def _watch_loop(self) -> None:
        while not self._stop.wait(0.05):
            if self.state.version == self._shown_version:
                continue
            self.panels.refresh()
            if self.render_mode == "splats":
                self._show_splats()
            else:
                self._shown_version = self.state.version
                for worker in list(self._workers.values()):
                    worker.wake.set()

    # -- clients --------------------------------------------------------------------------
    def jump(self, client, v: int) -> None:
        """Move a browser's camera to training camera `v`.

        Parameters
        ----------
        client : viser.ClientHandle
            The browser.
        v : int
            Camera index.
        """
        cam = self.state.cameras[v]
        position, wxyz, fov = camera_pose(cam)
        for u, handle in enumerate(self._client_frusta.get(client.client_id, ())):
            handle.visible = u != v  # seen from inside, its own frustum would frame the view
        with client.atomic():
            client.camera.up_direction = -cam.R[1]  # the photo's "up" (y points down in OpenCV axes)
            client.camera.wxyz = wxyz
            client.camera.position = position
            client.camera.fov = fov
            client.camera.look_at = position + cam.R[2] * self._look_distance(cam)

    def _look_distance(self, cam) -> float:
        z = self.state.gaussians.means @ cam.R[2] + cam.t[2]
        z = z[z > 0]
        return float(np.median(z)) if z.size else 1.0

    def client_camera(self, client, max_side: int | None = None):
        """The `Camera` of a browser's view, at most `max_side` pixels on its longer side.

        `max_side` defaults to the server's full frame size.
        """
        cam = client.camera
        w, h = int(cam.image_width or 640), int(cam.image_height or 480)
        s = min(1.0, (max_side or self.max_side) / max(w, h))
        return browser_camera(cam.position, cam.wxyz, cam.fov, max(1, round(w * s)), max(1, round(h * s)))

    def _connect(self, client) -> None:
        self._client_frusta[client.client_id] = self._frusta(client)
        if self.state.cameras:
            self.jump(client, 0)
        if self.render_mode == "server":
            worker = _FrameWorker(self, client)
            self._workers[client.client_id] = worker
            client.camera.on_update(lambda _: worker.wake.set())
            worker.wake.set()

    def _disconnect(self, client) -> None:
        self._client_frusta.pop(client.client_id, None)
        worker = self._workers.pop(client.client_id, None)
        if worker is not None:
            worker.done = True
            worker.wake.set()

    def frames_current(self) -> bool:
        """Server mode: whether every browser has been sent the frame of its present camera and state."""
        return all(w.current() for w in list(self._workers.values()))

    def clients(self) -> dict:
        """The connected browsers, {client id: viser.ClientHandle}."""
        return self.server.get_clients()

    def stop(self) -> None:
        """Stop serving: the frame workers, the watcher and the viser server."""
        self._stop.set()
        for worker in list(self._workers.values()):
            worker.done = True
            worker.wake.set()
        self._watch.join(timeout=2)
        for worker in list(self._workers.values()):
            worker.thread.join(timeout=5)
        self.server.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()

    def serve_forever(self, log=print) -> None:
        """Print the URL and serve until Ctrl-C, then stop cleanly."""
        log(f"extrinsplat viewer: open {self.url}  (Ctrl-C stops)")
        try:
            while True:
                time.sleep(0.5)
        except KeyboardInterrupt:
            log("stopping the viewer")
        finally:
            self.stop()
