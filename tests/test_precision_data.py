"""PrecisionDataModule and ``fourierpc demos precision``: generation, stamping, replay, batches."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from fourierpc.cli.main import main
from fourierpc.data import EpisodeCache
from fourierpc.integrations.precision import goal_texts
from fourierpc.integrations.precision.datamodule import (
    EVAL_SEED_LIMIT,
    PrecisionDataModule,
    default_cache_root,
    demo_seeds,
)
from fourierpc.sim import make_env


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> PrecisionDataModule:
    path = tmp_path_factory.mktemp("precision") / "cache"
    dm = PrecisionDataModule(num_demos=4, cache_dir=str(path), num_workers=0, batch_size=8, horizon=6, progress=False)
    dm.prepare_data()
    dm.setup()
    return dm


def test_dims_known_before_the_cache_exists(tmp_path) -> None:
    dm = PrecisionDataModule(num_demos=3, cache_dir=str(tmp_path / "none"))
    assert (dm.action_dim, dm.proprio_dim, dm.target_dim) == (4, 5, 0)
    assert not os.path.exists(tmp_path / "none")


def test_cache_is_built_stamped_and_reused(built: PrecisionDataModule) -> None:
    cache = EpisodeCache(built.cache_dir)
    assert cache.num_episodes == 4
    assert cache.params["env"]["clearance"] == 0.004 and cache.params["num_demos"] == 4
    assert cache.params["preprocessing"]["voxel_size"] == 0.005
    assert EpisodeCache.is_valid(built.cache_dir, built.cache_params())
    # Goals cycle through the slots; every demonstration succeeded.
    assert cache.goals == [goal_texts(3)[i % 3] for i in range(4)]
    assert all(cache.episode(i)["meta"]["success"] for i in range(4))
    stamp = os.path.getmtime(os.path.join(built.cache_dir, "manifest.json"))
    built.prepare_data()  # matching stamp: nothing rebuilt
    assert os.path.getmtime(os.path.join(built.cache_dir, "manifest.json")) == stamp


def test_replaying_the_expert_reproduces_the_cached_episode(built: PrecisionDataModule) -> None:
    """Frames are what the env showed along the executed (perturbed) actions; labels are the clean ones."""
    cache = EpisodeCache(built.cache_dir)
    env = make_env(built.env_name, **built.eval_env_kwargs())
    for i in (0, 3):
        meta = cache.episode(i)["meta"]
        obs = env.reset(seed=meta["seed"], goal_index=meta["goal_index"])
        assert env.goal == cache.goals[i]
        rng = np.random.default_rng([int(meta["seed"]), 0x5EED])  # run_expert's generator
        style = built.expert.begin(env, rng)
        acts, prop = cache.actions(i), cache.proprio(i)
        info = {}
        perturbed = 0
        for t in range(len(acts)):
            frame = cache.frame(i, t)
            assert np.abs(frame["proprio"] - obs.proprio[0].numpy()).max() < 1e-6
            assert frame["points"].shape == tuple(obs.points[0].shape)
            assert np.abs(frame["points"] - obs.points[0].numpy()).max() < 1e-4  # 0.1 mm quantisation
            assert np.allclose(prop[t], obs.proprio[0].numpy(), atol=1e-6)
            executed, label = built.expert.act_and_label(env, rng, style)
            np.testing.assert_allclose(acts[t], label, atol=1e-7)
            perturbed += int(not np.allclose(executed, label))
            obs, _, terminated, _, info = env.step(executed)
        assert info["success"] and terminated
        assert perturbed > 0  # DART-style: the executed actions carry the noise, the labels do not


def test_batches_and_statistics(built: PrecisionDataModule) -> None:
    batch = next(iter(built.train_dataloader()))
    assert batch["actions"].shape[1:] == (6, 4)
    assert batch["obs"].proprio.shape[1] == 5 and batch["obs"].points.shape[-1] == 3
    assert set(batch["goal"]) <= set(goal_texts(3)) and set(batch["task"]) == {"precision"}
    stats = built.normalization_stats()
    assert torch.all(stats["action_max"] <= torch.tensor([0.01, 0.01, 0.01, 0.08]) + 1e-6)
    assert torch.all(stats["action_min"] < 0)
    assert built.eval_goals == goal_texts(3)


def test_stamp_and_default_folder_follow_parameters(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("FOURIERPC_CACHE_DIR", str(tmp_path / "root"))
    assert default_cache_root() == tmp_path / "root"
    a = PrecisionDataModule(num_demos=10)
    b = PrecisionDataModule(num_demos=10, clearance=0.01)
    c = PrecisionDataModule(num_demos=10, seed=1)
    assert a.cache_dir.startswith(str(tmp_path / "root" / "precision-"))
    assert len({a.cache_dir, b.cache_dir, c.cache_dir}) == 3
    assert a.cache_dir == PrecisionDataModule(num_demos=10).cache_dir
    assert b.eval_env_kwargs()["clearance"] == 0.01
    d = PrecisionDataModule(num_demos=10, miss_prob=0.5, miss_range=[0.002, 0.008])  # a list, as YAML gives it
    assert d.expert.miss_range == (0.002, 0.008) and d.expert.miss_prob == 0.5
    assert d.cache_dir != PrecisionDataModule(num_demos=10, miss_prob=0.5).cache_dir  # the expert is stamped
    assert d.eval_envs() == [{"name": "precision", **d.eval_env_kwargs()}] and d.train_tasks() == ["precision"]
    with pytest.raises(ValueError, match="unknown keys"):
        PrecisionDataModule(env_overrides={"nope": 1})


def test_demo_seeds_never_collide_with_eval_seeds() -> None:
    seeds = demo_seeds(50, 0) + demo_seeds(50, 1)
    assert len(set(seeds)) == 100 and min(seeds) >= EVAL_SEED_LIMIT
    with pytest.raises(ValueError, match="num_demos"):
        demo_seeds(0, 0)


def test_demos_cli(tmp_path, capsys) -> None:
    out = tmp_path / "demos"
    assert main(["demos", "precision", "--num", "2", "--out", str(out), "--quiet", "--clearance", "0.006"]) == 0
    printed = capsys.readouterr().out
    assert "wrote 2 precision demos" in printed and str(out) in printed
    assert EpisodeCache(out).params["env"]["clearance"] == 0.006
    assert main(["demos", "precision", "--num", "2", "--out", str(out), "--quiet", "--clearance", "0.006"]) == 0
    assert "found 2" in capsys.readouterr().out
    assert main(["demos", "nope"]) == 2
    assert main(["demos"]) == 0 and "precision" in capsys.readouterr().out


def test_datamodule_defaults_match_the_env_defaults() -> None:
    from fourierpc.integrations.precision import PrecisionConfig, PrecisionEnv

    dm = PrecisionDataModule(cache_dir="unused")
    assert dm.env_config == PrecisionConfig()
    assert PrecisionEnv(**dm.eval_env_kwargs()).config == PrecisionConfig()


def _cache_arrays(path: str) -> dict[str, np.ndarray]:
    import h5py

    out: dict[str, np.ndarray] = {}
    with h5py.File(os.path.join(path, "episodes.h5"), "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


def test_demo_workers_give_the_same_cache(tmp_path) -> None:
    # A short step limit makes the expert fail about a third of the time, so replacement seeds are exercised.
    kwargs = dict(num_demos=6, max_episode_steps=40, miss_prob=0.5, progress=False)
    caches = {}
    for workers in (1, 2):
        dm = PrecisionDataModule(cache_dir=str(tmp_path / f"w{workers}"), demo_workers=workers, **kwargs)
        dm.prepare_data()
        caches[workers] = EpisodeCache(dm.cache_dir)
    one, two = caches[1], caches[2]
    assert one.num_episodes == two.num_episodes == 6
    assert [one.episode(i) for i in range(6)] == [two.episode(i) for i in range(6)]
    seeds = [one.episode(i)["meta"]["seed"] for i in range(6)]
    assert max(seeds) > demo_seeds(6, 0)[-1], "no expert failure was replaced: the test lost its point"
    assert [one.episode(i)["meta"]["goal_index"] for i in range(6)] == [0, 1, 2, 0, 1, 2]
    a, b = _cache_arrays(one.path), _cache_arrays(two.path)
    assert sorted(a) == sorted(b) and a
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_demo_workers_default_and_validation(monkeypatch, tmp_path, capsys) -> None:
    from fourierpc.integrations.precision import datamodule

    monkeypatch.setattr(datamodule.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    assert datamodule.default_demo_workers(500) == 4
    assert datamodule.default_demo_workers(17) == 2
    assert datamodule.default_demo_workers(3) == 1
    with pytest.raises(ValueError, match="demo_workers"):
        PrecisionDataModule(num_demos=2, cache_dir="unused", demo_workers=0)
    out = tmp_path / "cli"
    assert main(["demos", "precision", "--num", "2", "--workers", "2", "--out", str(out), "--quiet"]) == 0
    assert "wrote 2 precision demos" in capsys.readouterr().out
