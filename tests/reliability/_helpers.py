"""Shared helpers of the reliability suite: tiny caches, a tiny fit config and callbacks that stall a run.

The callbacks are imported by ``fourierpc fit`` subprocesses (the suite puts this folder on ``PYTHONPATH``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import numpy as np

from fourierpc.data.episode import Episode, EpisodeWriter

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
GOALS = ("insert the peg", "push the block")


def tiny_episodes(num: int = 6, length: int = 8, points: int = 32, action_dim: int = 2, seed: int = 0) -> list[Episode]:
    """Episodes whose actions depend on the cloud's centre (something a policy can learn)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(num):
        centre = rng.uniform(-0.3, 0.3, size=3)
        frames = [
            (centre + 0.05 * rng.standard_normal((points - (t % 3), 3))).astype(np.float32) for t in range(length)
        ]
        ramp = np.linspace(0.0, 1.0, length)[:, None]
        actions = (centre[None, :action_dim] * ramp + 0.01 * rng.standard_normal((length, action_dim))).astype(
            np.float32
        )
        proprio = np.repeat(centre[None, :2], length, 0).astype(np.float32)
        out.append(Episode(points=frames, actions=actions, proprio=proprio, goal=GOALS[i % 2], task="tiny"))
    return out


def write_cache(path: str | os.PathLike[str], params: dict[str, Any] | None = None, **kwargs: Any) -> Path:
    """Write a tiny episode cache at ``path``."""
    with EpisodeWriter(path, params or {"source": "reliability-tiny"}) as writer:
        for ep in tiny_episodes(**kwargs):
            writer.add(ep)
    return Path(path)


SHIPPED_TRANSFORM = {
    "class_path": "fourierpc.transforms.VariableJitter",
    "init_args": {"sigma_max": 0.001, "distribution": "gaussian"},
}
"""The training augmentation of the shipped ``precision.yaml``."""


def fit_config(
    root: Path,
    max_steps: int = 20,
    every: int = 4,
    extra_callbacks: list[dict] | None = None,
    transform: dict | None = SHIPPED_TRANSFORM,
    num_workers: int = 0,
) -> Path:
    """A tiny ``fourierpc fit`` config (JSON is YAML) training on ``root/cache`` into ``root/run``.

    ``transform`` is the datamodule's ``train_transform`` (default: the shipped config's VariableJitter).
    """
    ckpt = root / "run" / "checkpoints"
    callbacks = [
        {
            "class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
            "init_args": {"dirpath": str(ckpt), "save_last": True, "every_n_train_steps": every, "save_top_k": -1},
        },
        {"class_path": "fourierpc.callbacks.preemption.PreemptionCheckpoint", "init_args": {"dirpath": str(ckpt)}},
        *(extra_callbacks or []),
    ]
    config = {
        "seed_everything": 0,
        "trainer": {
            "accelerator": "cpu",
            "devices": 1,
            "max_steps": max_steps,
            "log_every_n_steps": 1,
            "enable_progress_bar": False,
            "enable_model_summary": False,
            "num_sanity_val_steps": 0,
            "deterministic": True,
            "default_root_dir": str(root / "run"),
            "callbacks": callbacks,
        },
        "model": {
            "class_path": "fourierpc.policy.DiffusionPolicy",
            "init_args": {
                "encoder": {
                    "class_path": "fourierpc.encoders.DP3",
                    "init_args": {
                        "hidden_dims": [16],
                        "token_dim": 16,
                        "point_features": {
                            "class_path": "fourierpc.features.FourierFeatures",
                            "init_args": {"num_bands": 4, "min_wavelength": 0.25},
                        },
                    },
                },
                "goal_encoder": {"class_path": "fourierpc.goals.LearnedGoalEmbedding", "init_args": {"dim": 8}},
                "embed_dim": 16,
                "num_blocks": 1,
                "num_heads": 2,
                "num_steps": 3,
                "lr": 1e-3,
                "lr_schedule": "cosine",
                "warmup_steps": 3,
                "ema_decay": 0.8,
            },
        },
        "data": {
            "class_path": "fourierpc.data.BaseDataModule",
            "init_args": {
                "cache_dir": str(root / "cache"),
                "horizon": 4,
                "batch_size": 4,
                "num_workers": num_workers,
                "val_fraction": 0.2,
                "train_transform": transform,
            },
        },
    }
    path = root / "fit.yaml"
    path.write_text(json.dumps(config, indent=1))
    return path


def fit_command(config: Path, *extra: str) -> list[str]:
    """argv of a ``fourierpc fit`` subprocess."""
    code = "import sys; from fourierpc.cli import main; a = sys.argv[1:]; del sys.argv[1:]; main(['fit', *a])"
    return [sys.executable, "-c", code, "--config", str(config), *extra]


