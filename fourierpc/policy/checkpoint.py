"""Build a deployable [`Policy`][fourierpc.policy.Policy] from a ``DiffusionPolicy`` checkpoint, without Lightning."""

from __future__ import annotations

import importlib
import inspect
import os
import pickle
from typing import Any

import torch
from torch import nn

from fourierpc._names import COMPONENT_MODULES, find_short_name
from fourierpc.policy.core import Policy, policy_arguments
from fourierpc.policy.parts import default_goal_encoder

__all__ = ["PickledCheckpointError", "instantiate", "load", "read_checkpoint", "upgrade_hyperparameters"]

_EDM_KEYS = ("sigma_data", "sigma_min", "sigma_max", "noise_distribution", "p_mean", "p_std")


class PickledCheckpointError(ValueError):
    """A checkpoint holding pickled Python objects, which ``torch.load(..., weights_only=True)`` refuses (and never runs)."""


def read_checkpoint(
    path: str | os.PathLike[str],
    map_location: str | torch.device = "cpu",
    weights_only: bool = True,
    mmap: bool = False,
) -> dict[str, Any]:
    """Load a Lightning checkpoint file, turning every way it can be unusable into one ``ValueError``.

    Used by [`load`][fourierpc.policy.load] (``fourierpc rollout``, ``fourierpc spectrum``) and by ``fourierpc
    fit`` before it resumes (``--ckpt_path`` or a checkpoint found in the run folder).

    Args:
        path: Checkpoint path.
        map_location: Device to load onto.
        weights_only: Passed to ``torch.load`` (``True`` runs no code from the file).
        mmap: Map the file instead of reading it (cheap when only the metadata is needed).

    Returns:
        The checkpoint dict (it has ``hyper_parameters`` and ``state_dict``).

    Raises:
        FileNotFoundError: If the file does not exist.
        PickledCheckpointError: If the file holds pickled objects that ``weights_only=True`` refuses.
        ValueError: If the file is not a checkpoint (text, truncated, torn) or not a Lightning one.
    """
    where = os.fspath(path)
    if not os.path.isfile(where):
        raise FileNotFoundError(f"no checkpoint file at {where!r}")
    try:
        try:
            ckpt = torch.load(where, map_location=map_location, weights_only=weights_only, mmap=mmap)
        except RuntimeError as err:
            if not (mmap and "mmap" in str(err)):
                raise
            # A file in torch's legacy (non-zip) format cannot be mapped; read it whole.
            ckpt = torch.load(where, map_location=map_location, weights_only=weights_only)
    except pickle.UnpicklingError as err:
        first = (str(err).splitlines() or [""])[0]
        if weights_only and "weights_only" in str(err):
            raise PickledCheckpointError(
                f"{where!r} holds pickled Python objects that weights_only=True refuses ({first})"
            ) from err
        raise ValueError(f"{where!r} is not a checkpoint file ({first})") from err
    except (RuntimeError, EOFError, KeyError, OSError, ValueError, AttributeError, TypeError) as err:
        first = (str(err).splitlines() or [type(err).__name__])[0]
        raise ValueError(
            f"{where!r} is not a checkpoint file (torch.load failed: {type(err).__name__}: {first})"
        ) from err
    if not isinstance(ckpt, dict):
        raise ValueError(f"{where!r} is not a Lightning checkpoint (holds {type(ckpt).__name__})")
    for key in ("hyper_parameters", "state_dict"):
        if key not in ckpt:
            raise ValueError(f"{where!r} is not a Lightning checkpoint (no {key!r} key)")
    return ckpt


def upgrade_hyperparameters(hp: dict[str, Any]) -> dict[str, Any]:
    """Translate the hyper-parameters of checkpoints written before frames and EDM became components.

    Such checkpoints store the end-effector frame as proprioception indices (``ego_frame``,
    ``ego_target_dims``, ``ego_yaw``, ``ego_target_yaw_dim``) and the EDM settings flat (``sigma_min``,
    ``noise_distribution``, ...). They become an ``EndEffectorFrame`` (whose pose the observation must then
    carry as ``ee_pose``) and an ``EDM`` ``class_path`` spec. Newer hyper-parameters are returned unchanged.

    Args:
        hp: A checkpoint's ``hyper_parameters``.

    Returns:
        A new dict in the current layout.
    """
    hp = dict(hp)
    edm = {k: hp.pop(k) for k in _EDM_KEYS if k in hp}
    if edm and hp.get("edm") is None:
        hp["edm"] = {"class_path": "fourierpc.diffusion.EDM", "init_args": edm}
    ego = {k: hp.pop(k, None) for k in ("ego_frame", "ego_target_dims", "ego_yaw", "ego_target_yaw_dim")}
    if ego["ego_frame"] is not None and hp.get("reference_frame") is None:
        turns = ego["ego_yaw"] is not None
        hp["reference_frame"] = {
            "class_path": "fourierpc.frames.EndEffectorFrame",
            "init_args": {
                "rotation": "yaw" if turns else "none",
                "action_dims": [0, 1] if turns else [],
                "target_dims": int(ego["ego_target_dims"] or 0),
                "target_yaw_dim": ego["ego_target_yaw_dim"],
            },
        }
    return hp


