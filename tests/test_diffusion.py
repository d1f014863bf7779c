from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import stats

from fourierpc.diffusion import EDM, TransformerDenoiser, exponential_schedule


def test_precondition_matches_formulas() -> None:
    edm = EDM(sigma_data=0.5, sigma_min=0.001, sigma_max=80.0)
    sig = np.array([0.001, 0.01, 0.3, 0.5, 2.0, 80.0])
    sd = 0.5
    c_skip, c_out, c_in, c_noise = (t.double().numpy() for t in edm.precondition(torch.tensor(sig)))
    np.testing.assert_allclose(c_skip, sd**2 / (sig**2 + sd**2), rtol=1e-12)
    np.testing.assert_allclose(c_out, sig * sd / np.sqrt(sig**2 + sd**2), rtol=1e-12)
    np.testing.assert_allclose(c_in, 1 / np.sqrt(sig**2 + sd**2), rtol=1e-12)
    np.testing.assert_allclose(c_noise, np.log(sig) / 4, rtol=1e-12)
    w = edm.loss_weight(torch.tensor(sig)).numpy()
    np.testing.assert_allclose(w, (sig**2 + sd**2) / (sig * sd) ** 2, rtol=1e-12)
    np.testing.assert_allclose(w, 1 / c_out**2, rtol=1e-10)
    # at sigma = sigma_data: c_skip = 1/2, c_out = c_in * sd^2 = sd / sqrt(2)
    c_skip, c_out, c_in, _ = edm.precondition(torch.tensor([0.5], dtype=torch.float64))
    assert float(c_skip) == pytest.approx(0.5)
    assert float(c_out) == pytest.approx(0.5 / math.sqrt(2))
    assert float(c_in) == pytest.approx(1 / (0.5 * math.sqrt(2)))


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="noise_distribution"):
        EDM(noise_distribution="cauchy")
    with pytest.raises(ValueError, match="sigma_min"):
        EDM(sigma_min=1.0, sigma_max=0.5)
    with pytest.raises(ValueError, match="sampler"):
        EDM().sample(lambda x, s: x, (2, 3), sampler="rk4")
    with pytest.raises(ValueError, match="x_init"):
        EDM().sample(lambda x, s: x, (2, 3), x_init=torch.zeros(3, 2))


def test_exponential_schedule_is_log_linear() -> None:
    s = exponential_schedule(10, 0.001, 80.0, dtype=torch.float64)
    assert s.shape == (11,)
    assert float(s[0]) == pytest.approx(80.0) and float(s[9]) == pytest.approx(0.001) and float(s[10]) == 0.0
    ratios = (s[1:10] / s[:9]).numpy()
    np.testing.assert_allclose(ratios, (0.001 / 80.0) ** (1 / 9), rtol=1e-10)


@pytest.mark.parametrize("dist", ["exponential", "lognormal", "uniform"])
def test_training_noise_distributions(dist: str) -> None:
    edm = EDM(noise_distribution=dist)
    sig = edm.sample_sigma(20000, generator=torch.Generator().manual_seed(0)).double()
    assert float(sig.min()) >= 0.001 * (1 - 1e-6) and float(sig.max()) <= 80.0 * (1 + 1e-6)
    lo, hi = math.log(0.001), math.log(80.0)
    if dist == "exponential":  # ln sigma ~ U(ln smin, ln smax)
        p = stats.kstest(sig.log().numpy(), stats.uniform(loc=lo, scale=hi - lo).cdf).pvalue
    elif dist == "uniform":
        p = stats.kstest(sig.numpy(), stats.uniform(loc=0.001, scale=80.0 - 0.001).cdf).pvalue
    else:  # clipping at the bounds is far in the tails of N(-1.2, 1.2^2) except the lower one (~0.2 %)
        inner = sig.log().numpy()
        inner = inner[(inner > lo + 1e-6) & (inner < hi - 1e-6)]
        p = stats.kstest(inner, stats.truncnorm((lo + 1.2) / 1.2, (hi + 1.2) / 1.2, loc=-1.2, scale=1.2).cdf).pvalue
    assert p > 1e-3


