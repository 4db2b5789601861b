"""A local web viewer (viser) of a scene and its index.

The scene, its training cameras, text queries highlighted, the object list, previews and exports
of a selection, and new objects from a box drawn in the view.

    import extrinsplat as xs
    xs.view("demo_out")                 # an index folder; or a PLY (no queries)
    # from the shell: extrinsplat view demo_out

Needs the optional extra: ``pip install "extrinsplat[viewer]"``. See docs/viewer.md.

Modules: state (ViewerState: the selection, queries, edits, exports, prompted objects),
objects (a prompted object appended to an index folder), frames (the browser's camera, the
nearest training camera, drawn points carried into a photo), panels (the GUI), server
(ViewerServer: viser, the splats or the server's frames).
"""

from __future__ import annotations

from pathlib import Path

from extrinsplat.viewer.objects import parse_nouns, save_prompted_object
from extrinsplat.viewer.state import Answer, ViewerState

__all__ = [
    "Answer",
    "ViewerServer",
    "ViewerState",
    "open_state",
    "parse_nouns",
    "save_prompted_object",
    "view",
]


def __getattr__(name):
    if name == "ViewerServer":  # imports viser, the optional extra, only when a server is made
        from extrinsplat.viewer.server import ViewerServer

        return ViewerServer
    raise AttributeError(name)


def _cameras_near(ply: Path) -> list:
    from extrinsplat.io.cameras import CameraFormatError, load_cameras

    for folder in (ply.parent, *ply.parents[:3]):
        if (folder / "cameras.json").is_file():
            try:
                return load_cameras(folder / "cameras.json")
            except CameraFormatError:
                return []
    return []


def open_state(path, encoder=None) -> ViewerState:
    """The viewer's state of an index folder or a PLY.

    Parameters
    ----------
    path : str or os.PathLike
        A folder holding index.npz (built by `extrinsplat build` or the demo), or a PLY file
        (its cameras are read from a cameras.json beside it or up to three folders above).
    encoder : TextEncoder, optional
        The index's encoder (default: the folder's encoder.json).

    Returns
    -------
    ViewerState
        With the scene, cameras, index, encoder and photos of the folder.

    Raises
    ------
    FileNotFoundError
        When `path` is neither.
    PipelineError, PlyFormatError
        For a folder or PLY that cannot be read.
    """
    path = Path(path)
    if path.is_file():
        from extrinsplat.io.ply import load_ply

        return ViewerState(load_ply(path), _cameras_near(path))
    if path.is_dir() and (path / "index.npz").is_file():
        from extrinsplat.build import open_built

        built = open_built(path, encoder)
        scene = built.scene
        return ViewerState(scene.gaussians, scene.cameras, built.index, built.encoder, path, scene.image)
    raise FileNotFoundError(f"{path}: neither an index folder (with index.npz) nor a PLY file")


def view(source, *, host: str = "127.0.0.1", port: int = 8080, render: str = "splats", block: bool = True, **kw):
    """Open the viewer on an index folder, a PLY or a `ViewerState`, and serve it.

    Parameters
    ----------
    source : str, os.PathLike or ViewerState
        What to show (see `open_state`).
    host : str, optional
        Interface to serve on; the default serves this machine only.
    port : int, optional
        TCP port; 0 picks a free one.
    render : str, optional
        "splats" (viser's renderer in the browser) or "server" (this project's rasterizer).
    block : bool, optional
        Print the URL and serve until Ctrl-C (True), or return the running server (False; call
        its ``stop()``).
    **kw
        More keywords of ViewerServer (max_side, background).

    Returns
    -------
    ViewerServer or None
        The server when not `block`.
    """
    from extrinsplat.viewer.server import ViewerServer

    state = source if isinstance(source, ViewerState) else open_state(source)
    server = ViewerServer(state, host=host, port=port, render=render, **kw)
    if not block:
        return server
    server.serve_forever()
    return None
