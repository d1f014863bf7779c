"""Policies: the deployable ``Policy`` (plain ``nn.Module``), ``DiffusionPolicy`` (LightningModule), ``load``.

[`Policy`][fourierpc.policy.Policy] and [`load`][fourierpc.policy.load] use no Lightning code;
[`DiffusionPolicy`][fourierpc.policy.DiffusionPolicy] is the training shell around a ``Policy``.
"""

from fourierpc.policy.checkpoint import instantiate, load
from fourierpc.policy.core import POLICY_ARGS, Policy
from fourierpc.policy.lightning import DiffusionPolicy
from fourierpc.policy.normalize import MinMaxNormalizer, StandardNormalizer
from fourierpc.policy.parts import ConcatEncoders, default_goal_encoder

__all__ = [
    "POLICY_ARGS",
    "ConcatEncoders",
    "DiffusionPolicy",
    "MinMaxNormalizer",
    "Policy",
    "StandardNormalizer",
    "default_goal_encoder",
    "instantiate",
    "load",
]
