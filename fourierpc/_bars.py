"""Progress bars that stay readable in a log: tqdm on a terminal (or in a notebook), plain lines elsewhere.

tqdm redraws one line with carriage returns; written to a pipe or a file that is one ever-growing line. When
the bar's stream is no terminal, [`progress_bar`][fourierpc._bars.progress_bar] gives a tqdm that prints an
ordinary line at most every ``PIPED_INTERVAL_S`` seconds and one when it closes.
"""

from __future__ import annotations

import sys
from typing import Any, TextIO

__all__ = ["PIPED_INTERVAL_S", "progress_bar"]

PIPED_INTERVAL_S = 30.0
"""Seconds between two lines of a bar whose stream is no terminal."""


class _Lines:
    """A text stream for tqdm that turns each redraw (a carriage return, then the bar) into one line of ``stream``."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self._last = ""

    def write(self, text: str) -> int:
        line = text.replace("\r", "").strip()
        if line and line != self._last:
            self.stream.write(line + "\n")
            self.stream.flush()
            self._last = line
        return len(text)

    def flush(self) -> None:
        self.stream.flush()


def _interactive(stream: TextIO) -> bool:
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty()) or "ipykernel" in sys.modules


def progress_bar(file: TextIO | None = None, **kwargs: Any) -> Any:
    """A tqdm progress bar; plain lines every ``PIPED_INTERVAL_S`` seconds when ``file`` is no terminal.

    Args:
        file: The bar's stream (default ``sys.stderr``, tqdm's).
        **kwargs: tqdm's arguments (``total``, ``desc``, ``unit``, ``disable``, ...).

    Returns:
        A ``tqdm.auto.tqdm`` on a terminal or in a notebook, else a ``tqdm.tqdm`` writing whole lines.
    """
    stream = file if file is not None else sys.stderr
    if _interactive(stream):
        from tqdm.auto import tqdm

        return tqdm(file=stream, **kwargs)
    from tqdm import tqdm

    kwargs.setdefault("mininterval", PIPED_INTERVAL_S)
    kwargs.setdefault("ascii", True)
    kwargs.setdefault("ncols", 100)
    return tqdm(file=_Lines(stream), dynamic_ncols=False, **kwargs)
