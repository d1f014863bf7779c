import importlib.util

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from fourierpc.geometry import (
    compact,
    crop_box,
    farthest_point_sample,
    group_patches,
    knn,
    max_depth_filter,
    random_downsample,
    remove_invalid,
    remove_plane,
    voxel_downsample,
)

HAS_FPSAMPLE = importlib.util.find_spec("fpsample") is not None
HAS_SCIPY = importlib.util.find_spec("scipy") is not None
BACKENDS = ["torch", "native"] if HAS_FPSAMPLE else ["torch"]


def _padded(clouds: list[np.ndarray], fill: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    n = max(len(c) for c in clouds)
    out = np.full((len(clouds), n, 3), fill, dtype=np.float32)
    for i, c in enumerate(clouds):
        out[i, : len(c)] = c
    return torch.tensor(out), torch.tensor([len(c) for c in clouds])


# ---------------------------------------------------------------- FPS


def _fps_reference(p: np.ndarray, k: int, start: int) -> list[int]:
    """Brute force: at every step recompute each point's distance to the whole selected set."""
    sel = [start]
    while len(sel) < min(k, len(p)):
        d = ((p[:, None] - p[sel][None]) ** 2).sum(-1).min(1)
        sel.append(int(np.argmax(d)))
    return sel


@pytest.mark.parametrize("backend", ["torch", "auto"])
def test_fps_matches_brute_force_with_padding_and_start(backend):
    rng = np.random.default_rng(0)
    clouds = [rng.normal(size=(n, 3)).astype(np.float64) for n in (50, 37, 8)]
    pts, lengths = _padded(clouds, fill=1e3)  # far-away padding would be picked first if it leaked
    idx = farthest_point_sample(pts, 10, lengths, start=5, backend=backend)
    assert idx.shape == (3, 10) and idx.dtype == torch.int64
    for i, c in enumerate(clouds):
        ref = _fps_reference(c.astype(np.float32).astype(np.float64), 10, 5)
        assert idx[i, : len(ref)].tolist() == ref
    # the 8-point cloud repeats its first index after exhausting its points
    assert sorted(idx[2, :8].tolist()) == list(range(8)) and idx[2, 8:].tolist() == [5, 5]
    assert int(idx.max()) < 50 and (idx < lengths[:, None]).all()


@pytest.mark.skipif(not HAS_FPSAMPLE, reason="fpsample not installed")
def test_fps_native_equals_torch():
    g = torch.Generator().manual_seed(1)
    pts = torch.rand(4, 3000, 3, generator=g)
    lengths = torch.tensor([3000, 2500, 64, 1])
    a = farthest_point_sample(pts, 100, lengths, start=3, backend="torch")
    b = farthest_point_sample(pts, 100, lengths, start=3, backend="native")
    assert torch.equal(a, b)


def test_fps_errors_and_start_clipped():
    with pytest.raises(ValueError, match="k must be positive"):
        farthest_point_sample(torch.zeros(1, 4, 3), 0)
    with pytest.raises(ValueError, match=r"\[B, N, 3\]"):
        farthest_point_sample(torch.zeros(4, 3), 2)
    with pytest.raises(ValueError, match="backend"):
        farthest_point_sample(torch.zeros(1, 4, 3), 2, backend="cuda")
    idx = farthest_point_sample(torch.rand(1, 4, 3), 2, torch.tensor([3]), start=10, backend="torch")
    assert idx[0, 0] == 2


# ---------------------------------------------------------------- kNN


@pytest.mark.parametrize("backend", ["torch", "auto"])
def test_knn_matches_brute_force_and_ignores_padding(backend):
    rng = np.random.default_rng(2)
    clouds = [rng.uniform(size=(n, 3)) for n in (40, 25)]
    query = torch.tensor(rng.uniform(size=(2, 7, 3)), dtype=torch.float32)
    pts, lengths = _padded(clouds)
    pts[1, 25:] = query[1, 0]  # padding sits exactly on a query: distance 0 if it leaked
    dist, idx = knn(query, pts, 5, lengths, backend=backend)
    for b, c in enumerate(clouds):
        c32 = c.astype(np.float32).astype(np.float64)
        d = np.sqrt(((query[b].numpy().astype(np.float64)[:, None] - c32[None]) ** 2).sum(-1))
        ref_idx = np.argsort(d, axis=1, kind="stable")[:, :5]
        np.testing.assert_allclose(dist[b].numpy(), np.take_along_axis(d, ref_idx, 1), atol=1e-6)
        assert idx[b].tolist() == ref_idx.tolist()
    assert (idx < lengths[:, None, None]).all()
    assert (dist[..., 1:] >= dist[..., :-1]).all()


def test_knn_short_and_empty_clouds_and_gradients():
    pts = torch.rand(2, 6, 3, requires_grad=True)
    q = torch.rand(2, 3, 3, requires_grad=True)
    lengths = torch.tensor([2, 0])
    for backend in ["torch", "auto"]:
        dist, idx = knn(q, pts, 4, lengths, backend=backend)
        assert (idx[0, :, 2:] == idx[0, :, :1]).all() and (idx[0] < 2).all()
        assert torch.isinf(dist[1]).all() and (idx[1] == 0).all()
        dist[0].sum().backward()
        assert pts.grad is not None and q.grad is not None and pts.grad[0, :2].abs().sum() > 0
        assert pts.grad[0, 2:].abs().sum() == 0
        pts.grad = None
        q.grad = None


def test_group_patches_relative_and_valid():
    g = torch.Generator().manual_seed(3)
    pts = torch.rand(2, 200, 3, generator=g)
    lengths = torch.tensor([200, 120])
    pts[1, 120:] = 100.0
    centers, neigh, idx = group_patches(pts, 8, 16, lengths)
    assert centers.shape == (2, 8, 3) and neigh.shape == (2, 8, 16, 3) and idx.shape == (2, 8, 16)
    assert (idx < lengths[:, None, None]).all() and (centers < 2).all()
    ar = torch.arange(2)[:, None, None]
    torch.testing.assert_close(neigh + centers[:, :, None], pts[ar, idx])
    # each centre is its own nearest neighbour
    assert torch.allclose(neigh[:, :, 0], torch.zeros(2, 8, 3))


# ---------------------------------------------------------------- voxel downsampling


def _voxel_reference(p: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    cells = np.floor(p.astype(np.float32) / np.float32(size)).astype(np.int64)
    # np.unique(axis=0) sorts cells lexicographically (x, y, z) and returns each cell's first index
    _, first, inv = np.unique(cells, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    cent = np.stack([np.bincount(inv, weights=p[:, j]) for j in range(3)], 1) / np.bincount(inv)[:, None]
    return p[first], cent


@pytest.mark.parametrize("spread", [0.3, 30.0])  # a small grid (dense counting) and a large one (sorting)
def test_voxel_counts_and_points_match_numpy(spread):
    rng = np.random.default_rng(4)
    p = rng.uniform(-spread, spread, size=(5000, 3)).astype(np.float32)
    p[2500:] = p[:2500] + 0.001  # shared voxels in both regimes
    ref_first, ref_cent = _voxel_reference(p, 0.05)
    first = voxel_downsample(torch.tensor(p), 0.05, reduce="first")
    cent = voxel_downsample(torch.tensor(p), 0.05)
    assert first.shape[0] == cent.shape[0] == len(ref_first)
    np.testing.assert_array_equal(first.numpy(), ref_first)
    np.testing.assert_allclose(cent.numpy(), ref_cent, atol=1e-6)


def test_voxel_batched_equals_single_and_padding_is_no_voxel():
    rng = np.random.default_rng(5)
    clouds = [rng.uniform(0, 0.2, size=(n, 3)).astype(np.float32) for n in (300, 80, 1)]
    pts, lengths = _padded(clouds, fill=5.0)  # padding would add a voxel at (5, 5, 5)
    out, out_len = voxel_downsample(pts, 0.02, lengths)
    for i, c in enumerate(clouds):
        single = voxel_downsample(torch.tensor(c), 0.02)
        assert int(out_len[i]) == single.shape[0]
        torch.testing.assert_close(out[i, : out_len[i]], single)
        assert (out[i, out_len[i] :] == 0).all()
    assert (out < 1).all()
    # two clouds with identical points keep separate voxels
    dup, dup_len = voxel_downsample(torch.tensor(clouds[1])[None].repeat(2, 1, 1), 0.02)
    assert dup_len[0] == dup_len[1] and torch.equal(dup[0], dup[1])


def test_voxel_errors():
    with pytest.raises(ValueError, match="NaN"):
        voxel_downsample(torch.tensor([[float("nan"), 0, 0]]), 0.01)
    with pytest.raises(ValueError, match="voxel_size"):
        voxel_downsample(torch.zeros(2, 3), 0.0)
    with pytest.raises(ValueError, match="reduce"):
        voxel_downsample(torch.zeros(2, 3), 0.1, reduce="mean")
    assert voxel_downsample(torch.zeros(0, 3), 0.1).shape == (0, 3)
    with pytest.raises(ValueError, match="64-bit"):
        voxel_downsample(torch.tensor([[0.0, 0.0, 0.0], [1e7, 1e7, 1e7]]), 1e-4)
    one = voxel_downsample(torch.tensor([[0.3, -0.2, 1.0]]), 0.01)
    torch.testing.assert_close(one, torch.tensor([[0.3, -0.2, 1.0]]))


# ---------------------------------------------------------------- random downsampling and filters


def test_random_downsample_subset_order_determinism():
    pts = torch.arange(300, dtype=torch.float32)[:, None].repeat(1, 3)
    a = random_downsample(pts, 50, generator=torch.Generator().manual_seed(0))
    b = random_downsample(pts, 50, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, b) and a.shape == (50, 3)
    assert (a[1:, 0] > a[:-1, 0]).all()  # original order, no repeats
    assert random_downsample(pts[:10], 50).shape == (10, 3)
    padded = torch.zeros(2, 300, 3)
    padded[0], padded[1, :40] = pts, pts[:40] + 1000
    out, ln = random_downsample(padded, 50, torch.tensor([300, 40]), generator=torch.Generator().manual_seed(1))
    assert ln.tolist() == [50, 40] and out.shape == (2, 50, 3)
    assert torch.equal(out[1, :40], pts[:40] + 1000) and (out[1, 40:] == 0).all()


def test_filters_single_and_batched_against_numpy():
    rng = np.random.default_rng(6)
    p = rng.uniform(-1, 1, size=(500, 3)).astype(np.float32)
    t = torch.tensor(p)
    lo, hi = [-0.5, -0.2, 0.0], [0.5, 0.8, 1.0]
    np.testing.assert_array_equal(crop_box(t, lo, hi).numpy(), p[np.all((p >= lo) & (p <= hi), 1)])
    np.testing.assert_array_equal(remove_plane(t, 0.1, margin=0.05).numpy(), p[p[:, 2] > 0.15])
    n = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    s = p.astype(np.float64) @ n - 0.2
    got = remove_plane(t, 0.2, normal=(2.0, 2.0, 0.0), margin=0.1, two_sided=True)
    np.testing.assert_allclose(got.numpy(), p[np.abs(s) > 0.1])
    bad = t.clone()
    bad[3, 1] = float("nan")
    bad[7, 0] = float("-inf")
    assert remove_invalid(bad).shape == (498, 3)
    depth = torch.tensor(rng.uniform(0, 3, size=500), dtype=torch.float32)
    np.testing.assert_array_equal(max_depth_filter(t, depth, 2.0).numpy(), p[depth.numpy() <= 2.0])
    # batched: padding is never kept even when it lies inside the box
    pts, lengths = _padded([p[:300], p[:120]])
    out, ln = crop_box(pts, -2.0, 2.0, lengths)
    assert ln.tolist() == [300, 120] and torch.equal(out[1, :120], t[:120])
    out, ln = remove_plane(pts, 0.1, lengths=lengths)
    assert ln[1] == int((p[:120, 2] > 0.1).sum())
    torch.testing.assert_close(out[1, : ln[1]], remove_plane(t[:120], 0.1))


def test_filter_errors():
    with pytest.raises(ValueError, match="lo <= hi"):
        crop_box(torch.zeros(2, 3), [1, 1, 1], [0, 0, 0])
    with pytest.raises(ValueError, match="normal"):
        remove_plane(torch.zeros(2, 3), normal=(0, 0, 0))
    with pytest.raises(ValueError, match="lengths"):
        crop_box(torch.zeros(2, 4, 3), 0, 1, torch.tensor([5, 1]))
    with pytest.raises(ValueError, match=r"\[N, 3\]"):
        crop_box(torch.zeros(4, 2), 0, 1)


def test_compact_keeps_order():
    pts = torch.arange(12, dtype=torch.float32).reshape(1, 4, 3)
    out, ln = compact(pts, torch.tensor([[False, True, False, True]]))
    assert ln.tolist() == [2] and out[0].tolist() == [[3, 4, 5], [9, 10, 11]]


# ---------------------------------------------------------------- properties


clouds_st = st.lists(st.tuples(*[st.floats(-5, 5, allow_nan=False, width=32)] * 3), min_size=0, max_size=40).map(
    lambda xs: np.array(xs, dtype=np.float32).reshape(-1, 3)
)


@settings(max_examples=40, deadline=None)
@given(clouds=st.lists(clouds_st, min_size=1, max_size=3), k=st.integers(1, 6), size=st.sampled_from([0.01, 0.5, 3.0]))
def test_property_padding_never_leaks(clouds, k, size):
    pts, lengths = _padded(clouds, fill=1e4)
    vox, vl = voxel_downsample(pts, size, lengths)
    assert (vl <= lengths).all() and (vl >= (lengths > 0).long()).all()
    assert vox.numel() == 0 or vox.abs().max() <= 5
    for backend in BACKENDS:
        idx = farthest_point_sample(pts, k, lengths, backend=backend)
        assert idx.shape == (len(clouds), k)
        assert ((idx < lengths[:, None]) | (lengths[:, None] == 0)).all()
        dist, nidx = knn(pts[:, :1] * 0, pts, k, lengths, backend=backend)
        assert ((nidx < lengths[:, None, None]) | (lengths[:, None, None] == 0)).all()
        assert torch.isfinite(dist[lengths > 0]).all()
    out, ln = crop_box(pts, -1, 1, lengths)
    assert (ln <= lengths).all() and (out.abs() <= 1).all()


@pytest.mark.skipif(not (HAS_FPSAMPLE and HAS_SCIPY), reason="needs fpsample and scipy")
@pytest.mark.parametrize(("b", "n", "native"), [(1, 1100, True), (7, 500, True), (64, 1100, False), (8, 4096, True)])
def test_auto_backend_takes_the_libraries_for_few_or_large_clouds_only(b, n, native, monkeypatch):
    from fourierpc.geometry import sampling

    calls: list[str] = []
    fps_native, knn_native = sampling._fps_native, sampling._knn_native
    monkeypatch.setattr(sampling, "_fps_native", lambda *a: calls.append("fps") or fps_native(*a))
    monkeypatch.setattr(sampling, "_knn_native", lambda *a: calls.append("knn") or knn_native(*a))
    pts = torch.rand(b, n, 3, generator=torch.Generator().manual_seed(b))
    idx = farthest_point_sample(pts, 16, backend="auto")
    _, nn_idx = knn(pts[:, :16], pts, 8, backend="auto")
    assert calls == (["fps", "knn"] if native else [])
    # whichever backend ran, the selections are the torch path's
    assert torch.equal(idx, farthest_point_sample(pts, 16, backend="torch"))
    assert torch.equal(nn_idx.sort(-1).values, knn(pts[:, :16], pts, 8, backend="torch")[1].sort(-1).values)
