"""Where short class names (``class_path: PointPatch``) are looked up: one list for the CLI and the loader."""

from __future__ import annotations

import importlib

__all__ = ["COMPONENT_MODULES", "find_short_name"]

COMPONENT_MODULES = (
    "fourierpc.features",
    "fourierpc.transforms",
    "fourierpc.encoders",
    "fourierpc.goals",
    "fourierpc.diffusion",
    "fourierpc.policy",
    "fourierpc.data",
    "fourierpc.sim",
    "fourierpc.callbacks",
)
"""Packages whose public names resolve as short ``class_path`` values, in lookup order (the model's first)."""


def find_short_name(name: str) -> type | None:
    """The class a short ``class_path`` names, searching ``COMPONENT_MODULES`` in order.

    Args:
        name: A class name without a module (``"PointPatch"``).

    Returns:
        The class, or ``None`` when no component package exports it.
    """
    for module in COMPONENT_MODULES:
        try:
            mod = importlib.import_module(module)
        except ImportError:
            continue
        value = getattr(mod, name, None)
        if isinstance(value, type):
            return value
    return None
