"""Scale-out on Lightning's own engine: ``fourierpc fit --trainer.devices=2 --trainer.strategy=ddp`` (gloo, CPU).

One DDP run (2 processes, launched by Lightning's subprocess launcher from the real ``fourierpc`` CLI) and
one single-process run of the same config, side by side. The DDP run must show that

* the two ranks train on disjoint samples that together cover the training split, every epoch;
* metrics logged with ``sync_dist=True`` are identical on both ranks and equal the mean of the ranks'
  local values;
* ``RolloutCallback`` evaluates each episode seed exactly once per evaluation, split across the ranks;
* the checkpoint has the same structure (keys, tensor shapes, optimiser state) as the single-process one.

The components the config names (datamodule, callback, env) live in this module; the subprocesses import
it through ``PYTHONPATH``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from torch.utils.data import DataLoader, Dataset

from fourierpc import Observation
from fourierpc.data import BaseDataModule
from fourierpc.data.dataset import collate_samples
from fourierpc.data.episode import Episode, EpisodeWriter
from fourierpc.sim.results import read_results

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
NUM_EPISODES, EPISODE_LEN = 6, 10  # 5 train episodes (50 samples, even: no DistributedSampler padding), 1 val
GOALS = ("go left", "go right")


def _rank() -> int:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank()
    return 0


# ------------------------------------------------------------------------------------------ components


class _Indexed(Dataset):
    """A dataset whose samples carry their index (to record which rank saw which sample)."""

    def __init__(self, dataset: Dataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, i: int) -> tuple[int, dict[str, Any]]:
        return i, self.dataset[i]


def collate_indexed(items: list[tuple[int, dict[str, Any]]]) -> dict[str, Any]:
    batch = collate_samples([s for _, s in items])
    batch["index"] = torch.tensor([i for i, _ in items])
    return batch


class IndexedDataModule(BaseDataModule):
    """A real ``BaseDataModule`` over a tiny generated episode cache; batches carry sample indices."""

    def __init__(self, cache_dir: str, horizon: int = 4, batch_size: int = 5, seed: int = 0) -> None:
        super().__init__(cache_dir=cache_dir, horizon=horizon, batch_size=batch_size, num_workers=0, val_fraction=0.15)
        self.seed = seed
        self.action_dim = 2
        self.proprio_dim = 2
        self.target_dim = 0

    def cache_params(self) -> dict[str, Any]:
        return {"source": "test_ddp", "episodes": NUM_EPISODES, "length": EPISODE_LEN, "seed": self.seed}

    def build_cache(self, writer: EpisodeWriter) -> None:
        rng = np.random.default_rng(self.seed)
        for e in range(NUM_EPISODES):
            pos = rng.uniform(-0.5, 0.5, (EPISODE_LEN, 2)).astype(np.float32)
            clouds = [
                np.concatenate([p + 0.02 * rng.standard_normal((12, 2)), np.zeros((12, 1))], 1).astype(np.float32)
                for p in pos
            ]
            writer.add(
                Episode(
                    points=clouds,
                    actions=(-0.1 * pos).astype(np.float32),
                    proprio=pos,
                    goal=GOALS[e % 2],
                    task="reach",
                )
            )

    def train_dataloader(self) -> DataLoader:
        self._require_setup()
        return DataLoader(_Indexed(self.train_dataset), batch_size=self.batch_size, shuffle=True,
                          collate_fn=collate_indexed)  # fmt: skip

    def val_dataloader(self) -> DataLoader:
        self._require_setup()
        return DataLoader(_Indexed(self.val_dataset), batch_size=self.batch_size, collate_fn=collate_indexed)


class SeedLogEnv:
    """A 2-D reaching env (the ``Env`` protocol) that appends ``"<rank> <seed>"`` to a log at every reset."""

    def __init__(self, log: str, max_episode_steps: int = 3) -> None:
        self.name = "seed_log"
        self.task = "reach"
        self.goal = GOALS[0]
        self.action_dim = 2
        self.proprio_dim = 2
        self.max_episode_steps = max_episode_steps
        self.log = log
        self.pos = np.zeros(2)

    def _obs(self) -> Observation:
        ring = 0.02 * np.stack([np.cos(np.arange(12)), np.sin(np.arange(12))], 1)
        pts = np.concatenate([self.pos + ring, np.zeros((12, 1))], 1).astype(np.float32)
        return Observation(
            points=torch.from_numpy(pts)[None], proprio=torch.tensor(self.pos[None], dtype=torch.float32)
        )

    def reset(self, seed: int | None = None) -> Observation:
        with open(self.log, "a") as f:
            f.write(f"{_rank()} {seed}\n")
        self.pos = np.random.default_rng(seed).uniform(-0.5, 0.5, 2)
        self.goal = GOALS[int(seed or 0) % 2]
        return self._obs()

    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        self.pos = self.pos + np.clip(np.asarray(action, dtype=np.float64), -0.1, 0.1)
        success = bool(np.linalg.norm(self.pos) < 0.05)
        return self._obs(), float(success), success, False, {"success": success}

    def close(self) -> None:
        pass


class RecordCallback(Callback):
    """Per rank: sample indices per epoch, local losses, and the final callback metrics, to ``<out>/rank<r>.json``."""

    def __init__(self, out: str) -> None:
        self.out = out
        self.indices: dict[int, list[int]] = {}
        self.local_losses: list[float] = []

    def on_train_batch_start(self, trainer: Trainer, pl_module: LightningModule, batch: Any, batch_idx: int) -> None:
        self.indices.setdefault(trainer.current_epoch, []).extend(batch["index"].tolist())

    def on_train_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        self.local_losses.append(float(outputs["loss"]))

    def on_fit_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
        record = {
            "rank": trainer.global_rank,
            "world": trainer.world_size,
            "strategy": type(trainer.strategy).__name__,
            "backend": torch.distributed.get_backend() if torch.distributed.is_initialized() else None,
            "indices": self.indices,
            "train_size": len(trainer.datamodule.train_dataset),
            "local_losses": self.local_losses,
            "metrics": metrics,
        }
        Path(self.out, f"rank{trainer.global_rank}.json").write_text(json.dumps(record))


# ------------------------------------------------------------------------------------------ the runs

CONFIG = """
seed_everything: 0
trainer:
  accelerator: cpu
  max_epochs: 2
  log_every_n_steps: 1
  enable_progress_bar: false
  enable_model_summary: false
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args: {{save_dir: "{root}", name: logs}}
  callbacks:
    - class_path: test_ddp.RecordCallback
      init_args: {{out: "{root}"}}
    - class_path: fourierpc.callbacks.RolloutCallback
      init_args:
        envs: [{{name: "test_ddp:SeedLogEnv", log: "{root}/resets.txt"}}]
        every_n_epochs: 1
        episodes_per_task: 5
        seed: 100
        save_visual: false
        print_table: false
