"""What the verbs read from a checkpoint: the deployable policy and the env it was trained for.

``fourierpc rollout`` and ``fourierpc spectrum`` build their policy with
[`load_policy`][fourierpc.cli.checkpoint.load_policy]; ``fourierpc rollout`` without ``--env`` evaluates on
[`checkpoint_env`][fourierpc.cli.checkpoint.checkpoint_env], the env spec the training datamodule stored in
the checkpoint (``PrecisionDataModule`` stores ``eval_env`` in its state).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fourierpc.policy import Policy

__all__ = ["checkpoint_env", "load_policy"]


def load_policy(checkpoint: str | os.PathLike[str], device: str = "cpu", weights_only: bool = True) -> Policy:
    """The deployable policy of a ``DiffusionPolicy`` checkpoint (EMA weights, eval mode) on ``device``.

    Args:
        checkpoint: Checkpoint path.
        device: Device to load the policy onto.
        weights_only: Passed to ``torch.load``; ``False`` loads checkpoints that hold pickled objects (runs
            their code: only for files you trust).

    Returns:
        The [`Policy`][fourierpc.policy.Policy].

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If the file is not a DiffusionPolicy checkpoint or needs ``weights_only=False``.
    """
    from fourierpc.policy import load

    return load(checkpoint, map_location=device, weights_only=weights_only)


def checkpoint_env(
    checkpoint: str | os.PathLike[str] | Mapping[str, Any], weights_only: bool = True, task: str | None = None
) -> dict[str, Any] | None:
    """The env spec a checkpoint was trained for: the ``eval_env`` (or ``eval_envs``) its datamodule stored.

    Lightning saves a datamodule's ``state_dict()`` in the checkpoint under the datamodule's class name; a
    datamodule that stores ``eval_env`` there (``{"name": "precision", **eval_env_kwargs()}``) thereby says
    which env evaluates the checkpoint. A multi-task datamodule (ManiSkill, RoboCasa) stores ``eval_envs``,
    one spec per task trained on; ``task`` (an ``env_id`` / ``env_name``) picks one of them.

    Args:
        checkpoint: Checkpoint path, or an already loaded checkpoint dict.
        weights_only: Passed to ``torch.load`` when ``checkpoint`` is a path.
        task: The task wanted from a multi-task checkpoint (``None``: its only task).

    Returns:
        A copy of the spec (``{"name": ..., **kwargs}``), or ``None`` when no datamodule state names one.

    Raises:
        ValueError: If a multi-task checkpoint has several tasks and ``task`` names none of them.

    Example:
        >>> checkpoint_env({"state_dict": {}, "PrecisionDataModule": {"eval_env": {"name": "precision"}}})
        {'name': 'precision'}
        >>> many = {"M": {"eval_envs": [{"name": "maniskill", "env_id": "PushCube-v1"},
        ...                            {"name": "maniskill", "env_id": "RollBall-v1"}]}}
        >>> checkpoint_env(many, task="RollBall-v1")
        {'name': 'maniskill', 'env_id': 'RollBall-v1'}
        >>> checkpoint_env({"state_dict": {}}) is None
        True
    """
    if isinstance(checkpoint, Mapping):
        data: Mapping[str, Any] = checkpoint
    else:
        import torch

        data = torch.load(os.fspath(checkpoint), map_location="cpu", weights_only=weights_only)
    for value in data.values():
        spec = value.get("eval_env") if isinstance(value, Mapping) else None
        if isinstance(spec, Mapping) and isinstance(spec.get("name"), str):
            return dict(spec)
    for value in data.values():
        specs = value.get("eval_envs") if isinstance(value, Mapping) else None
        if not isinstance(specs, list) or not specs or not all(isinstance(s, Mapping) for s in specs):
            continue
        names = [str(s.get("env_id") or s.get("env_name") or s.get("name")) for s in specs]
        if task is None and len(specs) == 1:
            return dict(specs[0])
        if task in names:
            return dict(specs[names.index(task)])
        wanted = "names none" if task is None else f"names {task!r}, not one"
        raise ValueError(
            f"the checkpoint was trained on {len(specs)} tasks ({', '.join(names)}); --env-kwargs {wanted} of them: "
            f'give --env-kwargs \'{{"env_id": "{names[0]}"}}\' (env_name for robosuite)'
        )
    return None
