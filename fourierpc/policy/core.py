"""The deployable policy: a plain ``nn.Module`` (no Lightning) from observations and goal text to actions."""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from fourierpc.diffusion import EDM, SAMPLERS, TransformerDenoiser
from fourierpc.features.fourier import FourierFeatures
from fourierpc.frames import Frame, WorldFrame
from fourierpc.policy.history import ObservationHistory, TemporalEnsembler
from fourierpc.policy.normalize import MinMaxNormalizer, StandardNormalizer
from fourierpc.types import Observation

__all__ = ["Policy", "policy_arguments"]


def policy_arguments() -> tuple[str, ...]:
    """The names of ``Policy``'s hyper-parameters, read off its signature (the single declaration).

    ``DiffusionPolicy`` forwards them, checkpoints store them flat, and
    [`fourierpc.policy.load`][fourierpc.policy.load] passes every one it finds back.

    Returns:
        Every argument of ``Policy.__init__`` but the two encoders, in signature order.
    """
    names = list(inspect.signature(Policy.__init__).parameters)
    return tuple(n for n in names if n not in ("self", "encoder", "goal_encoder"))


class Policy(nn.Module):
    """Goal-conditioned EDM diffusion policy over action chunks.

    Holds the observation encoder, the goal encoder, the transformer denoiser, the EDM preconditioning and
    the action / proprioception normalisers. Inputs and outputs are in raw units.

    Args:
        encoder: Observation encoder (``token_dim``, ``num_tokens``, ``forward(obs) -> [B, n, D]``).
        goal_encoder: Goal encoder (``goal_dim``, ``forward(goals) -> [B, goal_dim]``).
        action_dim: Action dimension ``A``.
        proprio_dim: Proprioception dimension (0: no proprio token).
        target_dim: Dimension of ``obs.target`` (0: none). The target is mapped with Fourier features and
            becomes a second goal token.
        horizon: Action chunk length ``H``.
        history: Observation frames per sample ``T`` (observations arrive with leading ``B * T``).
        memory_frame: The first of the ``history`` frames is the episode's first observation (a memory of
            the scene before the end effector moved over it and occluded it; the datamodule's
            ``memory_frame`` samples it so, and ``select_action`` keeps it). Needs ``history >= 2``.
        reference_frame: The coordinate frame the policy sees its inputs and predicts its actions in (see
            [`fourierpc.frames`][fourierpc.frames]); ``None``: the world frame. It expresses the cloud (and
            target positions) in the frame of the current observation before the encoder, the training
            labels in that frame, and turns predicted actions back into the world frame. The action
            statistics are computed in that frame too (``BaseDataModule.normalization_stats(frame)``).
        edm: EDM preconditioning, noise-level distribution and sampler settings
            ([`EDM`][fourierpc.diffusion.EDM]; YAML: ``class_path: EDM``); ``None``: the paper's defaults.
        embed_dim: Transformer width.
        num_blocks: Transformer blocks.
        num_heads: Attention heads.
        attn_dropout: Attention dropout.
        resid_dropout: Residual dropout.
        mlp_dropout: MLP dropout.
        attention: Denoiser attention layout (``"causal"``, ``"prefix"`` or ``"full"``).
        num_steps: Denoising steps per policy call.
        sampler: ``"ddim"``, ``"euler"`` or ``"heun"``.
        action_steps: Actions of each chunk that ``select_action`` executes before re-planning
            (``None``: the whole chunk).
        temporal_ensemble: ``None``: off. A number ``m``: ``select_action`` predicts a chunk at every step
            and executes the ensembled action of every chunk covering it
            ([`TemporalEnsembler`][fourierpc.policy.TemporalEnsembler]). Overrides ``action_steps``.
        cache_kv: Reuse the observation tokens' keys and values across denoising steps (not possible with
            ``attention="full"``, where it is ignored).
        proprio_fourier: Also map the raw proprioception with the paper's Fourier features (L=16, 4 m .. 2 cm)
            before the proprio token's linear layer (beside the standardised values), so positions in
            metres share the point cloud's representation.
        proprio_token: ``False``: no proprioception token even when the data has proprioception
            (``proprio_dim`` then counts as 0 and ``obs.proprio`` is not read). An ablation for a frame
            that already carries the end effector's pose, such as
            [`EndEffectorFrame`][fourierpc.frames.EndEffectorFrame], which reads ``obs.ee_pose``.

    Attributes:
        init_args: The hyper-parameters this policy was built with (every name of
            [`policy_arguments`][fourierpc.policy.policy_arguments]).
    """

    def __init__(
        self,
        encoder: nn.Module,
        goal_encoder: nn.Module,
        action_dim: int,
        proprio_dim: int = 0,
        target_dim: int = 0,
        horizon: int = 10,
        history: int = 1,
        memory_frame: bool = False,
        reference_frame: Frame | None = None,
        edm: EDM | None = None,
        embed_dim: int = 256,
        num_blocks: int = 4,
        num_heads: int = 4,
        attn_dropout: float = 0.3,
        resid_dropout: float = 0.1,
        mlp_dropout: float = 0.1,
        attention: str = "causal",
        num_steps: int = 10,
        sampler: str = "ddim",
        action_steps: int | None = None,
        temporal_ensemble: float | None = None,
        cache_kv: bool = True,
        proprio_fourier: bool = False,
        proprio_token: bool = True,
    ) -> None:
        super().__init__()
        args = dict(locals())
        if action_dim < 1:
            raise ValueError(
                f"Policy: action_dim must be >= 1, got {action_dim} (the CLI links it from data.action_dim)"
            )
        if history < 1 or horizon < 1:
            raise ValueError(f"Policy: need horizon >= 1 and history >= 1, got {horizon}, {history}")
        self._history = ObservationHistory(history, memory_frame)
        for name in ("token_dim", "num_tokens"):
            if not hasattr(encoder, name):
                raise TypeError(f"Policy: encoder {type(encoder).__name__} lacks the attribute {name!r}")
        if not hasattr(goal_encoder, "goal_dim"):
            raise TypeError(f"Policy: goal encoder {type(goal_encoder).__name__} lacks the attribute 'goal_dim'")
        if sampler not in SAMPLERS:
            raise ValueError(f"Policy: unknown sampler {sampler!r}; choose from {SAMPLERS}")
        if action_steps is not None and not 1 <= action_steps <= horizon:
            raise ValueError(f"Policy: action_steps must be in [1, horizon={horizon}], got {action_steps}")
        frame = reference_frame if reference_frame is not None else WorldFrame()
        if not isinstance(frame, Frame):
            raise TypeError(f"Policy: reference_frame must be a fourierpc.frames.Frame, got {type(frame).__name__}")
        frame.check(action_dim, target_dim)
        self.init_args: dict[str, Any] = {k: args[k] for k in policy_arguments()}
        self.reference_frame = frame
        self.encoder = encoder
        self.goal_encoder = goal_encoder
        self.action_dim = action_dim
        self.proprio_token = bool(proprio_token)
        if not self.proprio_token:
            proprio_dim = 0
        self.proprio_dim = proprio_dim
        self.target_dim = target_dim
        self.horizon = horizon
        self.history = history
        self.memory_frame = bool(memory_frame)
        self.num_steps = num_steps
        self.sampler = sampler
        self.action_steps = action_steps if action_steps is not None else horizon
        self.temporal_ensemble = None if temporal_ensemble is None else float(temporal_ensemble)
        self.cache_kv = cache_kv
        self.edm = edm if edm is not None else EDM()

        token_dim = int(encoder.token_dim)
        n_obs = encoder.num_tokens
        self.obs_proj = nn.Identity() if token_dim == embed_dim else nn.Linear(token_dim, embed_dim)
        self.goal_proj = nn.Linear(int(goal_encoder.goal_dim), embed_dim)
        if target_dim > 0:
            self.target_features = FourierFeatures(in_dim=target_dim)
            self.target_proj = nn.Linear(self.target_features.out_dim, embed_dim)
        self.proprio_fourier = bool(proprio_fourier) and proprio_dim > 0
        if proprio_dim > 0:
            width = proprio_dim
            if self.proprio_fourier:
                self.proprio_features = FourierFeatures(in_dim=proprio_dim, check_range=False)
                width += self.proprio_features.out_dim
            self.proprio_proj = nn.Linear(width, embed_dim)
            self.proprio_norm = StandardNormalizer(proprio_dim)
        self.action_norm = MinMaxNormalizer(action_dim)
        self.denoiser = TransformerDenoiser(
            action_dim=action_dim,
            horizon=horizon,
            embed_dim=embed_dim,
            num_blocks=num_blocks,
            num_heads=num_heads,
            attn_dropout=attn_dropout,
            resid_dropout=resid_dropout,
            mlp_dropout=mlp_dropout,
            attention=attention,
            num_goal_tokens=1 + (target_dim > 0),
            num_obs_tokens=None if n_obs is None else int(n_obs) * history,
            num_proprio_tokens=history if proprio_dim > 0 else 0,
        )
        self._queue: Tensor | None = None
        self._queue_pos = 0
        self._ensembler = None if temporal_ensemble is None else TemporalEnsembler(temporal_ensemble, horizon)
        self._generator: torch.Generator | None = None

    # ------------------------------------------------------------------ conditioning
    def set_normalization(self, stats: dict[str, Tensor]) -> None:
        """Copy a datamodule's ``normalization_stats()`` into the normaliser buffers.

        Args:
            stats: ``{"action_min", "action_max"}`` and, with proprioception, ``{"proprio_mean", "proprio_std"}``.

        Raises:
            KeyError: If a needed key is missing.
        """
        needed = ["action_min", "action_max"] + (["proprio_mean", "proprio_std"] if self.proprio_dim > 0 else [])
        missing = [k for k in needed if k not in stats]
        if missing:
            raise KeyError(f"normalization_stats() lacks {missing} (has {sorted(stats)})")
        self.action_norm.set_stats(stats["action_min"], stats["action_max"])
        if self.proprio_dim > 0:
            self.proprio_norm.set_stats(stats["proprio_mean"], stats["proprio_std"])

    def _goals(self, goal: Sequence[str] | str, batch: int) -> list[str]:
        goals = [goal] * batch if isinstance(goal, str) else list(goal)
        if len(goals) != batch:
            raise ValueError(f"Policy: got {len(goals)} goal strings for a batch of {batch}")
        return goals

    def encode(self, obs: Observation) -> Tensor:
        """The point-cloud encoder's tokens of an observation in the policy's reference frame.

        Args:
            obs: Observation with leading dimension ``B * history``.

        Returns:
            The encoder's tokens ``[B * history, n, token_dim]`` (before the projection to ``embed_dim``).
        """
        return self.encoder(self._in_frame(obs))

    def _in_frame(self, obs: Observation) -> Observation:
        """The observation in the frame of each sample's current pose (``reference_frame``)."""
        return self.reference_frame.observation(obs, self.reference_frame.current_pose(obs, self.history), self.history)

    def condition(self, obs: Observation, goal: Sequence[str] | str) -> Tensor:
        """Encode observation (once) and goal into the denoiser's prefix tokens.

        Args:
            obs: Observation with leading dimension ``B * history``.
            goal: ``B`` goal strings (or one, broadcast).

        Returns:
            Prefix tokens ``[B, Np, embed_dim]``.

        Raises:
            ValueError: If the observation's batch, proprio or target shapes do not match.
        """
        t = self.history
        if obs.batch_size % t:
            raise ValueError(f"Policy: observation batch {obs.batch_size} is not a multiple of history={t}")
        b = obs.batch_size // t
        goals = self._goals(goal, b)
        obs = self._in_frame(obs)
        tokens = self.encoder(obs)
        if tokens.ndim != 3 or tokens.shape[0] != b * t:
            raise ValueError(
                f"Policy: encoder {type(self.encoder).__name__} returned {tuple(tokens.shape)}, expected [{b * t}, n, D]"
            )
        tokens = self.obs_proj(tokens).reshape(b, t * tokens.shape[1], -1)
        g = self.goal_proj(self.goal_encoder(goals).to(tokens.device, tokens.dtype))[:, None]
        if self.target_dim > 0:
            if obs.target is None or obs.target.shape[-1] != self.target_dim:
                got = None if obs.target is None else tuple(obs.target.shape)
                raise ValueError(f"Policy: obs.target must be [B*T, {self.target_dim}] (target_dim), got {got}")
            tgt = obs.target.reshape(b, t, -1)[:, -1]
            g = torch.cat([g, self.target_proj(self.target_features(tgt)).to(g.dtype)[:, None]], dim=1)
        proprio = None
        if self.proprio_dim > 0:
            if obs.proprio is None or obs.proprio.shape[-1] != self.proprio_dim:
                got = None if obs.proprio is None else tuple(obs.proprio.shape)
                raise ValueError(f"Policy: obs.proprio must be [B*T, {self.proprio_dim}] (proprio_dim), got {got}")
            p = self.proprio_norm.normalize(obs.proprio.float())
            if self.proprio_fourier:
                p = torch.cat([p, self.proprio_features(obs.proprio.float())], dim=-1)
            proprio = self.proprio_proj(p.reshape(b, t, -1)).to(tokens.dtype)
        return self.denoiser.prefix(g, tokens, proprio)

    def labels(self, actions: Tensor, obs: Observation) -> Tensor:
        """Raw world-frame action chunks ``[B, H, A]`` as the network predicts them: in the policy's frame.

        Args:
            actions: Raw chunks ``[B, H, A]``.
            obs: Their observations (leading ``B * history``).

        Returns:
            The chunks in the frame of each sample's current observation.
        """
        return self.reference_frame.actions_to_frame(actions, self.reference_frame.current_pose(obs, self.history))

    def to_world(self, actions: Tensor, obs: Observation) -> Tensor:
        """Raw action chunks predicted in the policy's frame back into the world frame.

        Args:
            actions: Raw chunks ``[B, H, A]`` in the frame.
            obs: Their observations (leading ``B * history``).

        Returns:
            World-frame chunks ``[B, H, A]``.
        """
        return self.reference_frame.actions_to_world(actions, self.reference_frame.current_pose(obs, self.history))

    # ------------------------------------------------------------------ training
    def loss(
        self, obs: Observation, actions: Tensor, goal: Sequence[str] | str, generator: torch.Generator | None = None
    ) -> Tensor:
        """EDM denoising loss of raw action chunks (mean over the batch).

        Args:
            obs: Observations (leading ``B * history``).
            actions: Raw action chunks ``[B, H, A]``.
            goal: ``B`` goal strings.
            generator: Optional generator for noise levels and noise.

        Returns:
            Scalar loss.
        """
        self._check_actions(actions)
        prefix = self.condition(obs, goal)
        x0 = self.action_norm.normalize(self.labels(actions.float(), obs)).to(prefix.dtype)
        return self.edm.loss(lambda x, c: self.denoiser(x, c, prefix), x0, generator=generator).mean()

    def _check_actions(self, actions: Tensor) -> None:
        if actions.ndim != 3 or actions.shape[1:] != (self.horizon, self.action_dim):
            raise ValueError(
                f"Policy: actions must be [B, {self.horizon}, {self.action_dim}] (horizon, action_dim), "
                f"got {tuple(actions.shape)}"
            )

    # ------------------------------------------------------------------ inference
    def sample(
        self,
        obs: Observation,
        goal: Sequence[str] | str,
        generator: torch.Generator | None = None,
        num_steps: int | None = None,
        sampler: str | None = None,
        cache_kv: bool | None = None,
    ) -> Tensor:
        """Sample normalised action chunks (differentiable context; no mode changes).

        The observation encoder runs once; each denoising step runs only the denoiser (reusing the
        prefix keys/values when ``cache_kv``).

        Args:
            obs: Observations (leading ``B * history``).
            goal: ``B`` goal strings (or one).
            generator: Generator of the initial noise (seeded sampling).
            num_steps: Override of ``num_steps``.
            sampler: Override of ``sampler``.
            cache_kv: Override of ``cache_kv``.

        Returns:
            Normalised chunks ``[B, H, A]``.
        """
        prefix = self.condition(obs, goal)
        use_cache = self.cache_kv if cache_kv is None else cache_kv
        if use_cache:
            cache = self.denoiser.cache(prefix)

            def net(x: Tensor, c: Tensor) -> Tensor:
                return self.denoiser.forward_cached(x, c, cache)

        else:

            def net(x: Tensor, c: Tensor) -> Tensor:
                return self.denoiser(x, c, prefix)

        b = prefix.shape[0]
        noise = torch.randn(
            (b, self.horizon, self.action_dim), device=prefix.device, dtype=prefix.dtype, generator=generator
        )
        return self.edm.sample(
            lambda x, s: self.edm.denoise(net, x, s),
            noise.shape,
            steps=self.num_steps if num_steps is None else num_steps,
            sampler=self.sampler if sampler is None else sampler,
            x_init=noise,
        )

    def predict_action_chunk(
        self, obs: Observation, goal: Sequence[str] | str, generator: torch.Generator | None = None
    ) -> Tensor:
        """Predict raw action chunks, batched over environments, under ``torch.inference_mode``.

        Args:
            obs: Observations (leading ``B * history``), on the policy's device.
            goal: ``B`` goal strings (or one, broadcast).
            generator: Generator of the initial noise; default: the one seeded by ``reset(seed)``, else the
                global RNG.

        Returns:
            Raw action chunks ``[B, H, A]``.
        """
        with torch.inference_mode():
            gen = generator if generator is not None else self._generator
            chunk = self.sample(obs, goal, generator=gen)
            return self.to_world(self.action_norm.unnormalize(chunk.float()), obs)

    def reset(self, seed: int | None = None) -> None:
        """Forget queued actions and observation history (call at every episode start).

        Args:
            seed: Seed a private generator for the sampling noise (reproducible rollouts); ``None`` keeps
                the current generator (or the global RNG).
        """
        self._queue = None
        self._queue_pos = 0
        self._history.reset()
        if self._ensembler is not None:
            self._ensembler.reset()
        if seed is not None:
            self._generator = torch.Generator(device=self.action_norm.low.device).manual_seed(seed)

    def select_action(self, obs: Observation, goal: Sequence[str] | str) -> Tensor:
        """One action per environment from an action queue (receding horizon).

        When the queue is empty a chunk is predicted and its first ``action_steps`` actions are queued.
        With ``temporal_ensemble`` set, a chunk is predicted at every call and the action is the weighted
        mean of the predictions every chunk still covering this step makes for it.
        With ``history > 1`` the policy keeps the last ``history`` frames itself: pass only the current one.

        Args:
            obs: The current observation of ``B`` environments (leading dimension ``B``).
            goal: ``B`` goal strings (or one).

        Returns:
            Raw actions ``[B, A]``.
        """
        frames = self._history.push(obs)
        b = obs.batch_size
        if self._queue is not None and self._queue.shape[0] != b:
            raise ValueError(f"Policy.select_action: batch changed from {self._queue.shape[0]} to {b}; call reset()")
        if self._ensembler is not None:
            return self._ensembler.add(self.predict_action_chunk(frames, goal))
        if self._queue is None or self._queue_pos >= self._queue.shape[1]:
            self._queue = self.predict_action_chunk(frames, goal)[:, : self.action_steps]
            self._queue_pos = 0
        action = self._queue[:, self._queue_pos]
        self._queue_pos += 1
        return action
