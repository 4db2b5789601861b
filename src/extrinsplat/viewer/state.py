"""What the viewer shows, without the browser.

The scene, the current selection and how it is previewed, text queries, the staged removals,
exports, and objects added by a prompt.

Every change bumps `ViewerState.version`; `ViewerState.display()` gives the Gaussians to draw
for it (the selection tinted and the rest dimmed, or the selection alone, or the scene without
it), made once per version so that each frame only renders.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from extrinsplat.edit import keep, remove, tint
from extrinsplat.index import add_object, query, scene_hash
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.io.ply import save_ply
from extrinsplat.masks.prompted import select_by_prompt
from extrinsplat.raster import render
from extrinsplat.viewer.objects import save_prompted_object

__all__ = ["MODES", "Answer", "ViewerState"]

MODES = ("highlight", "isolate", "hide")
HIGHLIGHT = (1.0, 0.8, 0.0)  # the selection's tint (as edit.highlight_render)
DIM = 0.3  # brightness kept by the rest
STRENGTH = 0.5  # how far the selection's colours move towards HIGHLIGHT


@dataclass
class Answer:
    """What the panel says about the current selection.

    Attributes
    ----------
    title : str
        One line, e.g. ``"'mug': 1 object, 812 Gaussians"`` or ``"'giraffe': nothing matches"``.
    rows : list of tuple
        (object id, noun, score) of the matched objects, best first; for nothing matched, the
        closest objects.
    matched : bool
        Whether anything matched.
    """

    title: str
    rows: list = field(default_factory=list)
    matched: bool = True

    def markdown(self) -> str:
        """The answer as Markdown for the panel."""
        lines = [f"**{self.title}**"]
        if self.rows and not self.matched:
            lines.append("closest: " + ", ".join(f"{o} {n!r} ({s:.2f})" for o, n, s in self.rows))
        elif self.rows:
            lines += [f"- {o}: {n} ({s:.2f})" for o, n, s in self.rows]
        return "\n\n".join(lines)


class _Photos(Sequence):
    """The photos of the cameras, read on demand; a render of the scene where a camera has none."""

    def __init__(self, gaussians, cameras, image):
        self._g, self._cams, self._image = gaussians, cameras, image

    def __len__(self) -> int:
        return len(self._cams)

    def __getitem__(self, v):
        if self._image is not None:
            try:
                return self._image(v)
            except Exception:  # noqa: BLE001  (a missing or unreadable photo: the scene's own render stands in)
                pass
        return render(self._g, self._cams[v], background=(1.0, 1.0, 1.0)).rgb


class ViewerState:
    """The scene, its index and what the viewer shows of them.

    Parameters
    ----------
    gaussians : Gaussians
        The scene, N Gaussians.
    cameras : sequence of Camera, optional
        The training cameras (frusta to jump to; the prompt views).
    index : ExtrinsicIndex, optional
        The index over the scene; None: no queries, no object list.
    encoder : TextEncoder, optional
        The index's text encoder (needed with an index).
    out_dir : str or os.PathLike, optional
        The index folder: new objects and exports are written there (exports into out_dir/exports).
    image : callable, optional
        ``image(v)`` -> (H, W, 3) photo of camera v for the prompted selection; a render of the
        scene stands in where it is None or fails.
    """

    def __init__(self, gaussians: Gaussians, cameras=(), index=None, encoder=None, out_dir=None, image=None):
        self.gaussians = gaussians
        self.cameras = list(cameras)
        self.index = index
        self.encoder = encoder
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.photos = _Photos(gaussians, self.cameras, image)
        self.selection = np.zeros(0, np.int64)
        self.mode = "highlight"
        self.removed = np.zeros(len(gaussians), bool)
        self.answer = Answer("type a query, pick an object, or draw a box", matched=False)
        self.pending = None  # the last prompted selection, until it is added as an object
        self.version = 0
        self.lock = threading.RLock()
        self._display: tuple[int, Gaussians] | None = None

    # -- selection ---------------------------------------------------------------------
    def _set(self, ids, answer: Answer) -> None:
        with self.lock:
            self.selection = np.unique(np.asarray(ids, np.int64))
            self.answer = answer
            self.version += 1

    def run_query(self, text: str) -> Answer:
        """Select what a text names (`extrinsplat.index.query`); the closest objects when nothing does.

        Parameters
        ----------
        text : str
            The query.

        Returns
        -------
        Answer
            Also kept as `answer`; the selection becomes the query's Gaussians.
        """
        text = str(text).strip()
        if self.index is None or not text:
            self._set(
                [], Answer("no index: nothing to search" if self.index is None else "type a query", matched=False)
            )
            return self.answer
        sel = query(self.index, text, self.encoder)
        if len(sel):
            n = len(sel.object_ids)
            rows = [(o, nn, float(s)) for o, nn, s in zip(sel.object_ids, sel.nouns, sel.scores)]
            title = f"{text!r}: {n} object{'s' if n != 1 else ''}, {sel.gaussians.size:,} Gaussians"
            self._set(sel.gaussians, Answer(title, rows, True))
        else:
            closest = query(self.index, text, self.encoder, top_k=3)
            rows = [(o, nn, float(s)) for o, nn, s in zip(closest.object_ids, closest.nouns, closest.scores)]
            self._set([], Answer(f"{text!r}: nothing matches", rows, False))
        return self.answer

    def select_object(self, object_id: str) -> Answer:
        """Select one object of the index.

        Parameters
        ----------
        object_id : str
            Its id.

        Returns
        -------
        Answer
            Its id, nouns and size.
        """
        o = self.index.index_of(object_id)
        ids = self.index.gaussians(o)
        nouns = ", ".join(self.index.nouns[o]) or "(no nouns)"
        self._set(ids, Answer(f"{object_id}: {nouns}, {ids.size:,} Gaussians", [], True))
        return self.answer

    def clear(self) -> None:
        """Select nothing."""
        self._set([], Answer("nothing selected", matched=False))

    def object_rows(self) -> list[tuple[str, int, tuple, int]]:
        """The index's objects: (object id, level, nouns, size) each, in index order."""
        if self.index is None:
            return []
        sizes = self.index.sizes()
        return [
            (oid, int(self.index.levels[o]), tuple(self.index.nouns[o]), int(sizes[o]))
            for o, oid in enumerate(self.index.object_ids)
        ]

    # -- preview and edits ---------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        """Preview the selection highlighted, alone ("isolate") or hidden ("hide").

        Raises
        ------
        ValueError
            For another mode.
        """
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        with self.lock:
            self.mode = mode
            self.version += 1

    def remove_selection(self) -> int:
        """Stage the removal of the selection from the edited scene; returns the Gaussians removed so far."""
        with self.lock:
            self.removed[self.selection] = True
            self.version += 1
            return int(self.removed.sum())

    def undo_removals(self) -> None:
        """Forget the staged removals."""
        with self.lock:
            self.removed[:] = False
            self.version += 1

    def edited(self) -> Gaussians:
        """The scene without the staged removals."""
        return remove(self.gaussians, np.flatnonzero(self.removed)) if self.removed.any() else self.gaussians

    def display(self) -> tuple[int, Gaussians]:
        """The Gaussians to draw now, and the version they are of."""
        with self.lock:
            if self._display is not None and self._display[0] == self.version:
                return self._display
            version, sel, mode = self.version, self.selection, self.mode
            live = ~self.removed
            g = self.gaussians
            if mode == "isolate" and sel.size:
                shown = np.zeros(len(g), bool)
                shown[sel] = True
                g = g.subset(np.flatnonzero(shown & live))
            elif mode == "hide" and sel.size:
                shown = live.copy()
                shown[sel] = False
                g = g.subset(np.flatnonzero(shown))
            else:
                if sel.size:
                    others = np.ones(len(g), bool)
                    others[sel] = False
                    g = tint(tint(g, others, (0.0, 0.0, 0.0), 1.0 - DIM), sel, HIGHLIGHT, STRENGTH)
                if self.removed.any():
                    g = g.subset(np.flatnonzero(live))
            self._display = (version, g)
            return self._display

    def export(self, what: str, path=None) -> Path:
        """Write the selection ("selection") or the edited scene ("scene") as a PLY.

        Parameters
        ----------
        what : str
            "selection" or "scene".
        path : str or os.PathLike, optional
            The file; default out_dir/exports/<what>_<n>.ply (the next free n).

        Returns
        -------
        Path
            The file written.

        Raises
        ------
        ValueError
            For another `what`, an empty selection, or no path and no out_dir.
        """
        if what not in ("selection", "scene"):
            raise ValueError(f"export 'selection' or 'scene', not {what!r}")
        with self.lock:
            if what == "selection" and not self.selection.size:
                raise ValueError("nothing selected to export")
            g = keep(self.gaussians, self.selection) if what == "selection" else self.edited()
        if path is None:
            if self.out_dir is None:
                raise ValueError("no folder to export into: give a path")
            folder = self.out_dir / "exports"
            folder.mkdir(parents=True, exist_ok=True)
            n = 1
            while (folder / f"{what}_{n}.ply").exists():
                n += 1
            path = folder / f"{what}_{n}.ply"
        save_ply(path, g, overwrite=True)
        return Path(path)

    # -- prompted objects ----------------------------------------------------------------
    def prompt(self, view: int, box=None, points=None, labels=None, **kw):
        """Run the prompted selection (`select_by_prompt`) in one training view and select its result.

        Parameters
        ----------
        view : int
            Camera index.
        box : array_like, optional
            (x0, y0, x1, y1) in pixels of that camera.
        points : array_like, optional
            (n, 2) (x, y) in pixels of that camera.
        labels : array_like, optional
            (n,) 1 = object, 0 = background.
        **kw
            Passed to select_by_prompt (rounds, views, segmenter, ...).

        Returns
        -------
        PromptedSelection
            Kept as `pending` until `add_pending` names it.

        Raises
        ------
        ValueError
            As select_by_prompt (an empty mask, a prompt outside the photo, ...).
        """
        result = select_by_prompt(self.gaussians, self.cameras, self.photos, view, box, points, labels, **kw)
        with self.lock:
            self.pending = (result, dict(view=self.cameras[view].name, box=_listed(box), points=_listed(points)))
        name = self.cameras[view].name
        self._set(
            result.gaussians,
            Answer(
                f"new selection in {name}: {result.gaussians.size:,} Gaussians; type its nouns and add it", [], True
            ),
        )
        return result

    def add_pending(self, nouns) -> str:
        """Add the last prompted selection to the index as an object named by `nouns`, and save it.

        Parameters
        ----------
        nouns : sequence of str
            At least one noun.

        Returns
        -------
        str
            The new object's id.

        Raises
        ------
        ValueError
            When there is no prompted selection, no nouns, or no encoder.
        """
        if self.pending is None:
            raise ValueError("draw a box or click points first")
        if self.encoder is None:
            raise ValueError("no text encoder: open an index folder to add objects")
        result, prompt = self.pending
        with self.lock:
            index, oid = add_object(
                self.index,
                result.gaussians,
                nouns,
                self.encoder,
                n_gaussians=len(self.gaussians),
                means_sha256=scene_hash(self.gaussians.means),
                key_views=[self.cameras[v].name for v in result.views[:3]],
            )
            if self.out_dir is not None:
                save_prompted_object(self.out_dir, index, oid, self.cameras, result.masks, prompt)
            self.index, self.pending = index, None
        self.select_object(oid)
        return oid


def _listed(x):
    return None if x is None else np.asarray(x, np.float64).tolist()
