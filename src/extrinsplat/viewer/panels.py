"""The viewer's panel and the pointer gestures in the view.

Search, the selection's preview and exports, new objects from a box or clicks, the object list
and the training cameras.

Gestures: Shift + drag draws a box, Ctrl (Cmd) + click adds a point; both run the prompted
selection (`select_by_prompt`) on the training photo nearest to the browser's camera.
"""

from __future__ import annotations

import threading

import numpy as np

from extrinsplat.viewer.frames import nearest_camera, screen_to_view
from extrinsplat.viewer.objects import parse_nouns
from extrinsplat.viewer.state import MODES

__all__ = ["Panels"]

HELP = (
    "**New object**: *Shift + drag* a box in the view, or *Ctrl + click* points and press "
    "*Select from points*; then type its nouns and press *Add object*."
)


class Panels:
    """The GUI of a `ViewerServer` (built in the constructor; `refresh` shows the state's answer).

    Parameters
    ----------
    viewer : ViewerServer
        The server; its `state` is what the panels change.
    """

    def __init__(self, viewer):
        self.viewer = viewer
        self.state = viewer.state
        gui = viewer.server.gui
        self._points: list = []  # (x, y) in [0, 1] of the canvas, with the client that clicked
        self._busy = threading.Lock()
        has_index = self.state.index is not None
        with gui.add_folder("Search"):
            self.query = gui.add_text("Query", "", disabled=not has_index, hint="e.g. 'mug' or 'bear nose'")
            self.answer = gui.add_markdown(self.state.answer.markdown())
        self.query.on_update(lambda _: self.state.run_query(self.query.value))
        with gui.add_folder("Selection"):
            self.mode = gui.add_button_group("Preview", list(MODES))
            self.mode.on_click(lambda e: self.state.set_mode(e.target.value))
            remove = gui.add_button("Remove from scene", hint="stage the removal of the selection")
            remove.on_click(lambda _: self._say(f"{self.state.remove_selection():,} Gaussians removed (staged)"))
            undo = gui.add_button("Undo removals")
            undo.on_click(lambda _: (self.state.undo_removals(), self._say("removals undone")))
            clear = gui.add_button("Clear selection")
            clear.on_click(lambda _: self.state.clear())
            export_sel = gui.add_button("Export selection (PLY)")
            export_sel.on_click(lambda e: self._export("selection", e.client))
            export_scene = gui.add_button("Export edited scene (PLY)")
            export_scene.on_click(lambda e: self._export("scene", e.client))
            self.status = gui.add_markdown("")
        can_prompt = bool(self.state.cameras) and self.state.encoder is not None
        with gui.add_folder("New object", visible=can_prompt):
            gui.add_markdown(HELP)
            from_points = gui.add_button("Select from points")
            from_points.on_click(lambda e: self._from_points(e.client))
            self.nouns = gui.add_text("Nouns", "", hint="comma-separated, e.g. 'mug, coffee cup'")
            add = gui.add_button("Add object")
            add.on_click(lambda _: self._add())
        if self.state.cameras:
            names = [c.name or str(v) for v, c in enumerate(self.state.cameras)]
            with gui.add_folder("Cameras", expand_by_default=False):
                self.camera = gui.add_dropdown("Jump to", names, initial_value=names[0])
            self.camera.on_update(lambda e: self._jump(e.client, names.index(self.camera.value)))
        self.objects = gui.add_folder("Objects", expand_by_default=has_index)
        self._object_buttons: dict = {}
        self._add_object_buttons()
        if can_prompt:
            viewer.server.scene.on_rect_select(modifier="shift")(self._on_box)
            viewer.server.scene.on_click(modifier="cmd/ctrl")(self._on_click)
        self._shown = None

    # -- output -----------------------------------------------------------------------------
    def refresh(self) -> None:
        """Show the state's current answer (called when its version changes)."""
        text = self.state.answer.markdown()
        if text != self._shown:
            self.answer.content = text
            self._shown = text
        if set(self._object_buttons) != {r[0] for r in self.state.object_rows()}:
            self._add_object_buttons()

    def _say(self, text: str) -> None:
        self.status.content = text

    def _add_object_buttons(self) -> None:
        with self.objects:
            for oid, level, nouns, size in self.state.object_rows():
                if oid in self._object_buttons:
                    continue
                label = f"{oid} (level {level}, {size:,}): {', '.join(nouns[:3]) or 'no nouns'}"
                button = self.viewer.server.gui.add_button(label)
                button.on_click(lambda _, oid=oid: self.state.select_object(oid))
                self._object_buttons[oid] = button

    def _export(self, what: str, client) -> None:
        try:
            path = self.state.export(what)
        except ValueError as e:
            self._say(f"export: {e}")
            return
        self._say(f"wrote `{path}`")
        if client is not None:
            client.send_file_download(path.name, path.read_bytes())

    def _jump(self, client, v: int) -> None:
        targets = [client] if client is not None else list(self.viewer.clients().values())
        for c in targets:
            self.viewer.jump(c, v)

    # -- prompts ------------------------------------------------------------------------------
    def _prompt_async(self, client, box_xy=None, points_xy=None) -> None:
        """Map the drawn box / points to the nearest training camera and run the prompted selection there."""
        cam_b = self.viewer.client_camera(client)
        v = nearest_camera(self.state.cameras, client.camera.position, client.camera.wxyz)
        cam = self.state.cameras[v]
        means = self.state.gaussians.means
        box = points = None
        if box_xy is not None:
            (x0, y0), (x1, y1) = box_xy
            corners = screen_to_view(cam_b, cam, np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]]), means)
            lo = np.clip(corners.min(0), 0, [cam.width - 1, cam.height - 1])
            hi = np.clip(corners.max(0), 1, [cam.width, cam.height])
            box = (*lo, *hi)
        if points_xy is not None:
            pts = screen_to_view(cam_b, cam, np.asarray(points_xy), means)
            points = np.clip(pts, 0, [cam.width - 1e-3, cam.height - 1e-3])

        def run():
            if not self._busy.acquire(blocking=False):
                self._say("a selection is already running")
                return
            try:
                self._say(f"selecting in view {cam.name!r} ...")
                result = self.state.prompt(v, box=box, points=points)
                self._say(f"{result.gaussians.size:,} Gaussians from view {cam.name!r}; type nouns and *Add object*")
            except ValueError as e:
                self._say(f"selection failed: {e}")
            finally:
                self._busy.release()

        threading.Thread(target=run, name="prompt", daemon=True).start()

    def _on_box(self, event) -> None:
        self._points = []
        self._prompt_async(event.client, box_xy=(event.screen_min, event.screen_max))

    def _on_click(self, event) -> None:
        self._points.append(tuple(event.screen_pos))
        self._say(f"{len(self._points)} point(s); press *Select from points*")

    def _from_points(self, client) -> None:
        if not self._points:
            self._say("Ctrl + click points on the object first")
            return
        points, self._points = self._points, []
        self._prompt_async(client, points_xy=points)

    def _add(self) -> None:
        nouns = parse_nouns(self.nouns.value)
        try:
            oid = self.state.add_pending(nouns)
        except ValueError as e:
            self._say(f"not added: {e}")
            return
        where = f" to `{self.state.out_dir / 'index.npz'}`" if self.state.out_dir else ""
        self._say(f"added {oid} ({', '.join(nouns)}){where}")
        self.nouns.value = ""
