"""The environment protocol every simulator adapter implements, and the env registry.

An environment is anything with the attributes and methods of [`Env`][fourierpc.sim.Env]: the built-in
precision task, the ManiSkill3 and robosuite adapters and a real robot wrapper all look the same to the
evaluation harness, ``RolloutCallback`` and ``fourierpc rollout``.

Environments are built by name with [`make_env`][fourierpc.sim.make_env]. A name is either one
registered with [`register_env`][fourierpc.sim.register_env] (``"precision"``) or an import path of a
class or factory (``"fourierpc.integrations.precision.PrecisionEnv"`` or ``"fourierpc.integrations.precision:PrecisionEnv"``).
Registered factories may themselves be import-path strings, so registering an adapter whose simulator is
not installed costs nothing until it is built.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from fourierpc.types import Observation

__all__ = ["Env", "EnvFactory", "list_envs", "make_env", "register_env", "resolve_factory"]


@runtime_checkable
class Env(Protocol):
    """A single (batch 1) environment as the policy sees it.

    Observations are [`Observation`][fourierpc.Observation] objects of batch size 1 made by the same
    point-cloud preprocessing the datamodules use; actions are ``float`` arrays ``[action_dim]`` in the
    raw (unnormalised) units of the demonstrations.

    Attributes:
        name: Registered name of the environment (e.g. ``"precision"``).
        task: Task name used to group results (e.g. ``"precision"`` or ``"PushCube-v1"``).
        goal: Goal text of the current episode (set by ``reset``).
        action_dim: Size of an action vector.
        proprio_dim: Size of ``Observation.proprio`` (0 when there is none).
        max_episode_steps: Steps after which an episode is truncated.
    """

    name: str
    task: str
    goal: str
    action_dim: int
    proprio_dim: int
    max_episode_steps: int

    def reset(self, seed: int | None = None) -> Observation:
        """Start a new episode.

        Args:
            seed: Episode seed; the same seed gives the same episode. ``None`` draws a fresh one.

        Returns:
            The first observation (batch 1).
        """
        ...

    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        """Apply one action.

        Args:
            action: Action ``[action_dim]``.

        Returns:
            ``(observation, reward, terminated, truncated, info)`` with ``info["success"]: bool``.
        """
        ...

    def close(self) -> None:
        """Release the simulator's resources."""
        ...


EnvFactory = Callable[..., Env]
"""Anything that builds an env from keyword arguments (usually the env class itself)."""

_REGISTRY: dict[str, EnvFactory | str] = {}


def register_env(name: str, factory: EnvFactory | str, overwrite: bool = False) -> None:
    """Register an environment factory under a short name.

    Args:
        name: The name given to [`make_env`][fourierpc.sim.make_env].
        factory: A callable returning an [`Env`][fourierpc.sim.Env], or an import path to one
            (``"package.module:Name"`` or ``"package.module.Name"``), imported only when built.
        overwrite: Replace an existing registration of ``name`` instead of raising.

    Raises:
        ValueError: If ``name`` is empty or already registered (and ``overwrite`` is false).
        TypeError: If ``factory`` is neither callable nor a string.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"register_env: name must be a non-empty string, got {name!r}")
    if not (callable(factory) or isinstance(factory, str)):
        raise TypeError(f"register_env({name!r}): factory must be callable or an import path, got {type(factory)}")
    existing = _REGISTRY.get(name)
    if existing is not None and not overwrite and existing is not factory and not _same_target(existing, factory):
        raise ValueError(f"register_env: an env named {name!r} is already registered ({existing!r})")
    _REGISTRY[name] = factory


def _same_target(existing: EnvFactory | str, factory: EnvFactory | str) -> bool:
    """Whether a lazy (import-path) registration and a new one name the same object."""
    if isinstance(existing, str) and not isinstance(factory, str):
        try:
            return _import_path(existing) is factory
        except ImportError:
            return False
    return False


def list_envs() -> list[str]:
    """Names of the registered environments, sorted.

    Returns:
        The names accepted by [`make_env`][fourierpc.sim.make_env].
    """
    return sorted(_REGISTRY)


def _import_path(path: str) -> Any:
    """Import ``"pkg.mod:attr"`` or ``"pkg.mod.attr"`` (``attr`` may be dotted after ``:``)."""
    if ":" in path:
        module_name, _, attr = path.partition(":")
    else:
        module_name, _, attr = path.rpartition(".")
    if not module_name or not attr:
        raise ValueError(f"{path!r} is not an import path of the form 'package.module.Name' or 'package.module:Name'")
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as err:
        raise ImportError(f"cannot import module {module_name!r} for {path!r}: {err}") from err
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ImportError(f"module {module_name!r} has no attribute {attr!r} (from {path!r})")
        obj = getattr(obj, part)
    return obj


def resolve_factory(name_or_class_path: str) -> EnvFactory:
    """Find the factory for a registered name or an import path.

    Args:
        name_or_class_path: A registered name or an import path of a class or factory function.

    Returns:
        The callable that builds the env.

    Raises:
        KeyError: If it is neither a registered name nor an import path.
        ImportError: If the import path (or a lazily registered one) cannot be imported.
    """
    if name_or_class_path in _REGISTRY:
        factory = _REGISTRY[name_or_class_path]
        return _import_path(factory) if isinstance(factory, str) else factory
    if "." in name_or_class_path or ":" in name_or_class_path:
        factory = _import_path(name_or_class_path)
        if not callable(factory):
            raise TypeError(f"{name_or_class_path!r} is not callable (got {type(factory).__name__})")
        return factory
    raise KeyError(f"unknown env {name_or_class_path!r}; registered: {', '.join(list_envs()) or 'none'}")


def make_env(name_or_class_path: str, **kwargs: Any) -> Env:
    """Build an environment.

    Args:
        name_or_class_path: A registered name (see [`list_envs`][fourierpc.sim.list_envs]) or an import path
            (``"fourierpc.integrations.precision.PrecisionEnv"``).
        **kwargs: Passed to the factory.

    Returns:
        The environment.

    Raises:
        KeyError: If the name is unknown.
        TypeError: If the factory's result does not implement [`Env`][fourierpc.sim.Env].

    Example:
        >>> from fourierpc.sim import make_env
        >>> env = make_env("precision", seed=0)
        >>> obs = env.reset(seed=0)
        >>> obs.batch_size, env.action_dim
        (1, 4)
    """
    env = resolve_factory(name_or_class_path)(**kwargs)
    if not isinstance(env, Env):
        missing = [a for a in ("name", "task", "goal", "action_dim", "proprio_dim", "max_episode_steps",
                               "reset", "step", "close") if not hasattr(env, a)]  # fmt: skip
        raise TypeError(f"make_env({name_or_class_path!r}) built a {type(env).__name__} lacking {missing}")
    return env