model:
  class_path: fourierpc.policy.DiffusionPolicy
  init_args:
    encoder:
      class_path: DP3
      init_args:
        point_features: {{class_path: FourierFeatures, init_args: {{num_bands: 2}}}}
        hidden_dims: [16]
        token_dim: 16
    # goals given here: a vocabulary set later by DiffusionPolicy.setup leaves the EMA copy's goal table
    # trainable, which DDP rejects as an unused parameter (reported to the policy's owner)
    goal_encoder: {{class_path: LearnedGoalEmbedding, init_args: {{dim: 8, goals: ["go left", "go right"]}}}}
    embed_dim: 16
    num_blocks: 1
    num_heads: 2
    num_steps: 2
data:
  class_path: test_ddp.IndexedDataModule
  init_args: {{cache_dir: "{cache}"}}
"""


def _launch(root: Path, cache: Path, devices: int) -> subprocess.Popen:
    root.mkdir(parents=True)
    cfg = root / "config.yaml"
    cfg.write_text(CONFIG.format(root=root, cache=cache))
    args = [sys.executable, "-m", "fourierpc", "fit", "--config", str(cfg), f"--trainer.devices={devices}",
            f"--trainer.default_root_dir={root}"]  # fmt: skip
    if devices > 1:
        args.append("--trainer.strategy=ddp")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), str(REPO), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}  # fmt: skip
    log = open(root / "out.log", "w")  # noqa: SIM115 - closed with the process below
    return subprocess.Popen(args, cwd=root, env=env, stdout=log, stderr=subprocess.STDOUT)


def _wait(proc: subprocess.Popen, root: Path, timeout: float) -> None:
    try:
        rc = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(f"fourierpc fit in {root} timed out after {timeout} s:\n{(root / 'out.log').read_text()[-4000:]}")
    if rc != 0:
        pytest.fail(f"fourierpc fit in {root} exited with {rc}:\n{(root / 'out.log').read_text()[-4000:]}")


def _checkpoint(root: Path) -> dict[str, Any]:
    found = sorted(root.glob("logs/version_*/checkpoints/*.ckpt"))
    assert len(found) == 1, f"expected one checkpoint under {root}, found {found}"
    return torch.load(found[0], map_location="cpu", weights_only=False)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("ddp")
    cache = base / "cache"
    dm = IndexedDataModule(str(cache))
    dm.prepare_data()  # built once here, so both runs read the same cache
    procs = {"ddp": _launch(base / "ddp", cache, 2), "single": _launch(base / "single", cache, 1)}
    for name, proc in procs.items():
        _wait(proc, base / name, timeout=300)
    return {name: base / name for name in procs}


@pytest.mark.slow
def test_ranks_see_disjoint_data_that_covers_the_split(runs: dict[str, Path]) -> None:
    recs = [json.loads((runs["ddp"] / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [r["rank"] for r in recs] == [0, 1] and all(r["world"] == 2 for r in recs)
    assert recs[0]["strategy"] == "DDPStrategy" and recs[0]["backend"] == "gloo"
    size = recs[0]["train_size"]
    assert size % 2 == 0  # no padding duplicates from DistributedSampler
    for epoch in ("0", "1"):
        a, b = (r["indices"][epoch] for r in recs)
        assert len(a) == len(b) == size // 2
        assert not set(a) & set(b), f"epoch {epoch}: ranks share samples {sorted(set(a) & set(b))}"
        assert sorted(a + b) == list(range(size))
    assert recs[0]["indices"]["0"] != recs[0]["indices"]["1"]  # reshuffled per epoch (sampler.set_epoch)
    single = json.loads((runs["single"] / "rank0.json").read_text())
    assert single["world"] == 1 and sorted(single["indices"]["0"]) == list(range(size))


@pytest.mark.slow
def test_synced_metrics_are_equal_on_both_ranks(runs: dict[str, Path]) -> None:
    recs = [json.loads((runs["ddp"] / f"rank{r}.json").read_text()) for r in (0, 1)]
    m0, m1 = recs[0]["metrics"], recs[1]["metrics"]
    for key in ("train/loss", "val/loss", "val/action_mse", "rollout/success_mean", "rollout/reach/length"):
        assert key in m0, f"{key} not logged (have {sorted(m0)})"
        assert m0[key] == pytest.approx(m1[key], rel=1e-6), key
    # the synced step loss is the mean over ranks of the local losses of the last step, which differ
    last = [r["local_losses"][-1] for r in recs]
    assert last[0] != pytest.approx(last[1], rel=1e-4)
    assert m0["train/loss"] == pytest.approx(sum(last) / 2, rel=1e-5)


@pytest.mark.slow
def test_rollouts_are_split_across_ranks_not_duplicated(runs: dict[str, Path]) -> None:
    lines = [tuple(int(v) for v in ln.split()) for ln in (runs["ddp"] / "resets.txt").read_text().splitlines()]
    seeds = list(range(100, 105))
    evaluations = 2  # after each of the 2 epochs; the fit-end evaluation reuses the last one (same step)
    counts = Counter(seed for _, seed in lines)
    assert counts == Counter({s: evaluations for s in seeds}), counts
    by_rank = {r: sorted({s for rank, s in lines if rank == r}) for r in (0, 1)}
    assert by_rank == {0: [100, 102, 104], 1: [101, 103]}
    rollouts = sorted((runs["ddp"] / "logs" / "version_0" / "rollouts").glob("*.json"))
    assert [p.name for p in rollouts] == ["epoch=0000_test_ddp_SeedLogEnv.json", "epoch=0001_test_ddp_SeedLogEnv.json"]
    assert sorted(e.seed for e in read_results(rollouts[-1]).episodes) == seeds


@pytest.mark.slow
def test_ddp_checkpoint_has_the_single_process_structure(runs: dict[str, Path]) -> None:
    ddp, single = _checkpoint(runs["ddp"]), _checkpoint(runs["single"])
    assert set(ddp) == set(single)
    shapes = {k: tuple(v.shape) for k, v in ddp["state_dict"].items()}
    assert shapes == {k: tuple(v.shape) for k, v in single["state_dict"].items()}
    assert any(k.startswith("ema_model.") for k in shapes) and not any(k.startswith("module.") for k in shapes)
    (opt_d,), (opt_s,) = ddp["optimizer_states"], single["optimizer_states"]
    assert [len(g["params"]) for g in opt_d["param_groups"]] == [len(g["params"]) for g in opt_s["param_groups"]]
    assert {i: {k: tuple(v.shape) for k, v in s.items()} for i, s in opt_d["state"].items()} == {
        i: {k: tuple(v.shape) for k, v in s.items()} for i, s in opt_s["state"].items()
    }
    # each rank took half the optimiser steps of the single process (same global batch per rank)
    assert ddp["global_step"] * 2 == single["global_step"]
    assert ddp["callbacks"].keys() == single["callbacks"].keys()
    from fourierpc.policy import load

    found = sorted(runs["ddp"].glob("logs/version_*/checkpoints/*.ckpt"))
    policy = load(found[0])
    assert policy.action_dim == 2
