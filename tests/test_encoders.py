"""Tests of the encoder zoo: one contract test over the registry plus per-architecture checks."""

from __future__ import annotations

import inspect
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from fourierpc import Observation  # noqa: E402
from fourierpc.encoders import (  # noqa: E402
    DP3,
    PCM,
    RGB,
    MultiModal,
    PointMap,
    PointPatch,
    PointPatchAttn,
    PointTransformer,
    create_encoder,
    get_encoder_class,
    list_encoders,
    register_encoder,
)
from fourierpc.encoders.common import fps_from_centroid  # noqa: E402
from fourierpc.encoders.point_patch import MiniPointNet  # noqa: E402
from fourierpc.encoders.point_transformer import VectorAttention  # noqa: E402
from fourierpc.features import CartesianFeatures, FourierFeatures  # noqa: E402

ALL = ["PointPatch", "PointPatchAttn", "PCM", "DP3", "PointTransformer", "PointMap", "RGB", "MultiModal"]
D = 32
PATCH = dict(num_patches=8, patch_size=8, token_dim=D, depth=1, num_heads=2, pointnet_width=16, pos_hidden=16)
TINY: dict[str, dict] = {
    "PointPatch": PATCH,
    "PointPatchAttn": dict(PATCH, pool_heads=2),
    "PCM": dict(num_patches=8, patch_size=8, token_dim=D, embed_dim=32, pointnet_width=16),
    "DP3": dict(hidden_dims=(16, 32), token_dim=D),
    "PointTransformer": dict(planes=(16, 32), blocks=(1, 1), neighbours=(4, 4), stride=4, share=4, token_dim=D),
    # ConvNeXt V2 atto: the same architecture family as the default nano at a quarter of the size (CPU tests).
    "PointMap": dict(token_dim=D, backbone="convnextv2_atto"),
    "RGB": dict(token_dim=D, backbone="convnextv2_atto"),
}
V = 1
IMG = 32


def tiny(name: str, point_features: nn.Module | None = None) -> nn.Module:
    """A small instance of a registered encoder (defaults for encoders without an entry in TINY)."""
    torch.manual_seed(0)
    if name == "MultiModal":
        members = [tiny("PointPatch", point_features), tiny("RGB")]
        return MultiModal(encoders=members)
    kwargs = dict(TINY.get(name, {}))
    if point_features is not None and "point_features" in inspect.signature(get_encoder_class(name)).parameters:
        kwargs["point_features"] = point_features
    return create_encoder(name, **kwargs)


def make_obs(b: int = 3, n: int = 96, lengths: list[int] | None = None, seed: int = 0, pad_value: float = 0.0):
    """Random clouds in a 1 m cube with images and point maps; padding filled with ``pad_value``."""
    g = torch.Generator().manual_seed(seed)
    points = torch.rand(b, n, 3, generator=g) - 0.5
    lens = None
    if lengths is not None:
        lens = torch.tensor(lengths)
        pad = torch.arange(n)[None] >= lens[:, None]
        points[pad] = pad_value
    rgb = torch.randint(0, 256, (b, V, 3, IMG, IMG), generator=g, dtype=torch.uint8)
    maps = torch.rand(b, V, 3, IMG, IMG, generator=g) - 0.5
    return Observation(points=points, lengths=lens, rgb=rgb, point_maps=maps)


def reads_points(name: str) -> bool:
    return name == "MultiModal" or "points" in get_encoder_class(name).input_keys


# --------------------------------------------------------------------------------------------- registry


def test_registry_lists_every_encoder_in_order():
    assert list_encoders() == ALL
    assert list_encoders("PointPatch*") == ["PointPatch", "PointPatchAttn"]
    assert get_encoder_class("DP3") is DP3
    with pytest.raises(KeyError, match="registered encoders: PointPatch"):
        create_encoder("PointNet9000")
    with pytest.raises(ValueError, match="already taken"):

        @register_encoder(name="DP3")
        class Other(nn.Module):
            pass

    with pytest.raises(TypeError, match="nn.Module subclass"):
        register_encoder(int)
    assert list_encoders() == ALL


# ---------------------------------------------------------------------------------- contract (all encoders)


