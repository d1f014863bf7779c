"""The policy's observation parts: several encoders as one token sequence, and the default goal encoder."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from fourierpc.types import Observation

__all__ = ["ConcatEncoders", "default_goal_encoder"]


def default_goal_encoder() -> nn.Module:
    """The offline default goal encoder, [`SentenceGoalEncoder`][fourierpc.goals.SentenceGoalEncoder]."""
    from fourierpc.goals import SentenceGoalEncoder

    return SentenceGoalEncoder()


class ConcatEncoders(nn.Module):
    """Several observation encoders whose tokens are concatenated (e.g. RGB + PointPatch).

    Tokens of encoders whose ``token_dim`` differs from ``token_dim`` are projected linearly.

    Args:
        encoders: The encoders (each with ``token_dim``, ``num_tokens`` and ``forward(obs)``).
        token_dim: Common token width (default: the largest encoder ``token_dim``).
    """

    def __init__(self, encoders: list[nn.Module], token_dim: int | None = None) -> None:
        super().__init__()
        if not encoders:
            raise ValueError("ConcatEncoders needs at least one encoder")
        self.encoders = nn.ModuleList(encoders)
        dims = [int(e.token_dim) for e in encoders]
        self.token_dim = token_dim if token_dim is not None else max(dims)
        self.proj = nn.ModuleList(
            [nn.Identity() if d == self.token_dim else nn.Linear(d, self.token_dim) for d in dims]
        )
        counts = [getattr(e, "num_tokens", None) for e in encoders]
        self.num_tokens = None if any(c is None for c in counts) else int(sum(counts))

    def forward(self, obs: Observation) -> Tensor:
        """Encode ``obs`` with every encoder and concatenate the tokens: ``[B, sum n_i, token_dim]``."""
        return torch.cat([p(e(obs)) for e, p in zip(self.encoders, self.proj)], dim=1)
