"""Env specifications for evaluation: building envs from names, classes or factories, and checking what they return."""

from __future__ import annotations

import math
import os
import traceback
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor

from fourierpc.types import VECTOR_FIELDS, Observation

__all__ = ["EnvBuildError", "EnvSpec", "resolve_env_spec"]


EnvSpec = str | Mapping[str, Any] | Callable[[], Any]


"""An environment specification: a name (``"precision"``), a name plus keyword arguments
(``{"name": "precision", "clearance": 0.003}``) or a zero-argument factory returning an env."""


_OBS_FIELDS = ("points", "lengths", "rgb", "point_maps", *VECTOR_FIELDS)


class EnvBuildError(RuntimeError):
    """No environment could be built at the start of an evaluation (a configuration error)."""


class _RebuildError(Exception):
    """An env that was closed after a failure could not be built again."""


class _EnvFactory:
    """Picklable ``make_env(name, **kwargs)`` factory (worker processes receive it)."""

    def __init__(self, name: str, kwargs: Mapping[str, Any]) -> None:
        self.name = name
        self.kwargs = dict(kwargs)

    def __call__(self) -> Any:
        from fourierpc.sim.base import make_env

        return make_env(self.name, **self.kwargs)

    def __repr__(self) -> str:
        return f"make_env({self.name!r}, **{self.kwargs!r})"


def resolve_env_spec(spec: EnvSpec) -> tuple[str | None, dict[str, Any], Callable[[], Any]]:
    """Turn an environment specification into ``(name, kwargs, factory)``.

    Args:
        spec: ``"name"``, ``{"name": ..., **kwargs}`` or a zero-argument factory.

    Returns:
        The name (``None`` for a factory; the built env's ``name`` is used then), the keyword arguments and a
        picklable zero-argument factory (for a factory spec, the spec itself).

    Raises:
        ValueError: If a dict spec has no string ``"name"``.
        TypeError: If the spec is none of the accepted kinds.
    """
    if isinstance(spec, str):
        return spec, {}, _EnvFactory(spec, {})
    if isinstance(spec, Mapping):
        name = spec.get("name")
        if not isinstance(name, str) or not name:
            raise ValueError(f"env spec {dict(spec)!r}: needs a string 'name' key (e.g. {{'name': 'precision'}})")
        kwargs = {k: v for k, v in spec.items() if k != "name"}
        return name, kwargs, _EnvFactory(name, kwargs)
    if callable(spec):
        return None, {}, spec
    raise TypeError(f"env spec must be a name, a dict with 'name' or a factory, got {type(spec).__name__}")


def _format_error(err: BaseException) -> str:
    """One-line error message with the innermost source location."""
    msg = f"{type(err).__name__}: {err}"
    tb = traceback.extract_tb(err.__traceback__)
    if tb:
        frame = tb[-1]
        msg += f" (at {os.path.basename(frame.filename)}:{frame.lineno} in {frame.name})"
    return msg


def _detail(err: BaseException) -> str:
    text = str(err)
    return f", {type(err).__name__}: {text}" if text else ""


def _obs_to_numpy(obs: Observation) -> dict[str, np.ndarray]:
    return {k: getattr(obs, k).detach().cpu().numpy() for k in _OBS_FIELDS if getattr(obs, k) is not None}


def _obs_from_numpy(data: Mapping[str, np.ndarray]) -> Observation:
    return Observation(**{k: torch.from_numpy(np.asarray(v)) for k, v in data.items()})


def _env_info(env: Any) -> dict[str, Any]:
    return {
        "name": str(getattr(env, "name", type(env).__name__)),
        "task": str(getattr(env, "task", getattr(env, "name", type(env).__name__))),
        "action_dim": int(env.action_dim),
        "max_episode_steps": getattr(env, "max_episode_steps", None),
        "num_envs": int(getattr(env, "num_envs", 1) or 1),
    }


def _check_obs(obs: Any, where: str) -> Observation:
    if not isinstance(obs, Observation):
        raise TypeError(f"{where} returned {type(obs).__name__}, expected a fourierpc.Observation")
    if obs.batch_size != 1:
        raise ValueError(f"{where} returned an observation of batch size {obs.batch_size}, expected 1")
    return obs


def _do_reset(env: Any, seed: int) -> tuple[Observation, str, str]:
    obs = _check_obs(env.reset(seed=seed), "env.reset")
    task = str(getattr(env, "task", getattr(env, "name", "")))
    return obs, task, str(getattr(env, "goal", ""))


def _step_output(out: Any) -> tuple[Any, Any, Any, Any, Mapping[str, Any]]:
    """Check the shape of an ``env.step`` result: a 5-tuple whose info has ``success``."""
    if not isinstance(out, tuple) or len(out) != 5:
        raise TypeError("env.step must return (observation, reward, terminated, truncated, info)")
    obs, reward, terminated, truncated, info = out
    if not isinstance(info, Mapping) or "success" not in info:
        raise KeyError("env.step info has no 'success' key")
    return obs, reward, terminated, truncated, info


def _metrics(info: Mapping[str, Any], n: int | None = None) -> list[dict[str, float]]:
    """The continuous per-episode metrics of an ``env.step`` info (``info["metrics"]``), one dict per env.

    ``info["metrics"]`` is optional: a mapping of names to numbers (one env) or to ``n`` values (a
    vectorised env). Values that are not finite numbers are dropped.
    """
    raw = info.get("metrics")
    count = 1 if n is None else n
    out: list[dict[str, float]] = [{} for _ in range(count)]
    if not isinstance(raw, Mapping):
        return out
    for key, value in raw.items():
        try:
            vals = _flags(value, count, np.float64)
        except (TypeError, ValueError):
            continue
        for i, v in enumerate(vals):
            if math.isfinite(float(v)):
                out[i][str(key)] = float(v)
    return out


def _do_step(env: Any, action: np.ndarray) -> tuple[Observation, float, bool, bool, bool, dict[str, float]]:
    obs, reward, terminated, truncated, info = _step_output(env.step(action))
    obs = _check_obs(obs, "env.step")
    return obs, float(reward), bool(terminated), bool(truncated), bool(info["success"]), _metrics(info)[0]


def _close_quietly(env: Any) -> None:
    try:
        env.close()
    except Exception:  # noqa: BLE001 - a broken env must not stop the evaluation
        pass


def _flags(value: Any, n: int, dtype: type) -> np.ndarray:
    """A per-env array of ``n`` values from a scalar, array or tensor."""
    if isinstance(value, Tensor):
        value = value.detach().cpu().numpy()
    arr = np.asarray(value).reshape(-1)
    if arr.size == 1:
        arr = np.repeat(arr, n)
    if arr.size != n:
        raise ValueError(f"expected {n} values (one per sub-env), got {arr.size}")
    return arr.astype(dtype)
