"""Tests of RolloutCallback with a real Trainer: tiny point-reaching env, then the precision env and a real DiffusionPolicy."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from types import SimpleNamespace

import lightning.pytorch as pl
import numpy as np
import pytest
import torch
from lightning.pytorch.loggers import CSVLogger
from test_evaluate import GreedyPolicy, steps_to_reach
from torch import nn
from torch.utils.data import DataLoader

from fourierpc.callbacks import RolloutCallback, save_episode_animation
from fourierpc.sim.results import read_results

REACH = "test_evaluate:PointReachEnv"


class TinyModule(pl.LightningModule):
    """A module with ``deployable()`` returning the scripted greedy policy."""

    def __init__(self) -> None:
        super().__init__()
        self.layer = nn.Linear(1, 1)
        self.policy = GreedyPolicy()
        self.method = "Greedy+FF"
        self.modes: list[bool] = []

    def deployable(self) -> GreedyPolicy:
        self.modes.append(self.training)
        return self.policy

    def training_step(self, batch, batch_idx):
        return self.layer(batch).pow(2).sum()

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.01)


def _loader() -> DataLoader:
    return DataLoader(torch.ones(2, 1), batch_size=1)


def _trainer(tmp_path, callback: RolloutCallback, max_epochs: int) -> pl.Trainer:
    return pl.Trainer(
        max_epochs=max_epochs,
        logger=CSVLogger(tmp_path, name="run", version=0),
        callbacks=[callback],
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        log_every_n_steps=1,
        accelerator="cpu",
        devices=1,
    )


def _csv_metrics(path) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    with open(path) as f:
        for row in csv.DictReader(f):
            for k, v in row.items():
                if v not in ("", None):
                    out.setdefault(k, []).append(float(v))
    return out


def test_callback_logs_writes_and_survives_broken_envs(tmp_path, capsys) -> None:
    envs = [
        {"name": REACH},
        {"name": REACH, "task": "reach2", "reset_error_seeds": [11]},
        "no_such_env",
    ]
    cb = RolloutCallback(envs, every_n_epochs=2, episodes_per_task=3, seed=10, num_envs=2)
    assert cb.labels == ["test_evaluate_PointReachEnv-0", "test_evaluate_PointReachEnv-1", "no_such_env"]
    trainer = _trainer(tmp_path, cb, max_epochs=4)
    module = TinyModule()
    with pytest.warns(UserWarning, match="'no_such_env' could not be built"):
        trainer.fit(module, _loader())
    # training went on to the end; evaluations after epochs 2 and 4, the final one reused
    assert trainer.global_step == 8
    assert [h["tag"] for h in cb.history] == ["epoch=0001", "epoch=0003"]
    assert module.modes == [True, True] and module.training
    reach_len = float(np.mean([steps_to_reach(s) for s in (10, 11, 12)]))
    expected = {
        "rollout/reach/success": 1.0,
        "rollout/reach/length": reach_len,
        "rollout/reach2/success": 2 / 3,
        "rollout/reach2/errors": 1.0,
        "rollout/no_such_env/success": 0.0,
        "rollout/no_such_env/errors": 3.0,
        "rollout/success_mean": (1.0 + 2 / 3 + 0.0) / 3,
    }
    for key, value in expected.items():
        assert cb.history[-1]["metrics"][key] == pytest.approx(value), key
        assert float(trainer.callback_metrics[key]) == pytest.approx(value, rel=1e-6), key
    logged = _csv_metrics(tmp_path / "run" / "version_0" / "metrics.csv")
    assert logged["rollout/success_mean"] == pytest.approx([expected["rollout/success_mean"]] * 2)
    assert logged["epoch"][:2] == [1.0, 3.0]
    # files of each evaluation: JSON per env, an animation per env that ran, one plotly.min.js
    folder = tmp_path / "run" / "version_0" / "rollouts"
    names = sorted(p.name for p in folder.iterdir())
    assert "plotly.min.js" in names
    for tag in ("epoch=0001", "epoch=0003"):
        for label in cb.labels:
            assert f"{tag}_{label}.json" in names
        assert f"{tag}_test_evaluate_PointReachEnv-0.html" in names
        assert f"{tag}_no_such_env.html" not in names
    res = read_results(folder / "epoch=0003_test_evaluate_PointReachEnv-1.json")
    assert res.env == REACH and res.env_kwargs == {"task": "reach2", "reset_error_seeds": [11]}
    assert res.method == "Greedy+FF" and res.extra["global_step"] == 8
    assert res.checkpoint == str((Path(trainer.default_root_dir) / "checkpoints" / "step=8").resolve())
    # the fit-end files are what `fourierpc report` reads: one training seed (the run), one checkpoint
    from fourierpc.analysis.report import collect_success, load_rollout

    success, _ = collect_success([load_rollout(folder / "epoch=0003_test_evaluate_PointReachEnv-1.json")])
    assert success["Greedy+FF"]["reach2"].shape == (1, 1, 3)
    assert [(e.seed, e.success) for e in res.episodes] == [(10, True), (11, False), (12, True)]
    assert "reset exploded for seed 11" in res.episodes[1].error
    broken = read_results(folder / "epoch=0003_no_such_env.json")
    assert all("unknown env 'no_such_env'" in e.error for e in broken.episodes)
    html = (folder / "epoch=0001_test_evaluate_PointReachEnv-0.html").read_text()
    assert 'src="plotly.min.js"' in html and "step 0" in html
    # fit-end table
    out = capsys.readouterr().out
    assert "Rollout success (epoch=0003, step 8, 3 episodes per env)" in out
    assert any(line.split()[:4] == ["reach2", "3", "2", "0.667"] for line in out.splitlines())


def test_fit_end_evaluation_when_epochs_do_not_align(tmp_path) -> None:
    cb = RolloutCallback([{"name": REACH}], every_n_epochs=0, episodes_per_task=2, print_table=False)
    trainer = _trainer(tmp_path, cb, max_epochs=1)
    trainer.fit(TinyModule(), _loader())
    assert [h["tag"] for h in cb.history] == ["final"]
    logged = _csv_metrics(tmp_path / "run" / "version_0" / "metrics.csv")
    assert logged["rollout/reach/success"] == [1.0]
    assert (tmp_path / "run" / "version_0" / "rollouts" / "final_test_evaluate_PointReachEnv.json").is_file()


def test_rank_split_and_state_dict(tmp_path) -> None:
    cb = RolloutCallback([{"name": REACH}], episodes_per_task=5, seed=0, save_visual=False)
    policy = GreedyPolicy()
    module = SimpleNamespace(training=False, train=lambda mode: None, deployable=lambda: policy, method=None)
    trainer = SimpleNamespace(log_dir=str(tmp_path), global_rank=1, world_size=2, current_epoch=0, global_step=3)
    metrics = cb.run_evaluation(trainer, module, tag="t")  # type: ignore[arg-type]
    # rank 1 of 2 runs episodes 1 and 3 only (no process group: nothing to gather) and writes nothing
    assert [e.episode for e in cb.last_results[0].episodes] == [1, 3]
    assert [e.length for e in cb.last_results[0].episodes] == [steps_to_reach(1), steps_to_reach(3)]
    assert metrics["rollout/reach/success"] == 1.0 and cb.last_files == [] and not list(tmp_path.iterdir())
    fresh = RolloutCallback([{"name": REACH}])
    fresh.load_state_dict(cb.state_dict())
    assert fresh.history == cb.history


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="non-empty list"):
        RolloutCallback("precision")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="'name'"):
        RolloutCallback([{"clearance": 1.0}])
    with pytest.raises(ValueError, match="episodes_per_task"):
        RolloutCallback(["precision"], episodes_per_task=0)


def test_animation_file(tmp_path) -> None:
    frames = [np.random.default_rng(i).normal(size=(50, 3)).astype(np.float32) for i in range(100)]
    path = save_episode_animation(frames, tmp_path / "a.html", title="demo", max_frames=10)
    html = path.read_text()
    assert html.count('"name":"step ') == 10 and '"name":"step 99"' in html
    assert (tmp_path / "plotly.min.js").stat().st_size > 1_000_000
    with pytest.raises(ValueError, match="frame 1 has shape"):
        save_episode_animation([np.zeros((3, 3)), np.zeros((3, 2))], tmp_path / "b.html")


@pytest.mark.slow
def test_ddp_spawn_splits_and_gathers(tmp_path) -> None:
    cb = RolloutCallback([{"name": REACH}], every_n_epochs=1, episodes_per_task=5, seed=20, save_visual=False)
    trainer = pl.Trainer(
        max_epochs=1,
        logger=CSVLogger(tmp_path, name="run", version=0),
        callbacks=[cb],
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        log_every_n_steps=1,
        accelerator="cpu",
        devices=2,
        strategy="ddp_spawn",
    )
    trainer.fit(TinyModule(), _loader())
    res = read_results(tmp_path / "run" / "version_0" / "rollouts" / "epoch=0000_test_evaluate_PointReachEnv.json")
    assert [e.seed for e in res.episodes] == list(range(20, 25))
    assert [e.length for e in res.episodes] == [steps_to_reach(s) for s in range(20, 25)]
    assert all(e.success for e in res.episodes)


@pytest.mark.slow
def test_real_diffusion_policy_on_precision_env(tmp_path) -> None:
    from _tiny import GOALS, TinyDataModule, TinyEncoder

    from fourierpc.goals import LearnedGoalEmbedding
    from fourierpc.integrations.precision import PrecisionEnv
    from fourierpc.policy import DiffusionPolicy

    goals = [*GOALS, *PrecisionEnv().goals]
    model = DiffusionPolicy(
        encoder=TinyEncoder(),
        goal_encoder=LearnedGoalEmbedding(goals=goals, dim=16),
        action_dim=4,
        proprio_dim=5,
        horizon=4,
        embed_dim=32,
        num_blocks=1,
        num_heads=2,
        num_steps=2,
    )
    dm = TinyDataModule(action_dim=4, proprio_dim=5, horizon=4)
    cb = RolloutCallback(["precision"], every_n_epochs=1, episodes_per_task=2, max_steps=3, num_envs=2)
    trainer = _trainer(tmp_path, cb, max_epochs=1)
    trainer.fit(model, datamodule=dm)
    res = read_results(tmp_path / "run" / "version_0" / "rollouts" / "epoch=0000_precision.json")
    assert [(e.seed, e.length, e.error) for e in res.episodes] == [(0, 3, None), (1, 3, None)]
    assert all(e.goal in goals for e in res.episodes)
    assert math.isfinite(cb.history[0]["metrics"]["rollout/precision/length"])
    assert (tmp_path / "run" / "version_0" / "rollouts" / "epoch=0000_precision.html").is_file()


def test_json_method_defaults_to_the_encoder_label() -> None:
    from fourierpc.callbacks.rollout import _method_of

    encoder = {
        "class_path": "fourierpc.encoders.PointPatch",
        "init_args": {"point_features": {"class_path": "fourierpc.features.FourierFeatures"}},
    }
    assert _method_of(SimpleNamespace(method=None, hparams={"encoder": encoder})) == "PointPatch+FF"
    assert _method_of(SimpleNamespace(method="Mine", hparams={"encoder": encoder})) == "Mine"
    assert _method_of(SimpleNamespace(hparams={})) is None


def test_envs_null_takes_the_datamodules_tasks() -> None:
    """``envs: null`` evaluates what the data trains on; a datamodule without ``eval_envs`` is a clear error."""

    class _Data:
        env_name = None

        def eval_envs(self):
            return [{"name": "precision", "clearance": 0.006}, {"name": "precision", "clearance": 0.008}]

    cb = RolloutCallback(envs=None, every_n_epochs=0)
    assert cb.envs == []
    cb.setup(SimpleNamespace(datamodule=_Data()), None, "fit")
    assert [e["clearance"] for e in cb.envs] == [0.006, 0.008] and cb.labels == ["precision-0", "precision-1"]
    with pytest.raises(ValueError, match="has no eval_envs"):
        RolloutCallback(envs=None).setup(SimpleNamespace(datamodule=object()), None, "fit")


def test_labels_name_the_task_of_multi_task_simulators() -> None:
    pytest.importorskip("mani_skill")
    cb = RolloutCallback(
        envs=[{"name": "maniskill", "env_id": "PushCube-v1"}, {"name": "maniskill", "env_id": "RollBall-v1"}]
    )
    assert cb.labels == ["maniskill-PushCube-v1", "maniskill-RollBall-v1"]
