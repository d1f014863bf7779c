"""The decoder-only transformer that denoises action chunks.

Token layout (left to right): goal token(s), observation tokens, proprioception token(s) -- together the
*prefix*, which does not depend on the noisy actions -- then the noise-level token and ``H`` noisy action
tokens (the *suffix*). With ``attention="causal"`` (a decoder-only transformer, the default) or
``"prefix"`` (prefix bidirectional, suffix sees everything) no prefix token attends to the suffix, so the
prefix's keys and values at every layer are the same at every denoising step and are computed once per
policy call ([`TransformerDenoiser.cache`][fourierpc.diffusion.TransformerDenoiser.cache]).
``attention="full"`` lets every token see every other one; then the whole sequence is recomputed per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["ATTENTION_MODES", "NoiseLevelEmbedding", "PrefixCache", "SinusoidalEmbedding", "TransformerDenoiser"]

ATTENTION_MODES = ("causal", "prefix", "full")
"""Attention layouts of [`TransformerDenoiser`][fourierpc.diffusion.TransformerDenoiser]."""


class SinusoidalEmbedding(nn.Module):
    """Sinusoidal embedding of a scalar (as for DDPM time steps), with log-spaced frequencies.

    Args:
        dim: Output dimension (even).
        max_freq: Highest angular frequency; frequencies run log-spaced from 1 to ``max_freq``. EDM's
            ``c_noise = ln(sigma) / 4`` spans about ``[-1.7, 1.1]``, so frequencies from 1 to 1000 cover it
            from coarse to fine.
    """

    def __init__(self, dim: int, max_freq: float = 1000.0) -> None:
        super().__init__()
        if dim < 2 or dim % 2:
            raise ValueError(f"SinusoidalEmbedding: dim must be even and >= 2, got {dim}")
        half = dim // 2
        freqs = torch.exp(torch.linspace(0.0, math.log(max_freq), half))
        self.register_buffer("freqs", freqs, persistent=False)
        self.dim = dim

    def forward(self, x: Tensor) -> Tensor:
        """Embed ``x [B]`` into ``[B, dim]``."""
        arg = x.float()[:, None] * self.freqs[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class NoiseLevelEmbedding(nn.Module):
    """The noise-level token: sinusoidal embedding of ``c_noise`` followed by a two-layer MLP.

    Args:
        dim: Token dimension.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.sinusoid = SinusoidalEmbedding(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.Mish(), nn.Linear(4 * dim, dim))

    def forward(self, c_noise: Tensor) -> Tensor:
        """Map ``c_noise [B]`` to tokens ``[B, dim]``."""
        return self.mlp(self.sinusoid(c_noise))


