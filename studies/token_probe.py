"""Linear probes of a trained policy's point-cloud tokens: is the motion the expert makes next in them?

For each run's checkpoint, the encoder's tokens (in the policy's own reference frame, before the denoiser)
are computed on frames of the run's training demonstrations, and a ridge regression from the flattened
tokens to the expert's next chunk of motion (the sum of the labelled chunk's actions in the policy's frame:
``dx, dy, dz, dyaw``) is fitted on frames of training episodes and scored (R², per dimension) on frames of
the held-out validation episodes. A token that has lost the slot's orientation predicts ``dyaw`` badly; a
token that keeps it while the policy still misses the yaw points at the denoiser instead.

The goal (which of the slots) is not in the tokens, so ``dx, dy`` are only partly predictable from them by
construction; the comparison that matters is between the arms of one encoder.

Example::

    python studies/token_probe.py --group "DP3+FF" runs/abl/DP3_s{0,1,2} --group "DP3" runs/abl/DP3n_s{0,1,2} --step 3000
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

NAMES = ("dx", "dy", "dz", "dyaw")
LAMBDAS = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 1e1, 1e2, 1e3, 1e4)


def ridge_r2(
    x_fit: Tensor, y_fit: Tensor, x_test: Tensor, y_test: Tensor, lambdas: tuple[float, ...] = LAMBDAS
) -> tuple[Tensor, float]:
    """Held-out R² of a ridge regression, its penalty chosen on the last fifth of the fitting rows.

    Features are standardised with the fitting rows' mean and deviation (constant columns dropped) and the
    targets centred; the penalty with the best mean R² on the last fifth of ``x_fit`` is refitted on all of
    it and scored on ``x_test``.

    Args:
        x_fit: Fitting features ``[N, D]``.
        y_fit: Fitting targets ``[N, K]``.
        x_test: Test features ``[M, D]``.
        y_test: Test targets ``[M, K]``.
        lambdas: Candidate penalties (on the standardised features' Gram matrix).

    Returns:
        ``(r2, lam)``: the test R² per target ``[K]`` (``1 - SSE / SST`` about the test mean, so a constant
        prediction scores at most 0) and the chosen penalty.

    Raises:
        ValueError: If the shapes do not match or there are fewer than 10 fitting rows.
    """
    if x_fit.ndim != 2 or y_fit.ndim != 2 or x_fit.shape[0] != y_fit.shape[0]:
        raise ValueError(f"ridge_r2: x_fit {tuple(x_fit.shape)} and y_fit {tuple(y_fit.shape)} do not pair up")
    if x_test.shape[1:] != x_fit.shape[1:] or y_test.shape[1:] != y_fit.shape[1:] or len(x_test) != len(y_test):
        raise ValueError(f"ridge_r2: test shapes {tuple(x_test.shape)}, {tuple(y_test.shape)} do not match the fit's")
    if len(x_fit) < 10:
        raise ValueError(f"ridge_r2: {len(x_fit)} fitting rows, need at least 10")
    x_fit, y_fit, x_test, y_test = (t.double() for t in (x_fit, y_fit, x_test, y_test))
    mean, std = x_fit.mean(0), x_fit.std(0)
    keep = std > 1e-8
    scale = lambda x: (x[:, keep] - mean[keep]) / std[keep]  # noqa: E731

    def fit(x: Tensor, y: Tensor, lam: float) -> tuple[Tensor, Tensor]:
        xs, y_mean = scale(x), y.mean(0)
        gram = xs.T @ xs + lam * torch.eye(xs.shape[1], dtype=xs.dtype)
        return torch.linalg.solve(gram, xs.T @ (y - y_mean)), y_mean

    def r2(x: Tensor, y: Tensor, w: Tensor, y_mean: Tensor) -> Tensor:
        sse = ((scale(x) @ w + y_mean - y) ** 2).sum(0)
        sst = ((y - y.mean(0)) ** 2).sum(0).clamp_min(1e-12)
        return 1.0 - sse / sst

    cut = int(len(x_fit) * 0.8)
    scores = [float(r2(x_fit[cut:], y_fit[cut:], *fit(x_fit[:cut], y_fit[:cut], lam)).mean()) for lam in lambdas]
    lam = lambdas[max(range(len(lambdas)), key=scores.__getitem__)]
    return r2(x_test, y_test, *fit(x_fit, y_fit, lam)).float(), lam


def tokens_and_motion(policy: Any, loader: Any, max_frames: int) -> tuple[Tensor, Tensor]:
    """The encoder's flattened tokens and the labelled chunk's summed motion for up to ``max_frames`` frames.

    Args:
        policy: A loaded [`Policy`][fourierpc.policy.Policy] (eval mode).
        loader: Batches with ``obs`` (an ``Observation``, leading ``B * history``) and ``actions``.
        max_frames: Stop after this many frames.

    Returns:
        ``(tokens [N, n * D], motion [N, A])`` with the motion in the policy's reference frame.
    """
    feats, motion, seen = [], [], 0
    with torch.inference_mode():
        for batch in loader:
            obs, actions = batch["obs"], batch["actions"].float()
            tokens = policy.encode(obs)
            b = actions.shape[0]
            feats.append(tokens.reshape(b, -1).float())
            motion.append(policy.labels(actions, obs).sum(1).float())
            seen += b
            if seen >= max_frames:
                break
    return torch.cat(feats)[:max_frames], torch.cat(motion)[:max_frames]


def data_args(run: Path) -> dict[str, Any]:
    """The run's ``data.init_args`` (its config's ``extends`` chain merged), without augmentation or workers."""
    import yaml

    from fourierpc.cli.main import config_chain

    args: dict[str, Any] = {}
    config = run / "curve_train.yaml"
    if not config.is_file():
        raise FileNotFoundError(f"token_probe: {config} not found (a run of studies/learning_curve.py train)")
    for path in config_chain(str(config)):
        with open(path) as fh:
            data = (yaml.safe_load(fh) or {}).get("data") or {}
        args.update(data.get("init_args") or {})
    for key in ("train_transform", "num_workers", "batch_size", "progress"):
        args.pop(key, None)
    return args


def probe_run(run: Path, step: int, fit_frames: int, test_frames: int, batch_size: int) -> tuple[Tensor, float]:
    """R² per motion dimension of one run's checkpoint at ``step`` (see the module docstring).

    Args:
        run: A run folder with ``curve_train.yaml`` and ``checkpoints/stepNNNNNN.ckpt``.
        step: The checkpoint's optimiser step.
        fit_frames: Frames of training episodes to fit on.
        test_frames: Frames of validation episodes to score on.
        batch_size: Frames per encoder call.

    Returns:
        ``(r2 [4], penalty)``.

    Raises:
        FileNotFoundError: If the checkpoint or config is missing.
    """
    from fourierpc.integrations.precision.datamodule import PrecisionDataModule
    from fourierpc.policy import load

    ckpt = run / "checkpoints" / f"step{step:06d}.ckpt"
    if not ckpt.is_file():
        raise FileNotFoundError(f"token_probe: no checkpoint {ckpt}")
    policy = load(ckpt)
    dm = PrecisionDataModule(**data_args(run), num_workers=0, batch_size=batch_size, progress=False)
    dm.prepare_data()
    dm.setup("fit")
    torch.manual_seed(0)
    x_fit, y_fit = tokens_and_motion(policy, dm.train_dataloader(), fit_frames)
    x_test, y_test = tokens_and_motion(policy, dm.val_dataloader(), test_frames)
    return ridge_r2(x_fit, y_fit, x_test, y_test)


def main(argv: list[str] | None = None) -> int:
    """Print the probe's R² per run and the median per group.

    Args:
        argv: Command-line arguments (``sys.argv[1:]`` when ``None``).

    Returns:
        The exit status.
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--group", nargs="+", action="append", required=True, metavar=("LABEL", "RUN"))
    parser.add_argument("--step", type=int, default=3000)
    parser.add_argument("--fit-frames", type=int, default=4096)
    parser.add_argument("--test-frames", type=int, default=2048)
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    for label, *runs in args.group:
        if not runs:
            parser.error(f"--group {label!r} names no run folder")
        rows = []
        for run in runs:
            r2, lam = probe_run(Path(run), args.step, args.fit_frames, args.test_frames, args.batch_size)
            rows.append(r2.tolist())
            cells = "  ".join(f"{n} {v:+.2f}" for n, v in zip(NAMES, rows[-1]))
            print(f"{label:>10s}  {Path(run).name:>10s}  step {args.step}  R2  {cells}  (ridge {lam:g})", flush=True)
        med = "  ".join(f"{n} {statistics.median(r[k] for r in rows):+.2f}" for k, n in enumerate(NAMES))
        print(f"{label:>10s}  {'median':>10s}  step {args.step}  R2  {med}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
