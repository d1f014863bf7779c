"""``SpectrumCallback``: the graph-Fourier spectrum of the policy's saliency, tracked during training.

Every ``every_n_epochs`` training epochs (and once before training with ``at_start``), the callback takes
the same ``frames`` validation samples, computes the saliency of the EMA policy
(``pl_module.deployable()``) and its binned spectrum
([`policy_spectrum`][fourierpc.analysis.spectrum.policy_spectrum]), logs

* ``spectrum/frac_above_1``: the fraction of saliency energy at Laplacian eigenvalues above 1,
* ``spectrum/log10_total``: log10 of the total saliency energy,
* ``spectrum/log10_bin_XX``: log10 of each bin's mean energy,

to every logger, and writes ``<log_dir>/spectrum/epoch=NNNN.{json,html}`` (plotly figure) plus an overlay of
all spectra so far in ``<log_dir>/spectrum/all.html``. Only global rank 0 computes (DDP-safe).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from lightning.pytorch import Callback, LightningModule, Trainer

from fourierpc.analysis.spectrum import Spectrum, policy_spectrum, spectrum_figure, write_spectra
from fourierpc.types import Observation

__all__ = ["SpectrumCallback"]


class SpectrumCallback(Callback):
    """Log the saliency spectrum of the policy during training.

    Args:
        every_n_epochs: Compute after every ``n``-th training epoch.
        frames: Validation samples averaged per spectrum (the same ones every time).
        at_start: Also compute once before training starts (the untrained spectrum).
        bins: Eigenvalue bins over ``[0, 2]``.
        k: Graph neighbours.
        scale_k: Zelnik-Manor scale neighbour.
        max_points: Larger clouds are farthest-point subsampled to this many points.
        seed: Sampler noise seed.
        reduce: What the saliency differentiates (see [`saliency`][fourierpc.analysis.spectrum.saliency]).
        include_plotlyjs: ``True`` embeds plotly.js in the HTML files; ``"cdn"`` links it.

    Attributes:
        history: ``(epoch, Spectrum)`` of every computed spectrum (rank 0).
    """

    def __init__(
        self,
        every_n_epochs: int = 10,
        frames: int = 4,
        at_start: bool = True,
        bins: int = 20,
        k: int = 8,
        scale_k: int = 7,
        max_points: int = 2048,
        seed: int = 0,
        reduce: str | int = "sum",
        include_plotlyjs: bool | str = "cdn",
    ) -> None:
        super().__init__()
        if every_n_epochs < 1 or frames < 1:
            raise ValueError(
                f"SpectrumCallback: every_n_epochs and frames must be >= 1, got {every_n_epochs}, {frames}"
            )
        self.every_n_epochs = every_n_epochs
        self.frames = frames
        self.at_start = at_start
        self.spectrum_kwargs = dict(bins=bins, k=k, scale_k=scale_k, max_points=max_points)
        self.seed = seed
        self.reduce = reduce
        self.include_plotlyjs = include_plotlyjs
        self.history: list[tuple[int, Spectrum]] = []
        self._samples: list[tuple[Observation, str]] | None = None

    # ------------------------------------------------------------------ hooks
    def on_fit_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Compute the untrained spectrum (``at_start``)."""
        if self.at_start:
            self._run(trainer, pl_module, epoch=0, tag="start")

    def on_train_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Compute every ``every_n_epochs`` epochs."""
        epoch = trainer.current_epoch + 1
        if epoch % self.every_n_epochs == 0:
            self._run(trainer, pl_module, epoch=epoch, tag=f"epoch={epoch:04d}")

    # ------------------------------------------------------------------ work
    def _val_loader(self, trainer: Trainer) -> Any:
        dm = getattr(trainer, "datamodule", None)
        loader = dm.val_dataloader() if dm is not None and hasattr(dm, "val_dataloader") else trainer.val_dataloaders
        if isinstance(loader, (list, tuple)):
            loader = loader[0] if loader else None
        if loader is None:
            raise RuntimeError("SpectrumCallback: no validation dataloader to take frames from")
        return loader

    def _get_samples(self, trainer: Trainer, history: int) -> list[tuple[Observation, str]]:
        if self._samples is None:
            from fourierpc.analysis.spectrum import iter_samples

            self._samples = [(o.to("cpu"), g) for o, g in iter_samples(self._val_loader(trainer), history, self.frames)]
            if not self._samples:
                raise RuntimeError("SpectrumCallback: the validation dataloader yielded no samples")
        return self._samples

    def _run(self, trainer: Trainer, pl_module: LightningModule, epoch: int, tag: str) -> None:
        log_dir = trainer.log_dir  # collective under DDP: every rank asks
        if not trainer.is_global_zero:
            return
        deployable = getattr(pl_module, "deployable", None)
        policy = deployable() if callable(deployable) else pl_module
        history = int(getattr(policy, "history", getattr(pl_module, "history", 1)) or 1)
        samples = self._get_samples(trainer, history)
        was_training = policy.training
        policy.eval()
        try:
            spec = policy_spectrum(
                policy,
                [(o.to(pl_module.device), g) for o, g in samples],
                history=history,
                seed=self.seed,
                reduce=self.reduce,
                label=tag,
                **self.spectrum_kwargs,
            )
        finally:
            policy.train(was_training)
        self.history.append((epoch, spec))
        metrics = {
            "spectrum/frac_above_1": spec.fraction_above_one,
            "spectrum/log10_total": math.log10(max(spec.total_energy, 1e-300)),
        }
        for i, e in enumerate(spec.energy):
            metrics[f"spectrum/log10_bin_{i:02d}"] = math.log10(max(e, 1e-300))
        for logger in trainer.loggers:
            logger.log_metrics(metrics, step=trainer.global_step)
            if type(logger).__name__ == "WandbLogger":  # wandb renders plotly figures
                logger.experiment.log({"spectrum/figure": spectrum_figure([spec])})
        if log_dir is not None:
            out = Path(log_dir) / "spectrum"
            write_spectra([spec], out, name=tag, include_plotlyjs=self.include_plotlyjs)
            write_spectra([s for _, s in self.history], out, name="all", include_plotlyjs=self.include_plotlyjs)

    def state_dict(self) -> dict[str, Any]:
        """Computed spectra survive checkpoint resumption."""
        return {"history": [(e, s.to_dict()) for e, s in self.history]}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore the computed spectra."""
        self.history = [(int(e), Spectrum.from_dict(s)) for e, s in state_dict.get("history", [])]