def _gaussian_denoiser(mu: torch.Tensor, std: float):
    """Exact E[x0 | x] for x0 ~ N(mu, std^2 I), x = x0 + sigma n."""

    def denoise(x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        s2 = sigma.view(-1, *([1] * (x.ndim - 1))) ** 2
        return mu + std**2 / (std**2 + s2) * (x - mu)

    return denoise


@pytest.mark.parametrize(("sampler", "steps", "tol"), [("ddim", 100, 0.04), ("euler", 100, 0.04), ("heun", 40, 0.03)])
def test_sampler_recovers_gaussian(sampler: str, steps: int, tol: float) -> None:
    mu = torch.tensor([0.3, -0.2, 0.0], dtype=torch.float64)
    std = 0.25
    edm = EDM()
    gen = torch.Generator().manual_seed(1)
    den = _gaussian_denoiser(mu, std)
    x = edm.sample(den, (40000, 3), steps=steps, sampler=sampler, generator=gen, dtype=torch.float64)
    assert torch.allclose(x.mean(0), mu, atol=0.01)
    np.testing.assert_allclose(x.std(0).numpy(), std, rtol=tol)


def test_ddim_ten_steps_matches_its_discrete_prediction() -> None:
    # With an exact Gaussian denoiser each DDIM step scales (x - mu) by r + (1 - r) s^2 / (s^2 + sigma^2);
    # at the paper's 10 exponential steps the spread comes out at this product (first-order solver).
    mu, std, n = 0.2, 0.25, 10
    sig = [80.0 * (0.001 / 80.0) ** (i / (n - 1)) for i in range(n)] + [0.0]
    factor = 80.0
    for a, b in zip(sig[:-1], sig[1:]):
        factor *= b / a + (1 - b / a) * std**2 / (std**2 + a**2)
    den = _gaussian_denoiser(torch.tensor([mu], dtype=torch.float64), std)
    x = EDM().sample(den, (40000, 1), steps=n, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert float(x.std()) == pytest.approx(factor, rel=0.02)
    assert float(x.mean()) == pytest.approx(mu * (1 - factor / 80.0), abs=0.005)
    assert 0.7 * std < factor < std


def test_solvers_converge_to_exact_ode_solution_at_their_order() -> None:
    # The PF-ODE of N(mu, s^2) data has the closed form x(sigma) - mu ∝ sqrt(s^2 + sigma^2).
    mu, std, smax = torch.tensor([0.1, 0.4], dtype=torch.float64), 0.3, 80.0
    noise = torch.randn(500, 2, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    exact = mu + std / math.sqrt(std**2 + smax**2) * (smax * noise - mu)
    edm = EDM(sigma_max=smax)
    den = _gaussian_denoiser(mu, std)
    err = {}
    for sampler in ("ddim", "heun"):
        for n in (30, 60, 120):
            x = edm.sample(den, noise.shape, steps=n, sampler=sampler, x_init=noise, dtype=torch.float64)
            err[sampler, n] = float((x - exact).abs().max())
    for n in (30, 60):
        assert 1.6 < err["ddim", n] / err["ddim", 2 * n] < 2.5  # first order
        assert 3.0 < err["heun", n] / err["heun", 2 * n] < 5.0  # second order
    assert err["heun", 120] < 2e-3


def test_ddim_equals_euler_and_evaluation_counts() -> None:
    edm = EDM()
    calls = {"n": 0}
    base = _gaussian_denoiser(torch.zeros(2, dtype=torch.float64), 0.5)

    def counted(x: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        calls["n"] += 1
        return base(x, s)

    noise = torch.randn(8, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    out = {}
    for sampler, expected in [("ddim", 10), ("euler", 10), ("heun", 19)]:
        calls["n"] = 0
        out[sampler] = edm.sample(counted, noise.shape, steps=10, sampler=sampler, x_init=noise, dtype=torch.float64)
        assert calls["n"] == expected
    assert torch.allclose(out["ddim"], out["euler"], atol=1e-10)


def test_sampling_is_seeded_and_batched() -> None:
    edm = EDM()
    den = _gaussian_denoiser(torch.zeros(4), 0.5)
    a = edm.sample(den, (6, 4), generator=torch.Generator().manual_seed(5))
    b = edm.sample(den, (6, 4), generator=torch.Generator().manual_seed(5))
    c = edm.sample(den, (6, 4), generator=torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.allclose(a, c)


def test_loss_is_weighted_denoising_error() -> None:
    edm = EDM()
    x0 = torch.randn(5, 4, 2, generator=torch.Generator().manual_seed(0))

    def zero_net(x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(x)

    gen_a, gen_b = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    loss = edm.loss(zero_net, x0, generator=gen_a)
    sigma = edm.sample_sigma(5, generator=gen_b)
    n = torch.randn(x0.shape, generator=gen_b)
    c_skip = 0.25 / (sigma**2 + 0.25)
    d = c_skip[:, None, None] * (x0 + sigma[:, None, None] * n)
    ref = (sigma**2 + 0.25) / (sigma * 0.5) ** 2 * (d - x0).pow(2).mean(dim=(1, 2))
    assert torch.allclose(loss, ref, rtol=1e-5)


def _denoiser(attention: str, num_obs_tokens: int | None, proprio: int = 1) -> TransformerDenoiser:
    torch.manual_seed(0)
    return TransformerDenoiser(
        action_dim=3,
        horizon=5,
        embed_dim=32,
        num_blocks=2,
        num_heads=4,
        attention=attention,
        num_goal_tokens=2,
        num_obs_tokens=num_obs_tokens,
        num_proprio_tokens=proprio,
    ).eval()


def _inputs(n_obs: int = 6, b: int = 3):
    g = torch.Generator().manual_seed(1)
    goal = torch.randn(b, 2, 32, generator=g)
    obs = torch.randn(b, n_obs, 32, generator=g)
    pro = torch.randn(b, 1, 32, generator=g)
    x = torch.randn(b, 5, 3, generator=g)
    c = torch.randn(b, generator=g)
    return goal, obs, pro, x, c


@pytest.mark.parametrize("attention", ["causal", "prefix", "full"])
def test_cached_keys_values_give_the_same_output(attention: str) -> None:
    net = _denoiser(attention, None)
    goal, obs, pro, x, c = _inputs()
    prefix = net.prefix(goal, obs, pro)
    full = net(x, c, prefix)
    cache = net.cache(prefix)
    assert (cache.keys_values is None) == (attention == "full")
    assert full.shape == (3, 5, 3)
    assert torch.allclose(net.forward_cached(x, c, cache), full, atol=1e-5)


@pytest.mark.parametrize("attention", ["causal", "prefix", "full"])
def test_last_block_on_action_tokens_only_is_the_full_pass(attention: str) -> None:
    """The last block computes the action tokens alone: the same outputs and gradients as the whole sequence."""
    net = _denoiser(attention, None)
    goal, obs, pro, x, c = _inputs()

    def whole_sequence() -> torch.Tensor:  # every block over every token, then the action tokens read
        h = torch.cat([net.prefix(goal, obs, pro), net._suffix(x, c)], dim=1)
        mask = net._mask(h.shape[1] - net.horizon - 1, h.shape[1], h.device)
        for block in net.blocks:
            h, _ = block(h, mask)
        return net.action_out(net.ln_f(h[:, -net.horizon :]))

    assert torch.equal(whole_sequence(), net.reference_forward(x, c, net.prefix(goal, obs, pro)))
    outs, grads = [], []
    for fn in (lambda: net(x, c, net.prefix(goal, obs, pro)), whole_sequence):
        net.zero_grad()
        out = fn()
        (out * torch.linspace(-1, 1, out.numel()).view_as(out)).sum().backward()
        outs.append(out.detach())
        grads.append({n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None})
    assert torch.allclose(outs[0], outs[1], atol=1e-6)
    assert grads[0].keys() == grads[1].keys()
    for name in grads[0]:
        assert torch.allclose(grads[0][name], grads[1][name], atol=1e-5), name


@pytest.mark.parametrize(("attention", "invariant"), [("prefix", True), ("full", True), ("causal", False)])
def test_variable_observation_tokens_have_no_position(attention: str, invariant: bool) -> None:
    # Without position embeddings on variable-count tokens, bidirectional attention over them is
    # permutation invariant; a causal layout is not.
    net = _denoiser(attention, None)
    goal, obs, pro, x, c = _inputs()
    perm = torch.randperm(obs.shape[1], generator=torch.Generator().manual_seed(0))
    a = net(x, c, net.prefix(goal, obs, pro))
    b = net(x, c, net.prefix(goal, obs[:, perm], pro))
    assert torch.allclose(a, b, atol=1e-5) == invariant
    # variable counts are accepted
    assert net(x, c, net.prefix(goal, obs[:, :2], pro)).shape == (3, 5, 3)


def test_fixed_observation_tokens_are_positioned_and_checked() -> None:
    net = _denoiser("full", 6)
    goal, obs, pro, x, c = _inputs()
    perm = torch.arange(5, -1, -1)
    assert not torch.allclose(net(x, c, net.prefix(goal, obs, pro)), net(x, c, net.prefix(goal, obs[:, perm], pro)))
    with pytest.raises(ValueError, match="expected 6 observation tokens"):
        net.prefix(goal, obs[:, :4], pro)
    with pytest.raises(ValueError, match="noisy actions"):
        net(torch.zeros(3, 4, 3), c, net.prefix(goal, obs, pro))


def test_noise_level_changes_output_and_gradients_flow() -> None:
    net = _denoiser("causal", None).train()
    goal, obs, pro, x, c = _inputs()
    obs.requires_grad_(True)
    out = net(x, c, net.prefix(goal, obs, pro))
    out.sum().backward()
    assert obs.grad is not None and obs.grad.abs().sum() > 0
    net.eval()
    with torch.no_grad():
        a = net(x, c, net.prefix(goal, obs, pro))
        b = net(x, c + 1.0, net.prefix(goal, obs, pro))
    assert not torch.allclose(a, b)
