"""Every shipped config runs ``fourierpc fit`` with tiny overrides (torchgeo's configs-as-smoke-tests).

The shipped YAML cannot drift from the code: each config is parsed by the real CLI and trained for one
``fast_dev_run`` batch on small data made here. Only sizes are overridden (and the frozen CLIP goal encoder,
whose weights need the internet, is swapped for a learned table).
"""

from __future__ import annotations

import pytest

from fourierpc.cli.main import list_configs, main

TINY_MODEL = ["--model.init_args.embed_dim=32", "--model.init_args.num_blocks=1", "--model.init_args.num_heads=2"]
TINY_TRAINER = ["--trainer.fast_dev_run=1", "--trainer.accelerator=cpu", "--trainer.callbacks=null"]
ENCODER = {
    "PointPatch": ["num_patches=8", "patch_size=8", "token_dim=32", "depth=1", "num_heads=2", "pointnet_width=16"],
    "DP3": ["hidden_dims=[16, 32]", "token_dim=32"],
    "PCM": ["num_patches=8", "patch_size=8", "token_dim=32", "pointnet_width=16"],
    "NoObservation": ["token_dim=32"],
}


def _encoder_args(config: str) -> list[str]:
    name = "DP3" if "dp3" in config else "PCM" if "pcm" in config else "PointPatch"
    name = "NoObservation" if "oracle" in config else name
    return [f"--model.init_args.encoder.init_args.{a}" for a in ENCODER[name]]


PRECISION = [c for c in list_configs() if c.startswith("precision")]


@pytest.mark.parametrize("config", PRECISION)
def test_precision_configs_train_one_batch(config, tmp_path_factory, monkeypatch):
    cache = tmp_path_factory.getbasetemp() / "precision-cache"  # shared: demos are made once per settings
    monkeypatch.chdir(tmp_path_factory.mktemp("run"))
    args = [
        "fit",
        "--config",
        config,
        *TINY_MODEL,
        *TINY_TRAINER,
        *_encoder_args(config),
        "--data.init_args.num_demos=3",
        "--data.init_args.batch_size=4",
        "--data.init_args.num_workers=0",
        f"--data.init_args.cache_dir={cache}",
    ]
    assert main(args) is None
    assert (cache).exists()


@pytest.mark.parametrize(
    "config",
    [
        "maniskill.yaml",
        "maniskill_quick.yaml",
        "maniskill_quick_noff.yaml",
        "maniskill_laptop.yaml",
        "maniskill_laptop_noff.yaml",
    ],
)
def test_maniskill_configs_train_one_batch(config, tmp_path, monkeypatch):
    from test_data_maniskill import write_task_replays

    write_task_replays(tmp_path / "demos")  # the four tasks, where `fourierpc demos maniskill --env all` puts them
    monkeypatch.chdir(tmp_path)
    args = [
        "fit",
        "--config",
        config,
        *TINY_MODEL,
        *TINY_TRAINER,
        *_encoder_args("maniskill"),
        "--model.init_args.goal_encoder=LearnedGoalEmbedding",
        f"--data.init_args.root={tmp_path / 'demos'}",
        f"--data.init_args.cache_dir={tmp_path / 'cache'}",
        "--data.init_args.batch_size=4",
        "--data.init_args.num_workers=0",
    ]
    assert main(args) is None


@pytest.mark.parametrize("config", ["robocasa.yaml", "robocasa_8.yaml"])
def test_robocasa_configs_train_one_batch(config, tmp_path, monkeypatch):
    from test_data_robocasa import write_task_demos

    from fourierpc.integrations.robosuite import ROBOCASA_TASKS

    write_task_demos(tmp_path / "demos", ROBOCASA_TASKS)  # tiny files with depth, where `tasks` looks
    monkeypatch.chdir(tmp_path)
    args = [
        "fit",
        "--config",
        config,
        *TINY_MODEL,
        *TINY_TRAINER,
        *_encoder_args("robocasa"),
        "--model.init_args.goal_encoder=LearnedGoalEmbedding",
        f"--data.init_args.root={tmp_path / 'demos'}",
        f"--data.init_args.cache_dir={tmp_path / 'cache'}",
        "--data.init_args.batch_size=2",
        "--data.init_args.num_workers=0",
    ]
    assert main(args) is None


def test_every_shipped_run_config_is_covered():
    # each has a test above
    covered = set(PRECISION) | {
        "maniskill.yaml",
        "maniskill_quick.yaml",
        "maniskill_quick_noff.yaml",
        "maniskill_laptop.yaml",
        "maniskill_laptop_noff.yaml",
        "robocasa.yaml",
        "robocasa_8.yaml",
        "real.yaml",
    }
    runnable = {c for c in list_configs() if not c.startswith("encoders/")}
    assert runnable <= covered, runnable - covered


def test_real_config_trains_one_batch(tmp_path, monkeypatch):
    from test_data_real import make_folder

    rec = make_folder(tmp_path / "rec", episodes=2, frames=3)
    monkeypatch.chdir(tmp_path)
    args = [
        "fit",
        "--config",
        "real.yaml",
        *TINY_MODEL,
        *TINY_TRAINER,
        f"--data.init_args.recording_dir={rec}",
        f"--data.init_args.cache_dir={tmp_path / 'cache'}",
        "--data.init_args.image_size=32",
        "--data.init_args.batch_size=2",
        "--data.init_args.num_workers=0",
    ]
    assert main(args) is None


def _task_of(spec) -> str:
    """The task an env spec evaluates: ``env_id`` (ManiSkill), ``env_name`` (robosuite, RoboCasa) or the name."""
    if isinstance(spec, str):
        return spec
    return str(spec.get("env_id") or spec.get("env_name") or spec["name"])


@pytest.mark.parametrize("config", sorted(c for c in list_configs() if not c.startswith("encoders/")))
def test_every_shipped_config_evaluates_the_tasks_it_trains_on(config, tmp_path, monkeypatch):
    """The set of tasks a config's rollouts evaluate equals the set its data trains on (issue: paper runs)."""
    from fourierpc.callbacks import RolloutCallback
    from fourierpc.cli.main import FourierCLI

    monkeypatch.chdir(tmp_path)
    args = ["--config", config, "--model.init_args.goal_encoder=LearnedGoalEmbedding"]
    if config == "real.yaml":
        from test_data_real import make_folder

        args.append(f"--data.init_args.recording_dir={make_folder(tmp_path / 'rec', episodes=1, frames=2)}")
    elif config.startswith("maniskill"):  # tiny demos where the config looks (its default root)
        from test_data_maniskill import write_task_replays

        write_task_replays(tmp_path / "data" / "maniskill", num_eps=1)
    elif config.startswith("robocasa"):
        from test_data_robocasa import write_task_demos

        from fourierpc.integrations.robosuite import ROBOCASA_TASKS

        write_task_demos(tmp_path / "data" / "robocasa", ROBOCASA_TASKS)
    cli = FourierCLI(args, run=False)
    dm = cli.datamodule
    rollouts = [c for c in cli.trainer.callbacks if isinstance(c, RolloutCallback)]
    if not hasattr(dm, "train_tasks"):  # a real-robot recording: nothing to simulate
        assert not rollouts, f"{config}: rollouts without a simulator for the data"
        return
    trained = set(dm.train_tasks())
    assert rollouts, f"{config}: no RolloutCallback"
    for cb in rollouts:
        specs = cb.envs if cb.envs else dm.eval_envs()  # envs: null takes the datamodule's tasks
        assert {_task_of(s) for s in specs} == trained, config
