"""``DiffusionPolicy``: the thin LightningModule around [`Policy`][fourierpc.policy.Policy]."""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Sequence
from typing import Any

import lightning.pytorch as pl
import torch
from torch import Tensor, nn

from fourierpc.policy.core import Policy
from fourierpc.policy.parts import default_goal_encoder
from fourierpc.types import Observation

__all__ = ["DiffusionPolicy"]


class DiffusionPolicy(pl.LightningModule):
    """Goal-conditioned EDM diffusion policy (training shell).

    Trains ``self.model`` (a [`Policy`][fourierpc.policy.Policy]) with AdamW and keeps an exponential moving
    average of its weights in ``self.ema_model``; validation, [`deployable`][fourierpc.policy.DiffusionPolicy.deployable]
    and [`fourierpc.policy.load`][fourierpc.policy.load] use the EMA weights. Defaults are the paper's.

    Args:
        encoder: Observation encoder from the encoder zoo (YAML: ``class_path``), or
            [`ConcatEncoders`][fourierpc.policy.ConcatEncoders] for several.
        goal_encoder: Goal encoder; ``None``: [`SentenceGoalEncoder`][fourierpc.goals.SentenceGoalEncoder]
            (offline). The paper uses [`CLIPGoalEncoder`][fourierpc.goals.CLIPGoalEncoder].
        action_dim: Action dimension (linked from the datamodule by the CLI).
        lr: AdamW learning rate.
        betas: AdamW betas.
        weight_decay: AdamW weight decay (on weight matrices; not on biases, norms, embeddings).
        lr_schedule: ``"constant"`` or ``"cosine"`` (cosine decay to 0 over the run's optimiser steps).
        warmup_steps: Linear warm-up steps of the learning rate.
        ema_decay: Decay of the weights' exponential moving average.
        val_seed: Seed of validation's noise (validation metrics are reproducible).
        **policy_kwargs: The policy's hyper-parameters, declared once, in [`Policy`][fourierpc.policy.Policy]'s
            signature ([`policy_arguments`][fourierpc.policy.policy_arguments]): ``proprio_dim``, ``target_dim``,
            ``horizon``, ``history`` and ``memory_frame`` (linked from the datamodule by the CLI), the
            ``reference_frame`` and the ``edm`` settings (components chosen by ``class_path``), the transformer and the
            sampling. The CLI lists them as ``model.init_args.<name>``; checkpoints store them flat.
    """

    def __init__(
        self,
        encoder: nn.Module,
        goal_encoder: nn.Module | None = None,
        action_dim: int = 0,
        lr: float = 1e-4,
        betas: tuple[float, float] = (0.9, 0.9),
        weight_decay: float = 0.05,
        lr_schedule: str = "constant",
        warmup_steps: int = 0,
        ema_decay: float = 0.995,
        val_seed: int = 0,
        **policy_kwargs: Any,
    ) -> None:
        super().__init__()
        with warnings.catch_warnings():
            # Module-valued arguments are kept on purpose: from the CLI they are class_path data, which
            # lets load_from_checkpoint and fourierpc.policy.load rebuild the model.
            warnings.filterwarnings("ignore", message=r"Attribute '\w+' is an instance of `nn.Module`")
            self.save_hyperparameters()
        if lr_schedule not in ("constant", "cosine"):
            raise ValueError(f"DiffusionPolicy: lr_schedule must be 'constant' or 'cosine', got {lr_schedule!r}")
        if not 0.0 <= ema_decay < 1.0:
            raise ValueError(f"DiffusionPolicy: ema_decay must be in [0, 1), got {ema_decay}")
        if goal_encoder is None:
            goal_encoder = default_goal_encoder()
        self.model = Policy(encoder, goal_encoder, action_dim=action_dim, **policy_kwargs)
        self.ema_model = copy.deepcopy(self.model).requires_grad_(False)

    # ------------------------------------------------------------------ setup / EMA
    def setup(self, stage: str) -> None:
        """Take normalisation statistics (and a learned goal vocabulary) from the datamodule.

        Args:
            stage: Lightning stage.
        """
        trainer = getattr(self, "_trainer", None)
        dm = getattr(trainer, "datamodule", None) if trainer is not None else None
        if dm is None:
            return
        changed = False
        if hasattr(dm, "normalization_stats"):
            self.model.set_normalization(self._stats(dm))
            changed = True
        goal_enc = self.model.goal_encoder
        if hasattr(goal_enc, "set_vocabulary") and not goal_enc.vocabulary and getattr(dm, "goals", None):
            goal_enc.set_vocabulary(list(dm.goals))
            changed = True
        if changed and stage == "fit":
            self.ema_model.load_state_dict(self.model.state_dict())
            self.ema_model.requires_grad_(False)
        elif changed:
            # Outside fit only the statistics (buffers) of the EMA copy are refreshed.
            self.ema_model.set_normalization(self._stats(dm))

    def _stats(self, dm: Any) -> dict[str, Tensor]:
        """The datamodule's statistics, with the actions' computed in the policy's frame when it moves them."""
        frame = self.model.reference_frame
        if frame.moves_actions:
            return dm.normalization_stats(frame=frame)
        return dm.normalization_stats()

    @torch.no_grad()
    def update_ema(self) -> None:
        """One EMA step: ``ema <- decay * ema + (1 - decay) * weights``; buffers are copied."""
        decay = self.hparams.ema_decay
        src = dict(self.model.named_parameters())
        ema_params, model_params = [], []
        for name, p in self.ema_model.named_parameters():
            ema_params.append(p)
            model_params.append(src[name].detach())
        if ema_params:
            torch._foreach_lerp_(ema_params, model_params, 1.0 - decay)
        src_buf = dict(self.model.named_buffers())
        for name, buf in self.ema_model.named_buffers():
            buf.copy_(src_buf[name])

    def optimizer_step(self, epoch: int, batch_idx: int, optimizer: Any, optimizer_closure: Any = None) -> None:
        """Step the optimiser, then update the EMA.

        The update happens here rather than in ``on_train_batch_end`` because Lightning runs the callbacks'
        ``on_train_batch_end`` (where ``ModelCheckpoint`` saves) before the module's: a checkpoint would
        otherwise miss the EMA update of the step it records, and a resumed run would drift from an
        uninterrupted one.
        """
        super().optimizer_step(epoch, batch_idx, optimizer, optimizer_closure)
        self.update_ema()

    # ------------------------------------------------------------------ steps
    @staticmethod
    def _unpack(batch: dict[str, Any]) -> tuple[Observation, Tensor, list[str]]:
        for key in ("obs", "actions", "goal"):
            if key not in batch:
                raise KeyError(f"DiffusionPolicy: batch lacks key {key!r} (has {sorted(batch)})")
        obs = batch["obs"]
        if not isinstance(obs, Observation):
            raise TypeError(f"DiffusionPolicy: batch['obs'] must be an Observation, got {type(obs).__name__}")
        return obs, batch["actions"], list(batch["goal"])

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> Tensor:
        """Denoising loss of one batch; logs ``train/loss``."""
        obs, actions, goal = self._unpack(batch)
        loss = self.model.loss(obs, actions, goal)
        self.log("train/loss", loss, prog_bar=True, sync_dist=True, batch_size=actions.shape[0])
        return loss

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        """EMA model's denoising loss and sampled-chunk MSE (raw units); logs ``val/loss``, ``val/action_mse``."""
        obs, actions, goal = self._unpack(batch)
        gen = torch.Generator(device=actions.device).manual_seed(self.hparams.val_seed + batch_idx)
        loss = self.ema_model.loss(obs, actions, goal, generator=gen)
        chunk = self.ema_model.action_norm.unnormalize(self.ema_model.sample(obs, goal, generator=gen).float())
        chunk = self.ema_model.to_world(chunk, obs)
        mse = (chunk - actions.float()).pow(2).mean()
        b = actions.shape[0]
        self.log("val/loss", loss, prog_bar=True, sync_dist=True, batch_size=b)
        self.log("val/action_mse", mse, sync_dist=True, batch_size=b)

    def sample_actions(self, obs: Observation, goal: Sequence[str] | str, seed: int | None = None) -> Tensor:
        """Sample raw action chunks with the EMA weights (eval mode, inference mode).

        Args:
            obs: Observations (leading ``B * history``).
            goal: Goal strings.
            seed: Seed of the sampling noise (``None``: global RNG).

        Returns:
            ``[B, H, A]`` raw actions.
        """
        policy = self.deployable()
        gen = None if seed is None else torch.Generator(device=policy.action_norm.low.device).manual_seed(seed)
        return policy.predict_action_chunk(obs, goal, generator=gen)

    def deployable(self) -> Policy:
        """The EMA policy, in eval mode (shares weights with this module: no copy).

        Returns:
            The [`Policy`][fourierpc.policy.Policy] used for rollouts and export.
        """
        return self.ema_model.eval()

    # ------------------------------------------------------------------ optimisation
    def configure_optimizers(self) -> dict[str, Any]:
        """AdamW (decay on weight matrices only) with optional warm-up and cosine schedule."""
        decay, no_decay = [], []
        for name, p in self.model.named_parameters():
            if not p.requires_grad:
                continue
            is_matrix = p.ndim >= 2 and not name.endswith("_pos") and ".table." not in name
            (decay if is_matrix else no_decay).append(p)
        hp = self.hparams
        # Fused AdamW (one kernel over all parameters) is about 3x faster than the per-parameter loop on CPU
        # and GPU (benchmarks/train.py, "Fixes"); it needs floating-point parameters on a CPU or CUDA device.
        fused = all(p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in decay + no_decay)
        opt = torch.optim.AdamW(
            [{"params": decay, "weight_decay": hp.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
            lr=hp.lr,
            betas=tuple(hp.betas),
            fused=fused,
        )
        if hp.lr_schedule == "constant" and hp.warmup_steps <= 0:
            return {"optimizer": opt}
        total = None
        if hp.lr_schedule == "cosine":
            total = int(self.trainer.estimated_stepping_batches)
        warm = int(hp.warmup_steps)

        def factor(step: int) -> float:
            if warm > 0 and step < warm:
                return (step + 1) / warm
            if total is None:
                return 1.0
            progress = min(1.0, (step - warm) / max(1, total - warm))
            return 0.5 * (1.0 + math.cos(math.pi * progress))

        sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
