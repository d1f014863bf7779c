"""Policy-call latency of the default model (PointPatch + Fourier features, 10 DDIM steps).

Prints, for B=1 and B=16, the median time of one policy call (``predict_action_chunk``) beside one encoder
pass and one full denoiser pass, and the ratio call / (encoder + steps x denoiser). With the default
causal attention the policy reuses the observation tokens' keys/values across steps, so the ratio can
drop below 1; ``--no-cache`` and ``attention="full"`` rows show what that saves. Target: ratio <= 1.2.

    python benchmarks/latency.py [--points 2048] [--repeats 20] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Callable

import torch

from fourierpc import Observation
from fourierpc.features import FourierFeatures
from fourierpc.goals import LearnedGoalEmbedding
from fourierpc.policy import Policy

if os.path.dirname(os.path.abspath(__file__)) not in sys.path:  # the shared timing helper beside this script
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import round_robin  # noqa: E402

GOALS = ["push the cube to the goal", "pull the cube back"]


def make_encoder() -> tuple[torch.nn.Module, str]:
    try:
        from fourierpc.encoders import PointPatch
    except ImportError:
        from fourierpc.encoders import DP3

        return DP3(point_features=FourierFeatures()), "DP3 + FF (PointPatch unavailable)"
    return PointPatch(point_features=FourierFeatures()), "PointPatch + FF"


def _call(pol: Policy, obs: Observation, goals: list[str], cache: bool) -> torch.Tensor:
    pol.cache_kv = cache
    return pol.predict_action_chunk(obs, goals)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=2048)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--action-dim", type=int, default=7)
    parser.add_argument("--horizon", type=int, default=10)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 16])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args()
    device = torch.device(args.device)
    torch.manual_seed(0)
    enc, enc_name = make_encoder()
    print(f"device={device} encoder={enc_name} points={args.points} steps={args.steps} H={args.horizon}")
    variants = {}
    for attention in ("causal", "full"):
        torch.manual_seed(0)
        e, _ = make_encoder()
        pol = Policy(
            e,
            LearnedGoalEmbedding(GOALS, dim=256),
            action_dim=args.action_dim,
            horizon=args.horizon,
            num_steps=args.steps,
            attention=attention,
        )
        variants[attention] = pol.to(device).eval()
    header = f"{'B':>3} {'variant':<22} {'call ms':>9} {'enc ms':>8} {'den ms':>8} {'enc+N*den':>10} {'ratio':>6}"
    print(header)
    for b in args.batches:
        gen = torch.Generator(device=device).manual_seed(b)
        pts = torch.rand(b, args.points, 3, generator=gen, device=device) - 0.5
        obs = Observation(points=pts)
        goals = [GOALS[i % 2] for i in range(b)]
        fns: dict[str, Callable[[], object]] = {}
        with torch.inference_mode():
            for attention, pol in variants.items():
                prefix = pol.condition(obs, goals)
                x = torch.randn(b, args.horizon, args.action_dim, device=device)
                c = torch.zeros(b, device=device)
                fns[f"{attention}/enc"] = functools.partial(pol.encoder, obs)
                fns[f"{attention}/den"] = functools.partial(pol.denoiser, x, c, prefix)
                fns[f"{attention}/cache"] = functools.partial(_call, pol, obs, goals, True)
                fns[f"{attention}/no cache"] = functools.partial(_call, pol, obs, goals, False)
            if "full/cache" in fns:
                del fns["full/cache"]  # attention="full" has nothing to cache
            # median ms, two interleaved warm-up rounds, so all variants see the same machine load
            t = {k: sec * 1e3 for k, sec in round_robin(fns, args.repeats, device, warmup=2).medians().items()}
        for attention in variants:
            t_enc, t_den = t[f"{attention}/enc"], t[f"{attention}/den"]
            ref = t_enc + args.steps * t_den
            for label in ("cache", "no cache"):
                key = f"{attention}/{label}"
                if key in t:
                    print(
                        f"{b:>3} {key:<22} {t[key]:>9.2f} {t_enc:>8.2f} {t_den:>8.2f} {ref:>10.2f} {t[key] / ref:>6.2f}"
                    )


if __name__ == "__main__":
    main()