def subprocess_env() -> dict[str, str]:
    """Environment of the subprocesses: offline, one thread, this folder importable."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE.parent), str(REPO), env.get("PYTHONPATH", "")])
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", HF_HUB_OFFLINE="1", PYTHONHASHSEED="0")
    return env


def run_fit(config: Path, *extra: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    """Run ``fourierpc fit`` to completion in a subprocess (raises with its output on failure)."""
    proc = subprocess.run(
        fit_command(config, *extra), env=subprocess_env(), capture_output=True, text=True, timeout=timeout
    )
    if proc.returncode != 0:
        raise AssertionError(f"fit failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}")
    return proc


def wait_for(path: Path, proc: subprocess.Popen, timeout: float = 240.0) -> None:
    """Poll until ``path`` exists (failing early if ``proc`` exits)."""
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"process exited ({proc.returncode}) before {path} appeared:\n{out}\n{err[-6000:]}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"{path} did not appear within {timeout} s")
        time.sleep(0.05)


class StallAtStep(pl.Callback):
    """Write ``marker`` and block once ``global_step`` reaches ``step`` (until killed, or until SIGTERM arrives).

    Args:
        step: Optimiser step after which to stall.
        marker: File written when the stall begins.
        max_seconds: Give up stalling after this long (a safety net for the test machine).
    """

    def __init__(self, step: int, marker: str, max_seconds: float = 120.0) -> None:
        self.step = step
        self.marker = marker
        self.max_seconds = max_seconds
        self._done = False

    def on_train_batch_end(self, trainer: pl.Trainer, *args: Any, **kwargs: Any) -> None:
        """Stall once at ``step``."""
        if self._done or trainer.global_step < self.step:
            return
        self._done = True
        Path(self.marker).write_text(str(trainer.global_step))
        deadline = time.monotonic() + self.max_seconds
        while not trainer.received_sigterm and time.monotonic() < deadline:
            time.sleep(0.02)


class WaitForFile(pl.Callback):
    """Once ``global_step`` passes ``step``, block until ``path`` exists (the test writes it), then go on.

    A test that writes ``path`` only after reading something from the run's output thereby proves the output
    arrived while the run was still training. Past ``max_seconds`` the run fails.

    Args:
        step: Optimiser step after which to wait.
        path: File to wait for.
        max_seconds: Give up (raise) after this long.
    """

    def __init__(self, step: int, path: str, max_seconds: float = 120.0) -> None:
        self.step = step
        self.path = path
        self.max_seconds = max_seconds
        self._done = False

    def on_train_batch_end(self, trainer: pl.Trainer, *args: Any, **kwargs: Any) -> None:
        """Wait once, after ``step``."""
        if self._done or trainer.global_step <= self.step:
            return
        self._done = True
        deadline = time.monotonic() + self.max_seconds
        while not Path(self.path).exists():
            if time.monotonic() > deadline:
                raise RuntimeError(f"WaitForFile: {self.path} did not appear within {self.max_seconds} s")
            time.sleep(0.02)


def kill(proc: subprocess.Popen, sig: signal.Signals, timeout: float = 60.0) -> int:
    """Send ``sig`` to ``proc`` and wait for it to exit; returns its exit code."""
    proc.send_signal(sig)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise
    return proc.returncode


class PidEnv:
    """A minimal env (the ``fourierpc.sim.Env`` protocol) that records its worker's pid at every reset.

    Episode ``seed`` succeeds at step 4; seeds in ``hang_seeds`` hang forever in ``step``.

    Args:
        pid_dir: Folder of the ``<seed>.pid`` files.
        hang_seeds: Seeds whose episodes hang.
    """

    name = "pid-env"
    task = "pid"
    action_dim = 2
    proprio_dim = 0
    max_episode_steps = 8

    def __init__(self, pid_dir: str, hang_seeds: tuple[int, ...] = ()) -> None:
        self.pid_dir = Path(pid_dir)
        self.hang_seeds = set(hang_seeds)
        self.goal = "reach"
        self.seed = 0
        self.t = 0

    def _obs(self):  # noqa: ANN202
        import torch

        from fourierpc import Observation

        return Observation(points=torch.full((1, 4, 3), float(self.seed) * 0.01))

    def reset(self, seed: int | None = None):  # noqa: ANN201
        """Start an episode and write ``<seed>.pid``."""
        self.seed, self.t = int(seed or 0), 0
        tmp = self.pid_dir / f".{self.seed}.pid.tmp"
        tmp.write_text(str(os.getpid()))
        os.replace(tmp, self.pid_dir / f"{self.seed}.pid")
        return self._obs()

    def step(self, action):  # noqa: ANN001, ANN201
        """Advance one step (or hang)."""
        if self.seed in self.hang_seeds:
            time.sleep(10_000)
        self.t += 1
        return self._obs(), 0.0, False, False, {"success": self.t >= 4}

    def close(self) -> None:
        """Nothing to release."""


class PidEnvFactory:
    """Picklable zero-argument factory of ``PidEnv``."""

    def __init__(self, pid_dir: str, hang_seeds: tuple[int, ...] = ()) -> None:
        self.pid_dir = pid_dir
        self.hang_seeds = hang_seeds

    def __call__(self) -> PidEnv:
        return PidEnv(self.pid_dir, self.hang_seeds)
