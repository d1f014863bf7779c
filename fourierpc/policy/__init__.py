"""Policies: the deployable ``Policy`` (plain ``nn.Module``), ``DiffusionPolicy`` (LightningModule), ``load``.

[`Policy`][fourierpc.policy.Policy] and [`load`][fourierpc.policy.load] use no Lightning code;
[`DiffusionPolicy`][fourierpc.policy.DiffusionPolicy] is the training shell around a ``Policy``.
"""

from fourierpc.policy.checkpoint import instantiate, load, upgrade_hyperparameters
from fourierpc.policy.core import Policy, policy_arguments
from fourierpc.policy.history import ObservationHistory, TemporalEnsembler
from fourierpc.policy.lightning import DiffusionPolicy
from fourierpc.policy.normalize import MinMaxNormalizer, StandardNormalizer
from fourierpc.policy.parts import ConcatEncoders, default_goal_encoder

__all__ = [
    "ConcatEncoders",
    "DiffusionPolicy",
    "MinMaxNormalizer",
    "ObservationHistory",
    "Policy",
    "StandardNormalizer",
    "TemporalEnsembler",
    "default_goal_encoder",
    "instantiate",
    "load",
    "policy_arguments",
    "upgrade_hyperparameters",
]
