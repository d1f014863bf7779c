import pytest
import torch

from fourierpc import Observation
from fourierpc.transforms import GaussianJitter, UniformJitter, VariableJitter


def test_variable_jitter_per_cloud_sigma_statistics():
    """The paper's VariableJitter: per cloud a half-width sigma ~ U(0, sigma_max), per point U(-sigma, sigma)."""
    pts = torch.zeros(64, 4000, 3)
    out = VariableJitter(0.01, seed=0)(pts)
    half = out.abs().amax(dim=(1, 2))  # each cloud's own half-width (4000 x 3 draws reach it closely)
    assert (half <= 0.01).all() and half.min() < 0.002 and half.max() > 0.008
    # sigma ~ U(0, sigma_max): the mean per-cloud half-width is about sigma_max / 2
    assert abs(float(half.mean()) - 0.005) < 0.0015
    # within one cloud the noise is uniform on [-sigma, sigma]: std = sigma / sqrt(3), 50 % inside sigma / 2
    c = out[0]
    assert abs(float(c.std()) - float(half[0]) / 3**0.5) < 0.02 * float(half[0])
    assert abs(float((c.abs() < half[0] / 2).float().mean()) - 0.5) < 0.03


def test_variable_jitter_gaussian_option():
    pts = torch.zeros(64, 4000, 3)
    out = VariableJitter(0.01, seed=0, distribution="gaussian")(pts)
    std = out.std(dim=(1, 2))  # each cloud's own sigma
    assert (std <= 0.0105).all() and std.min() < 0.002 and std.max() > 0.008
    assert abs(float(std.mean()) - 0.005) < 0.0015
    frac = (out[0].abs() < std[0]).float().mean()  # Gaussian: about 68 % inside one std
    assert abs(float(frac) - 0.6827) < 0.03
    with pytest.raises(ValueError, match="distribution"):
        VariableJitter(0.01, distribution="laplace")


def test_uniform_and_gaussian_jitter_distributions():
    pts = torch.zeros(2, 20000, 3)
    u = UniformJitter(0.02, seed=1)(pts)
    assert u.abs().max() <= 0.02 and abs(float(u.std()) - 0.02 / 3**0.5) < 5e-4
    g = GaussianJitter(0.05, seed=2)(pts)
    assert abs(float(g.std()) - 0.05) < 1e-3 and abs(float(g.mean())) < 1e-3


def test_only_valid_points_move_and_observation_is_new():
    pts = torch.rand(2, 10, 3)
    obs = Observation(points=pts.clone(), lengths=torch.tensor([10, 4]), proprio=torch.zeros(2, 5))
    out = UniformJitter(0.01, seed=0)(obs)
    assert isinstance(out, Observation) and out is not obs and out.proprio is obs.proprio
    assert torch.equal(obs.points, pts)  # input untouched
    assert torch.equal(out.points[1, 4:], pts[1, 4:]) and not torch.equal(out.points[1, :4], pts[1, :4])
    t = UniformJitter(0.01, seed=0)(pts, lengths=torch.tensor([10, 4]))
    torch.testing.assert_close(t, out.points)


def test_train_only_and_rollout_mode():
    pts = torch.rand(1, 5, 3)
    for cls in (VariableJitter, UniformJitter, GaussianJitter):
        m = cls(0.01).eval()
        assert torch.equal(m(pts), pts)
    at_rollout = GaussianJitter(0.05, train_only=False).eval()
    assert not torch.equal(at_rollout(pts), pts)


def test_seeded_determinism_and_generator_override():
    pts = torch.zeros(3, 50, 3)
    a = VariableJitter(0.01, seed=7)(pts)
    b = VariableJitter(0.01, seed=7)(pts)
    assert torch.equal(a, b)
    m = VariableJitter(0.01, seed=7)
    assert not torch.equal(m(pts), m(pts))  # the module's generator advances
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    assert torch.equal(VariableJitter(0.01)(pts, generator=g1), VariableJitter(0.01)(pts, generator=g2))
    single = VariableJitter(0.01, seed=0)(torch.zeros(7, 3))
    assert single.shape == (7, 3)


def test_errors():
    with pytest.raises(ValueError, match="sigma_max"):
        VariableJitter(-1.0)
    with pytest.raises(ValueError, match="shape"):
        UniformJitter(0.1)(torch.zeros(2, 3, 4))
    with pytest.raises(ValueError, match="lengths"):
        UniformJitter(0.1)(torch.zeros(2, 3, 3), lengths=torch.tensor([1]))
    with pytest.raises(TypeError, match="Observation or a Tensor"):
        UniformJitter(0.1)([1, 2, 3])
