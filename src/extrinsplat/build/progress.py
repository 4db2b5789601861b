"""A small progress printer for long loops (views, objects, VLM calls), on stderr.

    with Progress("masks", total=len(cams), quiet=quiet) as bar:
        for v in ...:
            ...
            bar.update()            # or bar.set(done)

On a terminal it draws one line that rewrites itself (label, count, percentage, rate, time
left) at most ten times a second; in a log file or a pipe (CI) it prints a plain line at most
every PLAIN_INTERVAL_S seconds and one when the loop ends; with quiet=True it prints nothing.
`callback()` gives the (done, total) function that group_objects and friends take as
`progress=`. `announce_compilation` says once per process that the first steps include
compiling the kernels, so that a slow first view is not taken for slow work; `plural` words
counts ("1 object", "2 objects").
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def plural(n: int, word: str, many: str | None = None) -> str:
    """'1 object', '2 objects': a count and its noun.

    Parameters
    ----------
    n : int
        The count.
    word : str
        The noun in the singular.
    many : str, optional
        The plural when it is not `word` + "s" (e.g. "answers cached" for "answer cached").

    Returns
    -------
    str
        ``f"{n} {word}"`` or ``f"{n} {many}"``.
    """
    return f"{n} {word if n == 1 else (many or word + 's')}"


_announced: set[str] = set()


def announce_compilation(what: str, *, quiet: bool = False, stream: TextIO | None = None) -> bool:
    """Print once per process that `what` is compiled on first use, when its compiled cache is cold.

    Numba writes its compiled kernels beside the package (``__pycache__/*.nbi``); without them
    the first run compiles for about a minute, which looks like slow work unless said.

    Parameters
    ----------
    what : str
        The package whose kernels compile, e.g. "extrinsplat.raster".
    quiet : bool
        Print nothing.
    stream : TextIO, optional
        Where to print (default sys.stderr).

    Returns
    -------
    bool
        Whether the line was printed.
    """
    if quiet or what in _announced:
        return False
    _announced.add(what)
    import importlib.util
    from pathlib import Path

    spec = importlib.util.find_spec(what)
    folders = list(spec.submodule_search_locations or []) if spec else []
    if any(any((Path(f) / "__pycache__").glob("*.nbi")) for f in folders):
        return False
    stream = sys.stderr if stream is None else stream
    stream.write(f"compiling the kernels of {what} (first use only, about a minute; cached afterwards)\n")
    stream.flush()
    return True


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class Progress:
    """A one-line progress bar for `total` steps labelled `label` (see the module docstring).

    Parameters
    ----------
    label : str
        The text before the bar.
    total : int
        The steps (negative counts as 0).
    quiet : bool
        Draw nothing.
    stream : TextIO, optional
        Where to draw (default sys.stderr): a bar on a terminal, plain lines otherwise.
    unit : str
        Appended to the counts, e.g. " views".
    """

    WIDTH = 24  # characters of the bar itself
    INTERVAL_S = 0.1  # least time between two redraws
    PLAIN_INTERVAL_S = 10.0  # least time between two plain lines (not a terminal)

    def __init__(self, label: str, total: int, *, quiet: bool = False, stream: TextIO | None = None, unit: str = ""):
        self.label, self.total, self.unit = label, max(0, int(total)), unit
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.terminal = bool(isatty and isatty())
        self.enabled = not quiet
        self.done = 0
        self._start = time.perf_counter()
        self._last_draw = 0.0 if self.terminal else self._start

    def __enter__(self) -> Progress:
        self._draw(force=True)
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def update(self, steps: int = 1) -> None:
        """Count `steps` more steps done."""
        self.set(self.done + steps)

    def set(self, done: int, total: int | None = None) -> None:
        """Set the steps done (and, when given, the total); the bar is redrawn at the end."""
        if total is not None:
            self.total = max(0, int(total))
        self.done = int(done)
        self._draw(force=self.done >= self.total)

    def callback(self):
        """progress(done, total) for functions that report their own steps."""
        return lambda done, total: self.set(done, total)

    def line(self) -> str:
        """The text of the bar as it is now (drawn without the carriage return)."""
        elapsed = time.perf_counter() - self._start
        frac = min(1.0, self.done / self.total) if self.total else 1.0
        filled = int(round(frac * self.WIDTH))
        bar = "#" * filled + "-" * (self.WIDTH - filled)
        text = f"{self.label:<14} [{bar}] {self.done}/{self.total}{self.unit} {100 * frac:3.0f}% {_clock(elapsed)}"
        if 0 < self.done < self.total:
            text += f" (~{_clock(elapsed / self.done * (self.total - self.done))} left)"
        return text

    def _draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not self.terminal:  # plain lines: periodic, never at the start (force), one at the end (close)
            if now - self._last_draw >= self.PLAIN_INTERVAL_S:
                self._last_draw = now
                self.stream.write(self.line() + "\n")
                self.stream.flush()
            return
        if not force and now - self._last_draw < self.INTERVAL_S:
            return
        self._last_draw = now
        self.stream.write("\r" + self.line() + "\x1b[K")
        self.stream.flush()

    def close(self) -> None:
        """End the bar (once): its last state on its own line; later updates draw nothing."""
        if self.enabled:
            if self.terminal:
                self._draw(force=True)
                self.stream.write("\n")
            else:
                self.stream.write(self.line() + "\n")
            self.stream.flush()
            self.enabled = False
