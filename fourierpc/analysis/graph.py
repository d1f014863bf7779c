"""Graphs on point clouds: the self-tuning kNN graph, its normalised Laplacian and the graph Fourier transform."""

from __future__ import annotations

import torch
from torch import Tensor

from fourierpc.geometry import knn

__all__ = ["DENSE_LIMIT", "MAX_EIGEN_POINTS", "bin_energy", "graph_fourier_transform", "knn_graph", "knn_laplacian"]


DENSE_LIMIT = 4096


"""Clouds larger than this get a sparse graph / Laplacian from ``knn_graph`` / ``knn_laplacian`` by default."""


MAX_EIGEN_POINTS = 8192


"""Largest Laplacian ``graph_fourier_transform`` decomposes (dense float64, ``N^2`` memory, ``N^3`` time)."""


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
    """Symmetric normalised Laplacian ``L = I - D^-1/2 W D^-1/2`` of [`knn_graph`][fourierpc.analysis.graph.knn_graph].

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
