from __future__ import annotations

import gc
import tracemalloc
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from torch import nn

from fourierpc.data import (
    BaseDataModule,
    CorruptCacheError,
    Episode,
    EpisodeCache,
    EpisodeDataset,
    EpisodeWriter,
    split_episodes,
)
from fourierpc.data.episode import POINT_SCALE
from fourierpc.types import Observation


def toy_episode(i: int, t: int, n: int = 40, rng: np.random.Generator | None = None) -> Episode:
    """Frame f of episode i: points all at (i, f, k)/100 with k the point index, actions [i, f]."""
    rng = rng or np.random.default_rng(i)
    pts = []
    for f in range(t):
        m = n + f  # sizes differ between frames
        pts.append(np.stack([np.full(m, i), np.full(m, f), np.arange(m)], 1).astype(np.float32) / 100)
    return Episode(
        points=pts,
        actions=np.stack([np.full(t, i), np.arange(t)], 1).astype(np.float32),
        proprio=rng.normal(size=(t, 3)).astype(np.float32),
        goal=f"goal {i % 3}",
        task=f"task {i % 2}",
        meta={"i": i},
    )


class ToyDataModule(BaseDataModule):
    def __init__(self, cache_dir: str, num_episodes: int = 10, length: int = 6, scale: float = 1.0, **kwargs) -> None:
        super().__init__(cache_dir, **kwargs)
        self.num_episodes = num_episodes
        self.length = length
        self.scale = scale
        self.builds = 0
        self.action_dim = 2
        self.proprio_dim = 3
        self.target_dim = 0

    def cache_params(self) -> dict:
        return {"source": "toy", "n": self.num_episodes, "scale": self.scale}

    def build_cache(self, writer: EpisodeWriter) -> None:
        self.builds += 1
        for i in range(self.num_episodes):
            ep = toy_episode(i, self.length + i % 3)
            ep.points = [p * self.scale for p in ep.points]
            writer.add(ep)


def make_dm(tmp_path: Path, **kwargs) -> ToyDataModule:
    kwargs.setdefault("num_workers", 0)
    dm = ToyDataModule(str(tmp_path / "cache"), **kwargs)
    dm.prepare_data()
    dm.setup("fit")
    return dm


def test_split_is_deterministic_disjoint_and_seeded() -> None:
    tr, va = split_episodes(20, 0.2, seed=3)
    assert (tr, va) == split_episodes(20, 0.2, seed=3)
    assert sorted(tr + va) == list(range(20)) and len(va) == 4
    assert split_episodes(20, 0.2, seed=4) != (tr, va)
    assert split_episodes(3, 0.1, 0)[1] != []  # at least one validation episode
    assert len(split_episodes(1, 0.5, 0)[0]) == 1  # training keeps one
    assert split_episodes(5, 0.0, 0) == ([0, 1, 2, 3, 4], [])
    with pytest.raises(ValueError, match="val_fraction"):
        split_episodes(5, 1.0, 0)


def test_datamodule_split_determinism(tmp_path: Path) -> None:
    a = make_dm(tmp_path, split_seed=7, val_fraction=0.3)
    b = ToyDataModule(str(tmp_path / "cache"), split_seed=7, val_fraction=0.3, num_workers=0)
    b.prepare_data()
    b.setup()
    assert a.train_episodes == b.train_episodes and a.val_episodes == b.val_episodes
    assert len(a.val_episodes) == 3 and not set(a.train_episodes) & set(a.val_episodes)
    assert b.builds == 0  # reused the valid cache


def test_chunks_pad_at_episode_end_and_history_clamps(tmp_path: Path) -> None:
    h, hist = 4, 2
    dm = make_dm(tmp_path, horizon=h, history=hist, val_fraction=0.0)
    ds = dm.train_dataset
    assert len(ds) == sum(dm.cache.episode_lengths)
    k = 0
    for ep in range(dm.cache.num_episodes):
        length = dm.cache.episode_lengths[ep]
        for t in range(length):
            s = ds[k]
            k += 1
            # independent reference: actions are [ep, step]; step clamps at length - 1
            want = np.array([[ep, min(t + j, length - 1)] for j in range(h)], np.float32)
            np.testing.assert_array_equal(s["actions"].numpy(), want)
            frames = [max(t - 1, 0), t]
            for cloud, f in zip(s["points"], frames):
                assert cloud.shape[0] == 40 + f
                np.testing.assert_allclose(cloud[:, 1].numpy(), f / 100, atol=POINT_SCALE)
                np.testing.assert_allclose(cloud[:, 0].numpy(), ep / 100, atol=POINT_SCALE)
            assert s["proprio"].shape == (hist, 3)
            assert s["goal"] == f"goal {ep % 3}" and s["task"] == f"task {ep % 2}"


