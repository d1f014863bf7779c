"""The names of ``Policy``'s hyper-parameters (what ``DiffusionPolicy`` forwards and checkpoints store)."""

from __future__ import annotations

__all__ = ["POLICY_ARGS"]

POLICY_ARGS = (
    "action_dim",
    "proprio_dim",
    "proprio_fourier",
    "ego_frame",
    "ego_target_dims",
    "ego_yaw",
    "ego_target_yaw_dim",
    "memory_frame",
    "target_dim",
    "horizon",
    "history",
    "embed_dim",
    "num_blocks",
    "num_heads",
    "attn_dropout",
    "resid_dropout",
    "mlp_dropout",
    "attention",
    "sigma_data",
    "sigma_min",
    "sigma_max",
    "noise_distribution",
    "p_mean",
    "p_std",
    "num_steps",
    "sampler",
    "action_steps",
    "temporal_ensemble",
    "cache_kv",
)
"""Hyper-parameters of ``DiffusionPolicy`` that are passed on to ``Policy``."""
