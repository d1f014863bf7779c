"""Farthest point sampling, k-nearest neighbours and patch grouping on padded batches.

Backends: both ops select *indices* either with a native library (``fpsample`` for FPS,
``scipy.spatial.cKDTree`` for kNN; CPU only, one call per cloud) or with batched pure-torch code.
``"auto"`` takes the native library on the CPU for small batches (fewer than 8 clouds: a rollout's single
observation) and for clouds of more than 2,048 points (its tight per-cloud loops and trees beat batched
passes over the whole cloud there); batched torch otherwise, which on CPU is faster for a training batch
of small clouds (``benchmarks/step_speed.py --compare grouping``), and always on GPU. Both backends give
the same selections (FPS: identical indices; kNN: the same neighbour sets up to ties at equal distance).
Pass ``backend="torch"`` to force the torch path. When gradients are needed, kNN distances are recomputed
in torch from the selected indices, so gradients flow to the point coordinates.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import torch
from torch import Tensor

__all__ = ["farthest_point_sample", "group_patches", "knn", "valid_mask"]

_HAS_FPSAMPLE = importlib.util.find_spec("fpsample") is not None
_HAS_SCIPY = importlib.util.find_spec("scipy") is not None
_BACKENDS = ("auto", "torch", "native")
_KNN_CHUNK = 1 << 24  # distance-matrix elements per torch kNN chunk (64 MB of float32)
_NATIVE_BATCH = 8  # "auto": the native libraries below this many clouds (their per-cloud calls win there) ...
_NATIVE_POINTS = 2048  # ... and for clouds larger than this, whatever the batch


def valid_mask(points: Tensor, lengths: Tensor | None) -> Tensor:
    """Boolean mask ``[B, N]`` of real (non-padding) points.

    Args:
        points: Padded clouds ``[B, N, D]``.
        lengths: Valid counts ``[B]`` or ``None``.

    Returns:
        The mask.
    """
    b, n = points.shape[:2]
    if lengths is None:
        return torch.ones(b, n, dtype=torch.bool, device=points.device)
    return torch.arange(n, device=points.device)[None] < lengths.to(points.device)[:, None]


def _check(points: Tensor, name: str, what: str = "points") -> None:
    if not isinstance(points, Tensor):
        raise TypeError(f"{name}: {what} must be a torch.Tensor, got {type(points).__name__}")
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"{name}: {what} must have shape [B, N, 3], got {tuple(points.shape)}")


def _counts(points: Tensor, lengths: Tensor | None, name: str) -> Tensor:
    b, n = points.shape[:2]
    if lengths is None:
        return torch.full((b,), n, dtype=torch.long, device=points.device)
    if lengths.shape != (b,):
        raise ValueError(f"{name}: lengths must have shape [B]=({b},), got {tuple(lengths.shape)}")
    lengths = lengths.to(device=points.device, dtype=torch.long)
    if b and (int(lengths.min()) < 0 or int(lengths.max()) > n):
        raise ValueError(f"{name}: lengths must lie in [0, N={n}], got {lengths.tolist()}")
    return lengths


def _use_native(backend: str, points: Tensor, available: bool, name: str, lib: str) -> bool:
    if backend not in _BACKENDS:
        raise ValueError(f"{name}: backend must be one of {_BACKENDS}, got {backend!r}")
    if backend == "native" and not available:
        raise ValueError(f"{name}: backend='native' needs the '{lib}' package, which is not installed")
    if backend == "native" and points.device.type != "cpu":
        raise ValueError(f"{name}: backend='native' runs on CPU tensors only, got device {points.device}")
    # "auto": the per-cloud libraries win for few clouds or large ones; batched torch for a batch of small clouds
    prefer = points.shape[0] < _NATIVE_BATCH or points.shape[1] > _NATIVE_POINTS
    return backend == "native" or (backend == "auto" and prefer and available and points.device.type == "cpu")


def _fps_torch(pts: Tensor, k: int, nvalid: Tensor, start: Tensor) -> Tensor:
    """Exact FPS loop: k iterations of O(B N) in-place tensor ops, planar x/y/z for contiguous access."""
    b, n, _ = pts.shape
    device = pts.device
    planes = pts.permute(2, 0, 1).contiguous()  # [3, B, N]
    mask = torch.arange(n, device=device)[None] < nvalid[:, None]
    # padding starts at -1 and stays below every real squared distance, so it is never selected
    dist = torch.full((b, n), float("inf"), device=device, dtype=pts.dtype).masked_fill_(~mask, -1.0)
    d = torch.empty_like(dist)
    t = torch.empty_like(dist)
    sq = torch.empty_like(dist)
    idx = torch.empty(b, k, dtype=torch.long, device=device)
    cur = start
    for i in range(k):
        idx[:, i] = cur
        c = planes.gather(2, cur.view(1, b, 1).expand(3, b, 1))  # [3, B, 1]
        torch.sub(planes[0], c[0], out=t)
        torch.mul(t, t, out=d)
        for axis in (1, 2):  # (dx^2 + dy^2) + dz^2, the same rounding as a sequential sum
            torch.sub(planes[axis], c[axis], out=t)
            torch.mul(t, t, out=sq)
            d.add_(sq)
        torch.minimum(dist, d, out=dist)
        cur = dist.argmax(1)
    return idx


def _fps_native(pts: Tensor, k: int, nvalid: Tensor, start: Tensor) -> Tensor:
    import fpsample

    arr = pts.detach().cpu().numpy()
    out = np.zeros((pts.shape[0], k), dtype=np.int64)
    for i, (m, s) in enumerate(zip(nvalid.tolist(), start.tolist())):
        if m > 0:
            out[i, : min(k, m)] = fpsample.fps_sampling(arr[i, :m], min(k, m), start_idx=int(s))
    return torch.from_numpy(out).to(pts.device)


def farthest_point_sample(
    points: Tensor, k: int, lengths: Tensor | None = None, start: int = 0, backend: str = "auto"
) -> Tensor:
    """Exact farthest point sampling (deterministic).

    Selection ``0`` is ``start``; selection ``i`` is the valid point farthest (squared Euclidean
    distance in float32, first index on ties) from the ``i`` already selected. Padding is never selected.

    Args:
        points: Padded clouds ``[B, N, 3]``.
        k: Number of points to select.
        lengths: Valid counts ``[B]`` or ``None``.
        start: Index of the first selected point (clipped to each cloud's valid range).
        backend: ``"auto"`` (``fpsample`` on CPU when installed, for fewer than 8 clouds or clouds of more
            than 2,048 points; else batched torch), ``"torch"`` or ``"native"``.

    Returns:
        Indices ``[B, k]`` (``int64``). When a cloud has fewer than ``k`` valid points the selection
        repeats its first index after the valid points are exhausted (an empty cloud gives zeros).

    Raises:
        ValueError: If ``k < 1``, ``start < 0`` or a shape is wrong.
    """
    _check(points, "farthest_point_sample")
    if k <= 0:
        raise ValueError(f"farthest_point_sample: k must be positive, got {k}")
    if start < 0:
        raise ValueError(f"farthest_point_sample: start must be >= 0, got {start}")
    b = points.shape[0]
    nvalid = _counts(points, lengths, "farthest_point_sample")
    pts = points.detach().float()
    st = torch.clamp(torch.full((b,), start, device=points.device), max=(nvalid - 1).clamp(min=0))
    if points.shape[1] == 0:
        idx = torch.zeros(b, k, dtype=torch.long, device=points.device)
    elif _use_native(backend, points, _HAS_FPSAMPLE, "farthest_point_sample", "fpsample"):
        idx = _fps_native(pts, k, nvalid, st)
    else:
        idx = _fps_torch(pts, k, nvalid, st)
    over = torch.arange(k, device=points.device)[None] >= nvalid[:, None]
    return torch.where(over, idx[:, :1].expand(-1, k), idx)


def _knn_torch(query: Tensor, points: Tensor, k: int, mask: Tensor) -> Tensor:
    b, m, _ = query.shape
    n = points.shape[1]
    pp = (points * points).sum(-1).masked_fill(~mask, float("inf"))[:, None]  # [B, 1, N]
    step = max(1, _KNN_CHUNK // max(1, b * n))
    out = []
    for s in range(0, m, step):
        q = query[:, s : s + step]
        qq = (q * q).sum(-1, keepdim=True)
        d2 = torch.baddbmm(pp, q, points.transpose(1, 2), alpha=-2.0).add_(qq)
        out.append(torch.topk(d2, k, dim=-1, largest=False, sorted=True).indices)
    return torch.cat(out, 1) if out else torch.zeros(b, 0, k, dtype=torch.long, device=query.device)


def _knn_native(query: Tensor, points: Tensor, k: int, nvalid: Tensor) -> tuple[Tensor, Tensor]:
    from scipy.spatial import cKDTree

    q = query.cpu().numpy()
    p = points.cpu().numpy()
    b, m, _ = query.shape
    out = np.zeros((b, m, k), dtype=np.int64)
    dist = np.full((b, m, k), np.inf, dtype=np.float32)
    for i, nv in enumerate(nvalid.tolist()):
        if nv == 0 or m == 0:
            continue
        # an unbalanced, non-compacted tree builds faster and answers the same queries
        d, ind = cKDTree(p[i, :nv], balanced_tree=False, compact_nodes=False).query(q[i], k=k)
        out[i] = ind.reshape(m, k)
        dist[i] = d.reshape(m, k)
    return torch.from_numpy(out).to(query.device), torch.from_numpy(dist).to(query.device)


def knn(
    query: Tensor, points: Tensor, k: int, lengths: Tensor | None = None, backend: str = "auto"
) -> tuple[Tensor, Tensor]:
    """K nearest neighbours of each query among the valid points.

    Args:
        query: Query points ``[B, M, 3]``.
        points: Padded clouds ``[B, N, 3]``.
        k: Number of neighbours.
        lengths: Valid counts of ``points`` ``[B]`` or ``None``.
        backend: ``"auto"`` (``scipy``'s cKDTree on CPU when installed, for fewer than 8 clouds or clouds of
            more than 2,048 points; else batched torch), ``"torch"`` or ``"native"``.

    Returns:
        ``(dist, idx)``: Euclidean distances ``[B, M, k]`` sorted ascending (differentiable with respect
        to ``query`` and ``points`` when they require grad) and indices ``[B, M, k]``. If a cloud has
        fewer than ``k`` valid points, the missing neighbours repeat the nearest one; an empty cloud
        gives index 0 and distance ``inf``. Padding is never a neighbour.

    Raises:
        ValueError: If ``k < 1`` or a shape is wrong.
    """
    # Distances are computed in float32 even under autocast: bf16 distance matrices pick wrong neighbours.
    with torch.autocast(device_type=query.device.type, enabled=False):
        return _knn_impl(query, points, k, lengths, backend)


def _knn_impl(
    query: Tensor, points: Tensor, k: int, lengths: Tensor | None = None, backend: str = "auto"
) -> tuple[Tensor, Tensor]:
    """Implementation of [`knn`][fourierpc.geometry.knn] (always float32)."""
    _check(query, "knn", "query")
    _check(points, "knn")
    if query.shape[0] != points.shape[0]:
        raise ValueError(f"knn: query and points need the same batch size, got {query.shape[0]} and {points.shape[0]}")
    if k <= 0:
        raise ValueError(f"knn: k must be positive, got {k}")
    nvalid = _counts(points, lengths, "knn")
    b, n = points.shape[:2]
    kk = min(k, n)
    need_grad = torch.is_grad_enabled() and (query.requires_grad or points.requires_grad)
    dist: Tensor | None = None
    if kk == 0:  # N = 0: every cloud is empty (nothing to index into below)
        idx = torch.zeros(b, query.shape[1], k, dtype=torch.long, device=query.device)
        return torch.full(idx.shape, float("inf"), dtype=torch.float32, device=query.device), idx
    if _use_native(backend, points, _HAS_SCIPY, "knn", "scipy"):
        idx, dist = _knn_native(query.detach().float(), points.detach().float(), kk, nvalid)
    else:
        # centring on each cloud's valid mean keeps the float32 |q|^2 + |p|^2 - 2 q.p expansion accurate
        mask = valid_mask(points, nvalid)
        p = points.detach().float()
        centre = (p * mask[..., None]).sum(1, keepdim=True) / nvalid.clamp(min=1)[:, None, None]
        idx = _knn_torch(query.detach().float() - centre, p - centre, kk, mask)
    if 0 < kk < k:
        idx = torch.cat([idx, idx[..., :1].expand(-1, -1, k - kk)], -1)
    # neighbours past a cloud's valid count repeat the nearest one
    short = torch.arange(k, device=query.device)[None, None] >= nvalid[:, None, None]
    idx = torch.where(short, idx[..., :1], idx)
    if dist is None or need_grad:
        ar = torch.arange(b, device=query.device)[:, None, None]
        dist = torch.linalg.vector_norm((points[ar, idx] - query[:, :, None]).float(), dim=-1)
    else:
        if kk < k:
            dist = torch.cat([dist, dist[..., :1].expand(-1, -1, k - kk)], -1)
        dist = torch.where(short, dist[..., :1], dist)
    empty = (nvalid == 0)[:, None, None]
    if bool(empty.any()):
        dist = dist.masked_fill(empty, float("inf"))
        idx = idx.masked_fill(empty, 0)
    return dist, idx


def group_patches(
    points: Tensor,
    num_patches: int,
    patch_size: int,
    lengths: Tensor | None = None,
    start: int = 0,
    backend: str = "auto",
) -> tuple[Tensor, Tensor, Tensor]:
    """Group clouds into patches: FPS centres and their k nearest points, relative to the centre.

    Args:
        points: Padded clouds ``[B, N, 3]``.
        num_patches: Number of centres ``G``.
        patch_size: Points per patch ``K``.
        lengths: Valid counts ``[B]`` or ``None``.
        start: FPS start index.
        backend: Index backend of :func:`farthest_point_sample` and :func:`knn`.

    Returns:
        ``(centers [B, G, 3], neighbourhoods [B, G, K, 3] relative to the centre, idx [B, G, K])``.
        Centres and neighbours are always valid points; gradients flow to ``points``.
    """
    b = points.shape[0]
    c_idx = farthest_point_sample(points, num_patches, lengths, start=start, backend=backend)
    ar = torch.arange(b, device=points.device)[:, None]
    centers = points[ar, c_idx]  # [B, G, 3]
    _, idx = knn(centers, points, patch_size, lengths, backend=backend)  # [B, G, K]
    neigh = points[ar[:, :, None], idx]  # [B, G, K, 3]
    return centers, neigh - centers[:, :, None], idx
