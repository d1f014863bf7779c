"""Atomic file writes for the analysis outputs (the one helper of ``fourierpc._io``)."""

from __future__ import annotations

from fourierpc._io import atomic_write_text as atomic_write

__all__ = ["atomic_write"]
