"""The appendix's sphere experiment: a toy PointNet's sensitivity spectrum on a noisy unit ball, with and without Fourier features."""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn

from fourierpc.analysis.graph import bin_energy, knn_laplacian
from fourierpc.analysis.spectrum import Spectrum

__all__ = ["ToyPointNet", "sample_unit_ball", "sphere_sensitivity"]


# --------------------------------------------------------------------------------------------- sphere toy
class ToyPointNet(nn.Module):
    """The appendix's untrained PointNet: three-layer point MLP, global attention pooling, two-layer head.

    Args:
        point_features: Feature map applied to xyz first (``out_dim`` attribute), or ``None`` for raw xyz.
        hidden: Hidden width.
        out_dim: Output size.
    """

    def __init__(self, point_features: nn.Module | None = None, hidden: int = 128, out_dim: int = 1) -> None:
        super().__init__()
        self.point_features = point_features if point_features is not None else nn.Identity()
        in_dim = int(getattr(point_features, "out_dim", 3))
        self.mlp = nn.Sequential(
            nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, hidden)
        )
        self.score = nn.Linear(hidden, 1)
        self.head = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, out_dim))

    def forward(self, points: Tensor) -> Tensor:
        """Map clouds ``[B, N, 3]`` to outputs ``[B, out_dim]``."""
        h = self.mlp(self.point_features(points))
        a = torch.softmax(self.score(h), dim=1)  # [B, N, 1] attention over the points
        return self.head((a * h).sum(1))


def sample_unit_ball(num_clouds: int, num_points: int, seed: int = 0) -> Tensor:
    """Points uniformly distributed in the unit ball.

    Args:
        num_clouds: Number of clouds ``B``.
        num_points: Points per cloud ``N``.
        seed: Random seed.

    Returns:
        ``[B, N, 3]`` float32 points.
    """
    gen = torch.Generator().manual_seed(seed)
    d = torch.randn(num_clouds, num_points, 3, generator=gen)
    d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    r = torch.rand(num_clouds, num_points, 1, generator=gen) ** (1.0 / 3.0)
    return d * r


def sphere_sensitivity(
    model: nn.Module | Mapping[str, nn.Module] | None = None,
    num_points: int = 1024,
    num_clouds: int = 100,
    bins: int = 20,
    k: int = 8,
    scale_k: int = 7,
    seed: int = 0,
    hidden: int = 128,
) -> Spectrum | dict[str, Spectrum]:
    """The appendix experiment: graph spectrum of an untrained PointNet's input saliency on unit-ball clouds.

    For each of ``num_clouds`` clouds of ``num_points`` points uniform in the unit ball, the saliency is the
    gradient of the sum of the model's outputs with respect to every point's xyz; it is projected on the
    cloud's Laplacian eigenvectors (one decomposition per cloud, shared by all models) and binned.

    Args:
        model: A model ``[B, N, 3] -> outputs``, a mapping of labels to models, or ``None`` for the paper's pair
            ``{"FF": ToyPointNet(FourierFeatures()), "no FF": ToyPointNet(CartesianFeatures())}`` initialised
            from ``seed``.
        num_points: Points per cloud.
        num_clouds: Number of clouds.
        bins: Eigenvalue bins over ``[0, 2]``.
        k: Graph neighbours.
        scale_k: Zelnik-Manor scale neighbour.
        seed: Seed of the clouds (and of the default models).
        hidden: Width of the default models.

    Returns:
        One [`Spectrum`][fourierpc.analysis.spectrum.Spectrum] for a single model, else a dict by label.
    """
    from fourierpc.features import CartesianFeatures, FourierFeatures

    single = isinstance(model, nn.Module)
    if model is None:
        gen_state = torch.random.get_rng_state()
        torch.manual_seed(seed)
        models = {"FF": ToyPointNet(FourierFeatures(), hidden), "no FF": ToyPointNet(CartesianFeatures(), hidden)}
        torch.random.set_rng_state(gen_state)
    elif single:
        models = {"model": model}
    else:
        models = dict(model)
    clouds = sample_unit_ball(num_clouds, num_points, seed=seed)
    grads: dict[str, Tensor] = {}
    for name, m in models.items():
        pts = clouds.clone().requires_grad_(True)
        with torch.enable_grad():
            (g,) = torch.autograd.grad(m(pts).sum(), pts)
        grads[name] = g.double()
    energies: dict[str, list[Tensor]] = {name: [] for name in models}
    fracs: dict[str, list[float]] = {name: [] for name in models}
    totals: dict[str, list[float]] = {name: [] for name in models}
    for c in range(num_clouds):
        lap = knn_laplacian(clouds[c], k=k, scale_k=scale_k, sparse=False)
        evals, evecs = torch.linalg.eigh(0.5 * (lap + lap.T))
        for name in models:
            coeffs = evecs.T @ grads[name][c]
            e = coeffs.square().sum(1)
            energies[name].append(bin_energy(evals, coeffs, bins))
            totals[name].append(float(e.sum()))
            fracs[name].append(float(e[evals > 1.0].sum() / e.sum().clamp_min(1e-300)))
    method = (
        f"untrained PointNet, {num_clouds} unit-ball clouds of {num_points} points; dense float64 eigendecomposition "
        f"of the symmetric normalised kNN Laplacian (k={k}, Zelnik-Manor K={scale_k})"
    )
    out = {}
    for name in models:
        stacked = torch.stack(energies[name])
        out[name] = Spectrum(
            label=name,
            bin_edges=[2.0 * i / bins for i in range(bins + 1)],
            energy=stacked.mean(0).tolist(),
            fraction_above_one=sum(fracs[name]) / num_clouds,
            total_energy=sum(totals[name]) / num_clouds,
            num_frames=num_clouds,
            num_points=float(num_points),
            method=method,
            frame_energy=stacked.tolist(),
        )
    return out["model"] if single else out