@pytest.mark.parametrize("name", ALL)
def test_contract_shape_dtype(name):
    enc = tiny(name)
    obs = make_obs()
    out = enc(obs)
    assert isinstance(enc.token_dim, int) and enc.token_dim == D
    assert out.ndim == 3 and out.shape[0] == 3 and out.shape[2] == enc.token_dim
    if enc.num_tokens is not None:
        assert out.shape[1] == enc.num_tokens
    assert out.dtype == torch.float32
    assert torch.isfinite(out).all()
    assert set(enc.input_keys) <= {"points", "rgb", "point_maps"}
    assert isinstance(type(enc).summary, str) and type(enc).summary


@pytest.mark.parametrize("name", ALL)
def test_contract_batch_independence(name):
    enc = tiny(name).eval()
    obs = make_obs(lengths=[96, 70, 40])
    with torch.no_grad():
        full = enc(obs)
        for i in range(3):
            torch.testing.assert_close(enc(obs[i])[0], full[i], atol=1e-5, rtol=1e-4)
        # Changing sample 2 changes its own tokens and nobody else's.
        other = obs.replace(
            points=obs.points.clone().index_put_((torch.tensor([2]),), obs.points[2:3] * 0.5 + 0.1),
            rgb=obs.rgb.clone().index_put_((torch.tensor([2]),), 255 - obs.rgb[2:3]),
            point_maps=obs.point_maps.clone().index_put_((torch.tensor([2]),), -obs.point_maps[2:3]),
        )
        changed = enc(other)
    torch.testing.assert_close(changed[:2], full[:2], atol=1e-5, rtol=1e-4)
    assert not torch.allclose(changed[2], full[2], atol=1e-4)


