"""Class names: where short ``class_path`` values are looked up (CLI and loader), and method labels from them."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

__all__ = ["COMPONENT_MODULES", "find_short_name", "import_components", "method_label"]

COMPONENT_MODULES = (
    "fourierpc.features",
    "fourierpc.transforms",
    "fourierpc.encoders",
    "fourierpc.goals",
    "fourierpc.diffusion",
    "fourierpc.frames",
    "fourierpc.policy",
    "fourierpc.integrations",
    "fourierpc.data",
    "fourierpc.sim",
    "fourierpc.callbacks",
)
"""Packages whose public names resolve as short ``class_path`` values, in lookup order (the model's first)."""


def import_components() -> None:
    """Import every package of ``COMPONENT_MODULES``, so that jsonargparse resolves their short class names.

    Raises:
        ImportError: If a component package does not import (its optional dependencies are imported
            only when used, so this is a broken installation).
    """
    for module in COMPONENT_MODULES:
        importlib.import_module(module)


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


_FEATURE_SUFFIX = {"FourierFeatures": "+FF", "GaussianFourierFeatures": "+RFF"}


def _class_names(spec: Any) -> list[str]:
    """Class names named in a (nested) ``class_path`` spec or contained in a module, outermost first."""
    names: list[str] = []
    if isinstance(spec, Mapping):
        if isinstance(spec.get("class_path"), str):
            names.append(spec["class_path"].rsplit(".", 1)[-1].rsplit(":", 1)[-1])
        for value in spec.values():
            names += _class_names(value)
    elif isinstance(spec, list | tuple):
        for value in spec:
            names += _class_names(value)
    elif hasattr(spec, "modules") and callable(spec.modules):
        names += [type(m).__name__ for m in spec.modules()]
    return names


def method_label(encoder: Any) -> str | None:
    """A method label from an encoder spec: encoder class (without ``Encoder``) plus ``+FF`` / ``+RFF``.

    Args:
        encoder: The ``encoder`` hyper-parameter of a checkpoint: a ``class_path`` dict (as the CLI writes
            it) or an ``nn.Module``.

    Returns:
        E.g. ``"PointPatch+FF"`` or ``"DP3"``; ``None`` when no class name is found.

    Example:
        >>> method_label({"class_path": "fourierpc.encoders.PointPatch",
        ...               "init_args": {"point_features": {"class_path": "fourierpc.features.FourierFeatures"}}})
        'PointPatch+FF'
    """
    names = _class_names(encoder)
    if not names:
        return None
    head = names[0]
    if head == "ConcatEncoders":
        if isinstance(encoder, Mapping):
            parts = (encoder.get("init_args") or {}).get("encoders") or []
        else:
            parts = list(getattr(encoder, "encoders", []))
        inner = [_class_names(part)[0] for part in parts if _class_names(part)]
        head = "+".join(dict.fromkeys(n.removesuffix("Encoder") for n in inner)) or head
    else:
        head = head.removesuffix("Encoder") or head
    suffix = next((s for n, s in _FEATURE_SUFFIX.items() if n in names), "")
    return head + suffix
