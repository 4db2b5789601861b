"""Model files by name: a Hugging Face Hub repository id, or a local folder, resolved to local paths.

`resolve_files("Xenova/slimsam-77-uniform", ["onnx/vision_encoder.onnx", ...])` downloads the
files through huggingface_hub (its cache, so a second call reads the cache; `revision` pins a
branch, tag or commit) and returns their local paths; a local folder is used as it is. The
environment is read at each call, not at import: HF_ENDPOINT (another Hub or a mirror),
HF_HUB_CACHE or HF_HOME (where the cache lives), HF_HUB_OFFLINE=1 (the cache only, no network),
HF_TOKEN (gated repositories). When a file cannot be had (offline and not cached, not in the
repository, no network) a `HubError` says so and names the manual route: download the files into
a folder and pass the folder.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

_TRUE = {"1", "on", "yes", "true"}


class HubError(FileNotFoundError):
    """Model files that cannot be found locally or fetched from the Hub; the message says what to do.

    Attributes
    ----------
    missing : bool
        True when the source simply lacks the files asked for (a folder or repository without
        them, or, offline, a cache without them), so that another file layout may still be
        there; False when the source itself cannot be used (no such repository or revision,
        no network, not a folder nor a repository id).
    """

    def __init__(self, message: str, *, missing: bool = False):
        super().__init__(message)
        self.missing = missing


def _manual_route(repo_id: str, revision: str | None, filenames: Sequence[str]) -> str:
    return (
        f"download {', '.join(filenames)} from https://huggingface.co/{repo_id}/tree/{revision or 'main'} "
        "into a folder (keeping the sub-folders) and pass that folder instead of the repository id"
    )


def resolve_files(
    source: str | os.PathLike,
    filenames: Sequence[str],
    *,
    revision: str | None = None,
    cache_dir: str | os.PathLike | None = None,
    token: str | bool | None = None,
) -> dict[str, Path]:
    """Local paths of `filenames` inside a local folder or a Hub repository.

    Parameters
    ----------
    source : str or PathLike
        A folder that exists (used as it is), or a Hub repository id ``owner/name``.
    filenames : sequence of str
        Paths inside the folder or repository, with "/" between sub-folders
        (``"onnx/text_model.onnx"``).
    revision : str, optional
        Branch, tag or commit hash on the Hub (default: the main branch). Ignored for a folder.
    cache_dir : str or PathLike, optional
        The Hub cache; default HF_HUB_CACHE, else HF_HOME/hub, else huggingface_hub's default.
    token : str or bool, optional
        Hub token (default: HF_TOKEN or the one ``hf auth login`` saved).

    Returns
    -------
    dict of str to Path
        Each filename -> its local file.

    Raises
    ------
    HubError
        A FileNotFoundError: a file missing from the folder, or one the Hub does not have
        (repository, revision or file unknown), cannot be reached, or, offline
        (HF_HUB_OFFLINE=1), has not cached. The message names the manual route.
    """
    local = Path(source).expanduser()
    if local.is_dir():
        paths = {name: local / name for name in filenames}
        missing = [name for name, path in paths.items() if not path.is_file()]
        if missing:
            raise HubError(
                f"{local}: missing model files {', '.join(missing)} (expected {', '.join(filenames)})", missing=True
            )
        return paths
    repo_id = str(source)
    if repo_id.count("/") != 1 or any(c in repo_id for c in " \\:") or repo_id.startswith((".", "/")):
        raise HubError(f"{source}: neither a folder nor a Hub repository id (owner/name)")
    return {name: _download(repo_id, name, revision, cache_dir, token, filenames) for name in filenames}


def _download(repo_id: str, filename: str, revision, cache_dir, token, filenames) -> Path:
    """One file through hf_hub_download, with the environment as it is now."""
    import huggingface_hub
    from huggingface_hub import errors

    offline = os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in _TRUE
    if cache_dir is None:
        cache_dir = os.environ.get("HF_HUB_CACHE") or (
            os.path.join(os.environ["HF_HOME"], "hub") if os.environ.get("HF_HOME") else None
        )
    where = f"{repo_id}@{revision or 'main'}"
    try:
        path = huggingface_hub.hf_hub_download(
            repo_id,
            filename,
            revision=revision,
            cache_dir=cache_dir,
            token=token,
            local_files_only=offline,
            endpoint=os.environ.get("HF_ENDPOINT") or None,
            library_name="extrinsplat",
        )
    except errors.LocalEntryNotFoundError:
        why = "offline (HF_HUB_OFFLINE=1) and not in the cache" if offline else "the Hub cannot be reached"
        raise HubError(
            f"{where}: {filename}: {why}; {_manual_route(repo_id, revision, filenames)}", missing=offline
        ) from None
    except errors.RevisionNotFoundError:
        raise HubError(f"{where}: the Hub has no revision {revision!r} of {repo_id}") from None
    except errors.EntryNotFoundError:
        raise HubError(
            f"{where}: the repository has no file {filename}; {_manual_route(repo_id, revision, filenames)}",
            missing=True,
        ) from None
    except errors.RepositoryNotFoundError:
        raise HubError(
            f"{where}: no such repository on the Hub (or it is private/gated: set HF_TOKEN); "
            f"{_manual_route(repo_id, revision, filenames)}"
        ) from None
    except (errors.HfHubHTTPError, OSError, ValueError) as e:
        raise HubError(
            f"{where}: {filename}: download failed ({type(e).__name__}: {e}); "
            + _manual_route(repo_id, revision, filenames)
        ) from None
    return Path(path)


def resolve_layout(
    source: str | os.PathLike,
    layouts: Sequence[Sequence[str]],
    *,
    revision: str | None = None,
    cache_dir: str | os.PathLike | None = None,
    token: str | bool | None = None,
) -> dict[str, Path]:
    """The files of the first layout that `source` has (see `resolve_files`).

    A layout whose files the source lacks (`HubError.missing`) passes to the next; any other
    problem (no such repository or revision, no network) ends the search at once.

    Parameters
    ----------
    source : str or PathLike
        A folder or a Hub repository id.
    layouts : sequence of sequences of str
        Candidate file sets, tried in order (e.g. an official export's names, then the
        transformers.js ``onnx/...`` names).
    revision, cache_dir, token
        As for `resolve_files`.

    Returns
    -------
    dict of str to Path
        The first complete layout's filenames -> local files.

    Raises
    ------
    HubError
        No layout is complete (the message lists each layout's problem), or the source cannot be
        used (that error as `resolve_files` raised it).
    """
    problems = []
    for files in layouts:
        try:
            return resolve_files(source, files, revision=revision, cache_dir=cache_dir, token=token)
        except HubError as e:
            if not e.missing:
                raise
            problems.append(str(e))
    raise HubError(f"{source}: none of the known file layouts is there: " + " | ".join(problems), missing=True)