@pytest.mark.parametrize("name", ALL)
def test_contract_point_order_invariance(name):
    if not reads_points(name):
        pytest.skip("does not read point clouds")
    enc = tiny(name).eval()
    obs = make_obs(lengths=[96, 61, 33], seed=1)
    g = torch.Generator().manual_seed(5)
    points = obs.points.clone()
    for b, n in enumerate(obs.lengths.tolist()):
        perm = torch.randperm(n, generator=g)
        points[b, :n] = obs.points[b, perm]
    with torch.no_grad():
        a, b_ = enc(obs), enc(obs.replace(points=points))
    torch.testing.assert_close(a, b_, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("pad_value", [0.0, 1e3, float("nan")])
def test_contract_padding_invariance(name, pad_value):
    if not reads_points(name):
        pytest.skip("does not read point clouds")
    enc = tiny(name).eval()
    lengths = [80, 45, 9]
    obs = make_obs(n=80, lengths=lengths, seed=2)
    extra = obs.replace(
        points=torch.cat([obs.points, torch.full((3, 17, 3), pad_value)], dim=1),
    )
    if not math.isnan(pad_value):
        obs = obs.replace(points=torch.where(obs.mask()[..., None], obs.points, torch.tensor(pad_value)))
    with torch.no_grad():
        padded = enc(obs)
        more = enc(extra)
        for i, n in enumerate(lengths):
            alone = obs[i].replace(points=obs.points[i : i + 1, :n], lengths=None)
            torch.testing.assert_close(enc(alone)[0], padded[i], atol=1e-5, rtol=1e-4)
    assert torch.isfinite(padded).all()
    torch.testing.assert_close(more, padded, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("name", ALL)
def test_contract_gradients_reach_every_parameter(name):
    enc = tiny(name, point_features=FourierFeatures(learnable=True)).train()
    obs = make_obs(lengths=[96, 50, 20])
    out = enc(obs)
    weights = torch.randn(out.shape, generator=torch.Generator().manual_seed(0))
    (out * weights).sum().backward()
    missing = [n for n, p in enc.named_parameters() if p.grad is None]
    assert not missing, f"no gradient for {missing}"
    bad = [n for n, p in enc.named_parameters() if not torch.isfinite(p.grad).all()]
    assert not bad, f"non-finite gradient for {bad}"
    zero = [n for n, p in enc.named_parameters() if p.grad.abs().sum() == 0]
    assert not zero, f"zero gradient for {zero}"


class RecordingFeatures(CartesianFeatures):
    """Cartesian features that remember the shapes they were applied to."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[int, ...]] = []

    def forward(self, x):
        self.calls.append(tuple(x.shape))
        return super().forward(x)


@pytest.mark.parametrize("name", ALL)
def test_contract_ff_and_cartesian_variants(name):
    cls = get_encoder_class(name)
    if name != "MultiModal" and "point_features" not in inspect.signature(cls).parameters:
        pytest.skip("has no point feature map")
    obs = make_obs()
    ff = tiny(name, FourierFeatures())
    cart = tiny(name, CartesianFeatures())
    rec = tiny(name, RecordingFeatures())
    assert ff(obs).shape == cart(obs).shape == rec(obs).shape
    n_ff = sum(p.numel() for p in ff.parameters())
    n_cart = sum(p.numel() for p in cart.parameters())
    assert n_ff > n_cart  # the first layers widen from 3 to 96 inputs
    recorder = next(m for m in rec.modules() if isinstance(m, RecordingFeatures))
    assert recorder.calls, "the point feature map was never applied"


# ------------------------------------------------------------------------------------ shared building blocks


def numpy_fps(points: np.ndarray, k: int, start: int) -> list[int]:
    chosen = [start]
    dist = np.full(len(points), np.inf)
    for _ in range(k - 1):
        dist = np.minimum(dist, ((points - points[chosen[-1]]) ** 2).sum(1))
        chosen.append(int(dist.argmax()))
    return chosen


def test_fps_from_centroid_matches_reference_and_ignores_order():
    obs = make_obs(b=2, n=64, lengths=[64, 40], seed=3)
    idx = fps_from_centroid(obs.points, 10, obs.lengths)
    for b, n in enumerate([64, 40]):
        pts = obs.points[b, :n].double().numpy()
        start = int(((pts - pts.mean(0)) ** 2).sum(1).argmin())
        assert idx[b].tolist() == numpy_fps(pts, 10, start)
        perm = torch.randperm(n, generator=torch.Generator().manual_seed(b))
        shuffled = obs.points[b : b + 1, :n][:, perm]
        sel = shuffled[0, fps_from_centroid(shuffled, 10)[0]]
        torch.testing.assert_close(sel, obs.points[b, idx[b]])


def test_mini_pointnet_is_order_invariant_and_matches_manual():
    torch.manual_seed(0)
    net = MiniPointNet(3, 8, width=4)
    x = torch.randn(2, 5, 7, 3)
    out = net(x)
    torch.testing.assert_close(net(x[:, :, torch.randperm(7)]), out)
    f = net.first(x[0, 0])  # manual reference for one patch
    g = f.max(dim=0).values
    ref = net.second(torch.cat([g.expand(7, -1), f], dim=1)).max(dim=0).values
    torch.testing.assert_close(out[0, 0], ref)


def test_mini_pointnet_split_layer_matches_the_concatenation_in_values_and_gradients():
    torch.manual_seed(0)
    net = MiniPointNet(6, 16, width=8).double()
    x = torch.randn(3, 4, 9, 6, dtype=torch.float64, requires_grad=True)
    fast, ref = net(x), net.reference_forward(x)
    torch.testing.assert_close(fast, ref)
    w = torch.randn_like(fast)
    grads_fast = torch.autograd.grad((fast * w).sum(), [x, *net.parameters()])
    grads_ref = torch.autograd.grad((ref * w).sum(), [x, *net.parameters()])
    for a, b in zip(grads_fast, grads_ref, strict=True):
        torch.testing.assert_close(a, b)
    assert not torch.equal(grads_fast[0], torch.zeros_like(grads_fast[0]))


def test_vector_attention_matches_loop_reference():
    torch.manual_seed(0)
    att = VectorAttention(8, share=2)
    x, p = torch.randn(1, 6, 8), torch.randn(1, 6, 3)
    idx = torch.randint(0, 6, (1, 6, 3))
    out = att(x, p, idx)
    q, k, v = att.q(x[0]), att.k(x[0]), att.v(x[0])
    for i in range(6):
        js = idx[0, i].tolist()
        deltas = [att.pos(p[0, i] - p[0, j]) for j in js]
        logits = torch.stack([att.weight(q[i] - k[j] + d) for j, d in zip(js, deltas)])  # [3, 4]
        w = torch.softmax(logits, dim=0)
        y = sum(((v[j] + d).view(2, 4) * w[t]).flatten() for t, (j, d) in enumerate(zip(js, deltas)))
        torch.testing.assert_close(out[0, i], y, atol=1e-6, rtol=1e-5)


# -------------------------------------------------------------------------------------------- architectures


def test_dp3_equals_max_over_valid_points():
    enc = tiny("DP3", CartesianFeatures()).eval()
    obs = make_obs(lengths=[96, 30, 5], pad_value=7.0)
    out = enc(obs)
    for b, n in enumerate([96, 30, 5]):
        per_point = enc.mlp(obs.points[b, :n])
        torch.testing.assert_close(out[b, 0], enc.projection(per_point.max(dim=0).values))


def test_point_patch_content_is_relative_and_position_comes_from_centres():
    kw = dict(num_patches=6, patch_size=5, token_dim=16, num_heads=2, pointnet_width=4, pos_hidden=8)
    obs = make_obs(lengths=[96, 50, 20])
    shifted = obs.replace(points=obs.points + torch.tensor([0.2, -0.1, 0.05]))
    torch.manual_seed(0)
    no_pos = PointPatch(depth=0, **kw).eval()  # tokens = norm(mini PointNet(relative coordinates))
    torch.testing.assert_close(no_pos(shifted), no_pos(obs), atol=1e-5, rtol=1e-4)
    with_pos = PointPatch(depth=1, **kw).eval()  # the centre embedding makes tokens position-aware
    assert not torch.allclose(with_pos(shifted), with_pos(obs), atol=1e-3)
    rec = RecordingFeatures()
    PointPatch(point_features=rec, depth=1, **kw)(obs)
    assert rec.calls == [(3, 6, 5, 3), (3, 6, 3)]  # relative patch coordinates, then centres


def test_point_patch_attn_pools_to_queries():
    enc = tiny("PointPatchAttn")
    assert enc.num_tokens == 3 and enc(make_obs()).shape == (3, 3, D)
    enc5 = PointPatchAttn(num_queries=5, **dict(PATCH, pool_heads=2))
    assert enc5(make_obs()).shape == (3, 5, D)


def test_pcm_uses_absolute_and_relative_coordinates():
    rec = RecordingFeatures()
    enc = PCM(point_features=rec, num_patches=4, patch_size=5, token_dim=D, embed_dim=16, pointnet_width=4)
    enc(make_obs())
    assert rec.calls == [(3, 4, 5, 3), (3, 4, 5, 3)]  # absolute neighbours, then relative
    assert enc.tokenizer.first[0].in_features == 6
    # a rigid translation of the whole cloud changes the token (absolute coordinates are features)
    obs = make_obs()
    assert not torch.allclose(enc(obs), enc(obs.replace(points=obs.points + 0.2)))


def test_point_transformer_levels_and_raw_positions():
    assert PointTransformer.level_sizes(4096, 4, 5) == [4096, 1024, 256, 64, 16]
    assert PointTransformer.level_sizes(9, 4, 3) == [9, 3, 1]
    rec = RecordingFeatures()
    enc = PointTransformer(point_features=rec, planes=(8, 16, 16), blocks=(1, 1, 0), neighbours=(4, 4, 4), share=4)
    out = enc(make_obs(lengths=[96, 10, 3]))
    assert out.shape == (3, 1, 256)
    assert rec.calls == [(3, 96, 3)]  # the feature map sees the input positions once, as node features
    with pytest.raises(ValueError, match="same non-zero length"):
        PointTransformer(planes=(8, 16), blocks=(1,), neighbours=(4, 4))


def test_rgb_uint8_equals_float_and_checks_inputs():
    enc = tiny("RGB").eval()
    obs = make_obs()
    with torch.no_grad():
        torch.testing.assert_close(enc(obs), enc(obs.replace(rgb=obs.rgb.float() / 255)))
    with pytest.raises(ValueError, match="Observation.rgb"):
        enc(obs.replace(rgb=None))
    fixed = RGB(token_dim=D, num_cameras=3, backbone="convnextv2_atto")
    assert fixed.num_tokens == 3
    with pytest.raises(ValueError, match="num_cameras=3"):
        fixed(obs)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        RGB(pretrained="/nonexistent/convnextv2_nano.pth")


def test_rgb_loads_local_pretrained_file(tmp_path: Path):
    import timm

    torch.manual_seed(1)
    donor = timm.create_model("convnextv2_atto", pretrained=False)  # with its 1000-class head, like a real file
    path = tmp_path / "convnextv2_atto.pth"
    torch.save(donor.state_dict(), path)
    enc = RGB(pretrained=str(path), token_dim=D, backbone="convnextv2_atto")
    loaded = enc.backbone.state_dict()
    for key, value in donor.state_dict().items():
        if key.startswith("head.fc"):
            assert key not in loaded
            continue
        torch.testing.assert_close(loaded[key], value, msg=key)
    frozen = RGB(pretrained=str(path), token_dim=D, backbone="convnextv2_atto", freeze=True)
    assert not any(p.requires_grad for p in frozen.backbone.parameters())
    assert all(p.requires_grad for p in frozen.proj.parameters())


def test_point_map_stem_takes_mapped_channels():
    cart = PointMap(token_dim=D)  # the default backbone, ConvNeXt V2 nano
    assert cart.backbone.stem[0].in_channels == 3 and cart.backbone.num_features == 640
    assert 14e6 < sum(p.numel() for p in cart.backbone.parameters()) < 16e6
    ff = PointMap(point_features=FourierFeatures(), token_dim=D, backbone="convnextv2_atto")
    assert ff.backbone.stem[0].in_channels == 96
    obs = make_obs()
    assert ff(obs).shape == cart(obs).shape == (3, V, D)
    with pytest.raises(ValueError, match="Observation.point_maps"):
        cart(obs.replace(point_maps=None))


def test_multimodal_concatenates_members():
    pp, dp3 = tiny("PointPatch"), tiny("DP3")
    mm = MultiModal(encoders=[pp, dp3])
    obs = make_obs()
    torch.testing.assert_close(mm(obs), torch.cat([pp(obs), dp3(obs)], dim=1))
    assert mm.num_tokens == PATCH["num_patches"] + 1 and mm.input_keys == ("points",)
    assert MultiModal(encoders=[pp, tiny("RGB")]).num_tokens is None
    with pytest.raises(ValueError, match="same integer token_dim"):
        MultiModal(encoders=[pp, DP3(token_dim=64)])


def test_bad_inputs_have_clear_errors():
    enc = tiny("DP3")
    with pytest.raises(ValueError, match=r"lengths must lie in \[1, N=96\]"):
        enc(make_obs(lengths=[96, 0, 3]))
    with pytest.raises(TypeError, match="fourierpc.Observation"):
        enc(torch.zeros(2, 5, 3))
    with pytest.raises(ValueError, match="not divisible"):
        PointPatch(token_dim=30, num_heads=4)
    with pytest.raises(TypeError, match="out_dim"):
        DP3(point_features=nn.Identity())


# ---------------------------------------------------------------------------------------- configs / parsing

CONFIG_DIR = Path(__file__).resolve().parents[1] / "fourierpc" / "configs" / "encoders"


class _Model:
    """Stand-in for a LightningModule constructor that takes an encoder (as LightningCLI parses it)."""

    def __init__(self, encoder: nn.Module, lr: float = 1e-4) -> None:
        self.encoder = encoder


def _parser():
    from jsonargparse import ArgumentParser

    import fourierpc.features  # noqa: F401  (short class names resolve among imported classes)

    parser = ArgumentParser(exit_on_error=False)
    parser.add_class_arguments(_Model, "model", sub_configs=True)
    return parser


@pytest.mark.parametrize("path", sorted(CONFIG_DIR.glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_encoder_configs_build(path):
    assert path.read_text().startswith("# Encoder:")
    parser = _parser()
    cfg = parser.parse_args(["--model.encoder", str(path)])
    enc = parser.instantiate(cfg).model.encoder
    assert type(enc).__name__ in ALL
    assert enc.token_dim == 256
    ff = [m for m in enc.modules() if isinstance(m, FourierFeatures)]
    assert bool(ff) == ("FF" in path.read_text().splitlines()[0])


def test_every_encoder_has_a_shipped_config():
    named = {
        line.split(":", 1)[1].split("#")[0].strip().removeprefix("fourierpc.encoders.")
        for p in CONFIG_DIR.glob("*.yaml")
        for line in p.read_text().splitlines()
        if line.startswith("class_path:")
    }
    assert named == set(ALL)


def test_yaml_short_names_and_cartesian_switch():
    parser = _parser()
    text = (
        "model:\n  encoder:\n    class_path: PointPatch\n    init_args:\n      num_patches: 16\n"
        "      point_features: {class_path: CartesianFeatures}\n"
    )
    cfg = parser.parse_string(text)
    enc = parser.instantiate(cfg).model.encoder
    assert isinstance(enc, PointPatch) and isinstance(enc.point_features, CartesianFeatures)
    assert enc.num_patches == 16
    cfg = parser.parse_args(["--model.encoder", "DP3", "--model.encoder.hidden_dims", "[8, 16]"])
    enc = parser.instantiate(cfg).model.encoder
    assert isinstance(enc, DP3) and isinstance(enc.point_features, FourierFeatures)
    assert enc.mlp[0].out_features == 8


# --------------------------------------------------------------------------------------------------- training


@pytest.mark.slow
@pytest.mark.parametrize("name", ALL)
def test_trains_inside_the_policy_loss_goes_down(name):
    """A few AdamW steps of ``DiffusionPolicy``'s model (encoder + EDM denoiser) on a tiny fixed batch.

    The noise levels and noise are drawn from a generator re-seeded every step, so the loss is a fixed
    function of the weights and must fall.
    """
    from fourierpc.goals.encoders import LearnedGoalEmbedding
    from fourierpc.policy import DiffusionPolicy

    torch.manual_seed(0)
    policy = DiffusionPolicy(
        encoder=tiny(name),
        goal_encoder=LearnedGoalEmbedding(goals=["push the cube"], dim=D),
        action_dim=2,
        horizon=4,
        embed_dim=D,
        num_blocks=1,
        num_heads=2,
        attn_dropout=0.0,
        resid_dropout=0.0,
        mlp_dropout=0.0,
    )
    model = policy.model.train()
    model.set_normalization({"action_min": -torch.ones(2), "action_max": torch.ones(2)})
    obs = make_obs(b=4, n=64, lengths=[64, 50, 40, 30], seed=4)
    actions = torch.rand(4, 4, 2, generator=torch.Generator().manual_seed(9)) * 2 - 1
    goals = ["push the cube"] * 4
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    losses = []
    steps = 20 if get_encoder_class(name).input_keys == ("points",) and name != "MultiModal" else 8  # CNNs: slow
    for _ in range(steps):
        loss = model.loss(obs, actions, goals, generator=torch.Generator().manual_seed(0))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0], losses
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.encoder.parameters())


def test_fragments_parse_into_the_policy_signature():
    """The shipped fragments fit ``DiffusionPolicy``'s ``encoder`` argument as LightningCLI parses it."""
    from jsonargparse import ArgumentParser

    from fourierpc.policy import DiffusionPolicy

    parser = ArgumentParser(exit_on_error=False)
    parser.add_class_arguments(DiffusionPolicy, "model", sub_configs=True)
    for path in sorted(CONFIG_DIR.glob("*.yaml")):
        cfg = parser.parse_args(["--model.encoder", str(path)])
        assert cfg.model.encoder.class_path.startswith("fourierpc.encoders."), path.name


def test_masked_max_ignores_padding_and_matches_the_amax_pool() -> None:
    """Padding never wins the max; values and gradients equal the ``amax`` pool's (no ties in random floats)."""
    from fourierpc.encoders.common import masked_max

    gen = torch.Generator().manual_seed(0)
    x = torch.randn(3, 7, 5, generator=gen)
    x[:, 5:] = 100.0  # padding larger than any real value
    mask = torch.arange(7)[None, :] < torch.tensor([5, 4, 5])[:, None]
    weight = torch.randn(3, 5, generator=gen)
    grads = []
    for pool in (masked_max, lambda t, m: t.masked_fill(~m.unsqueeze(-1), float("-inf")).amax(dim=1)):
        leaf = x.clone().requires_grad_(True)
        out = pool(leaf, mask)
        assert torch.equal(out, torch.stack([x[i, : int(n)].amax(dim=0) for i, n in enumerate(mask.sum(1))]))
        (out * weight).sum().backward()
        grads.append(leaf.grad)
    assert torch.equal(grads[0], grads[1])
    assert not grads[0][~mask].any() and (grads[0] != 0).sum() == 3 * 5  # one arg-max entry per cloud and channel
    assert torch.equal(masked_max(x, None), x.amax(dim=1))