def test_collate_batch_contract(tmp_path: Path) -> None:
    dm = make_dm(tmp_path, horizon=5, history=2, batch_size=4, val_fraction=0.2)
    batch = next(iter(dm.train_dataloader()))
    obs = batch["obs"]
    assert isinstance(obs, Observation)
    assert obs.points.shape[0] == 8 and obs.points.dtype == torch.float32
    assert obs.lengths.dtype == torch.long and obs.lengths.shape == (8,)
    assert int(obs.lengths.max()) == obs.points.shape[1]
    for b in range(8):  # padding is zeros and only past lengths
        assert torch.all(obs.points[b, obs.lengths[b] :] == 0)
    assert obs.proprio.shape == (8, 3)
    assert obs.rgb is None and obs.point_maps is None and obs.target is None
    assert batch["actions"].shape == (4, 5, 2) and batch["actions"].dtype == torch.float32
    assert len(batch["goal"]) == 4 and len(batch["task"]) == 4


def test_train_shuffles_val_does_not(tmp_path: Path) -> None:
    dm = make_dm(tmp_path, num_episodes=12, batch_size=200, val_fraction=0.25)
    val = next(iter(dm.val_dataloader()))
    order = [(int(a[0, 0]), int(a[0, 1])) for a in val["actions"]]
    assert order == sorted(order)
    torch.manual_seed(0)
    train = next(iter(dm.train_dataloader()))
    order = [(int(a[0, 0]), int(a[0, 1])) for a in train["actions"]]
    assert order != sorted(order) and sorted(order) == sorted(
        (e, t) for e in dm.train_episodes for t in range(dm.cache.episode_lengths[e])
    )


def test_rebuild_on_param_change_and_torn_cache(tmp_path: Path) -> None:
    dm = make_dm(tmp_path)
    assert dm.builds == 1
    same = ToyDataModule(str(tmp_path / "cache"), num_workers=0)
    same.prepare_data()
    assert same.builds == 0
    changed = ToyDataModule(str(tmp_path / "cache"), scale=0.5, num_workers=0)
    changed.prepare_data()
    assert changed.builds == 1
    changed.setup()
    np.testing.assert_allclose(changed.cache.frame(1, 0)["points"][:, 0], 0.5 / 100, atol=POINT_SCALE)
    (tmp_path / "cache" / "manifest.json").unlink()
    torn = ToyDataModule(str(tmp_path / "cache"), scale=0.5, num_workers=0)
    with pytest.raises(CorruptCacheError, match="prepare_data"):
        torn.setup()
    torn.prepare_data()
    assert torn.builds == 1
    torn.setup()


def test_normalization_stats_on_train_split(tmp_path: Path) -> None:
    dm = make_dm(tmp_path, val_fraction=0.3, split_seed=1)
    stats = dm.normalization_stats()
    acts = np.concatenate([toy_episode(i, 6 + i % 3).actions for i in dm.train_episodes])
    prop = np.concatenate([toy_episode(i, 6 + i % 3).proprio for i in dm.train_episodes])
    np.testing.assert_allclose(stats["action_min"].numpy(), acts.min(0))
    np.testing.assert_allclose(stats["action_max"].numpy(), acts.max(0))
    np.testing.assert_allclose(stats["proprio_mean"].numpy(), prop.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats["proprio_std"].numpy(), prop.std(0), rtol=1e-5)
    assert all(v.dtype == torch.float32 for v in stats.values())
    assert stats["action_min"].shape == (2,) and stats["proprio_mean"].shape == (3,)
    # statistics come from the train split only: the maximum episode index seen is a train episode's
    assert stats["action_max"][0] == max(dm.train_episodes)


