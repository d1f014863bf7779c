"""What a policy keeps between the steps of an episode: the observation history and ensembled chunks."""

from __future__ import annotations

import torch
from torch import Tensor

from fourierpc.types import Observation

__all__ = ["ObservationHistory", "TemporalEnsembler"]


class ObservationHistory:
    """The last ``length`` observation frames of a batch of episodes, stacked as a policy reads them.

    Args:
        length: Frames per sample ``T`` (1: only the current one).
        memory_frame: Keep the episode's first frame as the oldest one (a memory of the scene before the
            robot occluded it), as the datamodule's ``memory_frame`` samples it. Needs ``length >= 2``.

    Raises:
        ValueError: If ``memory_frame`` is set with ``length < 2``.

    Example:
        >>> import torch
        >>> history = ObservationHistory(2)
        >>> obs = Observation(points=torch.zeros(3, 4, 3))
        >>> history.push(obs).batch_size  # the first frame fills the history
        6
    """

    def __init__(self, length: int = 1, memory_frame: bool = False) -> None:
        if length < 1:
            raise ValueError(f"ObservationHistory: length must be >= 1, got {length}")
        if memory_frame and length < 2:
            raise ValueError(f"memory_frame needs history >= 2 (the memory plus the current frame), got {length}")
        self.length = int(length)
        self.memory_frame = bool(memory_frame)
        self._frames: list[Observation] = []

    def reset(self) -> None:
        """Forget every frame (an episode starts)."""
        self._frames = []

    def push(self, obs: Observation) -> Observation:
        """Add the current frame and return the history, sample-major (index ``b * T + t``, oldest first).

        Args:
            obs: The current observation of ``B`` environments.

        Returns:
            The observation with leading ``B * length`` (``obs`` itself for ``length == 1``).
        """
        t = self.length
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


class TemporalEnsembler:
    """ACT's temporal ensembling (Zhao et al. 2023): one action from every chunk that covers this step.

    A chunk is predicted at every step; the action executed is the mean of the predictions every chunk
    still covering the step makes for it, weighted ``exp(-m * i)`` for the ``i``-th oldest (``m > 0``
    favours older predictions, ``m < 0`` newer ones, 0 weighs them equally).

    Args:
        m: The weight exponent.
        horizon: Chunk length ``H`` (how many chunks can cover one step).

    Example:
        >>> import torch
        >>> ens = TemporalEnsembler(0.0, horizon=2)
        >>> ens.add(torch.tensor([[[0.0], [1.0]]])).tolist()
        [[0.0]]
        >>> ens.add(torch.tensor([[[3.0], [5.0]]])).tolist()  # mean of 1 (old chunk) and 3 (new)
        [[2.0]]
    """

    def __init__(self, m: float, horizon: int) -> None:
        self.m = float(m)
        self.horizon = int(horizon)
        self._chunks: list[Tensor] = []  # newest first

    def reset(self) -> None:
        """Forget every chunk (an episode starts)."""
        self._chunks = []

    def add(self, chunk: Tensor) -> Tensor:
        """Add the chunk predicted at this step and return the ensembled action.

        Args:
            chunk: ``[B, H, A]`` raw actions.

        Returns:
            ``[B, A]``.

        Raises:
            ValueError: If the batch size changed since the last ``reset``.
        """
        if self._chunks and self._chunks[0].shape[0] != chunk.shape[0]:
            raise ValueError(
                f"Policy.select_action: batch changed from {self._chunks[0].shape[0]} to {chunk.shape[0]}; call reset()"
            )
        self._chunks = [chunk, *self._chunks[: self.horizon - 1]]
        # chunk j (made j steps ago) predicts this step at its index j; the oldest has rank 0
        preds = torch.stack([c[:, j] for j, c in enumerate(self._chunks)], dim=1)  # [B, K, A]
        rank = torch.arange(len(self._chunks) - 1, -1, -1, dtype=preds.dtype, device=preds.device)
        w = torch.exp(-self.m * rank)
        return (preds * (w / w.sum())[None, :, None]).sum(dim=1)
