"""Building blocks shared by the encoders: input checks, masked pooling, order-invariant FPS, MLPs.

Conventions:

* Every point encoder starts with [`point_input`][fourierpc.encoders.common.point_input], which checks the
  observation and zeroes the padding, so padded values (even NaN) can never reach a result or a gradient.
* Normalisation is ``LayerNorm`` everywhere the original architectures use ``BatchNorm``: batch statistics
  would make one sample's tokens depend on the others and on how much padding the batch carries.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from fourierpc.features import FourierFeatures
from fourierpc.geometry import farthest_point_sample
from fourierpc.types import Observation

__all__ = [
    "EncoderInfo",
    "MLP",
    "default_point_features",
    "fps_from_centroid",
    "gather",
    "masked_max",
    "masked_mean",
    "point_input",
]


class EncoderInfo:
    """Class-level facts every encoder declares (used by the docs table and the contract test).

    Attributes:
        summary: One line saying what the encoder is.
        ff_hook: Which inputs the point feature map is applied to ("-" when none).
        input_keys: The ``Observation`` fields the encoder reads.
    """

    summary: str = ""
    ff_hook: str = "-"
    input_keys: tuple[str, ...] = ("points",)


def default_point_features(point_features: nn.Module | None) -> nn.Module:
    """Return ``point_features``, or the paper's default ``FourierFeatures()`` when it is ``None``.

    Args:
        point_features: A point feature map or ``None``.

    Returns:
        A feature map module with an ``out_dim`` attribute.

    Raises:
        TypeError: If the module has no integer ``out_dim``.
    """
    pf = FourierFeatures() if point_features is None else point_features
    if not isinstance(getattr(pf, "out_dim", None), int):
        raise TypeError(f"point_features must be a feature map with an integer `out_dim`, got {type(pf).__name__}")
    return pf


def point_input(obs: Observation, owner: str) -> tuple[Tensor, Tensor | None, Tensor]:
    """Check an observation's point cloud and zero its padding.

    Args:
        obs: The observation.
        owner: Encoder name used in error messages.

    Returns:
        ``(points [B, N, 3] float32 with padding set to 0, lengths [B] or None, mask [B, N])``.

    Raises:
        TypeError: If ``obs`` is not an ``Observation``.
        ValueError: If a cloud is empty or ``lengths`` exceeds ``N``.
    """
    if not isinstance(obs, Observation):
        raise TypeError(f"{owner}.forward expects a fourierpc.Observation, got {type(obs).__name__}")
    points = obs.points.float()
    b, n, _ = points.shape
    if n == 0:
        raise ValueError(f"{owner}: Observation.points has no points (shape {tuple(points.shape)})")
    lengths = obs.lengths
    if lengths is None:
        return points, None, torch.ones(b, n, dtype=torch.bool, device=points.device)
    lengths = lengths.to(device=points.device, dtype=torch.long)
    if bool((lengths < 1).any()) or bool((lengths > n).any()):
        raise ValueError(
            f"{owner}: Observation.lengths must lie in [1, N={n}] (every cloud needs a point), got {lengths.tolist()}"
        )
    mask = torch.arange(n, device=points.device)[None] < lengths[:, None]
    points = torch.where(mask[..., None], points, torch.zeros((), device=points.device))
    return points, lengths, mask


def gather(x: Tensor, idx: Tensor) -> Tensor:
    """Batched gather of rows: ``out[b, ...] = x[b, idx[b, ...]]``.

    Args:
        x: Values ``[B, N, C]``.
        idx: Indices ``[B, *S]`` into the second dimension.

    Returns:
        ``[B, *S, C]``.
    """
    b = x.shape[0]
    ar = torch.arange(b, device=x.device).view(b, *([1] * (idx.ndim - 1)))
    return x[ar, idx]


def masked_max(x: Tensor, mask: Tensor | None, dim: int = 1) -> Tensor:
    """Max over ``dim`` ignoring masked-out entries (they are set to ``-inf`` first).

    ``max`` rather than ``amax``: the values are the same, and its backward scatters the gradient to the
    arg-max entries instead of comparing the whole input with the result (DP3's pool over ``[B, N, 256]``
    per-point features; `benchmarks/ops.py --only pool`). Of tied maxima one entry takes the gradient.

    Args:
        x: Values ``[B, N, C]`` (``dim`` indexes ``N``).
        mask: Boolean ``[B, N]`` (``True`` = real) or ``None``.
        dim: Dimension to reduce.

    Returns:
        ``[B, C]``.
    """
    if mask is not None:
        x = x.masked_fill(~mask.unsqueeze(-1), float("-inf"))
    return x.max(dim=dim).values


def masked_mean(x: Tensor, mask: Tensor | None, dim: int = 1) -> Tensor:
    """Mean over ``dim`` of the unmasked entries.

    Args:
        x: Values ``[B, N, C]``.
        mask: Boolean ``[B, N]`` or ``None``.
        dim: Dimension to reduce.

    Returns:
        ``[B, C]``.
    """
    if mask is None:
        return x.mean(dim=dim)
    m = mask.unsqueeze(-1).to(x.dtype)
    return (x * m).sum(dim=dim) / m.sum(dim=dim).clamp_min(1.0)


def fps_from_centroid(points: Tensor, k: int, lengths: Tensor | None = None) -> Tensor:
    """Farthest point sampling started at the point nearest the cloud's centroid.

    Starting at a fixed index makes FPS depend on the order of the points; starting at the valid point
    closest to the centroid of the valid points makes the selected *set and sequence* a function of the
    cloud alone (up to exact distance ties). The start point is swapped to index 0 and
    [`farthest_point_sample`][fourierpc.geometry.farthest_point_sample] runs with ``start=0``.

    Args:
        points: Padded clouds ``[B, N, 3]`` (padding already zeroed or arbitrary).
        k: Number of points to select.
        lengths: Valid counts ``[B]`` or ``None``.

    Returns:
        Indices ``[B, k]`` into the original ``points``.
    """
    b, n, _ = points.shape
    mask = torch.ones(b, n, dtype=torch.bool, device=points.device)
    if lengths is not None:
        mask = torch.arange(n, device=points.device)[None] < lengths[:, None]
    pts = points.float()
    centroid = masked_mean(pts, mask)  # [B, 3]
    d2 = (pts - centroid[:, None]).square().sum(-1).masked_fill(~mask, float("inf"))
    start = d2.argmin(dim=1)  # [B]
    ar = torch.arange(b, device=points.device)
    perm = torch.arange(n, device=points.device).repeat(b, 1)
    perm[ar, 0] = start
    perm[ar, start] = 0
    swapped = gather(pts, perm)
    idx = farthest_point_sample(swapped, k, lengths, start=0)
    return perm.gather(1, idx)


class MLP(nn.Sequential):
    """``Linear -> LayerNorm -> activation`` blocks, with a plain ``Linear`` last layer.

    Args:
        dims: Layer widths ``[in, hidden..., out]`` (at least two entries).
        activation: ``"relu"`` or ``"gelu"``.
        norm_last: Also put ``LayerNorm`` + activation after the last layer (DP3's style).
    """

    def __init__(self, dims: list[int], activation: str = "relu", norm_last: bool = False) -> None:
        if len(dims) < 2:
            raise ValueError(f"MLP needs at least [in, out] widths, got {dims}")
        acts = {"relu": nn.ReLU, "gelu": nn.GELU}
        if activation not in acts:
            raise ValueError(f"MLP: activation must be one of {sorted(acts)}, got {activation!r}")
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
            layers.append(nn.Linear(a, b))
            if i < len(dims) - 2 or norm_last:
                layers += [nn.LayerNorm(b), acts[activation]()]
        super().__init__(*layers)
