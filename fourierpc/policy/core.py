"""The deployable policy: a plain ``nn.Module`` (no Lightning) from observations and goal text to actions."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from fourierpc.diffusion import EDM, SAMPLERS, TransformerDenoiser
from fourierpc.features.fourier import FourierFeatures
from fourierpc.policy.args import POLICY_ARGS
from fourierpc.policy.normalize import MinMaxNormalizer, StandardNormalizer
from fourierpc.policy.parts import ConcatEncoders, default_goal_encoder  # noqa: F401  (their old import path)
from fourierpc.types import Observation

__all__ = ["POLICY_ARGS", "Policy"]


def _rotate_xy(xy: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
    """Rotate the first two coordinates of ``xy`` by the angle of ``(cos, sin)`` (broadcast over the rest)."""
    x, y = xy[..., 0], xy[..., 1]
    turned = torch.stack([cos * x - sin * y, sin * x + cos * y], dim=-1)
    return torch.cat([turned, xy[..., 2:]], dim=-1) if xy.shape[-1] > 2 else turned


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
        embed_dim: Transformer width.
        num_blocks: Transformer blocks.
        num_heads: Attention heads.
        attn_dropout: Attention dropout.
        resid_dropout: Residual dropout.
        mlp_dropout: MLP dropout.
        attention: Denoiser attention layout (``"causal"``, ``"prefix"`` or ``"full"``).
        sigma_data: EDM ``sigma_data``.
        sigma_min: EDM ``sigma_min``.
        sigma_max: EDM ``sigma_max``.
        noise_distribution: Training noise-level distribution (see [`EDM`][fourierpc.diffusion.EDM]).
        p_mean: Mean of ``ln sigma`` for ``noise_distribution="lognormal"`` (EDM's -1.2).
        p_std: Standard deviation of ``ln sigma`` for ``"lognormal"`` (EDM's 1.2).
        num_steps: Denoising steps per policy call.
        sampler: ``"ddim"``, ``"euler"`` or ``"heun"``.
        action_steps: Actions of each chunk that ``select_action`` executes before re-planning
            (``None``: the whole chunk).
        temporal_ensemble: ``None``: off. A number ``m``: ``select_action`` predicts a chunk at every step
            and executes the weighted mean of every chunk's prediction for the current step, with weight
            ``exp(-m * i)`` for the ``i``-th oldest (ACT's temporal ensembling, Zhao et al. 2023; ``m > 0``
            favours older predictions, ``m < 0`` newer ones, 0 weighs them equally). Overrides ``action_steps``.
        cache_kv: Reuse the observation tokens' keys and values across denoising steps (not possible with
            ``attention="full"``, where it is ignored).
        proprio_fourier: Also map the raw proprioception with the paper's Fourier features (L=16, 4 m .. 2 cm)
            before the proprio token's linear layer (beside the standardised values). Positions in metres
            then share the point cloud's representation, so the policy can compare the end-effector with
            the scene at millimetre scale (see the docs page "Policies that learn").
        ego_frame: Indices of the three proprioception entries that hold the end effector's ``x, y, z``
            (e.g. ``[0, 1, 2]``). When set, the point cloud is expressed relative to the end effector (a
            translation, axes kept) before the encoder sees it, so the scene's offset from the end effector,
            which the action must undo, is read off the points directly. ``None``: the world frame.
        ego_target_dims: With ``ego_frame``, how many leading ``obs.target`` coordinates are positions
            (``x``, ``y`` and maybe ``z``) to express relative to the end effector too (0: none).
        ego_yaw: Indices of the proprioception entries that hold ``cos`` and ``sin`` of the end effector's yaw
            (e.g. ``[3, 4]``). With ``ego_frame``, the frame also turns with the end effector about the
            vertical axis: the cloud (and target positions) are rotated by minus the yaw, and the first two
            action dimensions (a planar translation, world frame in the data and the env) are predicted in
            that frame and turned back before they leave the policy. A scene's yaw relative to the end
            effector is then read off the points directly. ``None``: the axes stay the world's.
        ego_target_yaw_dim: With ``ego_yaw``, the ``obs.target`` coordinate that holds a yaw angle (radians)
            to express relative to the end effector's (``None``: none).
        memory_frame: The first of the ``history`` frames is the episode's first observation (a memory of
            the scene before the end effector moved over it and occluded it; the datamodule's
            ``memory_frame`` samples it so, and ``select_action`` keeps it). Needs ``history >= 2``. With
            ``ego_frame``, every frame is expressed in the end effector's frame at the *current* (last)
            frame, so the remembered scene lines up with the current one.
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
        embed_dim: int = 256,
        num_blocks: int = 4,
        num_heads: int = 4,
        attn_dropout: float = 0.3,
        resid_dropout: float = 0.1,
        mlp_dropout: float = 0.1,
        attention: str = "causal",
        sigma_data: float = 0.5,
        sigma_min: float = 0.001,
        sigma_max: float = 80.0,
        noise_distribution: str = "exponential",
        p_mean: float = -1.2,
        p_std: float = 1.2,
        num_steps: int = 10,
        sampler: str = "ddim",
        action_steps: int | None = None,
        temporal_ensemble: float | None = None,
        cache_kv: bool = True,
        proprio_fourier: bool = False,
        ego_frame: Sequence[int] | None = None,
        ego_target_dims: int = 0,
        ego_yaw: Sequence[int] | None = None,
        ego_target_yaw_dim: int | None = None,
        memory_frame: bool = False,
    ) -> None:
        super().__init__()
        if action_dim < 1:
            raise ValueError(
                f"Policy: action_dim must be >= 1, got {action_dim} (the CLI links it from data.action_dim)"
            )
        if history < 1 or horizon < 1:
            raise ValueError(f"Policy: need horizon >= 1 and history >= 1, got {horizon}, {history}")
        if memory_frame and history < 2:
            raise ValueError(
                f"Policy: memory_frame needs history >= 2 (the memory plus the current frame), got {history}"
            )
        for name in ("token_dim", "num_tokens"):
            if not hasattr(encoder, name):
                raise TypeError(f"Policy: encoder {type(encoder).__name__} lacks the attribute {name!r}")
        if not hasattr(goal_encoder, "goal_dim"):
            raise TypeError(f"Policy: goal encoder {type(goal_encoder).__name__} lacks the attribute 'goal_dim'")
        if sampler not in SAMPLERS:
            raise ValueError(f"Policy: unknown sampler {sampler!r}; choose from {SAMPLERS}")
        if action_steps is not None and not 1 <= action_steps <= horizon:
            raise ValueError(f"Policy: action_steps must be in [1, horizon={horizon}], got {action_steps}")
        if ego_frame is not None:
            ego_frame = [int(i) for i in ego_frame]
            if len(ego_frame) != 3 or not all(0 <= i < proprio_dim for i in ego_frame):
                raise ValueError(
                    f"Policy: ego_frame must name 3 proprio entries (x, y, z) below proprio_dim={proprio_dim}, "
                    f"got {ego_frame}"
                )
        if not 0 <= ego_target_dims <= min(3, target_dim) or (ego_target_dims and ego_frame is None):
            raise ValueError(
                f"Policy: ego_target_dims must be in [0, min(3, target_dim={target_dim})] and needs ego_frame, "
                f"got {ego_target_dims}"
            )
        if ego_yaw is not None:
            ego_yaw = [int(i) for i in ego_yaw]
            if ego_frame is None or len(ego_yaw) != 2 or not all(0 <= i < proprio_dim for i in ego_yaw):
                raise ValueError(
                    f"Policy: ego_yaw must name 2 proprio entries (cos, sin of the yaw) below "
                    f"proprio_dim={proprio_dim} and needs ego_frame, got {ego_yaw}"
                )
            if action_dim < 2:
                raise ValueError("Policy: ego_yaw turns the first two action dimensions; action_dim must be >= 2")
        if ego_target_yaw_dim is not None and (ego_yaw is None or not 0 <= ego_target_yaw_dim < target_dim):
            raise ValueError(
                f"Policy: ego_target_yaw_dim must be a target coordinate below target_dim={target_dim} and needs "
                f"ego_yaw, got {ego_target_yaw_dim}"
            )
        self.ego_frame = ego_frame
        self.ego_target_dims = int(ego_target_dims)
        self.ego_yaw = ego_yaw
        self.ego_target_yaw_dim = ego_target_yaw_dim
        self.encoder = encoder
        self.goal_encoder = goal_encoder
        self.action_dim = action_dim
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
        self.edm = EDM(sigma_data, sigma_min, sigma_max, noise_distribution, p_mean=p_mean, p_std=p_std)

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
        self._chunks: list[Tensor] = []  # temporal ensembling: past chunks, newest first
        self._frames: list[Observation] = []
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
        if self.ego_frame is not None:
            obs = self.to_ego_frame(obs)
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

    def to_ego_frame(self, obs: Observation) -> Observation:
        """Express the cloud (and the first ``ego_target_dims`` target coordinates) relative to the end effector.

        Args:
            obs: Observation with ``proprio`` (leading ``B * history``).

        Returns:
            The translated observation (padding points move too; they stay masked by ``lengths``).

        Raises:
            ValueError: If ``obs.proprio`` is missing or too short.
        """
        if self.ego_frame is None:
            return obs
        if obs.proprio is None or obs.proprio.shape[-1] != self.proprio_dim:
            got = None if obs.proprio is None else tuple(obs.proprio.shape)
            raise ValueError(f"Policy: ego_frame needs obs.proprio [B*T, {self.proprio_dim}], got {got}")
        pose = obs.proprio
        if self.memory_frame:  # every frame in the end effector's frame at the current (last) frame
            t = self.history
            pose = pose.reshape(-1, t, pose.shape[-1])[:, -1:].expand(-1, t, -1).reshape(-1, pose.shape[-1])
        origin = pose[:, self.ego_frame].to(obs.points.dtype)
        points = obs.points - origin[:, None, :]
        target = None if obs.target is None else obs.target.clone()
        k = self.ego_target_dims
        if k and target is not None:
            target[:, :k] = target[:, :k] - origin[:, :k].to(target.dtype)
        if self.ego_yaw is not None:
            cos, sin = self._yaw(pose)
            points = _rotate_xy(points, cos[:, None], -sin[:, None])
            if target is not None and k >= 2:
                target[:, :2] = _rotate_xy(target[:, :2], cos, -sin)
            if target is not None and self.ego_target_yaw_dim is not None:
                j = self.ego_target_yaw_dim
                target[:, j] = target[:, j] - torch.atan2(sin, cos).to(target.dtype)
        changes: dict[str, Tensor] = {"points": points}
        if target is not None:
            changes["target"] = target
        return obs.replace(**changes)

    def _yaw(self, proprio: Tensor) -> tuple[Tensor, Tensor]:
        """``cos`` and ``sin`` of the end effector's yaw (normalised to the unit circle), ``[B*T]`` each."""
        assert self.ego_yaw is not None
        c, s = proprio[:, self.ego_yaw[0]].float(), proprio[:, self.ego_yaw[1]].float()
        norm = torch.sqrt(c * c + s * s).clamp_min(1e-8)
        return c / norm, s / norm

    def actions_to_ego(self, actions: Tensor, obs: Observation, inverse: bool = False) -> Tensor:
        """Turn raw action chunks between the world frame and the ego frame of ``ego_yaw``.

        The frame is the end effector's at the chunk's current (last) observation frame; only the first two
        action dimensions (a planar translation) turn. Without ``ego_yaw`` the chunks are returned as they are.

        Args:
            actions: Raw chunks ``[B, H, A]``.
            obs: Their observations (leading ``B * history``, with ``proprio``).
            inverse: ``False``: world to ego (for the training labels); ``True``: ego to world (for the
                policy's output).

        Returns:
            The turned chunks ``[B, H, A]``.
        """
        if self.ego_yaw is None:
            return actions
        if obs.proprio is None:
            raise ValueError("Policy: ego_yaw needs obs.proprio")
        b = actions.shape[0]
        cos, sin = self._yaw(obs.proprio.reshape(b, self.history, -1)[:, -1])
        sin = sin if inverse else -sin
        out = actions.clone()
        out[..., :2] = _rotate_xy(actions[..., :2], cos[:, None].to(actions.dtype), sin[:, None].to(actions.dtype))
        return out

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
        x0 = self.action_norm.normalize(self.actions_to_ego(actions.float(), obs)).to(prefix.dtype)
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
            return self.actions_to_ego(self.action_norm.unnormalize(chunk.float()), obs, inverse=True)

    def reset(self, seed: int | None = None) -> None:
        """Forget queued actions and observation history (call at every episode start).

        Args:
            seed: Seed a private generator for the sampling noise (reproducible rollouts); ``None`` keeps
                the current generator (or the global RNG).
        """
        self._queue = None
        self._queue_pos = 0
        self._chunks = []
        self._frames = []
        if seed is not None:
            self._generator = torch.Generator(device=self.action_norm.low.device).manual_seed(seed)

    def _stack_history(self, obs: Observation) -> Observation:
        t = self.history
        if t == 1:
            return obs
        if not self._frames:
            self._frames = [obs] * t
        elif self.memory_frame:  # the episode's first frame stays first
            self._frames = [self._frames[0], *self._frames[2:], obs]
        else:
            self._frames = [*self._frames[1:], obs]
        b = obs.batch_size
        joined = Observation.collate(self._frames)  # frame-major: index f * B + b
        order = (torch.arange(t)[None, :] * b + torch.arange(b)[:, None]).flatten().to(obs.device)
        return joined[order]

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
        frames = self._stack_history(obs)
        b = obs.batch_size
        if self._queue is not None and self._queue.shape[0] != b:
            raise ValueError(f"Policy.select_action: batch changed from {self._queue.shape[0]} to {b}; call reset()")
        if self.temporal_ensemble is not None:
            if self._chunks and self._chunks[0].shape[0] != b:
                raise ValueError(
                    f"Policy.select_action: batch changed from {self._chunks[0].shape[0]} to {b}; call reset()"
                )
            self._chunks = [self.predict_action_chunk(frames, goal), *self._chunks[: self.horizon - 1]]
            # chunk j (made j steps ago) predicts this step at its index j; the oldest has rank 0
            preds = torch.stack([c[:, j] for j, c in enumerate(self._chunks)], dim=1)  # [B, K, A]
            rank = torch.arange(len(self._chunks) - 1, -1, -1, dtype=preds.dtype, device=preds.device)
            w = torch.exp(-self.temporal_ensemble * rank)
            return (preds * (w / w.sum())[None, :, None]).sum(dim=1)
        if self._queue is None or self._queue_pos >= self._queue.shape[1]:
            self._queue = self.predict_action_chunk(frames, goal)[:, : self.action_steps]
            self._queue_pos = 0
        action = self._queue[:, self._queue_pos]
        self._queue_pos += 1
        return action
