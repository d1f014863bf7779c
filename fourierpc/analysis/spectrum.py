"""Graph-Fourier spectrum of a policy's input sensitivity (the paper's "Spectral Density" analysis).

Pipeline:

1. **Graph** ([`knn_graph`][fourierpc.analysis.spectrum.knn_graph]): a k-nearest-neighbour graph of the
   cloud (``k = 8``) with Zelnik-Manor self-tuning weights ``w_ij = exp(-d_ij^2 / (s_i s_j))``, where ``s_i``
   is the distance from point ``i`` to its ``K``-th nearest neighbour (``K = 7``), symmetrised by union (an
   edge wherever either point is among the other's ``k`` nearest).
2. **Laplacian** ([`knn_laplacian`][fourierpc.analysis.spectrum.knn_laplacian]): the symmetric normalised
   ``L = I - D^-1/2 W D^-1/2``, eigenvalues in ``[0, 2]``.
3. **Saliency** ([`saliency`][fourierpc.analysis.spectrum.saliency]): the gradient of the predicted actions
   (summed over the chunk) with respect to every input point's coordinates, through the whole model
   including the point feature map.
4. **Spectrum** ([`saliency_spectrum`][fourierpc.analysis.spectrum.saliency_spectrum]): each saliency
   channel projected on the Laplacian's eigenvectors
   ([`graph_fourier_transform`][fourierpc.analysis.spectrum.graph_fourier_transform]); the energy
   (squared coefficients summed over the channels) is binned over ``[0, 2]`` per frame and averaged over
   frames.

Clouds of up to ``max_points`` points (2048 by default) get a dense eigendecomposition in float64; larger
clouds are first reduced to ``max_points`` points by farthest point sampling (the saliency is kept at the
selected points), and the result's ``method`` says so.
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from fourierpc.analysis._io import atomic_write
from fourierpc.geometry import farthest_point_sample, knn
from fourierpc.types import Observation

__all__ = [
    "DENSE_LIMIT",
    "SCHEMA",
    "Spectrum",
    "ToyPointNet",
    "bin_energy",
    "fixed_noise",
    "graph_fourier_transform",
    "knn_graph",
    "knn_laplacian",
    "policy_action_fn",
    "policy_spectrum",
    "read_spectra",
    "saliency",
    "saliency_spectrum",
    "sample_unit_ball",
    "spectrum_figure",
    "sphere_sensitivity",
    "write_spectra",
]

DENSE_LIMIT = 4096
"""Clouds larger than this get a sparse graph / Laplacian from ``knn_graph`` / ``knn_laplacian`` by default."""

MAX_EIGEN_POINTS = 8192
"""Largest Laplacian ``graph_fourier_transform`` decomposes (dense float64, ``N^2`` memory, ``N^3`` time)."""

SCHEMA = "fourierpc.spectrum/1"
"""The ``schema`` value of spectrum JSON files."""


# --------------------------------------------------------------------------------------------- graph
def _as_points(points: Tensor, name: str = "points") -> Tensor:
    if not isinstance(points, Tensor):
        points = torch.as_tensor(points)
    if points.ndim != 2 or points.shape[-1] != 3:
        raise ValueError(f"{name} must have shape [N, 3], got {tuple(points.shape)}")
    if points.shape[0] < 2:
        raise ValueError(f"{name} needs at least 2 points to build a graph, got {points.shape[0]}")
    if not torch.isfinite(points).all():
        raise ValueError(f"{name} holds non-finite coordinates")
    return points


def _neighbours(points: Tensor, count: int) -> tuple[Tensor, Tensor]:
    """``count`` nearest neighbours of every point (itself excluded), float64 distances sorted ascending."""
    n = points.shape[0]
    _, idx = knn(points[None].float(), points[None].float(), count + 1)  # chunked internally
    idx = idx[0]  # [N, count + 1]
    own = torch.arange(n, device=idx.device)[:, None]
    # drop the point itself (it may not come first when points coincide); otherwise drop the farthest
    order = torch.sort((idx == own).to(torch.int8), dim=1, stable=True).indices
    idx = torch.gather(idx, 1, order)[:, :count]
    p64 = points.double()
    dist = (p64[idx] - p64[:, None]).norm(dim=-1)
    dist, order = torch.sort(dist, dim=1, stable=True)
    return dist, torch.gather(idx, 1, order)


def knn_graph(points: Tensor, k: int = 8, scale_k: int = 7, sparse: bool | None = None) -> Tensor:
    """Weighted kNN graph with Zelnik-Manor self-tuning scales, symmetrised by union.

    ``w_ij = exp(-d_ij^2 / (s_i s_j))`` with ``s_i`` the distance from point ``i`` to its ``scale_k``-th
    nearest neighbour; ``w_ij`` is set wherever ``j`` is among ``i``'s ``k`` nearest or ``i`` among ``j``'s.
    Coinciding points get weight 1 (their scales are floored at ``1e-12`` m).

    Args:
        points: One cloud ``[N, 3]``.
        k: Neighbours per point (capped at ``N - 1``).
        scale_k: Neighbour rank that sets the local scale ``s_i`` (capped at ``N - 1``).
        sparse: Return a sparse COO tensor; ``None`` chooses sparse when ``N > DENSE_LIMIT``.

    Returns:
        Symmetric float64 weight matrix ``[N, N]`` with a zero diagonal (dense, or sparse coalesced COO).
    """
    points = _as_points(points)
    if k < 1 or scale_k < 1:
        raise ValueError(f"knn_graph: k and scale_k must be >= 1, got k={k}, scale_k={scale_k}")
    n = points.shape[0]
    k, scale_k = min(k, n - 1), min(scale_k, n - 1)
    dist, idx = _neighbours(points, max(k, scale_k))
    scale = dist[:, scale_k - 1].clamp_min(1e-12)
    d, j = dist[:, :k], idx[:, :k]
    w = torch.exp(-(d**2) / (scale[:, None] * scale[j]))
    i = torch.arange(n, device=points.device)[:, None].expand_as(j)
    if sparse is None:
        sparse = n > DENSE_LIMIT
    if not sparse:
        a = torch.zeros(n, n, dtype=torch.float64, device=points.device)
        a[i.reshape(-1), j.reshape(-1)] = w.reshape(-1)
        return torch.maximum(a, a.T)
    rows = torch.cat([i.reshape(-1), j.reshape(-1)])
    cols = torch.cat([j.reshape(-1), i.reshape(-1)])
    vals = torch.cat([w.reshape(-1), w.reshape(-1)])
    key, inverse = torch.unique(rows * n + cols, return_inverse=True)
    uvals = torch.zeros(key.shape[0], dtype=torch.float64, device=points.device)
    uvals = uvals.scatter_reduce(0, inverse, vals, reduce="amax", include_self=False)
    return torch.sparse_coo_tensor(torch.stack([key // n, key % n]), uvals, (n, n), check_invariants=False).coalesce()


def knn_laplacian(points: Tensor, k: int = 8, scale_k: int = 7, sparse: bool | None = None) -> Tensor:
    """Symmetric normalised Laplacian ``L = I - D^-1/2 W D^-1/2`` of [`knn_graph`][fourierpc.analysis.spectrum.knn_graph].

    Its eigenvalues lie in ``[0, 2]``; ``D^1/2 1`` spans the null space of each connected component.

    Args:
        points: One cloud ``[N, 3]``.
        k: Neighbours per point.
        scale_k: Neighbour rank of the Zelnik-Manor local scale.
        sparse: Sparse COO output; ``None`` chooses sparse when ``N > DENSE_LIMIT``.

    Returns:
        Float64 ``[N, N]`` Laplacian, dense or sparse (``.to_dense()`` gives the dense form).

    Example:
        >>> lap = knn_laplacian(torch.rand(100, 3))
        >>> bool(torch.allclose(lap, lap.T))
        True
    """
    w = knn_graph(points, k=k, scale_k=scale_k, sparse=sparse)
    n = w.shape[0]
    if not w.is_sparse:
        deg = w.sum(1)
        dinv = torch.where(deg > 0, deg.clamp_min(1e-300).rsqrt(), torch.zeros_like(deg))
        return torch.eye(n, dtype=w.dtype, device=w.device) - dinv[:, None] * w * dinv[None, :]
    ind, val = w.indices(), w.values()
    deg = torch.zeros(n, dtype=val.dtype, device=val.device).index_add_(0, ind[0], val)
    dinv = torch.where(deg > 0, deg.clamp_min(1e-300).rsqrt(), torch.zeros_like(deg))
    diag = torch.arange(n, device=val.device)
    indices = torch.cat([ind, torch.stack([diag, diag])], 1)
    values = torch.cat([-dinv[ind[0]] * val * dinv[ind[1]], torch.ones(n, dtype=val.dtype, device=val.device)])
    return torch.sparse_coo_tensor(indices, values, (n, n), check_invariants=False).coalesce()


def graph_fourier_transform(signal: Tensor, laplacian: Tensor) -> tuple[Tensor, Tensor]:
    """Project a graph signal on the Laplacian's eigenvectors.

    Args:
        signal: Node signal ``[N, C]`` (or ``[N]``).
        laplacian: Symmetric ``[N, N]`` Laplacian, dense or sparse (at most ``MAX_EIGEN_POINTS`` nodes).

    Returns:
        ``(eigenvalues [N], coefficients [N, C])`` in float64, eigenvalues ascending; coefficient row ``i``
        belongs to eigenvalue ``i`` (``[N]`` coefficients for a ``[N]`` signal). By Parseval the squared
        coefficients sum to the signal's squared norm.
    """
    if laplacian.ndim != 2 or laplacian.shape[0] != laplacian.shape[1]:
        raise ValueError(f"graph_fourier_transform: laplacian must be square [N, N], got {tuple(laplacian.shape)}")
    n = laplacian.shape[0]
    if signal.shape[0] != n or signal.ndim not in (1, 2):
        raise ValueError(
            f"graph_fourier_transform: signal must be [N] or [N, C] with N={n} (the laplacian's size), "
            f"got {tuple(signal.shape)}"
        )
    if n > MAX_EIGEN_POINTS:
        raise ValueError(
            f"graph_fourier_transform: {n} nodes exceed MAX_EIGEN_POINTS={MAX_EIGEN_POINTS} for a dense "
            "eigendecomposition; subsample the cloud first (saliency_spectrum(max_points=...) does this)"
        )
    lap = laplacian.to_dense() if laplacian.is_sparse else laplacian
    lap = lap.double()
    lap = 0.5 * (lap + lap.T)
    evals, evecs = torch.linalg.eigh(lap)
    coeffs = evecs.T @ signal.to(device=lap.device, dtype=torch.float64)
    return evals, coeffs


def bin_energy(eigenvalues: Tensor, coefficients: Tensor, bins: int = 20, max_eigenvalue: float = 2.0) -> Tensor:
    """Spectral energy per eigenvalue bin.

    Args:
        eigenvalues: ``[N]`` eigenvalues.
        coefficients: ``[N]`` or ``[N, C]`` graph-Fourier coefficients (energy sums over ``C``).
        bins: Number of equal bins over ``[0, max_eigenvalue]`` (values outside go to the end bins).
        max_eigenvalue: Upper end of the binned range.

    Returns:
        ``[bins]`` float64 energies; they sum to the total energy.
    """
    energy = coefficients.double().square()
    if energy.ndim == 2:
        energy = energy.sum(1)
    pos = (eigenvalues.double() / max_eigenvalue * bins).floor().long().clamp(0, bins - 1)
    return torch.zeros(bins, dtype=torch.float64, device=energy.device).index_add_(0, pos, energy)


# --------------------------------------------------------------------------------------------- spectra
@dataclass
class Spectrum:
    """Binned graph-Fourier spectrum of saliency clouds, averaged over frames.

    Attributes:
        label: Name shown in plots (e.g. a checkpoint or ``"FF"``).
        bin_edges: ``bins + 1`` edges over ``[0, 2]``.
        energy: Mean over frames of the per-frame energy in each bin.
        fraction_above_one: Mean over frames of the fraction of energy at eigenvalues above 1.
        total_energy: Mean over frames of the total energy (the squared saliency norm).
        num_frames: Number of frames averaged.
        num_points: Mean number of graph nodes per frame.
        method: How the spectra were computed (graph, eigensolver, subsampling).
        frame_energy: Per-frame bin energies ``[num_frames][bins]``.
    """

    label: str
    bin_edges: list[float]
    energy: list[float]
    fraction_above_one: float
    total_energy: float
    num_frames: int
    num_points: float
    method: str
    frame_energy: list[list[float]] = field(default_factory=list)

    @property
    def bin_centers(self) -> list[float]:
        """Centres of the bins."""
        return [0.5 * (a + b) for a, b in zip(self.bin_edges[:-1], self.bin_edges[1:])]

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        return asdict(self)

    @staticmethod
    def from_dict(data: Mapping[str, Any], where: str = "spectrum") -> Spectrum:
        """Rebuild from [`to_dict`][fourierpc.analysis.spectrum.Spectrum.to_dict] output.

        Args:
            data: The mapping.
            where: Location used in error messages.

        Returns:
            The spectrum.
        """
        names = [f for f in Spectrum.__dataclass_fields__ if f != "frame_energy"]
        missing = [n for n in names if n not in data]
        if missing:
            raise ValueError(f"{where}: missing key(s) {missing}")
        return Spectrum(**{n: data[n] for n in [*names, "frame_energy"] if n in data})


def saliency_spectrum(
    points: Sequence[Tensor],
    saliencies: Sequence[Tensor],
    bins: int = 20,
    k: int = 8,
    scale_k: int = 7,
    max_points: int = 2048,
    label: str = "",
) -> Spectrum:
    """Binned, frame-averaged graph-Fourier spectrum of saliency clouds.

    Args:
        points: Per-frame clouds ``[N_f, 3]`` (valid points only).
        saliencies: Per-frame saliency ``[N_f, C]`` at those points.
        bins: Number of eigenvalue bins over ``[0, 2]``.
        k: Graph neighbours.
        scale_k: Zelnik-Manor scale neighbour.
        max_points: Frames with more points are reduced to this many by farthest point sampling.
        label: Label of the result.

    Returns:
        The [`Spectrum`][fourierpc.analysis.spectrum.Spectrum].
    """
    if len(points) != len(saliencies) or len(points) == 0:
        raise ValueError(
            f"saliency_spectrum: need equally many (>0) clouds and saliencies, got {len(points)}, {len(saliencies)}"
        )
    frame_energy, frac, total, sizes, reduced = [], [], [], [], 0
    for f, (p, s) in enumerate(zip(points, saliencies)):
        p = _as_points(p, name=f"points[{f}]")
        s = s.reshape(s.shape[0], -1)
        if s.shape[0] != p.shape[0]:
            raise ValueError(f"saliency_spectrum: saliencies[{f}] has {s.shape[0]} rows, points[{f}] has {p.shape[0]}")
        if p.shape[0] > max_points:
            keep = farthest_point_sample(p[None].float(), max_points)[0]
            p, s = p[keep], s[keep]
            reduced += 1
        evals, coeffs = graph_fourier_transform(s, knn_laplacian(p, k=k, scale_k=scale_k, sparse=False))
        e = coeffs.square().sum(1)
        tot = float(e.sum())
        frame_energy.append(bin_energy(evals, coeffs, bins).cpu())
        frac.append(float(e[evals > 1.0].sum()) / tot if tot > 0 else 0.0)
        total.append(tot)
        sizes.append(p.shape[0])
    method = (
        f"dense float64 eigendecomposition of the symmetric normalised kNN Laplacian (k={k}, Zelnik-Manor K={scale_k})"
    )
    if reduced:
        method += f"; {reduced} of {len(points)} frames farthest-point subsampled to {max_points} points"
    stacked = torch.stack(frame_energy)
    return Spectrum(
        label=label,
        bin_edges=[2.0 * i / bins for i in range(bins + 1)],
        energy=stacked.mean(0).tolist(),
        fraction_above_one=float(sum(frac) / len(frac)),
        total_energy=float(sum(total) / len(total)),
        num_frames=len(points),
        num_points=float(sum(sizes) / len(sizes)),
        method=method,
        frame_energy=stacked.tolist(),
    )


# --------------------------------------------------------------------------------------------- saliency
def _reduce_actions(actions: Tensor, reduce: str | int | Callable[[Tensor], Tensor]) -> Tensor:
    if callable(reduce):
        return reduce(actions)
    if reduce == "sum":
        return actions.sum()
    if actions.ndim != 3:
        raise ValueError(f"saliency: reduce={reduce!r} needs action chunks [B, H, A], got {tuple(actions.shape)}")
    step = 0 if reduce == "first" else reduce
    if not isinstance(step, int) or not -actions.shape[1] <= step < actions.shape[1]:
        raise ValueError(f"saliency: reduce must be 'sum', 'first', a chunk index or a callable, got {reduce!r}")
    return actions[:, step].sum()


def saliency(
    f: Callable[[Observation], Tensor], obs: Observation, reduce: str | int | Callable[[Tensor], Tensor] = "sum"
) -> Tensor:
    """Saliency cloud: gradient of the predicted actions with respect to every input point's coordinates.

    Args:
        f: Any differentiable callable ``f(obs) -> actions`` (e.g. from
            [`policy_action_fn`][fourierpc.analysis.spectrum.policy_action_fn]); for a stochastic sampler its
            noise must be fixed (see [`fixed_noise`][fourierpc.analysis.spectrum.fixed_noise]).
        obs: The observation (its points are not modified).
        reduce: What is differentiated: ``"sum"`` (all actions of the chunk and batch), ``"first"`` (the first
            action of each chunk), a chunk index, or a callable ``actions -> scalar``.

    Returns:
        ``[B, N, 3]`` gradients in the points' dtype (zero at padding and where the output does not depend on a point).
    """
    pts = obs.points.detach().clone().requires_grad_(True)
    with torch.enable_grad():
        out = f(obs.replace(points=pts))
        if not isinstance(out, Tensor):
            raise TypeError(f"saliency: f must return a tensor of actions, got {type(out).__name__}")
        if not out.requires_grad:
            raise RuntimeError(
                "saliency: f's output carries no gradient; was it computed under torch.no_grad or "
                "torch.inference_mode? Use policy_action_fn(policy, goal) for a fourierpc Policy"
            )
        (grad,) = torch.autograd.grad(_reduce_actions(out, reduce), pts, allow_unused=True)
    if grad is None:
        grad = torch.zeros_like(pts)
    return (grad * obs.mask()[..., None]).detach()


def fixed_noise(f: Callable[[Observation], Tensor], seed: int = 0) -> Callable[[Observation], Tensor]:
    """Wrap ``f`` so that every call sees the same global random state (a fixed sampler noise).

    The global RNG is forked (restored after the call), so the caller's random stream is untouched.

    Args:
        f: The callable.
        seed: Seed set before each call.

    Returns:
        The wrapped callable.
    """

    def wrapped(obs: Observation) -> Tensor:
        devices = [obs.device.index or 0] if obs.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(seed)
            return f(obs)

    return wrapped


def policy_action_fn(policy: nn.Module, goal: Sequence[str] | str, seed: int = 0) -> Callable[[Observation], Tensor]:
    """A differentiable ``obs -> raw action chunk`` function of a policy, with its sampler noise fixed.

    A fourierpc [`Policy`][fourierpc.policy.Policy] predicts under ``torch.inference_mode``; this runs the
    same computation (``sample`` with a generator seeded by ``seed``, then the action unnormaliser) with
    gradients. Any other object must have ``predict_action_chunk(obs, goal)``; a decorator-style
    ``inference_mode`` is unwrapped and the global RNG is seeded per call.

    Args:
        policy: The policy.
        goal: Goal text(s) passed with each observation.
        seed: Noise seed.

    Returns:
        ``f(obs) -> Tensor[B, H, A]``.
    """
    if hasattr(policy, "sample") and hasattr(policy, "action_norm"):

        def f(obs: Observation) -> Tensor:
            gen = torch.Generator(device=obs.device).manual_seed(seed)
            chunk = policy.action_norm.unnormalize(policy.sample(obs, goal, generator=gen).float())
            to_world = getattr(policy, "actions_to_ego", None)
            return to_world(chunk, obs, inverse=True) if to_world is not None else chunk

        return f
    if not hasattr(policy, "predict_action_chunk"):
        raise TypeError(f"policy_action_fn: {type(policy).__name__} has no predict_action_chunk(obs, goal)")
    raw = inspect.unwrap(type(policy).predict_action_chunk)
    return fixed_noise(lambda obs: raw(policy, obs, goal), seed)


def policy_spectrum(
    policy: nn.Module,
    samples: Iterable[tuple[Observation, str]],
    history: int = 1,
    seed: int = 0,
    reduce: str | int = "sum",
    label: str = "",
    **spectrum_kwargs: Any,
) -> Spectrum:
    """Spectrum of a policy's saliency over observation samples.

    Each sample's saliency is taken for its newest frame (the last of ``history``).

    Args:
        policy: The policy (see [`policy_action_fn`][fourierpc.analysis.spectrum.policy_action_fn]).
        samples: ``(obs, goal)`` pairs, ``obs`` with leading dimension ``history`` (one sample).
        history: Observation frames per sample.
        seed: Sampler noise seed.
        reduce: See [`saliency`][fourierpc.analysis.spectrum.saliency].
        label: Label of the result.
        **spectrum_kwargs: Passed to [`saliency_spectrum`][fourierpc.analysis.spectrum.saliency_spectrum].

    Returns:
        The spectrum.
    """
    clouds, grads = [], []
    for obs, goal in samples:
        if obs.batch_size != history:
            raise ValueError(f"policy_spectrum: each sample must hold history={history} frames, got {obs.batch_size}")
        g = saliency(policy_action_fn(policy, [goal], seed=seed), obs, reduce=reduce)
        n = int(obs.lengths[-1]) if obs.lengths is not None else obs.points.shape[1]
        clouds.append(obs.points[-1, :n].detach().cpu())
        grads.append(g[-1, :n].cpu())
    if not clouds:
        raise ValueError("policy_spectrum: got no samples")
    return saliency_spectrum(clouds, grads, label=label, **spectrum_kwargs)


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


# --------------------------------------------------------------------------------------------- output
def _is_baseline_label(label: str) -> bool:
    low = label.lower()
    return "no ff" in low or "no-ff" in low or "baseline" in low


def spectrum_figure(spectra: Sequence[Spectrum], normalize: bool = False, title: str | None = None) -> Any:
    """Plotly figure of binned spectra (log-scale energy over eigenvalue), one line per spectrum.

    Labels containing "no FF" or "baseline" are drawn dashed, like the paper's figure.

    Args:
        spectra: Spectra to overlay.
        normalize: Plot each spectrum's energy as a fraction of its total.
        title: Figure title.

    Returns:
        A ``plotly.graph_objects.Figure``.
    """
    import plotly.graph_objects as go

    fig = go.Figure()
    for s in spectra:
        y = s.energy
        if normalize:
            tot = sum(y) or 1.0
            y = [v / tot for v in y]
        fig.add_trace(
            go.Scatter(
                x=s.bin_centers,
                y=y,
                mode="lines+markers",
                name=f"{s.label} (above 1: {100 * s.fraction_above_one:.1f}%)",
                line=dict(dash="dash" if _is_baseline_label(s.label) else "solid"),
            )
        )
    fig.add_vline(x=1.0, line=dict(color="gray", dash="dot"))
    fig.update_layout(
        title=title or "Graph Fourier spectrum of the saliency",
        xaxis_title="eigenvalue of the normalised Laplacian",
        yaxis_title="fraction of energy" if normalize else "mean energy per bin",
        yaxis_type="log",
        template="plotly_white",
        legend=dict(orientation="h", y=-0.25),
    )
    return fig


def write_spectra(
    spectra: Sequence[Spectrum], out_dir: str | Path, name: str = "spectrum", include_plotlyjs: bool | str = True
) -> tuple[Path, Path]:
    """Write spectra as ``NAME.json`` and a plotly ``NAME.html`` (both atomically).

    Args:
        spectra: The spectra.
        out_dir: Output folder (created if missing).
        name: File stem.
        include_plotlyjs: ``True`` embeds plotly.js (about 3.5 MB, works offline); ``"cdn"`` links it.

    Returns:
        ``(json_path, html_path)``.
    """
    out_dir = Path(out_dir)
    doc = {"schema": SCHEMA, "spectra": [s.to_dict() for s in spectra]}
    json_path = atomic_write(out_dir / f"{name}.json", json.dumps(doc, indent=1) + "\n")
    html = spectrum_figure(spectra).to_html(include_plotlyjs=include_plotlyjs, full_html=True)
    html_path = atomic_write(out_dir / f"{name}.html", html)
    return json_path, html_path


def read_spectra(path: str | Path) -> list[Spectrum]:
    """Read spectra written by [`write_spectra`][fourierpc.analysis.spectrum.write_spectra].

    Args:
        path: The JSON file.

    Returns:
        The spectra.
    """
    data = json.loads(Path(path).read_text())
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise ValueError(f"{path}: key 'schema' must be {SCHEMA!r}")
    return [Spectrum.from_dict(s, where=f"{path}: spectra[{i}]") for i, s in enumerate(data.get("spectra", []))]
