"""The resume engine of a build folder: manifest.json, stage keys, hashes and JSON files.

manifest.json holds, per finished stage, a key (a sha256 of the stage's inputs and parameters,
the earlier stages' keys included) and the files the stage wrote. A stage whose key matches and
whose files are all there is skipped; any other stage drops its entry before it reruns. The
manifest also records the entries the folder held before the first build ("foreign": the user's,
never replaced nor deleted) and the sha256 of the files a person may edit ("written"), so that
hand edits are noticed instead of overwritten. Every file is written atomically.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from extrinsplat.build.errors import PipelineError
from extrinsplat.build.progress import Progress
from extrinsplat.io.files import read_bounded, remove_orphan_temps, write_atomically

MANIFEST = "manifest.json"
JSON_MAX_BYTES = 256 << 20  # the largest JSON file of a build folder read (a hypotheses.json of 1M objects)
MANIFEST_FORMAT, MANIFEST_VERSION = "extrinsplat.build", 1


def hash_json(value: Any) -> str:
    """Hash a JSON-serialisable value.

    Parameters
    ----------
    value : Any
        Dicts, lists, strings and numbers; other objects are hashed by their ``str``.

    Returns
    -------
    str
        The sha256 hex digest of the value as JSON with sorted keys.
    """
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()


def file_stat(path: str | os.PathLike | None) -> list | None:
    """Describe a file by name, size and modification time, as make decides that a file changed.

    Parameters
    ----------
    path : str, os.PathLike or None
        The file.

    Returns
    -------
    list or None
        ``[name, size in bytes, mtime in ns]``, or None when there is no such file (or no path).
    """
    try:
        st = os.stat(path)
    except (OSError, TypeError):
        return None
    return [str(path), st.st_size, st.st_mtime_ns]


def file_sha(path: str | os.PathLike) -> str:
    """Hash a file's content.

    Parameters
    ----------
    path : str or os.PathLike
        The file, read in blocks of 1 MiB.

    Returns
    -------
    str
        The sha256 hex digest of its bytes.
    """
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_json_object(path: Path) -> dict:
    """Read a JSON object from a file the build wrote.

    Parameters
    ----------
    path : Path
        The file (UTF-8 JSON).

    Returns
    -------
    dict
        Its content.

    Raises
    ------
    PipelineError
        Naming the file, when it cannot be read, is not JSON, or holds no JSON object.
    """
    try:
        value = json.loads(read_bounded(path, JSON_MAX_BYTES, "build record").decode("utf-8"))
    except OSError as e:
        raise PipelineError(f"{path}: cannot read it ({e.strerror or e})") from None
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise PipelineError(f"{path}: damaged, not readable JSON ({type(e).__name__}: {e})") from None
    except ValueError as e:  # not a regular file, or larger than a build's record can be
        raise PipelineError(str(e)) from None
    if not isinstance(value, dict):
        raise PipelineError(f"{path}: damaged: a JSON {type(value).__name__}, expected an object")
    return value


def write_json(path: Path, value: Any) -> Path:
    """Write a value as indented JSON, atomically, replacing the file.

    Parameters
    ----------
    path : Path
        The file.
    value : Any
        What to write; objects JSON does not know are written as their ``str``.

    Returns
    -------
    Path
        The path written.
    """
    data = json.dumps(value, indent=1, default=str).encode("utf-8")
    return write_atomically(path, lambda f: f.write(data), overwrite=True)


def _read_manifest(path: Path) -> dict:
    """The build folder's manifest.

    A damaged one is refused, not guessed at: it records which entries were the user's before
    the first build, and without that record those entries could be replaced.
    """
    hint = (
        f"it records which entries of the folder are yours; move what you need out of {path.parent} "
        "and build into a new folder"
    )
    try:
        old = read_json_object(path)
    except PipelineError as e:
        raise PipelineError(f"{e} ({hint})") from None
    # "foreign" and "written" may be absent: such a manifest records no entry of the user's and no
    # file to check for hand edits
    fields = dict(stages=(dict,), foreign=(list, type(None)), written=(dict, type(None)))
    well_formed = (
        old.get("format") == MANIFEST_FORMAT
        and all(isinstance(old.get(k), t) for k, t in fields.items())
        and all(isinstance(e, dict) for e in old["stages"].values())
        and all(isinstance(name, str) for name in old.get("foreign") or ())
    )
    if not well_formed:
        raise PipelineError(f"{path}: damaged ({hint})")
    return old


class _Run:
    """One build into an output folder: its manifest, and the seconds and status of each step.

    Opening it makes the folder a build folder (a manifest.json is written at once), so a run that
    stops anywhere after this resumes.

    Parameters
    ----------
    out_dir : Path
        The output folder; made when absent.
    overwrite : bool
        Build into a non-empty folder that holds no manifest; its entries become "foreign".
    log : callable
        ``log(str)`` receives the messages of the build.
    quiet : bool
        No progress bars.

    Raises
    ------
    PipelineError
        When `out_dir` is a file, or its manifest is damaged.
    FileExistsError
        When `out_dir` is not empty, holds no manifest and `overwrite` is False.
    """

    def __init__(self, out_dir: Path, overwrite: bool, log: Callable[[str], None], quiet: bool):
        self.out, self.log, self.quiet = out_dir, log, quiet
        if out_dir.exists() and not out_dir.is_dir():
            raise PipelineError(f"{out_dir}: exists and is not a folder")
        manifest = out_dir / MANIFEST
        # the temporary files of a write that was killed (the first manifest's included) are
        # nobody's work: removed, so that the folder resumes
        remove_orphan_temps(out_dir)
        if out_dir.exists() and any(out_dir.iterdir()) and not manifest.is_file() and not overwrite:
            raise FileExistsError(
                f"{out_dir}: folder exists, is not empty and holds no {MANIFEST}; "
                "choose another output folder or pass --overwrite"
            )
        first = not manifest.is_file()
        # what the folder held before the first build is the user's: never replaced or deleted
        foreign = sorted(os.listdir(out_dir)) if first and out_dir.is_dir() else []
        self.created = not out_dir.exists()
        self.first = first
        out_dir.mkdir(parents=True, exist_ok=True)
        self.manifest = {
            "format": MANIFEST_FORMAT,
            "version": MANIFEST_VERSION,
            "stages": {},
            "foreign": foreign,
            "written": {},
        }
        if not first:
            self.manifest = _read_manifest(manifest)
        write_json(manifest, self.manifest)  # from now on the folder is a build folder, resumable
        self.seconds: dict[str, float] = {}
        self.status: dict[str, str] = {}

    # what opening a run and recording the scene write before any stage does its work
    START_FILES = (MANIFEST, "scene.json", "scene", "timings.json")

    def undo_start(self) -> None:
        """After a failed first run, leave the folder as it was before, when no work is lost by it.

        Only when this run wrote the manifest and the folder holds nothing but what the start
        writes (START_FILES), empty folders and the entries that were there before; a folder this
        run made is removed.
        """
        if not self.first or not self.out.is_dir():
            return
        foreign = set(self.manifest.get("foreign") or ())
        ours = [name for name in os.listdir(self.out) if name not in foreign]

        def empty_folder(path: Path) -> bool:
            return path.is_dir() and not path.is_symlink() and not any(p.is_file() for p in path.rglob("*"))

        if any(name not in self.START_FILES and not empty_folder(self.out / name) for name in ours):
            return  # a stage wrote files: they may be resumed
        for name in ours:
            path = self.out / name
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
        if self.created and not any(self.out.iterdir()):
            self.out.rmdir()

    def key(self, stage: str, **parts: Any) -> str:
        """The key of a stage: a hash of its name and of `parts` (its inputs and parameters)."""
        return hash_json({"stage": stage, **parts})

    def done(self, stage: str, key: str) -> bool:
        """Whether the stage finished with this key and its outputs are there.

        When not, its entry is dropped at once: the stage reruns and replaces its files, and an
        interrupted rerun must not leave them under the old entry (a later run with the old inputs
        would take the new files for its own).
        """
        entry = self.manifest["stages"].get(stage)
        finished = bool(
            entry and entry.get("key") == key and all((self.out / p).exists() for p in entry.get("outputs", []))
        )
        if not finished:
            self.forget(stage)
        return finished

    def info(self, stage: str) -> dict:
        """What a finished stage recorded about itself (the keywords given to `finish`)."""
        return self.manifest["stages"].get(stage, {}).get("info", {})

    def finish(self, stage: str, key: str, outputs: Sequence[str], **info: Any) -> None:
        """Record the stage as finished with this key and these output paths (relative to OUT)."""
        self.manifest["stages"][stage] = {"key": key, "outputs": list(outputs), "info": info, "finished": time.time()}
        write_json(self.out / MANIFEST, self.manifest)

    def forget(self, stage: str) -> None:
        """Drop the stage's entry, so that it reruns."""
        if self.manifest["stages"].pop(stage, None) is not None:
            write_json(self.out / MANIFEST, self.manifest)

    def add(self, step: str, seconds: float) -> None:
        """Add `seconds` to the time of a step of the report."""
        self.seconds[step] = self.seconds.get(step, 0.0) + seconds

    def progress(self, label: str, total: int) -> Progress:
        """A progress bar for `total` steps (silent when the run is quiet)."""
        return Progress(label, total, quiet=self.quiet)

    def path(self, name: str) -> Path:
        """OUT/name, to be written.

        Raises
        ------
        PipelineError
            When its top-level entry was in the folder before the first build (the user's, e.g. a
            scene's own masks/ with overwrite=True).
        """
        top = Path(name).parts[0]
        if top in self.manifest.get("foreign", ()):
            raise PipelineError(
                f"{self.out / top}: was in the output folder before the build and would be replaced; "
                "move it away or choose another output folder"
            )
        return self.out / name

    def clear(self, sub: str) -> Path:
        """An empty subfolder OUT/sub (its old files belong to an earlier run)."""
        path = self.path(sub)
        if path.is_dir():
            shutil.rmtree(path)
        path.mkdir(parents=True)
        return path

    def check_not_edited(
        self, name: str, given: str | os.PathLike | None = None, fate: str = "would be replaced"
    ) -> Path:
        """OUT/name, to be replaced, or trusted as a finished stage's output (`fate` "would be ignored").

        A manifest without a "written" record has nothing to compare with: its files pass.

        Raises
        ------
        PipelineError
            When the file changed since a build last wrote it (hand edits), unless it is the file
            `given` (then the edits are what is being used).
        """
        path = self.path(name)
        written = self.manifest.get("written")
        if written is None or not path.is_file() or (given is not None and path.resolve() == Path(given).resolve()):
            return path
        if written.get(name) != file_sha(path):
            raise PipelineError(
                f"{path}: changed since the last build wrote it (edited by hand?) and {fate}: to use the "
                f"edits, give it back as the hypotheses (--hypotheses {path}); to replace it, move it away first"
            )
        return path

    def record_written(self, name: str) -> None:
        """Remember OUT/name's content, so that later edits to it are noticed."""
        self.manifest.setdefault("written", {})[name] = file_sha(self.out / name)
        write_json(self.out / MANIFEST, self.manifest)
