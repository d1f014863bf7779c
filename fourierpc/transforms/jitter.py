"""Point jitter augmentations: VariableJitter, UniformJitter and GaussianJitter."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import overload

import torch
from torch import Tensor, nn

from fourierpc.types import Observation

__all__ = ["GaussianJitter", "PointJitter", "UniformJitter", "VariableJitter"]


class PointJitter(nn.Module, ABC):
    """Base class: add per-point noise to the valid points of an ``Observation`` or a point tensor.

    Subclasses implement :meth:`noise`. The transform acts only in training mode unless ``train_only``
    is ``False``; padded points (past ``lengths``) are never moved. Randomness comes from, in order: the
    ``generator`` passed to :meth:`forward`, a module-owned generator seeded with ``seed`` (one per
    device), or torch's global generator.

    Args:
        train_only: Act only while ``self.training`` (identity in eval mode).
        seed: Seed of the module's own generator, or ``None`` for torch's global generator.
    """

    def __init__(self, train_only: bool = True, seed: int | None = None) -> None:
        super().__init__()
        self.train_only = train_only
        self.seed = seed
        self._generators: dict[str, torch.Generator] = {}

    def _generator(self, device: torch.device) -> torch.Generator | None:
        if self.seed is None:
            return None
        key = str(device)
        if key not in self._generators:
            self._generators[key] = torch.Generator(device=device).manual_seed(self.seed)
        return self._generators[key]

    @abstractmethod
    def noise(self, points: Tensor, generator: torch.Generator | None) -> Tensor:
        """Noise with the shape of ``points`` (``[B, N, 3]`` or ``[N, 3]``).

        Args:
            points: The points to jitter.
            generator: Random generator on ``points.device`` (or ``None``).

        Returns:
            The noise.
        """

    @overload
    def forward(
        self, x: Observation, lengths: Tensor | None = None, generator: torch.Generator | None = None
    ) -> Observation: ...

    @overload
    def forward(self, x: Tensor, lengths: Tensor | None = None, generator: torch.Generator | None = None) -> Tensor: ...

    def forward(
        self, x: Observation | Tensor, lengths: Tensor | None = None, generator: torch.Generator | None = None
    ) -> Observation | Tensor:
        """Jitter an observation's points (returning a new ``Observation``) or a tensor ``[B, N, 3]`` / ``[N, 3]``.

        Args:
            x: The observation or the points.
            lengths: Valid counts ``[B]`` for a padded tensor (an ``Observation`` carries its own).
            generator: Random generator on the points' device (overrides ``seed``).

        Returns:
            The jittered observation or tensor (the input is not modified).

        Raises:
            TypeError: If ``x`` is neither an ``Observation`` nor a tensor.
            ValueError: If the tensor shape is wrong.
        """
        if isinstance(x, Observation):
            return x.replace(points=self._jitter(x.points, x.lengths, generator))
        if not isinstance(x, Tensor):
            raise TypeError(f"{type(self).__name__}: expected an Observation or a Tensor, got {type(x).__name__}")
        if x.ndim not in (2, 3) or x.shape[-1] != 3:
            raise ValueError(f"{type(self).__name__}: points must have shape [B, N, 3] or [N, 3], got {tuple(x.shape)}")
        if lengths is not None and (x.ndim != 3 or lengths.shape != (x.shape[0],)):
            raise ValueError(
                f"{type(self).__name__}: lengths must have shape [B] for points [B, N, 3], got "
                f"{tuple(lengths.shape)} for {tuple(x.shape)}"
            )
        return self._jitter(x, lengths, generator)

    def _jitter(self, points: Tensor, lengths: Tensor | None, generator: torch.Generator | None) -> Tensor:
        if self.train_only and not self.training:
            return points
        gen = generator if generator is not None else self._generator(points.device)
        eps = self.noise(points, gen).to(points.dtype)
        if lengths is not None:
            live = torch.arange(points.shape[1], device=points.device)[None] < lengths.to(points.device)[:, None]
            eps = eps * live[..., None]
        return points + eps


class VariableJitter(PointJitter):
    """VariableJitter: per cloud a noise scale ``sigma ~ U(0, sigma_max)``, then per-point noise of that scale.

    The paper's augmentation (``sigma_max`` 5 mm on ManiSkill, 2 mm on RoboCasa, 1 mm on the real robot),
    after the source it cites (Gyenes et al. 2025): each cloud draws its own half-width ``sigma`` and every
    coordinate of every point moves by ``U(-sigma, sigma)`` (``distribution="uniform"``, the default).
    ``distribution="gaussian"`` moves it by ``N(0, sigma^2)`` instead (fourierpc before v0.4; the precision
    task's configs keep it, since their learning curves were measured with it).

    Args:
        sigma_max: Largest noise scale in metres.
        train_only: Act only in training mode.
        seed: Seed of the module's own generator, or ``None``.
        distribution: ``"uniform"`` (the paper's) or ``"gaussian"``.

    Raises:
        ValueError: If ``sigma_max`` is negative or ``distribution`` is unknown.

    Example:
        >>> import torch
        >>> jitter = VariableJitter(0.005, seed=0)
        >>> bool(jitter(torch.zeros(2, 4, 3)).abs().max() <= 0.005)
        True
    """

    def __init__(
        self, sigma_max: float = 0.005, train_only: bool = True, seed: int | None = None, distribution: str = "uniform"
    ) -> None:
        super().__init__(train_only, seed)
        if not sigma_max >= 0:
            raise ValueError(f"VariableJitter: sigma_max must be >= 0, got {sigma_max}")
        if distribution not in ("uniform", "gaussian"):
            raise ValueError(f"VariableJitter: distribution must be 'uniform' or 'gaussian', got {distribution!r}")
        self.sigma_max = float(sigma_max)
        self.distribution = distribution

    def noise(self, points: Tensor, generator: torch.Generator | None) -> Tensor:
        """Per-cloud scale times unit noise (uniform in ``[-1, 1)`` or standard normal).

        Args:
            points: ``[B, N, 3]`` (one scale per cloud) or ``[N, 3]`` (one scale).
            generator: Random generator or ``None``.

        Returns:
            The noise.
        """
        lead = points.shape[:-2]
        sigma = torch.rand(lead + (1, 1), generator=generator, device=points.device) * self.sigma_max
        if self.distribution == "uniform":
            unit = torch.rand(points.shape, generator=generator, device=points.device) * 2.0 - 1.0
        else:
            unit = torch.randn(points.shape, generator=generator, device=points.device)
        return sigma * unit


class UniformJitter(PointJitter):
    """Random jitter: per-point noise ``U(-sigma, sigma)`` per coordinate.

    Args:
        sigma: Half-width of the noise in metres.
        train_only: Act only in training mode.
        seed: Seed of the module's own generator, or ``None``.
    """

    def __init__(self, sigma: float = 0.005, train_only: bool = True, seed: int | None = None) -> None:
        super().__init__(train_only, seed)
        if not sigma >= 0:
            raise ValueError(f"UniformJitter: sigma must be >= 0, got {sigma}")
        self.sigma = float(sigma)

    def noise(self, points: Tensor, generator: torch.Generator | None) -> Tensor:
        """Uniform noise in ``[-sigma, sigma)``.

        Args:
            points: The points.
            generator: Random generator or ``None``.

        Returns:
            The noise.
        """
        u = torch.rand(points.shape, generator=generator, device=points.device)
        return (2 * u - 1) * self.sigma


class GaussianJitter(PointJitter):
    """Fixed-scale Gaussian jitter ``N(0, sigma^2)`` per coordinate.

    With ``train_only=False`` it also acts at rollout time (the paper's 5 cm ablation that removes fine
    geometry from training and rollout observations alike).

    Args:
        sigma: Noise standard deviation in metres.
        train_only: Act only in training mode (``False``: also in eval mode / at rollout).
        seed: Seed of the module's own generator, or ``None``.
    """

    def __init__(self, sigma: float = 0.05, train_only: bool = True, seed: int | None = None) -> None:
        super().__init__(train_only, seed)
        if not sigma >= 0:
            raise ValueError(f"GaussianJitter: sigma must be >= 0, got {sigma}")
        self.sigma = float(sigma)

    def noise(self, points: Tensor, generator: torch.Generator | None) -> Tensor:
        """Gaussian noise of standard deviation ``sigma``.

        Args:
            points: The points.
            generator: Random generator or ``None``.

        Returns:
            The noise.
        """
        return self.sigma * torch.randn(points.shape, generator=generator, device=points.device)
