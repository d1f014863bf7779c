"""Parameter counts and forward times of every registered encoder, with and without Fourier features.

Usage:
    python benchmarks/encoders.py [--batch 8] [--points 4096] [--cameras 3] [--image-size 128]
                                  [--repeats 5] [--threads N] [--device cpu|cuda] [--only PointPatch DP3 ...]
                                  [--markdown]

The input is a synthetic tabletop scene (a 1 m x 1 m table with three boxes, sampled densely, voxelised at
1 cm with ``fourierpc.geometry.voxel_downsample`` and randomly cut to exactly ``--points`` points per cloud),
``B`` clouds per batch, plus ``--cameras`` RGB images and point maps of ``--image-size`` pixels for the grid
encoders. Each encoder is built with its defaults twice, once with ``FourierFeatures()`` and once with
``CartesianFeatures()``; the two variants are timed alternately in the same loop (eval mode, no grad) and the
medians and their ratio are printed. ``--markdown`` prints the docs table (what, tokens, parameters, time,
FF hook), generated from the registry's class attributes and these measurements.
"""

from __future__ import annotations

import argparse
import functools
import inspect
import os
import platform
import sys

import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from fourierpc import Observation  # noqa: E402
from fourierpc.encoders import MultiModal, PointPatch, create_encoder, get_encoder_class, list_encoders  # noqa: E402
from fourierpc.encoders.image import RGB  # noqa: E402
from fourierpc.features import CartesianFeatures, FourierFeatures  # noqa: E402
from fourierpc.geometry import random_downsample, voxel_downsample  # noqa: E402

if os.path.dirname(os.path.abspath(__file__)) not in sys.path:  # the shared timing helper beside this script
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import round_robin  # noqa: E402


def tabletop(batch: int, points: int, seed: int = 0) -> torch.Tensor:
    """``[B, points, 3]`` clouds of a table with three boxes, voxelised at 1 cm."""
    g = torch.Generator().manual_seed(seed)
    clouds = []
    for _ in range(batch):
        table = torch.rand(60000, 3, generator=g) * torch.tensor([1.0, 1.0, 0.0]) - torch.tensor([0.5, 0.5, 0.0])
        parts = [table]
        for _ in range(3):
            size = torch.rand(3, generator=g) * 0.1 + 0.04
            centre = torch.rand(3, generator=g) * torch.tensor([0.6, 0.6, 0.0]) - torch.tensor([0.3, 0.3, 0.0])
            surf = torch.rand(8000, 3, generator=g) - 0.5
            face = torch.randint(0, 3, (8000,), generator=g)
            surf[torch.arange(8000), face] = torch.sign(surf[torch.arange(8000), face]) * 0.5
            parts.append(surf * size + centre + torch.tensor([0.0, 0.0, 0.5]) * size)
        cloud = torch.cat(parts)
        vox = voxel_downsample(cloud, 0.01)
        vox = vox[0] if isinstance(vox, tuple) else vox
        if vox.shape[0] < points:
            raise ValueError(f"tabletop: only {vox.shape[0]} voxels, fewer than --points={points}")
        sub = random_downsample(vox, points, generator=g)
        clouds.append(sub[0] if isinstance(sub, tuple) else sub)
    return torch.stack(clouds)


def build(name: str, features: str) -> torch.nn.Module | None:
    """The encoder with its defaults and the given feature map (``None`` if it has no point feature map)."""
    pf = {"ff": FourierFeatures, "cartesian": CartesianFeatures}[features]
    torch.manual_seed(0)
    if name == "MultiModal":
        return MultiModal(encoders=[PointPatch(point_features=pf()), RGB()])
    if "point_features" not in inspect.signature(get_encoder_class(name)).parameters:
        return create_encoder(name) if features == "ff" else None
    return create_encoder(name, point_features=pf())


def params(module: torch.nn.Module | None) -> int | None:
    return None if module is None else sum(p.numel() for p in module.parameters())


def fmt_params(n: int | None) -> str:
    return "-" if n is None else f"{n / 1e6:.2f} M"


def fmt_ms(t: float | None) -> str:
    return "-" if t is None else f"{t * 1e3:.0f}"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--points", type=int, default=4096)
    parser.add_argument("--cameras", type=int, default=3)
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--only", nargs="*", default=None, help="encoder names (default: all registered)")
    parser.add_argument("--markdown", action="store_true", help="print the docs table")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    names = args.only or list_encoders()
    g = torch.Generator().manual_seed(1)
    b, v, s = args.batch, args.cameras, args.image_size
    pts = tabletop(b, args.points)
    obs = Observation(
        points=pts,
        rgb=torch.randint(0, 256, (b, v, 3, s, s), generator=g, dtype=torch.uint8),
        point_maps=torch.rand(b, v, 3, s, s, generator=g) - 0.5,
    ).to(device)

    results = []
    for name in names:
        variants = {k: build(name, k) for k in ("ff", "cartesian")}
        variants = {k: m.to(device).eval() for k, m in variants.items() if m is not None}
        tokens = None
        with torch.no_grad():
            for m in variants.values():  # warm-up
                tokens = m(obs).shape[1]
            # alternate the variants: both see the same machine load
            fns = {k: functools.partial(m, obs) for k, m in variants.items()}
            med = round_robin(fns, args.repeats, device, warmup=0).medians()
        results.append(
            dict(
                name=name,
                cls=get_encoder_class(name),
                tokens=tokens,
                params={k: params(m) for k, m in variants.items()},
                time=med,
            )
        )
        ff_t, ca_t = med.get("ff"), med.get("cartesian")
        ratio = f"{ff_t / ca_t:5.2f}" if ff_t and ca_t else "  n/a"
        print(
            f"{name:<18} tokens {tokens:>3}  params FF {fmt_params(params(variants.get('ff'))):>9} "
            f"Cart {fmt_params(params(variants.get('cartesian'))):>9}  forward ms FF {fmt_ms(ff_t):>6} "
            f"Cart {fmt_ms(ca_t):>6}  FF/Cart {ratio}",
            file=sys.stderr if args.markdown else sys.stdout,
            flush=True,
        )

    if args.markdown:
        cmd = "python benchmarks/encoders.py " + " ".join(argv if argv is not None else sys.argv[1:])
        print(
            f"Measured with `{cmd.strip()}` (torch {torch.__version__}, {torch.get_num_threads()} threads, "
            f"{platform.machine()}, {os.cpu_count()} CPUs, device {device}): B={b}, {args.points} points per cloud, "
            f"{v} camera(s) at {s}x{s} for the grid encoders; medians of {args.repeats} eval-mode forward passes.\n"
        )
        print("| encoder | what | tokens | parameters (FF / Cartesian) | forward ms (FF / Cartesian) | FF hook |")
        print("|---|---|---|---|---|---|")
        for r in results:
            p, t = r["params"], r["time"]
            ptxt = " / ".join(fmt_params(p.get(k)) for k in ("ff", "cartesian"))
            ttxt = " / ".join(fmt_ms(t.get(k)) for k in ("ff", "cartesian"))
            tok = r["tokens"] if r["cls"].__name__ not in ("RGB", "PointMap", "MultiModal") else f"{r['tokens']}*"
            print(f"| `{r['name']}` | {r['cls'].summary} | {tok} | {ptxt} | {ttxt} | {r['cls'].ff_hook} |")
        print(f"\n\\* one token per camera ({v} here); `num_tokens` is `None` unless `num_cameras` is given.")


if __name__ == "__main__":
    main()
