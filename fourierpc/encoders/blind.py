"""`NoObservation`: an encoder that reads nothing, for the privileged-state oracle.

The oracle of the precision task (``precision_oracle.yaml``) replaces the point cloud by the true state:
the goal slot's pose arrives as the target token (``obs.target``, mapped with Fourier features by the
policy) and the peg's pose as the proprioception token. The denoiser still expects observation tokens, so
this encoder emits learned constant tokens that carry no information about the scene. Whatever the oracle
cannot learn within a budget is a fault of the recipe or the control loop, not of perception.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from fourierpc.types import Observation

__all__ = ["NoObservation"]


class NoObservation(nn.Module):
    """Learned constant tokens, whatever the observation (the oracle's stand-in for a cloud encoder).

    Not registered in [`list_encoders`][fourierpc.encoders.list_encoders]: it is not a point-cloud encoder
    and fails the encoder contract on purpose (its output does not depend on the cloud).

    Args:
        token_dim: Token width ``D``.
        num_tokens: Number of tokens ``n``.

    Example:
        >>> import torch
        >>> from fourierpc import Observation
        >>> enc = NoObservation(token_dim=8)
        >>> enc(Observation(points=torch.zeros(2, 5, 3))).shape
        torch.Size([2, 1, 8])
    """

    input_keys: tuple[str, ...] = ()

    def __init__(self, token_dim: int = 128, num_tokens: int = 1) -> None:
        super().__init__()
        if token_dim < 1 or num_tokens < 1:
            raise ValueError(f"NoObservation: token_dim and num_tokens must be >= 1, got {token_dim}, {num_tokens}")
        self.token_dim = int(token_dim)
        self.num_tokens = int(num_tokens)
        self.tokens = nn.Parameter(torch.randn(num_tokens, token_dim) * 0.02)

    def forward(self, obs: Observation) -> Tensor:
        """``[B, num_tokens, token_dim]`` copies of the learned tokens (``B`` = ``obs.batch_size``)."""
        return self.tokens[None].expand(obs.batch_size, -1, -1)
