"""Point-cloud op speed, measured side by side with peer libraries on the same data in one run.

Usage:
    python benchmarks/ops.py [--repeats 5] [--device cpu|cuda|all] [--threads 1] [--quick] [--only fps knn ...]

Prints median wall times and the ratio ours/theirs:

* exact FPS vs fpsample ``fps_sampling`` (same start; identical selections asserted);
* kNN vs ``scipy.spatial.cKDTree`` (B=32, 256 queries into 8192 points, k=32);
* voxel downsampling of 32768 points at 1 cm vs Open3D ``voxel_down_sample``;
* Fourier feature throughput and its cost relative to the first encoder MLP layer it feeds;
* the masked max-pool of DP3's per-point features, forward and backward: ``masked_max`` (``max``) vs the
  same pool with ``amax`` (equal values and gradients asserted).

Peers that are not installed are reported as ``n/a``. GPU rows use the pure-torch backend (``cuda``).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys

import numpy as np
import torch

from fourierpc.encoders.common import masked_max
from fourierpc.features import FourierFeatures
from fourierpc.geometry import farthest_point_sample, knn, voxel_downsample

if os.path.dirname(os.path.abspath(__file__)) not in sys.path:  # the shared timing helper beside this script
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import median_time, round_robin  # noqa: E402


def _has(name: str) -> bool:
    return importlib.util.find_spec(name) is not None


def row(name: str, ours: float, theirs: float | None, target: float | None = None, note: str = "") -> None:
    ratio = f"{ours / theirs:6.2f}" if theirs else "   n/a"
    th = f"{theirs * 1e3:10.2f}" if theirs else "       n/a"
    tg = f"<= {target:.1f}" if target is not None else ""
    print(f"{name:<44} {ours * 1e3:10.2f} {th} {ratio} {tg:>7}  {note}")


def bench_fps(repeats: int, quick: bool) -> None:
    gen = torch.Generator().manual_seed(0)
    cases = [("FPS B=32 N=8192 -> 256", 32, 8192, 256), ("FPS B=1 N=32768 -> 4096", 1, 32768, 4096)]
    if quick:
        cases = [("FPS B=4 N=2048 -> 64", 4, 2048, 64)]
    for name, b, n, k in cases:
        pts = torch.rand(b, n, 3, generator=gen)
        arr = pts.numpy()
        theirs = None
        if _has("fpsample"):
            import fpsample

            ref = np.stack([fpsample.fps_sampling(arr[i], k, start_idx=0) for i in range(b)])
            for backend in ("auto", "torch"):
                got = farthest_point_sample(pts, k, start=0, backend=backend).numpy()
                assert np.array_equal(got, ref), f"{name}: {backend} selections differ from fpsample"
            theirs = median_time(
                lambda arr=arr, k=k, b=b: [fpsample.fps_sampling(arr[i], k, start_idx=0) for i in range(b)], repeats
            )
        ours = median_time(lambda pts=pts, k=k: farthest_point_sample(pts, k, start=0), repeats)
        row(f"{name} [auto]", ours, theirs, 1.5, "identical selections" if theirs else "")
        ours_t = median_time(
            lambda pts=pts, k=k: farthest_point_sample(pts, k, start=0, backend="torch"), max(1, repeats // 3), warmup=0
        )
        row(f"{name} [torch]", ours_t, theirs, None)


def bench_knn(repeats: int, quick: bool) -> None:
    gen = torch.Generator().manual_seed(1)
    b, m, n, k = (4, 64, 2048, 16) if quick else (32, 256, 8192, 32)
    pts = torch.rand(b, n, 3, generator=gen)
    query = torch.rand(b, m, 3, generator=gen)
    name = f"kNN B={b} M={m} N={n} k={k}"
    theirs = None
    if _has("scipy"):
        from scipy.spatial import cKDTree

        p, q = pts.numpy(), query.numpy()

        def peer() -> list:
            return [cKDTree(p[i]).query(q[i], k=k) for i in range(b)]

        ref_d = np.stack([r[0] for r in peer()])
        for backend in ("auto", "torch"):
            d, _ = knn(query, pts, k, backend=backend)
            assert np.allclose(d.numpy(), ref_d, atol=1e-5), f"{name}: {backend} distances differ from cKDTree"
        theirs = median_time(peer, repeats)
    row(f"{name} [auto]", median_time(lambda: knn(query, pts, k), repeats), theirs, 1.0)
    row(f"{name} [torch]", median_time(lambda: knn(query, pts, k, backend="torch"), repeats), theirs, None)


def bench_voxel(repeats: int, quick: bool) -> None:
    gen = torch.Generator().manual_seed(2)
    n = 4096 if quick else 32768
    # a table-top slab 40 x 40 x 5 cm: about 8000 occupied 1 cm voxels, 4 points per voxel
    pts = torch.rand(n, 3, generator=gen) * torch.tensor([0.4, 0.4, 0.05])
    ours = median_time(lambda: voxel_downsample(pts, 0.01), repeats)
    count = voxel_downsample(pts, 0.01).shape[0]
    theirs, note = None, f"ours {count} voxels"
    try:
        import open3d as o3d

        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.numpy().astype(np.float64)))
        theirs = median_time(lambda: cloud.voxel_down_sample(0.01), repeats)
        note += f", open3d {len(cloud.voxel_down_sample(0.01).points)} (grid anchored at the cloud's min)"
    except (ImportError, OSError) as err:
        note += f"; open3d unavailable ({type(err).__name__})"
    row(f"voxel N={n} at 1 cm", ours, theirs, 1.0, note)


def bench_fourier(repeats: int, quick: bool, device: str) -> None:
    n = 65536 if quick else 32 * 8192
    pts = torch.rand(n, 3, device=device) * 2 - 1
    ff = FourierFeatures(check_range=False).to(device)
    layer = torch.nn.Linear(ff.out_dim, 128).to(device)
    feats = ff(pts)
    with torch.no_grad():
        t_ff = median_time(lambda: ff(pts), repeats, device)
        t_lin = median_time(lambda: layer(feats), repeats, device)
    print(
        f"{'Fourier map N=' + str(n) + ' [' + device + ']':<44} {t_ff * 1e3:10.2f} ms   "
        f"{n / t_ff / 1e6:8.1f} M points/s; first MLP layer Linear(96, 128) {t_lin * 1e3:.2f} ms; "
        f"map/layer = {t_ff / t_lin:.2f}"
    )


def bench_pool(repeats: int, quick: bool) -> None:
    """DP3's pool over per-point features ``[B, N, 256]`` of ragged clouds, forward + backward."""
    gen = torch.Generator().manual_seed(0)
    b, n = (8, 512) if quick else (64, 1224)  # the precision task's batch and its largest cloud
    feats = torch.randn(b, n, 256, generator=gen).relu().requires_grad_(True)
    mask = torch.arange(n)[None, :] < torch.randint(n * 2 // 3, n + 1, (b,), generator=gen)[:, None]
    weight = torch.randn(b, 256, generator=gen)

    def amax_pool(x: torch.Tensor) -> torch.Tensor:
        return x.masked_fill(~mask.unsqueeze(-1), float("-inf")).amax(dim=1)

    grads = {}
    for name, pool in (("max", lambda x: masked_max(x, mask)), ("amax", amax_pool)):
        (pool(feats) * weight).sum().backward()
        grads[name], feats.grad = feats.grad, None
    assert torch.equal(grads["max"], grads["amax"]), "masked_max: gradients differ from the amax pool"

    def step(pool):  # noqa: ANN001, ANN202
        def run() -> None:
            (pool(feats) * weight).sum().backward()
            feats.grad = None

        return run

    t = round_robin({"max": step(lambda x: masked_max(x, mask)), "amax": step(amax_pool)}, repeats).medians()
    row(f"masked max-pool fwd+bwd B={b} N={n} C=256", t["max"], t["amax"], 1.0, "theirs: the same pool with amax")


def bench_gpu(repeats: int, quick: bool) -> None:
    dev = "cuda"
    gen = torch.Generator(device=dev).manual_seed(0)
    b, n, k = (4, 2048, 64) if quick else (32, 8192, 256)
    pts = torch.rand(b, n, 3, generator=gen, device=dev)
    t = median_time(lambda: farthest_point_sample(pts, k), repeats, dev)
    print(f"{f'FPS B={b} N={n} -> {k} [cuda]':<44} {t * 1e3:10.2f} ms")
    one = torch.rand(1, 32768, 3, generator=gen, device=dev)
    t = median_time(lambda: farthest_point_sample(one, 4096), max(1, repeats // 2), dev)
    print(f"{'FPS B=1 N=32768 -> 4096 [cuda]':<44} {t * 1e3:10.2f} ms")
    q = torch.rand(32, 256, 3, generator=gen, device=dev)
    p = torch.rand(32, 8192, 3, generator=gen, device=dev)
    t = median_time(lambda: knn(q, p, 32), repeats, dev)
    print(f"{'kNN B=32 M=256 N=8192 k=32 [cuda]':<44} {t * 1e3:10.2f} ms")
    v = torch.rand(32768, 3, generator=gen, device=dev)
    t = median_time(lambda: voxel_downsample(v, 0.01), repeats, dev)
    print(f"{'voxel N=32768 at 1 cm [cuda]':<44} {t * 1e3:10.2f} ms")
    bench_fourier(repeats, quick, dev)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--device", choices=["cpu", "cuda", "all"], default="all")
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch CPU threads (default 1: the peers run single-threaded too)"
    )
    parser.add_argument(
        "--only",
        nargs="+",
        choices=["fps", "knn", "voxel", "fourier", "pool"],
        default=None,
        help="run only these CPU cases",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads; peers: "
        f"fpsample={_has('fpsample')} scipy={_has('scipy')} open3d={_has('open3d')}"
    )
    if args.device in ("cpu", "all"):
        print(f"{'case':<44} {'ours ms':>10} {'theirs ms':>10} {'ratio':>6} {'target':>7}")
        only = set(args.only or ["fps", "knn", "voxel", "fourier", "pool"])
        if "fps" in only:
            bench_fps(args.repeats, args.quick)
        if "knn" in only:
            bench_knn(args.repeats, args.quick)
        if "voxel" in only:
            bench_voxel(args.repeats, args.quick)
        if "fourier" in only:
            bench_fourier(args.repeats, args.quick, "cpu")
        if "pool" in only:
            bench_pool(args.repeats, args.quick)
    if args.device in ("cuda", "all") and torch.cuda.is_available():
        print(f"GPU: {torch.cuda.get_device_name()}")
        bench_gpu(args.repeats, args.quick)


if __name__ == "__main__":
    main()
