"""Patch-based point-cloud encoders: ``PointPatch``, ``PointPatchAttn`` and ``PCM``.

All three group a cloud into ``num_patches`` overlapping patches (farthest point sampling centres, the
``patch_size`` nearest points of each) and embed every patch with a light PointNet, as in Point-MAE. They
differ in what follows (the paper's appendix, "Architectures"):

* ``PointPatch``: a transformer over the patch tokens; one token per patch.
* ``PointPatchAttn``: ``PointPatch`` then attention pooling with learned queries (3 tokens).
* ``PCM``: Point Cloud Matters' "PointNet": each point carries absolute *and* relative coordinates, the
  patch embeddings are max-pooled over patches and a projection head gives one token.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fourierpc.encoders.common import EncoderInfo, default_point_features, fps_from_centroid, gather, point_input
from fourierpc.encoders.registry import register_encoder
from fourierpc.geometry import knn
from fourierpc.types import Observation

__all__ = ["PCM", "MiniPointNet", "PointPatch", "PointPatchAttn", "group"]


def group(points: Tensor, lengths: Tensor | None, num_patches: int, patch_size: int) -> tuple[Tensor, Tensor]:
    """Order-invariant patch grouping.

    Args:
        points: Padded clouds ``[B, N, 3]`` (padding zeroed).
        lengths: Valid counts ``[B]`` or ``None``.
        num_patches: Number of patch centres ``G`` (FPS from the point nearest the centroid).
        patch_size: Points per patch ``K`` (nearest valid points, the centre included).

    Returns:
        ``(centres [B, G, 3], neighbours [B, G, K, 3])`` in absolute world coordinates.
    """
    c_idx = fps_from_centroid(points, num_patches, lengths)
    centres = gather(points, c_idx)
    _, n_idx = knn(centres, points, patch_size, lengths)
    return centres, gather(points, n_idx)


class MiniPointNet(nn.Module):
    """Point-MAE's patch tokenizer: shared MLP, max-pool, concatenate the pooled feature, MLP, max-pool.

    ``BatchNorm`` of the original is ``LayerNorm`` here (see [`common`][fourierpc.encoders.common]).

    Args:
        in_dim: Per-point input features.
        out_dim: Patch embedding size.
        width: Hidden width ``w``: the first MLP is ``in -> w -> 2w``, the second ``4w -> 4w -> out``.
    """

    def __init__(self, in_dim: int, out_dim: int, width: int = 128) -> None:
        super().__init__()
        self.first = nn.Sequential(
            nn.Linear(in_dim, width), nn.LayerNorm(width), nn.ReLU(), nn.Linear(width, 2 * width)
        )
        self.second = nn.Sequential(
            nn.Linear(4 * width, 4 * width), nn.LayerNorm(4 * width), nn.ReLU(), nn.Linear(4 * width, out_dim)
        )

    def forward(self, x: Tensor) -> Tensor:
        """Embed patches ``[..., K, in_dim] -> [..., out_dim]`` (invariant to the order of the K points).

        The same function as [`reference_forward`][fourierpc.encoders.point_patch.MiniPointNet.reference_forward]
        (Point-MAE's concatenation), computed without building the concatenation: the second MLP's first
        layer ``W [g; f] + b`` is split into ``W_f f`` per point plus ``W_g g + b`` once per patch, since the
        pooled feature ``g`` is the same for all ``K`` points of a patch. That halves the layer's
        multiply-adds and drops the ``[..., K, 4w]`` copy (forward and backward); the parameters are the same
        ones, so checkpoints load either way.
        """
        f = self.first(x)
        g = f.amax(dim=-2, keepdim=True)
        lin = self.second[0]
        half = f.shape[-1]
        h = F.linear(f, lin.weight[:, half:]) + F.linear(g, lin.weight[:, :half], lin.bias)
        for layer in self.second[1:]:
            h = layer(h)
        return h.amax(dim=-2)

    def reference_forward(self, x: Tensor) -> Tensor:
        """Point-MAE's formulation of [`forward`][fourierpc.encoders.point_patch.MiniPointNet.forward].

        Concatenates the max-pooled feature to every point's before the second MLP. Equal to ``forward`` up
        to float rounding (the tests check values and gradients); kept as the reference the tests and the
        step benchmark (``benchmarks/step_speed.py``) compare against.
        """
        f = self.first(x)
        g = f.amax(dim=-2, keepdim=True).expand_as(f)
        return self.second(torch.cat([g, f], dim=-1)).amax(dim=-2)


@register_encoder
class PointPatch(EncoderInfo, nn.Module):
    """PointPatch: FPS + kNN patches, a mini PointNet per patch, a transformer over the patch tokens.

    Coordinates relative to each patch centre go through the point feature map and the mini PointNet; the
    centre position embedding is a two-layer MLP on the mapped centre (Point-MAE), added before every
    transformer block. One token per patch, no aggregation.

    Args:
        point_features: Point feature map applied to relative coordinates and centres; ``None`` means
            ``FourierFeatures()`` (the paper's method). ``CartesianFeatures()`` is the "no FF" baseline.
        num_patches: Number of patches ``G`` (= tokens).
        patch_size: Points per patch ``K``.
        token_dim: Token width ``D``.
        depth: Transformer blocks.
        num_heads: Attention heads.
        mlp_ratio: Transformer MLP width as a multiple of ``D``.
        dropout: Dropout inside the transformer.
        pointnet_width: Hidden width of the mini PointNet.
        pos_hidden: Hidden width of the centre position MLP.

    Example:
        >>> import torch
        >>> from fourierpc import Observation
        >>> enc = PointPatch(num_patches=8, patch_size=4, depth=1)
        >>> enc(Observation(points=torch.rand(2, 100, 3))).shape
        torch.Size([2, 8, 256])
    """

    summary = "FPS + kNN patches, mini PointNet per patch, transformer over patch tokens"
    ff_hook = "patch-relative coordinates and patch centres"

    def __init__(
        self,
        point_features: nn.Module | None = None,
        num_patches: int = 64,
        patch_size: int = 32,
        token_dim: int = 256,
        depth: int = 4,
        num_heads: int = 4,
        mlp_ratio: float = 4.0,
        dropout: float = 0.0,
        pointnet_width: int = 128,
        pos_hidden: int = 128,
    ) -> None:
        super().__init__()
        if num_patches < 1 or patch_size < 1:
            raise ValueError(
                f"{type(self).__name__}: num_patches and patch_size must be >= 1, got {num_patches}, {patch_size}"
            )
        if token_dim % num_heads:
            raise ValueError(f"{type(self).__name__}: token_dim={token_dim} is not divisible by num_heads={num_heads}")
        self.point_features = default_point_features(point_features)
        self.num_patches = num_patches
        self.patch_size = patch_size
        self.token_dim = token_dim
        self.num_tokens: int | None = num_patches
        f = self.point_features.out_dim
        self.tokenizer = MiniPointNet(f, token_dim, pointnet_width)
        self.pos_embed = nn.Sequential(nn.Linear(f, pos_hidden), nn.GELU(), nn.Linear(pos_hidden, token_dim))
        self.blocks = nn.ModuleList(
            nn.TransformerEncoderLayer(
                token_dim,
                num_heads,
                dim_feedforward=int(token_dim * mlp_ratio),
                dropout=dropout,
                activation="gelu",
                batch_first=True,
                norm_first=True,
            )
            for _ in range(depth)
        )
        self.norm = nn.LayerNorm(token_dim)

    def patch_tokens(self, obs: Observation) -> Tensor:
        """Patch tokens after the transformer, ``[B, num_patches, token_dim]``."""
        points, lengths, _ = point_input(obs, type(self).__name__)
        centres, neigh = group(points, lengths, self.num_patches, self.patch_size)
        tokens = self.tokenizer(self.point_features(neigh - centres[:, :, None]))
        pos = self.pos_embed(self.point_features(centres))
        for block in self.blocks:
            tokens = block(tokens + pos)
        return self.norm(tokens)

    def forward(self, obs: Observation) -> Tensor:
        """Encode ``obs`` into ``[B, num_patches, token_dim]`` tokens."""
        return self.patch_tokens(obs)


@register_encoder
class PointPatchAttn(PointPatch):
    """PointPatch followed by attention pooling with learned queries (PointPatchRL style).

    ``num_queries`` learned query vectors cross-attend to the patch tokens; their outputs (after a residual
    MLP and a LayerNorm) are the tokens.

    Args:
        point_features: Point feature map (``None``: ``FourierFeatures()``).
        num_queries: Output tokens (the paper uses 3).
        pool_heads: Attention heads of the pooling.
        num_patches: Number of patches (see [`PointPatch`][fourierpc.encoders.PointPatch]).
        patch_size: Points per patch.
        token_dim: Token width.
        depth: Transformer blocks before the pooling.
        num_heads: Attention heads of the transformer.
        mlp_ratio: Transformer MLP width as a multiple of ``token_dim``.
        dropout: Dropout inside the transformer.
        pointnet_width: Hidden width of the mini PointNet.
        pos_hidden: Hidden width of the centre position MLP.
    """

    summary = "PointPatch + attention pooling with learned queries"

    def __init__(
        self,
        point_features: nn.Module | None = None,
        num_queries: int = 3,
        pool_heads: int = 4,
        num_patches: int = 64,
        patch_size: int = 32,
        token_dim: int = 256,
        depth: int = 4,
        num_heads: int = 4,
        mlp_ratio: float = 4.0,
        dropout: float = 0.0,
        pointnet_width: int = 128,
        pos_hidden: int = 128,
    ) -> None:
        super().__init__(
            point_features=point_features,
            num_patches=num_patches,
            patch_size=patch_size,
            token_dim=token_dim,
            depth=depth,
            num_heads=num_heads,
            mlp_ratio=mlp_ratio,
            dropout=dropout,
            pointnet_width=pointnet_width,
            pos_hidden=pos_hidden,
        )
        if num_queries < 1:
            raise ValueError(f"PointPatchAttn: num_queries must be >= 1, got {num_queries}")
        if token_dim % pool_heads:
            raise ValueError(f"PointPatchAttn: token_dim={token_dim} is not divisible by pool_heads={pool_heads}")
        self.num_tokens = num_queries
        self.queries = nn.Parameter(torch.randn(num_queries, token_dim) * 0.02)
        self.pool = nn.MultiheadAttention(token_dim, pool_heads, batch_first=True)
        self.pool_mlp = nn.Sequential(
            nn.LayerNorm(token_dim), nn.Linear(token_dim, 4 * token_dim), nn.GELU(), nn.Linear(4 * token_dim, token_dim)
        )
        self.pool_norm = nn.LayerNorm(token_dim)

    def forward(self, obs: Observation) -> Tensor:
        """Encode ``obs`` into ``[B, num_queries, token_dim]`` tokens."""
        tokens = self.patch_tokens(obs)
        q = self.queries.unsqueeze(0).expand(tokens.shape[0], -1, -1)
        pooled, _ = self.pool(q, tokens, tokens, need_weights=False)
        pooled = q + pooled
        return self.pool_norm(pooled + self.pool_mlp(pooled))


@register_encoder
class PCM(EncoderInfo, nn.Module):
    """Point Cloud Matters' "PointNet" encoder (Zhu et al. 2024).

    Patches as in Point-MAE; each point's features are its mapped absolute coordinates concatenated with
    its mapped coordinates relative to the patch centre. A mini PointNet embeds each patch, a max over
    patches aggregates them and a projection head gives one token.

    Args:
        point_features: Point feature map applied to absolute and relative coordinates (``None``:
            ``FourierFeatures()``).
        num_patches: Number of patches.
        patch_size: Points per patch.
        token_dim: Token width.
        embed_dim: Patch embedding width before the max over patches.
        pointnet_width: Hidden width of the mini PointNet.
    """

    summary = "Point Cloud Matters' PointNet: patches, max over patches, projection head"
    ff_hook = "absolute and patch-relative coordinates of every point"

    def __init__(
        self,
        point_features: nn.Module | None = None,
        num_patches: int = 64,
        patch_size: int = 32,
        token_dim: int = 256,
        embed_dim: int = 256,
        pointnet_width: int = 128,
    ) -> None:
        super().__init__()
        if num_patches < 1 or patch_size < 1:
            raise ValueError(f"PCM: num_patches and patch_size must be >= 1, got {num_patches}, {patch_size}")
        self.point_features = default_point_features(point_features)
        self.num_patches = num_patches
        self.patch_size = patch_size
        self.token_dim = token_dim
        self.num_tokens: int | None = 1
        self.tokenizer = MiniPointNet(2 * self.point_features.out_dim, embed_dim, pointnet_width)
        self.head = nn.Sequential(
            nn.Linear(embed_dim, embed_dim), nn.LayerNorm(embed_dim), nn.GELU(), nn.Linear(embed_dim, token_dim)
        )

    def forward(self, obs: Observation) -> Tensor:
        """Encode ``obs`` into one ``[B, 1, token_dim]`` token."""
        points, lengths, _ = point_input(obs, "PCM")
        centres, neigh = group(points, lengths, self.num_patches, self.patch_size)
        feats = torch.cat([self.point_features(neigh), self.point_features(neigh - centres[:, :, None])], dim=-1)
        patches = self.tokenizer(feats)  # [B, G, E]
        return self.head(patches.amax(dim=1)).unsqueeze(1)
