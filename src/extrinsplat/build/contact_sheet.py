"""A contact sheet of the objects: per object its key views (green outline) and its nouns.

With it a person checks the hypotheses at a glance.

    write_contact_sheet(out_dir, objects)   # out_dir/contact_sheet/<object id>.png + out_dir/index.html

`objects` is a list of SheetObject (id, level, Gaussian count, nouns, key-view image files).
The HTML page is self-contained apart from the PNGs, which it references by relative paths, so
the folder can be moved or zipped as it is; every name in it is HTML-escaped.
"""

from __future__ import annotations

import html
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import numpy as np
from PIL import Image, ImageDraw

from extrinsplat.io.files import write_atomically

SHEET_DIR = "contact_sheet"
TILE_HEIGHT = 200  # pixels of each key view in an object's PNG
CAPTION_HEIGHT = 28
GAP = 4


@dataclass(frozen=True)
class SheetObject:
    """One row of the sheet.

    Parameters
    ----------
    object_id : str
        The object's id, e.g. "L0_3".
    level : int
        Its granularity level.
    n_gaussians : int
        The Gaussians in its group.
    nouns : tuple of str
        Its nouns (empty when it has none).
    views : tuple of path
        The key-view image files (PNG or JPEG, largest mask first).
    view_names : tuple of str
        The names of the cameras of those views.
    """

    object_id: str
    level: int
    n_gaussians: int
    nouns: tuple = ()
    views: tuple = ()
    view_names: tuple = field(default=())


def _read_rgb(path: Path) -> np.ndarray:
    with Image.open(path) as img:
        return np.asarray(img.convert("RGB"))


def object_strip(views: Sequence[np.ndarray], caption: str, tile_height: int = TILE_HEIGHT) -> np.ndarray:
    """The views of one object side by side, under a caption bar.

    Parameters
    ----------
    views : sequence of np.ndarray
        (H, W, 3) uint8 images, each resized (Lanczos) to `tile_height` rows.
    caption : str
        The text of the bar.
    tile_height : int
        Height of each view, pixels.

    Returns
    -------
    np.ndarray
        (tile_height + CAPTION_HEIGHT, W, 3) uint8, at least 320 pixels wide.
    """
    tiles = []
    for v in views:
        h, w = v.shape[:2]
        width = max(1, int(round(w * tile_height / h)))
        tiles.append(np.asarray(Image.fromarray(v).resize((width, tile_height), Image.LANCZOS)))
    width = sum(t.shape[1] for t in tiles) + GAP * max(0, len(tiles) - 1) if tiles else 320
    canvas = Image.new("RGB", (max(width, 320), tile_height + CAPTION_HEIGHT), (255, 255, 255))
    x = 0
    for t in tiles:
        canvas.paste(Image.fromarray(t), (x, CAPTION_HEIGHT))
        x += t.shape[1] + GAP
    ImageDraw.Draw(canvas).text((6, 7), caption, fill=(0, 0, 0))
    return np.asarray(canvas)


def _png_bytes(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def _caption(obj: SheetObject) -> str:
    nouns = " / ".join(obj.nouns) if obj.nouns else "(no nouns)"
    return f"{obj.object_id}  ({obj.n_gaussians:,} Gaussians):  {nouns}"


def write_contact_sheet(out_dir, objects: Sequence[SheetObject], title: str = "extrinsplat objects") -> Path:
    """Write one PNG per object under out_dir/contact_sheet/ and out_dir/index.html listing them all.

    Existing sheet files are replaced (they belong to the run).

    Parameters
    ----------
    out_dir : str or os.PathLike
        The folder; made when absent.
    objects : sequence of SheetObject
        The rows, in order.
    title : str
        The page's title.

    Returns
    -------
    Path
        out_dir/index.html.
    """
    out_dir = Path(out_dir)
    sheet = out_dir / SHEET_DIR
    sheet.mkdir(parents=True, exist_ok=True)
    rows = []
    for k, obj in enumerate(objects):
        views = [_read_rgb(Path(p)) for p in obj.views]
        name = _file_name(obj.object_id, k)
        data = _png_bytes(object_strip(views, _caption(obj)))
        write_atomically(sheet / name, lambda f, d=data: f.write(d), overwrite=True)
        rows.append(_row(obj, f"{SHEET_DIR}/{quote(name)}"))
    page = _page(title, rows, len(objects))
    return write_atomically(out_dir / "index.html", lambda f: f.write(page.encode("utf-8")), overwrite=True)


def _file_name(object_id: str, k: int) -> str:
    """The object's PNG name in the sheet folder.

    Its id where that is a plain file name (letters, digits, _ . -, not starting with a dot), else
    object+<k>, which no plain id can be (no path can escape the folder).
    """
    plain = re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,100}", object_id) is not None
    return f"{object_id}.png" if plain else f"object+{k:05d}.png"


def _row(obj: SheetObject, src: str) -> str:
    e = html.escape
    nouns = ", ".join(e(n) for n in obj.nouns) if obj.nouns else "<em>none</em>"
    views = ", ".join(e(v) for v in obj.view_names)
    return (
        f'<tr id="{e(obj.object_id)}"><td><b>{e(obj.object_id)}</b><br>level {obj.level}<br>'
        f"{obj.n_gaussians:,} Gaussians<br><small>{views}</small></td><td>{nouns}</td>"
        f'<td><img src="{e(src)}" alt="{e(obj.object_id)}" loading="lazy"></td></tr>'
    )


def _page(title: str, rows: list[str], n: int) -> str:
    e = html.escape
    style = (
        "body{font-family:sans-serif;margin:1em}table{border-collapse:collapse}"
        "td{border-top:1px solid #ccc;padding:6px;vertical-align:top}img{max-width:80vw}"
    )
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{e(title)}</title>'
        f"<style>{style}</style></head><body>\n<h1>{e(title)}</h1>\n<p>{n} objects: key views with the "
        "object outlined in green, and the nouns it was given.</p>\n<table>\n"
        "<tr><th>object</th><th>nouns</th><th>key views</th></tr>\n" + "\n".join(rows) + "\n</table></body></html>\n"
    )
