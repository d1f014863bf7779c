import math
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from torch import nn

from fourierpc import Observation
from fourierpc.analysis.graph import bin_energy, graph_fourier_transform, knn_graph, knn_laplacian
from fourierpc.analysis.spectrum import (
    Spectrum,
    fixed_noise,
    policy_action_fn,
    policy_spectrum,
    read_spectra,
    saliency,
    saliency_spectrum,
    write_spectra,
)
from fourierpc.analysis.sphere import ToyPointNet, sphere_sensitivity
from fourierpc.features import FourierFeatures


def _reference_weights(points: np.ndarray, k: int, scale_k: int) -> np.ndarray:
    """Zelnik-Manor kNN weights with union symmetrisation, from a KD-tree and plain loops."""
    n = len(points)
    dist, idx = cKDTree(points).query(points, k=max(k, scale_k) + 1)
    scale = dist[:, scale_k]  # column 0 is the point itself
    w = np.zeros((n, n))
    for i in range(n):
        for j in idx[i, 1 : k + 1]:
            d = np.linalg.norm(points[i] - points[j])
            w[i, j] = w[j, i] = math.exp(-(d**2) / (scale[i] * scale[j]))
    return w


def test_graph_matches_reference_construction():
    pts = torch.rand(80, 3, generator=torch.Generator().manual_seed(0))
    for k, scale_k in [(8, 7), (4, 6)]:
        w = knn_graph(pts, k=k, scale_k=scale_k)
        np.testing.assert_allclose(w.numpy(), _reference_weights(pts.double().numpy(), k, scale_k), atol=1e-12)
        sparse = knn_graph(pts, k=k, scale_k=scale_k, sparse=True)
        assert sparse.is_sparse
        np.testing.assert_allclose(sparse.to_dense().numpy(), w.numpy(), atol=1e-15)


def test_laplacian_properties():
    pts = torch.rand(150, 3, generator=torch.Generator().manual_seed(1)) * torch.tensor([1.0, 0.5, 0.1])
    lap = knn_laplacian(pts)
    assert lap.dtype == torch.float64 and lap.shape == (150, 150)
    torch.testing.assert_close(lap, lap.T, rtol=0, atol=1e-14)
    evals = torch.linalg.eigvalsh(lap)
    assert evals.min() > -1e-10 and evals.max() < 2 + 1e-10
    # unnormalised form D - W annihilates the constant vector; the normalised one annihilates D^1/2 1
    w = knn_graph(pts)
    deg = w.sum(1)
    unnorm = torch.diag(deg) - w
    assert unnorm.matmul(torch.ones(150, dtype=torch.float64)).abs().max() < 1e-12
    assert lap.matmul(deg.sqrt()).abs().max() < 1e-12
    assert abs(float(evals[0])) < 1e-10
    sparse = knn_laplacian(pts, sparse=True)
    assert sparse.is_sparse
    torch.testing.assert_close(sparse.to_dense(), lap, rtol=0, atol=1e-14)


def test_ring_graph_has_closed_form_spectrum():
    # evenly spaced points on a circle with k=2: the cycle graph, eigenvalues 1 - cos(2 pi j / N)
    n = 40
    t = torch.arange(n, dtype=torch.float64) * 2 * math.pi / n
    pts = torch.stack([t.cos(), t.sin(), torch.zeros(n, dtype=torch.float64)], 1)
    lap = knn_laplacian(pts, k=2, scale_k=2)
    evals, _ = graph_fourier_transform(torch.ones(n), lap)
    want = np.sort(1 - np.cos(2 * np.pi * np.arange(n) / n))
    np.testing.assert_allclose(evals.numpy(), want, atol=1e-10)


def test_gft_smooth_vs_alternating_signal():
    # a noisy line of points: a slow cosine lives at low eigenvalues, an alternating sign at high ones
    n = 120
    x = torch.linspace(0, 1, n, dtype=torch.float64)
    pts = torch.stack([x, 0.001 * torch.sin(37 * x), torch.zeros(n, dtype=torch.float64)], 1)
    lap = knn_laplacian(pts)
    smooth = torch.cos(math.pi * x)
    alternating = (-1.0) ** torch.arange(n, dtype=torch.float64)
    evals, coeffs = graph_fourier_transform(torch.stack([smooth, alternating], 1), lap)
    energy = coeffs.square()
    # Parseval
    torch.testing.assert_close(energy.sum(0), torch.stack([smooth, alternating], 1).square().sum(0))
    frac_high = energy[evals > 1].sum(0) / energy.sum(0)
    assert frac_high[0] < 0.01
    assert frac_high[1] > 0.95
    low = energy[evals < 0.1].sum(0) / energy.sum(0)
    assert low[0] > 0.95
    binned = bin_energy(evals, coeffs[:, :1], bins=10)
    assert torch.isclose(binned.sum(), energy[:, 0].sum())
    assert binned.argmax() == 0