def test_goals_tasks_and_dims(tmp_path: Path) -> None:
    dm = ToyDataModule(str(tmp_path / "cache"), num_workers=0, val_fraction=0.0)
    assert (dm.action_dim, dm.proprio_dim, dm.target_dim) == (2, 3, 0)  # before prepare_data
    with pytest.raises(RuntimeError, match="setup"):
        _ = dm.goals
    dm.prepare_data()
    dm.setup()
    assert dm.goals == ["goal 0", "goal 1", "goal 2"] and dm.tasks == ["task 0", "task 1"]
    # the base class reads sizes from an existing cache, and explains itself when there is none
    base = BaseDataModule(str(tmp_path / "cache"), num_workers=0)
    assert (base.action_dim, base.proprio_dim, base.target_dim) == (2, 3, 0)
    missing = BaseDataModule(str(tmp_path / "nothing"), num_workers=0)
    with pytest.raises(RuntimeError, match="subclass must define action_dim"):
        _ = missing.action_dim
    with pytest.raises(FileNotFoundError, match="no valid episode cache"):
        missing.prepare_data()
    base.prepare_data()
    base.setup()
    assert len(base.train_dataset) + len(base.val_dataset) == base.cache.num_frames


def test_max_points_subsample(tmp_path: Path) -> None:
    dm = make_dm(tmp_path, max_points=16, val_fraction=0.0)
    full = EpisodeDataset(dm.cache, dm.train_episodes, horizon=2)
    for k in (0, 5, 17):
        s, ref = dm.train_dataset[k], full[k]
        cloud = s["points"][0].numpy()
        assert cloud.shape == (16, 3)
        rows = {tuple(r) for r in ref["points"][0].numpy().tolist()}
        assert all(tuple(r) in rows for r in cloud.tolist()) and len({tuple(r) for r in cloud.tolist()}) == 16
        np.testing.assert_array_equal(cloud, dm.train_dataset[k]["points"][0].numpy())  # deterministic


class AddOne(nn.Module):
    def forward(self, obs: Observation) -> Observation:
        return obs.replace(points=obs.points + 1.0)


def test_train_transform_only_while_training(tmp_path: Path) -> None:
    dm = make_dm(tmp_path, train_transform=AddOne(), batch_size=2)
    batch = next(iter(dm.val_dataloader()))
    original = batch["obs"].points.clone()
    assert dm.on_after_batch_transfer(batch, 0)["obs"].points.equal(original)  # no trainer
    dm.trainer = SimpleNamespace(training=False)
    assert dm.on_after_batch_transfer(batch, 0)["obs"].points.equal(original)
    dm.trainer = SimpleNamespace(training=True)
    out = dm.on_after_batch_transfer(batch, 0)
    assert torch.allclose(out["obs"].points, original + 1.0)
    assert out["actions"] is batch["actions"]


def test_workers_read_the_same_samples(tmp_path: Path) -> None:
    dm = make_dm(tmp_path, num_workers=2, batch_size=8, val_fraction=0.3, persistent_workers=False)
    dm0 = make_dm(tmp_path, num_workers=0, batch_size=8, val_fraction=0.3)
    for a, b in zip(dm.val_dataloader(), dm0.val_dataloader()):
        assert torch.equal(a["obs"].points, b["obs"].points) and torch.equal(a["actions"], b["actions"])


def test_lightning_trainer_runs_with_transform(tmp_path: Path) -> None:
    import lightning.pytorch as pl

    seen = []

    class Probe(pl.LightningModule):
        def __init__(self) -> None:
            super().__init__()
            self.w = nn.Parameter(torch.zeros(1))

        def training_step(self, batch, _):
            seen.append(("train", float(batch["obs"].points[0, 0, 0])))
            return (self.w - batch["actions"].mean()) ** 2

        def validation_step(self, batch, _):
            seen.append(("val", float(batch["obs"].points[0, 0, 0])))

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.1)

    dm = ToyDataModule(str(tmp_path / "cache"), num_workers=0, batch_size=4, train_transform=AddOne(), val_fraction=0.2)
    trainer = pl.Trainer(
        max_steps=2,
        limit_val_batches=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        num_sanity_val_steps=0,
        val_check_interval=2,
    )
    trainer.fit(Probe(), datamodule=dm)
    train_vals = [v for k, v in seen if k == "train"]
    val_vals = [v for k, v in seen if k == "val"]
    assert train_vals and val_vals
    assert all(v >= 0.99 for v in train_vals)  # jittered (+1) clouds; raw coordinates are below 0.2
    assert all(v < 0.5 for v in val_vals)


