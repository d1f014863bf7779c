"""EDM preconditioning, training noise distributions and the probability-flow ODE samplers.

Follows Karras et al. (2022), "Elucidating the Design Space of Diffusion-Based Generative Models", in the
variance-exploding form used by score-based diffusion policies: ``x = x0 + sigma * n`` with
``n ~ N(0, I)``, and a network ``F`` wrapped as ``D(x; sigma) = c_skip x + c_out F(c_in x, c_noise)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor, nn

__all__ = [
    "EDM",
    "NOISE_DISTRIBUTIONS",
    "SAMPLERS",
    "exponential_schedule",
]

NOISE_DISTRIBUTIONS = ("exponential", "lognormal", "uniform")
"""Training noise-level distributions accepted by [`EDM`][fourierpc.diffusion.EDM]."""

SAMPLERS = ("ddim", "euler", "heun")
"""Probability-flow ODE solvers accepted by [`EDM.sample`][fourierpc.diffusion.EDM.sample]."""

DenoiseFn = Callable[[Tensor, Tensor], Tensor]
"""``denoise(x [B, ...], sigma [B]) -> D(x; sigma) [B, ...]``, the preconditioned denoiser."""


def exponential_schedule(
    steps: int,
    sigma_min: float,
    sigma_max: float,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """Exponential (log-linear) noise levels from ``sigma_max`` down to ``sigma_min``, then 0.

    Args:
        steps: Number of solver steps (denoiser evaluations for first-order solvers), at least 1.
        sigma_min: Smallest positive noise level.
        sigma_max: Largest noise level (where sampling starts).
        device: Device of the result.
        dtype: Dtype of the result.

    Returns:
        ``[steps + 1]`` noise levels, decreasing, the last one exactly 0.

    Raises:
        ValueError: If ``steps < 1`` or the bounds are not ``0 < sigma_min <= sigma_max``.
    """
    if steps < 1:
        raise ValueError(f"exponential_schedule: steps must be >= 1, got {steps}")
    if not 0 < sigma_min <= sigma_max:
        raise ValueError(f"exponential_schedule: need 0 < sigma_min <= sigma_max, got {sigma_min}, {sigma_max}")
    if steps == 1:
        sig = torch.tensor([sigma_max], dtype=torch.float64)
    else:
        sig = torch.linspace(math.log(sigma_max), math.log(sigma_min), steps, dtype=torch.float64).exp()
    return torch.cat([sig, sig.new_zeros(1)]).to(device=device, dtype=dtype)


class EDM(nn.Module):
    """EDM preconditioning, loss weighting, training noise levels and sampling.

    Args:
        sigma_data: Standard deviation of the (normalised) data, ``s_d``.
        sigma_min: Smallest noise level of training and sampling.
        sigma_max: Largest noise level of training and sampling.
        noise_distribution: How training noise levels are drawn. ``"exponential"`` (the paper's
            "exponential time steps"): ``ln sigma`` uniform on ``[ln sigma_min, ln sigma_max]``, the continuous
            form of uniformly chosen steps of the exponential schedule. ``"lognormal"``: EDM's
            ``ln sigma ~ N(p_mean, p_std^2)`` clipped to the bounds. ``"uniform"``: ``sigma`` uniform on
            the bounds.
        p_mean: Mean of ``ln sigma`` for ``"lognormal"``.
        p_std: Standard deviation of ``ln sigma`` for ``"lognormal"``.

    Example:
        >>> import torch
        >>> edm = EDM()
        >>> c_skip, c_out, c_in, c_noise = edm.precondition(torch.tensor([0.5]))
        >>> round(float(c_skip), 3), round(float(c_noise), 3)
        (0.5, -0.173)
    """

    def __init__(
        self,
        sigma_data: float = 0.5,
        sigma_min: float = 0.001,
        sigma_max: float = 80.0,
        noise_distribution: str = "exponential",
        p_mean: float = -1.2,
        p_std: float = 1.2,
    ) -> None:
        super().__init__()
        if sigma_data <= 0:
            raise ValueError(f"EDM: sigma_data must be > 0, got {sigma_data}")
        if not 0 < sigma_min <= sigma_max:
            raise ValueError(f"EDM: need 0 < sigma_min <= sigma_max, got {sigma_min}, {sigma_max}")
        if noise_distribution not in NOISE_DISTRIBUTIONS:
            raise ValueError(
                f"EDM: unknown noise_distribution {noise_distribution!r}; choose from {NOISE_DISTRIBUTIONS}"
            )
        self.sigma_data = float(sigma_data)
        self.sigma_min = float(sigma_min)
        self.sigma_max = float(sigma_max)
        self.noise_distribution = noise_distribution
        self.p_mean = float(p_mean)
        self.p_std = float(p_std)

    def extra_repr(self) -> str:
        """The settings, as ``repr`` shows them."""
        return (
            f"sigma_data={self.sigma_data}, sigma_min={self.sigma_min}, sigma_max={self.sigma_max}, "
            f"noise_distribution={self.noise_distribution!r}, p_mean={self.p_mean}, p_std={self.p_std}"
        )

    def __repr__(self) -> str:
        return (
            f"EDM(sigma_data={self.sigma_data}, sigma_min={self.sigma_min}, sigma_max={self.sigma_max}, "
            f"noise_distribution={self.noise_distribution!r})"
        )

    def precondition(self, sigma: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """EDM's preconditioning coefficients.

        Args:
            sigma: Noise levels (any shape, positive).

        Returns:
            ``(c_skip, c_out, c_in, c_noise)``, each shaped like ``sigma``:
            ``c_skip = s_d^2 / (s^2 + s_d^2)``, ``c_out = s s_d / sqrt(s^2 + s_d^2)``,
            ``c_in = 1 / sqrt(s^2 + s_d^2)``, ``c_noise = ln(s) / 4``.
        """
        sd2 = self.sigma_data**2
        total = sigma**2 + sd2
        c_skip = sd2 / total
        c_out = sigma * self.sigma_data / total.sqrt()
        c_in = total.rsqrt()
        c_noise = sigma.log() / 4
        return c_skip, c_out, c_in, c_noise

    def loss_weight(self, sigma: Tensor) -> Tensor:
        """EDM's loss weight ``(s^2 + s_d^2) / (s s_d)^2`` (equal to ``1 / c_out^2``).

        Args:
            sigma: Noise levels (any shape, positive).

        Returns:
            The weights, shaped like ``sigma``.
        """
        return (sigma**2 + self.sigma_data**2) / (sigma * self.sigma_data) ** 2

    def sample_sigma(
        self,
        n: int,
        device: torch.device | str | None = None,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """Draw ``n`` training noise levels from the configured distribution.

        Args:
            n: Number of draws.
            device: Device of the result.
            generator: Optional random generator (on ``device``).

        Returns:
            ``[n]`` float32 noise levels within ``[sigma_min, sigma_max]``.
        """
        u = torch.rand(n, device=device, generator=generator)
        lo, hi = math.log(self.sigma_min), math.log(self.sigma_max)
        if self.noise_distribution == "exponential":
            return (lo + (hi - lo) * u).exp()
        if self.noise_distribution == "uniform":
            return self.sigma_min + (self.sigma_max - self.sigma_min) * u
        z = torch.randn(n, device=device, generator=generator)
        return (self.p_mean + self.p_std * z).clamp(lo, hi).exp()

    def denoise(self, model: Callable[[Tensor, Tensor], Tensor], x: Tensor, sigma: Tensor) -> Tensor:
        """Apply the preconditioned denoiser ``D(x; sigma) = c_skip x + c_out F(c_in x, c_noise)``.

        Args:
            model: The raw network ``F(scaled_x [B, ...], c_noise [B]) -> [B, ...]``.
            x: Noisy samples ``[B, ...]``.
            sigma: Their noise levels ``[B]``.

        Returns:
            The denoised estimate ``[B, ...]``.
        """
        c_skip, c_out, c_in, c_noise = self.precondition(sigma.to(x.dtype))
        shape = (-1,) + (1,) * (x.ndim - 1)
        out = model(x * c_in.view(shape), c_noise)
        return c_skip.view(shape) * x + c_out.view(shape) * out

    def loss(
        self,
        model: Callable[[Tensor, Tensor], Tensor],
        x0: Tensor,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """Weighted denoising score-matching loss per sample.

        Draws ``sigma`` from the training distribution and ``n ~ N(0, I)``, and returns
        ``loss_weight(sigma) * mean((D(x0 + sigma n; sigma) - x0)^2)`` for each sample.

        Args:
            model: The raw network ``F`` (see [`denoise`][fourierpc.diffusion.EDM.denoise]).
            x0: Clean (normalised) samples ``[B, ...]``.
            generator: Optional random generator (on ``x0``'s device).

        Returns:
            ``[B]`` losses.
        """
        b = x0.shape[0]
        sigma = self.sample_sigma(b, device=x0.device, generator=generator).to(x0.dtype)
        noise = torch.randn(x0.shape, device=x0.device, dtype=x0.dtype, generator=generator)
        shape = (-1,) + (1,) * (x0.ndim - 1)
        denoised = self.denoise(model, x0 + sigma.view(shape) * noise, sigma)
        err = (denoised - x0).pow(2).flatten(1).mean(dim=1)
        return self.loss_weight(sigma) * err

    def schedule(self, steps: int, device: torch.device | str | None = None) -> Tensor:
        """The sampling schedule: exponential from ``sigma_max`` to ``sigma_min``, then 0.

        Args:
            steps: Number of solver steps.
            device: Device of the result.

        Returns:
            ``[steps + 1]`` noise levels.
        """
        return exponential_schedule(steps, self.sigma_min, self.sigma_max, device=device)

    def sample(
        self,
        denoise: DenoiseFn,
        shape: tuple[int, ...] | torch.Size,
        steps: int = 10,
        sampler: str = "ddim",
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
        x_init: Tensor | None = None,
    ) -> Tensor:
        """Solve the probability-flow ODE from pure noise at ``sigma_max`` down to 0.

        Samplers, with ``r = sigma_next / sigma``:

        * ``"ddim"`` (default, the paper's): the first-order exponential integrator in
          ``t = -ln sigma``, ``x <- r x + (1 - r) D(x; sigma)``.
        * ``"euler"``: Euler's method in ``sigma`` on ``dx/dsigma = (x - D(x; sigma)) / sigma``. In this
          variance-exploding parametrisation it gives the same update as DDIM (Karras et al. 2022, Sec. 3);
          it is kept as the textbook form.
        * ``"heun"``: Heun's second-order method (EDM's Algorithm 1 without churn); two denoiser
          evaluations per step except the last one (to ``sigma = 0``), i.e. ``2 * steps - 1`` in all.

        Args:
            denoise: The preconditioned denoiser ``D(x [B, ...], sigma [B])``.
            shape: Shape of the samples ``(B, ...)``.
            steps: Number of solver steps over the exponential schedule.
            sampler: ``"ddim"``, ``"euler"`` or ``"heun"``.
            generator: Random generator for the initial noise (seeded sampling); on ``device``.
            device: Device of the samples.
            dtype: Dtype of the samples.
            x_init: Optional initial noise ``N(0, I)`` of ``shape`` (scaled by ``sigma_max`` here) instead of
                drawing it.

        Returns:
            Samples of ``shape``.

        Raises:
            ValueError: On an unknown sampler or an ``x_init`` of the wrong shape.
        """
        if sampler not in SAMPLERS:
            raise ValueError(f"EDM.sample: unknown sampler {sampler!r}; choose from {SAMPLERS}")
        shape = tuple(shape)
        if x_init is None:
            x_init = torch.randn(shape, device=device, dtype=dtype, generator=generator)
        elif tuple(x_init.shape) != shape:
            raise ValueError(f"EDM.sample: x_init has shape {tuple(x_init.shape)}, expected {shape}")
        sigmas = self.schedule(steps, device=x_init.device).to(torch.float64)
        x = x_init.to(dtype) * float(sigmas[0])
        b = shape[0]
        for i in range(steps):
            s, s_next = float(sigmas[i]), float(sigmas[i + 1])
            sig = torch.full((b,), s, device=x.device, dtype=x.dtype)
            d_x = denoise(x, sig)
            if sampler == "ddim":
                r = s_next / s
                x = r * x + (1.0 - r) * d_x
            else:
                slope = (x - d_x) / s
                x_next = x + (s_next - s) * slope
                if sampler == "heun" and s_next > 0:
                    sig_next = torch.full((b,), s_next, device=x.device, dtype=x.dtype)
                    slope_next = (x_next - denoise(x_next, sig_next)) / s_next
                    x_next = x + (s_next - s) * 0.5 * (slope + slope_next)
                x = x_next
        return x