def test_gft_errors():
    lap = knn_laplacian(torch.rand(20, 3))
    with pytest.raises(ValueError, match="N=20"):
        graph_fourier_transform(torch.ones(19, 3), lap)
    with pytest.raises(ValueError, match=r"\[N, 3\]"):
        knn_laplacian(torch.rand(10, 2))


class TinyChunkModel(nn.Module):
    """Fourier features -> MLP -> masked mean pooling -> an action chunk [B, H, A]."""

    def __init__(self, horizon=3, action_dim=2):
        super().__init__()
        torch.manual_seed(0)
        self.features = FourierFeatures(num_bands=4, min_wavelength=0.5)
        self.mlp = nn.Sequential(nn.Linear(self.features.out_dim, 16), nn.Tanh(), nn.Linear(16, horizon * action_dim))
        self.horizon, self.action_dim = horizon, action_dim

    def forward(self, obs):
        h = self.mlp(self.features(obs.points))  # [B, N, H*A]
        m = obs.mask()[..., None].float()
        pooled = (h * m).sum(1) / m.sum(1)
        return pooled.view(-1, self.horizon, self.action_dim)


def _finite_difference(f, obs, reduce_fn, eps=1e-3):
    base = obs.points.clone()
    grad = torch.zeros_like(base)
    for b in range(base.shape[0]):
        for i in range(base.shape[1]):
            for c in range(3):
                plus, minus = base.clone(), base.clone()
                plus[b, i, c] += eps
                minus[b, i, c] -= eps
                fp = reduce_fn(f(obs.replace(points=plus)))
                fm = reduce_fn(f(obs.replace(points=minus)))
                grad[b, i, c] = (fp - fm) / (2 * eps)
    return grad


@pytest.mark.parametrize("reduce", ["sum", "first"])
def test_saliency_equals_finite_differences(reduce):
    model = TinyChunkModel()
    pts = torch.rand(2, 6, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64).float()
    obs = Observation(points=pts, lengths=torch.tensor([6, 4]))
    g = saliency(model, obs, reduce=reduce)
    reduce_fn = (lambda a: a.sum()) if reduce == "sum" else (lambda a: a[:, 0].sum())
    with torch.no_grad():
        fd = _finite_difference(model, obs, reduce_fn)
    torch.testing.assert_close(g, fd, atol=2e-3, rtol=2e-2)
    assert g[1, 4:].abs().max() == 0  # padding
    assert g.abs().max() > 1e-3


class NoisyPolicy(nn.Module):
    """Duck-typed policy whose predictions add sampler noise and run under inference_mode."""

    def __init__(self):
        super().__init__()
        self.net = TinyChunkModel()

    @torch.inference_mode()
    def predict_action_chunk(self, obs, goal):
        out = self.net(obs)
        return out + out.square() * torch.randn_like(out)


def test_saliency_through_policy_with_fixed_noise():
    policy = NoisyPolicy()
    obs = Observation(points=torch.rand(1, 5, 3, generator=torch.Generator().manual_seed(2)))
    with pytest.raises(RuntimeError, match="no gradient"):
        saliency(lambda o: policy.predict_action_chunk(o, "goal"), obs)
    f = policy_action_fn(policy, ["goal"], seed=3)
    g = saliency(f, obs)
    with torch.no_grad():
        fd = _finite_difference(f, obs, lambda a: a.sum())
    torch.testing.assert_close(g, fd, atol=2e-3, rtol=2e-2)
    # the noise is fixed per call and the caller's RNG stream is untouched
    torch.manual_seed(0)
    before = torch.rand(1)
    torch.manual_seed(0)
    f(obs)
    assert torch.equal(torch.rand(1), before)
    torch.testing.assert_close(
        fixed_noise(lambda o: torch.randn(2), 5)(obs), fixed_noise(lambda o: torch.randn(2), 5)(obs)
    )


class SamplerPolicy(nn.Module):
    """Duck type of fourierpc.policy.Policy's inference surface: sample() + action_norm.unnormalize()."""

    class Norm(nn.Module):
        def unnormalize(self, x):
            return 2 * x + 1

    def __init__(self):
        super().__init__()
        self.net = TinyChunkModel()
        self.action_norm = self.Norm()

    def sample(self, obs, goal, generator=None):
        out = self.net(obs)
        return out + 0.1 * torch.randn(out.shape, generator=generator)


