"""Runs that are never silently changed or lost: one folder per config, resumes that refuse what they cannot
honour, ``--ckpt_path last`` that finds the newest complete checkpoint, checkpoint writes that leave nothing
behind, and command-line errors that keep their cause. Each case runs ``fourierpc fit`` as a user types it."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import pytest
import torch
import yaml

from fourierpc.cli.main import config_chain, config_dir, list_configs, main
from reliability._helpers import fit_command, fit_config, kill, subprocess_env, wait_for, write_cache

SHIPPED = [name for name in list_configs() if not name.startswith("encoders/")]
CARTESIAN = {"class_path": "fourierpc.features.CartesianFeatures"}


# ------------------------------------------------------------------------------------------ helpers
def _fit(config: Path, *extra: str) -> int | None:
    return main(["fit", "--config", str(config), "--trainer.logger=false", *extra])


def _errors(capsys: pytest.CaptureFixture) -> list[str]:
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return [line for line in err.splitlines() if "error:" in line]


def _config(root: Path, max_steps: int = 4, cartesian: bool = False, **model: Any) -> Path:
    """The reliability suite's tiny fit config (DP3 + Fourier features), optionally with Cartesian features."""
    path = fit_config(root, max_steps=max_steps, every=2)
    config = json.loads(path.read_text())
    init = config["model"]["init_args"]
    if cartesian:
        init["encoder"]["init_args"]["point_features"] = CARTESIAN
    init.update(model)
    path.write_text(json.dumps(config, indent=1))
    return path


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished tiny run (4 steps, checkpoints at steps 2 and 4 and last.ckpt) with its cache."""
    root = tmp_path_factory.mktemp("trained")
    write_cache(root / "cache")
    assert _fit(_config(root)) is None
    assert sorted(p.name for p in (root / "run" / "checkpoints").iterdir()) == [
        "epoch=0-step=2.ckpt",
        "epoch=0-step=4.ckpt",
        "last.ckpt",
    ]
    return root


def _copy(trained: Path, dst: Path) -> Path:
    """The trained run folder and cache copied to ``dst`` (a copied run folder, as a user makes one)."""
    shutil.copytree(trained / "run", dst / "run")
    shutil.copytree(trained / "cache", dst / "cache")
    return dst / "run" / "checkpoints"


# ------------------------------------------------------------------------------ one run, one folder
def _root_dir(name: str) -> str | None:
    root = None
    for path in config_chain(name):
        trainer = (yaml.safe_load(Path(path).read_text()) or {}).get("trainer") or {}
        root = trainer.get("default_root_dir", root)
    return root


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_config_trains_into_its_own_folder(name: str) -> None:
    assert _root_dir(name) == f"runs/{Path(name).stem}"


def test_shipped_run_folders_are_distinct_and_the_checkpoints_follow(capsys: pytest.CaptureFixture) -> None:
    assert len({_root_dir(n) for n in SHIPPED}) == len(SHIPPED)
    with pytest.raises(SystemExit):
        main(["fit", "--config", "precision_noff.yaml", "--print_config"])
    config = yaml.safe_load(capsys.readouterr().out)
    assert config["trainer"]["default_root_dir"] == "runs/precision_noff"
    dirpaths = {cb["init_args"].get("dirpath") for cb in config["trainer"]["callbacks"]}
    assert "runs/precision_noff/checkpoints" in dirpaths


# -------------------------------------------------------------------------- resumes that refuse
def test_fit_into_the_folder_of_another_model_refuses(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    ckpts = _copy(trained, tmp_path)
    before = {p.name: p.read_bytes() for p in ckpts.iterdir()}
    assert _fit(_config(tmp_path, max_steps=8, cartesian=True)) == 2
    (error,) = _errors(capsys)
    assert str(ckpts) in error
    assert "model.init_args.encoder.init_args.point_features.class_path: FourierFeatures vs CartesianFeatures" in error
    assert "--trainer.default_root_dir" in error and "--ckpt_path last" in error
    assert {p.name: p.read_bytes() for p in ckpts.iterdir()} == before  # the run is untouched


def test_fit_with_other_data_into_a_run_folder_refuses(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    _copy(trained, tmp_path)
    assert _fit(_config(tmp_path, max_steps=8), "--data.init_args.horizon=3") == 2
    (error,) = _errors(capsys)
    assert "data.init_args.horizon: 4 vs 3" in error and "model.init_args.horizon: 4 vs 3" in error


def test_a_finished_run_says_so_and_more_steps_train_on(trained: Path, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    ckpts = _copy(trained, tmp_path)
    config = _config(tmp_path, max_steps=4)
    assert _fit(config) == 2
    (error,) = _errors(capsys)
    assert "already reached trainer.max_steps=4" in error and "--trainer.max_steps" in error
    # The way on: more steps. The copied folder's last.ckpt is the one updated (no last-v1.ckpt).
    assert _fit(config, "--trainer.max_steps=6") is None
    assert f"resuming from {ckpts / 'last.ckpt'} (step 4)" in capsys.readouterr().err
    assert sorted(p.name for p in ckpts.iterdir()) == [
        "epoch=0-step=2.ckpt",
        "epoch=0-step=4.ckpt",
        "epoch=0-step=6.ckpt",
        "last.ckpt",
    ]
    assert torch.load(ckpts / "last.ckpt", weights_only=True)["global_step"] == 6


def test_ckpt_path_of_another_config_is_refused(trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_cache(tmp_path / "cache")
    other = trained / "run" / "checkpoints" / "epoch=0-step=2.ckpt"
    assert _fit(_config(tmp_path, max_steps=8, cartesian=True), "--ckpt_path", str(other)) == 2
    (error,) = _errors(capsys)
    assert f"--ckpt_path {other} was trained with other settings" in error
    assert "point_features.class_path: FourierFeatures vs CartesianFeatures" in error
    assert not (tmp_path / "run").exists()


def test_an_override_a_resume_cannot_honour_is_refused(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    _copy(trained, tmp_path)
    config = _config(tmp_path, max_steps=8)
    assert _fit(config, "--model.init_args.lr=1e-6", "--ckpt_path", "last") == 2
    (error,) = _errors(capsys)
    assert "a resume cannot honour model.init_args.lr: 0.001 vs 1e-06" in error
    assert "optimiser" in error and "--trainer.default_root_dir" in error


# --------------------------------------------------------------------------- --ckpt_path last
def test_ckpt_path_last_takes_the_newest_complete_checkpoint(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    ckpts = _copy(trained, tmp_path)
    data = (ckpts / "last.ckpt").read_bytes()
    (ckpts / "last.ckpt").write_bytes(data[: len(data) // 2])  # torn
    os.utime(ckpts / "epoch=0-step=2.ckpt")  # the newest file by time is not the newest checkpoint
    assert _fit(_config(tmp_path, max_steps=6), "--ckpt_path", "last") is None
    err = capsys.readouterr().err
    assert f"resuming from {ckpts / 'epoch=0-step=4.ckpt'} (step 4); skipped last.ckpt" in err
    assert torch.load(ckpts / "last.ckpt", weights_only=True)["global_step"] == 6


def test_ckpt_path_last_without_a_checkpoint_refuses(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_cache(tmp_path / "cache")
    assert _fit(_config(tmp_path), "--ckpt_path", "last") == 2
    (error,) = _errors(capsys)
    assert "--ckpt_path last: no checkpoint in" in error and str(tmp_path / "run" / "checkpoints") in error


def test_a_run_folder_with_only_a_torn_checkpoint_refuses(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    ckpts = _copy(trained, tmp_path)
    data = (ckpts / "last.ckpt").read_bytes()
    for path in ckpts.iterdir():
        path.unlink()
    (ckpts / "last.ckpt").write_bytes(data[:1000])
    assert _fit(_config(tmp_path, max_steps=6)) == 2
    (error,) = _errors(capsys)
    assert "no complete checkpoint to resume from (last.ckpt:" in error and "is not a checkpoint file" in error


class StallInSave(pl.Callback):
    """Block inside the write of ``last.ckpt`` at ``step`` (the second file written then) until killed."""

    def __init__(self, step: int, marker: str) -> None:
        self.step, self.marker, self.saves = step, marker, 0

    def on_save_checkpoint(self, trainer: pl.Trainer, pl_module: pl.LightningModule, checkpoint: dict) -> None:
        """Put an object that stalls when pickled into the second checkpoint written at ``step``."""
        if trainer.global_step == self.step:
            self.saves += 1
            if self.saves == 2:
                checkpoint["stall"] = _Stall(self.marker)


class _Stall:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):  # noqa: ANN204
        Path(self.marker).write_text("stalled")
        time.sleep(120)
        return (str, ())


@pytest.mark.slow
def test_a_killed_checkpoint_write_leaves_nothing_and_the_newest_complete_one_resumes(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    write_cache(tmp_path / "cache")
    marker = tmp_path / "stalled"
    stall = {"class_path": f"{__name__}.StallInSave", "init_args": {"step": 4, "marker": str(marker)}}
    config = fit_config(tmp_path, max_steps=6, every=2, extra_callbacks=[stall])
    env = {**subprocess_env(), "TMPDIR": str(tmp_path / "tmpdir")}
    (tmp_path / "tmpdir").mkdir()
    proc = subprocess.Popen(
        fit_command(config, "--trainer.logger=false"), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    wait_for(marker, proc)
    assert kill(proc, signal.SIGKILL) == -signal.SIGKILL
    ckpts = tmp_path / "run" / "checkpoints"
    partial = [p.name for p in ckpts.iterdir() if p.name.endswith(".ckpt-part")]
    assert len(partial) == 1 and partial[0].startswith(".last.ckpt.")  # staged beside its target ...
    assert list((tmp_path / "tmpdir").iterdir()) == []  # ... never in $TMPDIR
    assert torch.load(ckpts / "last.ckpt", weights_only=True)["global_step"] == 2  # the old one, intact
    assert _fit(fit_config(tmp_path, max_steps=6, every=2), "--ckpt_path", "last") is None
    assert f"resuming from {ckpts / 'epoch=0-step=4.ckpt'} (step 4)" in capsys.readouterr().err
    assert sorted(p.name for p in ckpts.iterdir()) == [
        "epoch=0-step=2.ckpt",
        "epoch=0-step=4.ckpt",
        "epoch=0-step=6.ckpt",
        "last.ckpt",
    ]  # the killed writer's file is gone


# ------------------------------------------------------------------------ errors keep their cause
@pytest.mark.parametrize(
    ("arg", "cause"),
    [
        ("--data.init_args.batch_size=-4", "batch_size must be >= 1, got -4"),
        ("--data.init_args.clearance=0", "clearance must be in (0, 0.05] m, got 0.0"),
        ("--data.init_args.clearance=-0.004", "clearance must be in (0, 0.05] m, got -0.004"),
        ("--data.init_args.num_demos=0", "num_demos"),
        ("--data.init_args.horizon=0", "horizon and history must be >= 1, got horizon=0"),
        ("--data.init_args.val_fraction=1.5", "val_fraction must be in [0, 1), got 1.5"),
    ],
)
def test_a_bad_value_prints_its_cause(arg: str, cause: str, capsys: pytest.CaptureFixture) -> None:
    assert main(["fit", arg, "--trainer.logger=false"]) == 2
    (error,) = _errors(capsys)
    assert cause in error and "Union subtypes" not in error, error


class _Payload:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # noqa: ANN204
        return (Path.touch, (self.marker,))


def _bad_checkpoint(kind: str, path: Path, trained: Path, marker: Path) -> None:
    good = (trained / "run" / "checkpoints" / "last.ckpt").read_bytes()
    if kind == "text":
        path.write_text("hi\n")
    elif kind == "truncated":
        path.write_bytes(good[: len(good) // 3])
    else:
        ckpt = torch.load(trained / "run" / "checkpoints" / "last.ckpt", weights_only=True)
        ckpt["hyper_parameters"]["encoder"] = _Payload(marker)
        torch.save(ckpt, path)


@pytest.mark.parametrize(
    ("kind", "needle"),
    [("text", "is not a checkpoint file"), ("truncated", "is not a checkpoint file"), ("pickled", "pickled Python")],
)
@pytest.mark.parametrize("where", ["--ckpt_path", "last.ckpt"])
def test_an_unusable_checkpoint_is_one_line(
    kind: str, needle: str, where: str, trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    marker = tmp_path / "code-ran"
    write_cache(tmp_path / "cache")
    config = _config(tmp_path, max_steps=8)
    if where == "last.ckpt":
        (tmp_path / "run" / "checkpoints").mkdir(parents=True)
        path = tmp_path / "run" / "checkpoints" / "last.ckpt"
        _bad_checkpoint(kind, path, trained, marker)
        code = _fit(config)
    else:
        path = tmp_path / "given.ckpt"
        _bad_checkpoint(kind, path, trained, marker)
        code = _fit(config, "--ckpt_path", str(path))
    assert code in (1, 2)
    (error,) = _errors(capsys)
    assert needle in error and str(path) in error, error
    assert not marker.exists()  # the pickled payload never ran


# ----------------------------------------------------------------------- encoder fragments
def test_the_byod_command_finds_the_shipped_encoder_fragment(capsys: pytest.CaptureFixture) -> None:
    """``--model.init_args.encoder encoders/point_patch.yaml``, as docs/guide/byod.md types it."""
    args = ["fit", "--config", "real.yaml", "--data.init_args.recording_dir", "store.zarr",
            "--data.init_args.use_rgb", "false", "--model.init_args.encoder", "encoders/point_patch.yaml",
            "--data.init_args.crop_min", "null", "--data.init_args.crop_max", "null", "--print_config"]  # fmt: skip
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code in (0, None)
    encoder = yaml.safe_load(capsys.readouterr().out)["model"]["init_args"]["encoder"]
    fragment = yaml.safe_load((config_dir() / "encoders" / "point_patch.yaml").read_text())
    assert encoder["class_path"].endswith("PointPatch")
    assert encoder["init_args"]["num_patches"] == fragment["init_args"]["num_patches"] == 64
    with pytest.raises(SystemExit):
        main(["fit", "--model.init_args.encoder=point_patch_attn", "--print_config"])
    assert yaml.safe_load(capsys.readouterr().out)["model"]["init_args"]["encoder"]["class_path"].endswith(
        "PointPatchAttn"
    )