def _resolve_class(path: str) -> type:
    if "." in path:
        module, _, name = path.rpartition(".")
        try:
            return getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as err:
            raise ImportError(f"cannot import class_path {path!r} from the checkpoint: {err}") from err
    found = find_short_name(path)
    if found is None:
        raise ImportError(f"class_path {path!r} is not a dotted path and not found in {COMPONENT_MODULES}")
    return found


def instantiate(spec: Any) -> Any:
    """Recursively build objects from jsonargparse-style ``{"class_path": ..., "init_args": {...}}`` data.

    Only ``torch.nn.Module`` subclasses are built (a checkpoint cannot make this call arbitrary code);
    other values are returned unchanged (lists and dicts are walked).

    Args:
        spec: Plain data from a checkpoint's hyper-parameters.

    Returns:
        The built object (or the value itself).

    Raises:
        TypeError: If a ``class_path`` names something that is not an ``nn.Module`` subclass.
    """
    if isinstance(spec, dict) and "class_path" in spec:
        cls = _resolve_class(str(spec["class_path"]))
        if not (inspect.isclass(cls) and issubclass(cls, nn.Module)):
            raise TypeError(
                f"class_path {spec['class_path']!r} is not a torch.nn.Module subclass; refusing to build it"
            )
        kwargs = {**spec.get("init_args", {}), **spec.get("dict_kwargs", {})}
        return cls(**{k: instantiate(v) for k, v in kwargs.items()})
    if isinstance(spec, list):
        return [instantiate(v) for v in spec]
    if isinstance(spec, dict):
        return {k: instantiate(v) for k, v in spec.items()}
    return spec


def load(
    checkpoint: str | os.PathLike[str] | dict[str, Any],
    map_location: str | torch.device = "cpu",
    use_ema: bool = True,
    weights_only: bool = True,
) -> Policy:
    """Load a deployable policy (plain ``nn.Module``, eval mode) from a ``DiffusionPolicy`` checkpoint.

    The architecture is rebuilt from the checkpoint's ``hyper_parameters`` and the EMA weights are loaded.
    Checkpoints written by ``fourierpc fit`` (the CLI) store the encoders as plain ``class_path`` data and
    load with ``torch.load(..., weights_only=True)``. A ``DiffusionPolicy`` built in Python from module
    objects pickles those objects into its hyper-parameters; such a file loads only with
    ``weights_only=False``, which runs pickled code: use it only for files you trust.

    Args:
        checkpoint: Path of a Lightning checkpoint, or an already loaded checkpoint dict.
        map_location: Device to load onto.
        use_ema: Load the EMA weights (``False``: the raw training weights).
        weights_only: Passed to ``torch.load``.

    Returns:
        The [`Policy`][fourierpc.policy.Policy] in eval mode.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If the file is not a DiffusionPolicy checkpoint or needs ``weights_only=False``.
    """
    where = "<dict>"
    if isinstance(checkpoint, dict):
        ckpt = checkpoint
        for key in ("hyper_parameters", "state_dict"):
            if key not in ckpt:
                raise ValueError(f"fourierpc.policy.load: {where} is not a Lightning checkpoint (no {key!r} key)")
    else:
        where = os.fspath(checkpoint)
        if not os.path.isfile(where):
            raise FileNotFoundError(f"fourierpc.policy.load: no checkpoint file at {where!r}")
        try:
            ckpt = read_checkpoint(where, map_location=map_location, weights_only=weights_only)
        except PickledCheckpointError as err:
            raise ValueError(
                f"fourierpc.policy.load: {err}. This happens when DiffusionPolicy was built in Python from module "
                "objects instead of class_path config; if you trust the file, pass weights_only=False."
            ) from err
        except ValueError as err:
            raise ValueError(f"fourierpc.policy.load: {err}") from err
    hp = upgrade_hyperparameters(ckpt["hyper_parameters"])
    if "encoder" not in hp:
        raise ValueError(f"fourierpc.policy.load: {where} hyper_parameters lack 'encoder' (not a DiffusionPolicy)")
    encoder = instantiate(hp["encoder"])
    goal_encoder = instantiate(hp.get("goal_encoder"))
    if goal_encoder is None:
        goal_encoder = default_goal_encoder()
    args = {k: instantiate(hp[k]) for k in policy_arguments() if k in hp}
    policy = Policy(encoder, goal_encoder, **args)
    prefix = "ema_model." if use_ema else "model."
    state = {k[len(prefix) :]: v for k, v in ckpt["state_dict"].items() if k.startswith(prefix)}
    if not state:
        raise ValueError(f"fourierpc.policy.load: {where} state_dict has no {prefix!r} entries")
    policy.load_state_dict(state)
    return policy.to(map_location).eval()
