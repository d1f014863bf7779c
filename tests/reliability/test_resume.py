"""Resume: a ``fourierpc fit`` run killed mid-epoch (SIGKILL, or SIGTERM from a scheduler) and resumed with
``--ckpt_path last`` ends with the same weights, EMA, optimiser, scheduler, step counters and logged losses as
an uninterrupted run with the same seed."""

from __future__ import annotations

import csv
import signal
import subprocess
from pathlib import Path

import pytest
import torch

from fourierpc.data.base import BaseDataModule
from fourierpc.data.dataset import EpochSampler
from reliability._helpers import (
    SHIPPED_TRANSFORM,
    StallAtStep,
    fit_command,
    fit_config,
    kill,
    run_fit,
    subprocess_env,
    wait_for,
    write_cache,
)

MAX_STEPS = 20
EVERY = 4
STALL = 14  # killed during epoch 1 (10 batches per epoch); the newest periodic checkpoint is step 12


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted run (with the shipped augmentation)."""
    root = tmp_path_factory.mktemp("uninterrupted")
    write_cache(root / "cache")
    run_fit(fit_config(root, MAX_STEPS, EVERY))
    return root


_REFERENCES: dict[tuple[bool, int], Path] = {}


def _reference_for(factory: pytest.TempPathFactory, augment: bool, workers: int) -> Path:
    key = (augment, workers)
    if key not in _REFERENCES:
        root = factory.mktemp(f"uninterrupted_aug{int(augment)}_w{workers}")
        write_cache(root / "cache")
        run_fit(
            fit_config(root, MAX_STEPS, EVERY, transform=SHIPPED_TRANSFORM if augment else None, num_workers=workers)
        )
        _REFERENCES[key] = root
    return _REFERENCES[key]


def _losses(root: Path) -> dict[int, float]:
    """``train/loss`` per optimiser step from every CSV log under ``root`` (later runs win)."""
    out: dict[int, float] = {}
    for path in sorted((root / "run" / "lightning_logs").glob("version_*/metrics.csv")):
        with path.open() as f:
            for row in csv.DictReader(f):
                if row.get("train/loss"):
                    out[int(row["step"])] = float(row["train/loss"])
    return out


def _final(root: Path) -> dict:
    return torch.load(root / "run" / "checkpoints" / f"epoch=1-step={MAX_STEPS}.ckpt", weights_only=True)


def _assert_same_final_state(a: dict, b: dict) -> None:
    assert a["global_step"] == b["global_step"] == MAX_STEPS
    assert a["epoch"] == b["epoch"]
    assert a["state_dict"].keys() == b["state_dict"].keys()
    for key, value in a["state_dict"].items():
        torch.testing.assert_close(b["state_dict"][key], value, rtol=1e-5, atol=1e-6, msg=f"state_dict[{key!r}]")
    assert any(k.startswith("ema_model.") for k in a["state_dict"])
    (opt_a,), (opt_b,) = a["optimizer_states"], b["optimizer_states"]
    assert opt_a["state"].keys() == opt_b["state"].keys()
    for pid, state in opt_a["state"].items():
        for name, value in state.items():
            torch.testing.assert_close(opt_b["state"][pid][name], value, rtol=1e-5, atol=1e-6, msg=f"adam {pid}.{name}")
    assert [g["lr"] for g in opt_a["param_groups"]] == pytest.approx([g["lr"] for g in opt_b["param_groups"]])
    assert a["lr_schedulers"][0]["last_epoch"] == b["lr_schedulers"][0]["last_epoch"] == MAX_STEPS
    loops_a, loops_b = a["loops"]["fit_loop"], b["loops"]["fit_loop"]
    progress = "epoch_loop.batch_progress"
    assert loops_a[progress]["total"] == loops_b[progress]["total"]
    assert loops_b[progress]["total"]["processed"] == MAX_STEPS


def _stall(root: Path) -> list[dict]:
    marker = root / "stalled"
    return [
        {"class_path": f"{StallAtStep.__module__}.StallAtStep", "init_args": {"step": STALL, "marker": str(marker)}}
    ]


def _resume_and_compare(root: Path, reference: Path, resumed_from: int, **config: object) -> None:
    proc = run_fit(fit_config(root, MAX_STEPS, EVERY, **config), "--ckpt_path", "last")  # type: ignore[arg-type]
    assert "not resumable" not in proc.stderr  # the datamodule resumes mid-epoch: no misleading warning
    ref_losses, losses = _losses(reference), _losses(root)
    assert sorted(ref_losses) == list(range(MAX_STEPS))
    resumed = {s: v for s, v in losses.items() if s >= resumed_from}
    assert sorted(resumed) == list(range(resumed_from, MAX_STEPS))
    for step, value in resumed.items():
        assert value == pytest.approx(ref_losses[step], rel=1e-5, abs=1e-6), f"train/loss at step {step}"
    _assert_same_final_state(_final(reference), _final(root))


@pytest.mark.slow
def test_sigkill_mid_epoch_then_resume_matches_uninterrupted(tmp_path: Path, reference: Path) -> None:
    write_cache(tmp_path / "cache")
    config = fit_config(tmp_path, MAX_STEPS, EVERY, extra_callbacks=_stall(tmp_path))
    proc = subprocess.Popen(fit_command(config), env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    wait_for(tmp_path / "stalled", proc)
    assert kill(proc, signal.SIGKILL) == -signal.SIGKILL
    ckpts = tmp_path / "run" / "checkpoints"
    assert torch.load(ckpts / "last.ckpt", weights_only=True)["global_step"] == 12
    assert not (ckpts / "preempted.ckpt").exists()  # SIGKILL cannot be caught: only periodic checkpoints exist
    _resume_and_compare(tmp_path, reference, resumed_from=12)


@pytest.mark.slow
@pytest.mark.parametrize(("augment", "workers"), [(False, 0), (True, 2), (False, 2)])
def test_sigkill_resume_is_exact_with_and_without_augmentation_and_workers(
    tmp_path: Path, tmp_path_factory: pytest.TempPathFactory, augment: bool, workers: int
) -> None:
    """The issue's scenario: killed right after a periodic checkpoint, resumed with ``--ckpt_path last``."""
    reference = _reference_for(tmp_path_factory, augment, workers)
    config = dict(transform=SHIPPED_TRANSFORM if augment else None, num_workers=workers)
    write_cache(tmp_path / "cache")
    cfg = fit_config(tmp_path, MAX_STEPS, EVERY, extra_callbacks=_stall(tmp_path), **config)  # type: ignore[arg-type]
    proc = subprocess.Popen(fit_command(cfg), env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    wait_for(tmp_path / "stalled", proc)
    assert kill(proc, signal.SIGKILL) == -signal.SIGKILL
    _resume_and_compare(tmp_path, reference, resumed_from=12, **config)


def test_augmentation_draws_depend_only_on_seed_epoch_and_batch(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from fourierpc.transforms import VariableJitter
    from fourierpc.types import Observation

    write_cache(tmp_path / "cache")
    dm = BaseDataModule(str(tmp_path / "cache"), horizon=4, batch_size=4, num_workers=0,
                        train_transform=VariableJitter(0.001))  # fmt: skip
    dm.trainer = SimpleNamespace(training=True, current_epoch=2, global_rank=0)
    batch = {"obs": Observation(points=torch.zeros(2, 5, 3))}
    torch.manual_seed(0)
    before = torch.get_rng_state()
    first = dm.on_after_batch_transfer(batch, 0)["obs"].points
    assert torch.equal(torch.get_rng_state(), before)  # the global RNG is neither used nor moved
    again = BaseDataModule(str(tmp_path / "cache"), horizon=4, batch_size=4, num_workers=0,
                           train_transform=VariableJitter(0.001))  # fmt: skip
    again.trainer = SimpleNamespace(training=True, current_epoch=2, global_rank=0)
    torch.manual_seed(123)  # another global state: the same draws
    assert torch.equal(again.on_after_batch_transfer(batch, 0)["obs"].points, first)
    second = again.on_after_batch_transfer(batch, 0)["obs"].points  # the next batch: other draws
    assert not torch.equal(second, first) and first.abs().max() > 0


@pytest.mark.slow
def test_sigterm_saves_a_checkpoint_and_resume_matches_uninterrupted(tmp_path: Path, reference: Path) -> None:
    write_cache(tmp_path / "cache")
    config = fit_config(tmp_path, MAX_STEPS, EVERY, extra_callbacks=_stall(tmp_path))
    proc = subprocess.Popen(fit_command(config), env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    wait_for(tmp_path / "stalled", proc)
    kill(proc, signal.SIGTERM)
    preempted = tmp_path / "run" / "checkpoints" / "preempted.ckpt"
    assert preempted.is_file(), "SIGTERM must save a checkpoint before the process exits"
    ckpt = torch.load(preempted, weights_only=True)
    assert ckpt["global_step"] == STALL  # saved at the end of the batch that was running, not at the epoch's end
    _resume_and_compare(tmp_path, reference, resumed_from=STALL)
    assert not preempted.exists(), "a finished run removes its preemption checkpoint"


# ------------------------------------------------------------------------------- fast unit checks
def test_epoch_sampler_order_depends_only_on_seed_and_epoch() -> None:
    a, b = EpochSampler(23, seed=3), EpochSampler(23, seed=3)
    torch.manual_seed(0)
    first = list(a)
    torch.manual_seed(1)  # the global RNG plays no part
    assert list(b) == first and sorted(first) == list(range(23))
    a.set_epoch(1)
    assert list(a) != first
    a.skip_once(5)
    b.set_epoch(1)
    full = list(b)
    assert list(a) == full[5:]
    assert list(a) == full  # the skip applies to one iteration only


@pytest.mark.parametrize("workers", [0, 2])
def test_datamodule_resumes_mid_epoch_from_its_state(tmp_path: Path, workers: int) -> None:
    """The resumed loader continues the epoch's permutation, also with worker processes, which draw their
    first indices at ``iter()``, before Lightning's ``set_epoch`` (so the test never calls it on ``rest``)."""
    from types import SimpleNamespace

    write_cache(tmp_path / "cache")
    dm = BaseDataModule(str(tmp_path / "cache"), horizon=4, batch_size=4, num_workers=0, val_fraction=0.2)
    dm.setup("fit")
    dm.trainer = SimpleNamespace(training=True, current_epoch=1, world_size=1)
    loader = dm.train_dataloader()
    loader.sampler.set_epoch(1)
    batches = list(loader)
    for batch in batches[:3]:
        dm.on_after_batch_transfer(batch, 0)
    state = dm.state_dict()
    assert state == {"train_progress": {"epoch": 1, "batches": 3}}
    resumed = BaseDataModule(
        str(tmp_path / "cache"), horizon=4, batch_size=4, num_workers=workers, val_fraction=0.2,
        persistent_workers=False,
    )  # fmt: skip
    resumed.setup("fit")
    resumed.trainer = SimpleNamespace(training=True, current_epoch=1, world_size=1)
    resumed.load_state_dict(state)
    rest = resumed.train_dataloader()
    rest_batches = list(rest)
    assert len(rest) == len(loader)  # Lightning keeps counting batches of the full epoch
    assert len(rest_batches) == len(batches) - 3
    for got, want in zip(rest_batches, batches[3:]):
        assert torch.equal(got["actions"], want["actions"]) and torch.equal(got["obs"].points, want["obs"].points)
    assert len(list(rest)) == len(batches)  # the next epoch is whole again


def test_checkpoint_time_ema_already_holds_the_step(tmp_path: Path) -> None:
    """``ModelCheckpoint`` saves in callbacks' ``on_train_batch_end``: the EMA must be updated by then."""
    import lightning.pytorch as pl

    from fourierpc.encoders import DP3
    from fourierpc.features import FourierFeatures
    from fourierpc.goals import LearnedGoalEmbedding
    from fourierpc.policy import DiffusionPolicy

    class Probe(pl.Callback):
        def __init__(self) -> None:
            self.prev: dict[str, torch.Tensor] | None = None
            self.checked = 0

        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:  # noqa: ANN001
            ema = {k: v.detach().clone() for k, v in pl_module.ema_model.named_parameters()}
            if self.prev is not None:
                decay = pl_module.hparams.ema_decay
                for name, p in pl_module.model.named_parameters():
                    torch.testing.assert_close(ema[name], decay * self.prev[name] + (1 - decay) * p.detach())
                self.checked += 1
            self.prev = ema

    write_cache(tmp_path / "cache")
    pl.seed_everything(0, verbose=False)
    dm = BaseDataModule(str(tmp_path / "cache"), horizon=4, batch_size=4, num_workers=0, val_fraction=0.2)
    enc = DP3(FourierFeatures(num_bands=2), hidden_dims=(8,), token_dim=8)
    model = DiffusionPolicy(enc, LearnedGoalEmbedding(dim=4), action_dim=2, proprio_dim=2, horizon=4, embed_dim=8,
                            num_blocks=1, num_heads=1, ema_decay=0.5, lr=1e-2)  # fmt: skip
    probe = Probe()
    trainer = pl.Trainer(accelerator="cpu", max_steps=4, logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0,
                         callbacks=[probe])  # fmt: skip
    trainer.fit(model, datamodule=dm)
    assert probe.checked == 3