@pytest.mark.slow
def test_bounded_memory_on_a_larger_set(tmp_path: Path) -> None:
    """Reading every frame of a cache ~6x larger than the allowed peak keeps Python allocations bounded."""
    rng = np.random.default_rng(0)
    n_eps, t, n = 30, 40, 6000
    with EpisodeWriter(tmp_path / "big", {"big": True}) as w:
        for i in range(n_eps):
            pts = [rng.uniform(-1, 1, size=(n, 3)).astype(np.float32) for _ in range(t)]
            w.add(Episode(points=pts, actions=rng.normal(size=(t, 7)).astype(np.float32), goal=str(i)))
    total_float32 = n_eps * t * n * 3 * 4  # 86 MB of float32 points
    cache = EpisodeCache(tmp_path / "big")
    ds = EpisodeDataset(cache, range(n_eps), horizon=16, history=2)
    gc.collect()
    tracemalloc.start()
    count = 0
    for k in range(len(ds)):
        s = ds[k]
        count += s["points"][0].shape[0]
        del s
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert count == n_eps * t * n
    assert peak < total_float32 / 6, f"peak {peak / 1e6:.1f} MB while reading {total_float32 / 1e6:.0f} MB"


def test_memory_frame_puts_the_episodes_first_frame_first(tmp_path: Path) -> None:
    dm = make_dm(tmp_path, horizon=2, history=3, memory_frame=True, val_fraction=0.0)
    ds = dm.train_dataset
    k = 0
    for ep in range(dm.cache.num_episodes):
        for t in range(dm.cache.episode_lengths[ep]):
            s = ds[k]
            k += 1
            # frames 0, t-1, t (the toy cloud of frame f has 40 + f points)
            want = [0, max(t - 1, 0), t]
            assert [int(c.shape[0]) - 40 for c in s["points"]] == want, (ep, t)
            assert s["proprio"].shape == (3, 3)
    with pytest.raises(ValueError, match="memory_frame needs history >= 2"):
        ToyDataModule(str(tmp_path / "cache"), history=1, memory_frame=True)


class CountingDataModule(ToyDataModule):
    """A toy source whose build is slow and leaves one line per build in ``<cache>.builds`` (any process)."""

    def build_cache(self, writer: EpisodeWriter) -> None:
        import os
        import time

        with open(f"{self.cache_dir}.builds", "a") as f:
            f.write(f"{os.getpid()}\n")
        time.sleep(1.5)  # long enough for the other process to arrive while this one builds
        super().build_cache(writer)


_RACER = """
import sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from test_data_module import CountingDataModule
cache, me = sys.argv[2], sys.argv[3]
dm = CountingDataModule(cache, num_episodes=4, num_workers=0)
Path(cache + "." + me + ".ready").touch()
while not Path(cache + ".go").exists():
    time.sleep(0.01)
dm.prepare_data()
dm.setup("fit")
print("episodes", dm.cache.num_episodes, "frames", dm.cache.num_frames, flush=True)
"""


def test_two_processes_build_a_missing_cache_once(tmp_path: Path) -> None:
    """Two fits on one empty cache: one builds it under the lock, the other waits (and says so), then uses it."""
    import subprocess
    import sys
    import time

    cache = tmp_path / "cache"
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _RACER, str(Path(__file__).parent), str(cache), name],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for name in ("a", "b")
    ]
    deadline = time.monotonic() + 240
    while not all((tmp_path / f"cache.{n}.ready").exists() for n in "ab"):  # both imported: start together
        assert time.monotonic() < deadline and all(p.poll() is None for p in procs), [p.communicate() for p in procs]
        time.sleep(0.05)
    (tmp_path / "cache.go").touch()
    outputs = [p.communicate(timeout=240)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    builds = (tmp_path / "cache.builds").read_text().split()
    assert len(builds) == 1, outputs  # built once, by one of the two
    expected = f"episodes 4 frames {sum(6 + i % 3 for i in range(4))}"
    assert all(expected in out for out in outputs), outputs
    waiter = [out for p, out in zip(procs, outputs, strict=True) if str(p.pid) not in builds]
    assert len(waiter) == 1 and "Waiting for another process building the episode cache" in waiter[0], outputs
    assert "another process built" in waiter[0]
    assert EpisodeCache.is_valid(cache) and (tmp_path / ".cache.lock").is_file()
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]  # no build left behind