def test_policy_spectrum_pipeline_and_roundtrip(tmp_path):
    policy = SamplerPolicy()
    gen = torch.Generator().manual_seed(0)
    samples = []
    for n in (150, 90):
        pts = torch.zeros(2, 150, 3)
        pts[:, :n] = torch.rand(2, n, 3, generator=gen)
        samples.append((Observation(points=pts, lengths=torch.tensor([150, n])), "press the button"))
    spec = policy_spectrum(policy, samples, history=2, label="tiny", max_points=100)
    assert spec.num_frames == 2 and spec.num_points == pytest.approx((100 + 90) / 2)
    assert "subsampled to 100" in spec.method
    assert len(spec.energy) == 20 and len(spec.bin_edges) == 21
    assert 0 <= spec.fraction_above_one <= 1
    # the frame average of Parseval-consistent energies
    assert sum(spec.energy) == pytest.approx(spec.total_energy, rel=1e-9)
    json_path, html_path = write_spectra([spec], tmp_path, name="s", include_plotlyjs="cdn")
    assert html_path.read_text().count("plotly") > 0
    (back,) = read_spectra(json_path)
    assert back == spec
    with pytest.raises(ValueError, match="history=1"):
        policy_spectrum(policy, samples, history=1)


def test_saliency_spectrum_matches_direct_gft():
    gen = torch.Generator().manual_seed(4)
    pts = [torch.rand(60, 3, generator=gen), torch.rand(70, 3, generator=gen)]
    sal = [torch.randn(60, 3, generator=gen), torch.randn(70, 3, generator=gen)]
    spec = saliency_spectrum(pts, sal, bins=4)
    fracs = []
    for p, s in zip(pts, sal):
        ev, co = graph_fourier_transform(s, knn_laplacian(p))
        e = co.square().sum(1)
        fracs.append(float(e[ev > 1].sum() / e.sum()))
    assert spec.fraction_above_one == pytest.approx(sum(fracs) / 2)
    assert isinstance(spec, Spectrum) and spec.method.startswith("dense")


def test_sphere_sensitivity_fourier_features_shift_energy_above_one():
    out = sphere_sensitivity(num_points=256, num_clouds=3, seed=0)
    assert set(out) == {"FF", "no FF"}
    ff, base = out["FF"], out["no FF"]
    assert ff.fraction_above_one > base.fraction_above_one + 0.2

    # relative energy of the upper half of the spectrum is larger with Fourier features
    def upper(s):
        return sum(e for e, c in zip(s.energy, s.bin_centers) if c > 1) / sum(s.energy)

    assert upper(ff) > upper(base)
    single = sphere_sensitivity(ToyPointNet(), num_points=64, num_clouds=2)
    assert isinstance(single, Spectrum) and single.num_frames == 2


def test_spectrum_callback_logs_and_writes(tmp_path):
    import csv

    import lightning.pytorch as pl
    from lightning.pytorch.loggers import CSVLogger

    from fourierpc.callbacks.spectrum import SpectrumCallback

    class Batches:
        def __init__(self, batches):
            self.batches = batches

        def __iter__(self):
            return iter(self.batches)

        def __len__(self):
            return len(self.batches)

    class DM(pl.LightningDataModule):
        def setup(self, stage=None):
            gen = torch.Generator().manual_seed(0)
            self.batches = [
                {"obs": Observation(points=torch.rand(2, 40, 3, generator=gen)), "goal": ["g", "g"]} for _ in range(2)
            ]

        def train_dataloader(self):
            return Batches(self.batches)

        def val_dataloader(self):
            return Batches(self.batches)

    class Module(pl.LightningModule):
        def __init__(self):
            super().__init__()
            self.policy = SamplerPolicy()

        def deployable(self):
            return self.policy

        def training_step(self, batch, idx):
            return self.policy.net(batch["obs"]).square().mean()

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.1)

    cb = SpectrumCallback(every_n_epochs=2, frames=3, bins=8)
    trainer = pl.Trainer(
        max_epochs=2,
        logger=CSVLogger(tmp_path),
        callbacks=[cb],
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        limit_val_batches=0,
        accelerator="cpu",
        devices=1,
    )
    trainer.fit(Module(), datamodule=DM())
    assert [e for e, _ in cb.history] == [0, 2]
    assert all(s.num_frames == 3 and len(s.energy) == 8 for _, s in cb.history)
    assert cb.history[0][1].energy != cb.history[1][1].energy  # training changed the policy
    out = Path(trainer.log_dir) / "spectrum"
    assert (out / "start.json").is_file() and (out / "epoch=0002.html").is_file() and (out / "all.json").is_file()
    rows = list(csv.DictReader(open(Path(trainer.log_dir) / "metrics.csv")))
    assert any(r.get("spectrum/frac_above_1") for r in rows) and "spectrum/log10_bin_07" in rows[0]
    state = cb.state_dict()
    fresh = SpectrumCallback()
    fresh.load_state_dict(state)
    assert fresh.history == cb.history