class _SelfAttention(nn.Module):
    def __init__(self, dim: int, heads: int, attn_dropout: float, resid_dropout: float) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.attn_dropout = attn_dropout
        self.resid_dropout = nn.Dropout(resid_dropout)

    def forward(
        self, x: Tensor, mask: Tensor | None, past: tuple[Tensor, Tensor] | None = None, n_out: int | None = None
    ) -> tuple[Tensor, tuple[Tensor, Tensor]]:
        b, n, d = x.shape
        if n_out is None:
            q, k, v = self.qkv(x).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        else:  # queries of the last n_out tokens only; keys and values of all (the same outputs for those tokens)
            w, bias = self.qkv.weight, self.qkv.bias
            k, v = F.linear(x, w[d:], bias[d:]).view(b, n, 2, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
            q = F.linear(x[:, -n_out:], w[:d], bias[:d]).view(b, n_out, self.heads, d // self.heads).transpose(1, 2)
            n = n_out
            mask = None if mask is None else mask[-n_out:]
        own = (k, v)
        if past is not None:
            k = torch.cat([past[0], k], dim=2)
            v = torch.cat([past[1], v], dim=2)
        p = self.attn_dropout if self.training else 0.0
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=p)
        out = out.transpose(1, 2).reshape(b, n, d)
        return self.resid_dropout(self.proj(out)), own


class _Block(nn.Module):
    def __init__(self, dim: int, heads: int, attn_dropout: float, resid_dropout: float, mlp_dropout: float) -> None:
        super().__init__()
        self.ln1 = nn.LayerNorm(dim)
        self.attn = _SelfAttention(dim, heads, attn_dropout, resid_dropout)
        self.ln2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(
            nn.Linear(dim, 4 * dim),
            nn.GELU(),
            nn.Dropout(mlp_dropout),
            nn.Linear(4 * dim, dim),
            nn.Dropout(resid_dropout),
        )

    def forward(
        self, x: Tensor, mask: Tensor | None, past: tuple[Tensor, Tensor] | None = None, n_out: int | None = None
    ) -> tuple[Tensor, tuple[Tensor, Tensor]]:
        a, kv = self.attn(self.ln1(x), mask, past, n_out)
        x = (x if n_out is None else x[:, -n_out:]) + a
        x = x + self.mlp(self.ln2(x))
        return x, kv


@dataclass
class PrefixCache:
    """What one policy call reuses across its denoising steps.

    Attributes:
        prefix: The prefix tokens ``[B, Np, E]`` (position embeddings added).
        keys_values: Per-layer ``(key, value)`` of the prefix tokens, each ``[B, heads, Np, E / heads]``;
            ``None`` for ``attention="full"`` (the prefix is then re-run each step).
    """

    prefix: Tensor
    keys_values: list[tuple[Tensor, Tensor]] | None


class TransformerDenoiser(nn.Module):
    """Decoder-only transformer ``F(c_in x, c_noise | goal, observation, proprio)`` over action chunks.

    Defaults are the paper's (4 blocks, 4 heads, embedding 256, attention dropout 0.3, residual and MLP
    dropout 0.1). A learned position embedding is added to every token except the observation tokens when
    their number is variable (``num_obs_tokens=None``).

    Args:
        action_dim: Action dimension ``A``.
        horizon: Action chunk length ``H``.
        embed_dim: Token width ``E``.
        num_blocks: Number of transformer blocks.
        num_heads: Attention heads.
        attn_dropout: Dropout on attention probabilities.
        resid_dropout: Dropout on each residual branch's output.
        mlp_dropout: Dropout inside the MLPs.
        attention: ``"causal"``, ``"prefix"`` or ``"full"`` (see the module docstring).
        num_goal_tokens: Goal tokens at the start (1, or 2 with a target token).
        num_obs_tokens: Observation tokens, or ``None`` when the count varies.
        num_proprio_tokens: Proprioception tokens after the observation tokens (0 for none).
    """

    def __init__(
        self,
        action_dim: int,
        horizon: int,
        embed_dim: int = 256,
        num_blocks: int = 4,
        num_heads: int = 4,
        attn_dropout: float = 0.3,
        resid_dropout: float = 0.1,
        mlp_dropout: float = 0.1,
        attention: str = "causal",
        num_goal_tokens: int = 1,
        num_obs_tokens: int | None = None,
        num_proprio_tokens: int = 0,
    ) -> None:
        super().__init__()
        if attention not in ATTENTION_MODES:
            raise ValueError(f"TransformerDenoiser: unknown attention {attention!r}; choose from {ATTENTION_MODES}")
        if embed_dim % num_heads:
            raise ValueError(f"TransformerDenoiser: embed_dim={embed_dim} is not divisible by num_heads={num_heads}")
        if action_dim < 1 or horizon < 1:
            raise ValueError(f"TransformerDenoiser: need action_dim >= 1 and horizon >= 1, got {action_dim}, {horizon}")
        self.action_dim = action_dim
        self.horizon = horizon
        self.embed_dim = embed_dim
        self.attention = attention
        self.num_goal_tokens = num_goal_tokens
        self.num_obs_tokens = num_obs_tokens
        self.num_proprio_tokens = num_proprio_tokens

        def pos(n: int) -> nn.Parameter:
            return nn.Parameter(torch.randn(n, embed_dim) * 0.02)

        self.goal_pos = pos(num_goal_tokens)
        self.obs_pos = pos(num_obs_tokens) if num_obs_tokens is not None else None
        self.proprio_pos = pos(num_proprio_tokens) if num_proprio_tokens > 0 else None
        self.noise_pos = pos(1)
        self.action_pos = pos(horizon)
        self.action_in = nn.Linear(action_dim, embed_dim)
        self.noise_embed = NoiseLevelEmbedding(embed_dim)
        self.blocks = nn.ModuleList(
            [_Block(embed_dim, num_heads, attn_dropout, resid_dropout, mlp_dropout) for _ in range(num_blocks)]
        )
        self.ln_f = nn.LayerNorm(embed_dim)
        self.action_out = nn.Linear(embed_dim, action_dim)

    def prefix(self, goal_tokens: Tensor, obs_tokens: Tensor, proprio_tokens: Tensor | None = None) -> Tensor:
        """Assemble the prefix tokens and add their position embeddings.

        Args:
            goal_tokens: ``[B, num_goal_tokens, E]``.
            obs_tokens: ``[B, n, E]`` (``n == num_obs_tokens`` when that is fixed).
            proprio_tokens: ``[B, num_proprio_tokens, E]`` or ``None``.

        Returns:
            ``[B, Np, E]``.

        Raises:
            ValueError: If a token group has the wrong shape.
        """
        e = self.embed_dim
        if goal_tokens.ndim != 3 or goal_tokens.shape[1:] != (self.num_goal_tokens, e):
            raise ValueError(
                f"TransformerDenoiser: goal tokens must be [B, {self.num_goal_tokens}, {e}], got {tuple(goal_tokens.shape)}"
            )
        if obs_tokens.ndim != 3 or obs_tokens.shape[-1] != e or obs_tokens.shape[0] != goal_tokens.shape[0]:
            raise ValueError(
                f"TransformerDenoiser: observation tokens must be [B, n, {e}], got {tuple(obs_tokens.shape)}"
            )
        parts = [goal_tokens + self.goal_pos]
        if self.obs_pos is not None:
            if obs_tokens.shape[1] != self.obs_pos.shape[0]:
                raise ValueError(
                    f"TransformerDenoiser: expected {self.obs_pos.shape[0]} observation tokens (fixed count), "
                    f"got {obs_tokens.shape[1]}"
                )
            parts.append(obs_tokens + self.obs_pos)
        else:
            parts.append(obs_tokens)
        if self.proprio_pos is not None:
            if proprio_tokens is None or proprio_tokens.shape[1:] != (self.num_proprio_tokens, e):
                got = None if proprio_tokens is None else tuple(proprio_tokens.shape)
                raise ValueError(
                    f"TransformerDenoiser: proprio tokens must be [B, {self.num_proprio_tokens}, {e}], got {got}"
                )
            parts.append(proprio_tokens + self.proprio_pos)
        return torch.cat(parts, dim=1)

    def _suffix(self, x_in: Tensor, c_noise: Tensor) -> Tensor:
        if x_in.ndim != 3 or x_in.shape[1:] != (self.horizon, self.action_dim):
            raise ValueError(
                f"TransformerDenoiser: noisy actions must be [B, {self.horizon}, {self.action_dim}], got {tuple(x_in.shape)}"
            )
        noise_tok = (self.noise_embed(c_noise) + self.noise_pos)[:, None, :]
        act = self.action_in(x_in) + self.action_pos
        return torch.cat([noise_tok.to(act.dtype), act], dim=1)

    def _mask(self, n_prefix: int, n_total: int, device: torch.device) -> Tensor | None:
        """Boolean attention mask ``[n_total - q0, n_total]`` (True = may attend) or None for full."""
        if self.attention == "full":
            return None
        idx = torch.arange(n_total, device=device)
        if self.attention == "causal":
            return idx[:, None] >= idx[None, :]
        is_prefix = idx < n_prefix
        return ~(is_prefix[:, None] & ~is_prefix[None, :])

    def forward(self, x_in: Tensor, c_noise: Tensor, prefix: Tensor) -> Tensor:
        """Denoise in one pass over the whole sequence (training).

        The last block computes the action tokens alone, the only ones read after it (see
        [`reference_forward`][fourierpc.diffusion.TransformerDenoiser.reference_forward]).

        Args:
            x_in: Scaled noisy actions ``c_in * x`` ``[B, H, A]``.
            c_noise: Noise conditioning ``[B]``.
            prefix: Prefix tokens from [`prefix`][fourierpc.diffusion.TransformerDenoiser.prefix].

        Returns:
            The raw network output ``F`` ``[B, H, A]``.
        """
        return self._denoise(x_in, c_noise, prefix, trim_last=True)

    def _denoise(self, x_in: Tensor, c_noise: Tensor, prefix: Tensor, trim_last: bool) -> Tensor:
        h = torch.cat([prefix, self._suffix(x_in, c_noise)], dim=1)
        mask = self._mask(prefix.shape[1], h.shape[1], h.device)
        last = len(self.blocks) - 1
        for i, block in enumerate(self.blocks):
            # only the action tokens of the last block are read: its queries, projection and MLP skip the rest
            h, _ = block(h, mask, n_out=self.horizon if trim_last and i == last else None)
        return self.action_out(self.ln_f(h[:, -self.horizon :]))

    def reference_forward(self, x_in: Tensor, c_noise: Tensor, prefix: Tensor) -> Tensor:
        """``forward`` with every block over the whole sequence (the reference the shipped pass is tested on).

        [`forward`][fourierpc.diffusion.TransformerDenoiser.forward] runs its last block on the action tokens
        alone (the only ones read after it: their queries against every token's keys and values), which skips
        the last block's queries, output projection and MLP on the prefix and noise tokens. The outputs and
        gradients are the same up to float rounding (``tests/test_diffusion.py``); this is the plain version,
        kept for that test and ``benchmarks/step_speed.py --compare denoiser``.

        Args:
            x_in: Scaled noisy actions ``c_in * x`` ``[B, H, A]``.
            c_noise: Noise conditioning ``[B]``.
            prefix: Prefix tokens from [`prefix`][fourierpc.diffusion.TransformerDenoiser.prefix].

        Returns:
            The raw network output ``F`` ``[B, H, A]``.
        """
        return self._denoise(x_in, c_noise, prefix, trim_last=False)

    def cache(self, prefix: Tensor) -> PrefixCache:
        """Compute what every denoising step of one call reuses.

        Args:
            prefix: Prefix tokens ``[B, Np, E]``.

        Returns:
            The cache; with ``attention="full"`` it only holds the prefix tokens.
        """
        if self.attention == "full":
            return PrefixCache(prefix, None)
        mask = self._mask(prefix.shape[1], prefix.shape[1], prefix.device)
        h = prefix
        kvs = []
        for block in self.blocks:
            h, kv = block(h, mask)
            kvs.append(kv)
        return PrefixCache(prefix, kvs)

    def forward_cached(self, x_in: Tensor, c_noise: Tensor, cache: PrefixCache) -> Tensor:
        """Denoise reusing the prefix's keys and values (same result as ``forward``).

        Args:
            x_in: Scaled noisy actions ``[B, H, A]``.
            c_noise: Noise conditioning ``[B]``.
            cache: From [`cache`][fourierpc.diffusion.TransformerDenoiser.cache].

        Returns:
            ``F`` ``[B, H, A]``.
        """
        if cache.keys_values is None:
            return self.forward(x_in, c_noise, cache.prefix)
        h = self._suffix(x_in, c_noise)
        n_prefix = cache.prefix.shape[1]
        n_total = n_prefix + h.shape[1]
        mask = self._mask(n_prefix, n_total, h.device)
        mask = None if mask is None else mask[n_prefix:]
        if mask is not None and bool(mask.all()):
            mask = None
        for block, past in zip(self.blocks, cache.keys_values):
            h, _ = block(h, mask, past)
        return self.action_out(self.ln_f(h[:, -self.horizon :]))
