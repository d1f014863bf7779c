"""Old import paths of the 0.1 layout: modules that moved keep working through 0.2, with a warning."""

from __future__ import annotations

import importlib
import sys
import warnings
from types import ModuleType
from typing import Any

__all__ = ["MOVED", "moved_attribute", "reexport"]

MOVED: dict[str, str] = {
    "fourierpc.sim.precision": "fourierpc.integrations.precision",
    "fourierpc.sim.maniskill": "fourierpc.integrations.maniskill",
    "fourierpc.sim.robosuite": "fourierpc.integrations.robosuite",
    "fourierpc.sim.experts": "fourierpc.integrations.maniskill.experts and fourierpc.integrations.robosuite.experts",
    "fourierpc.sim.demos": "fourierpc.cli.demos",
    "fourierpc.sim.rollout_cli": "fourierpc.cli.rollout",
    "fourierpc.data.precision": "fourierpc.integrations.precision",
    "fourierpc.data.maniskill": "fourierpc.integrations.maniskill",
    "fourierpc.data.robocasa": "fourierpc.integrations.robosuite",
    "fourierpc.data.real": "fourierpc.integrations.real",
    "fourierpc.data.imports": "fourierpc.integrations.real.imports",
    "fourierpc.data.cli": "fourierpc.cli.data",
    "fourierpc.analysis.cli": "fourierpc.cli.analysis",
}
"""Old module -> where it lives now (what the warning says)."""


def _warn(old: str, new: str, stacklevel: int = 3) -> None:
    warnings.warn(
        f"{old} moved to {new}; the old path keeps working in 0.2 and is removed in fourierpc 0.3",
        DeprecationWarning,
        stacklevel=stacklevel,
    )


def reexport(namespace: dict[str, Any], old: str, modules: list[str], submodules: dict[str, str] | None = None) -> None:
    """Fill an old module's namespace from the modules that replaced it, and warn once on import.

    The new modules are imported by name (``importlib``), so the old path adds no import edge to the graph.

    Args:
        namespace: ``globals()`` of the old module.
        old: The old module's name.
        modules: The new modules, in lookup order (a name defined in several comes from the first).
        submodules: Old submodule name -> new module (``"fourierpc.sim.precision.env"`` ->
            ``"fourierpc.integrations.precision.env"``), registered in ``sys.modules`` so that importing
            them works too.
    """
    _warn(old, MOVED.get(old, ", ".join(modules)), stacklevel=4)
    names: list[str] = []
    for name in reversed(modules):
        mod = importlib.import_module(name)
        for key, value in vars(mod).items():
            if not (key.startswith("__") and key.endswith("__")):
                namespace[key] = value
                names.append(key)
    namespace["__all__"] = sorted({n for n in names if not n.startswith("_")})
    for old_sub, new_sub in (submodules or {}).items():
        sys.modules[old_sub] = importlib.import_module(new_sub)


def moved_attribute(module: ModuleType | str, name: str, new_module: str) -> Any:
    """Look up a name that moved out of a package, with a warning (for a package's ``__getattr__``).

    Args:
        module: The package (or its name) the name was looked up in.
        name: The attribute.
        new_module: Where it lives now.

    Returns:
        The attribute from ``new_module``.
    """
    old = module if isinstance(module, str) else module.__name__
    _warn(f"{old}.{name}", f"{new_module}.{name}")
    return getattr(importlib.import_module(new_module), name)
