from __future__ import annotations

import copy
import statistics

import pytest
import torch
import yaml
from _tiny import GOALS, TinyDataModule, TinyEncoder, TinyPatchEncoder, collate, make_samples

from fourierpc import Observation
from fourierpc.diffusion import EDM
from fourierpc.goals import LearnedGoalEmbedding
from fourierpc.policy import ConcatEncoders, DiffusionPolicy, MinMaxNormalizer, Policy, StandardNormalizer, load

SMALL = dict(embed_dim=32, num_blocks=2, num_heads=2, attn_dropout=0.0, resid_dropout=0.0, mlp_dropout=0.0)


def _policy(**kw) -> Policy:  # noqa: ANN003
    torch.manual_seed(0)
    args = dict(action_dim=2, horizon=4, **SMALL)
    args.update(kw)
    enc = args.pop("encoder", None) or TinyEncoder()
    return Policy(enc, LearnedGoalEmbedding(list(GOALS), dim=16), **args)


def _stats(batch: dict) -> dict[str, torch.Tensor]:
    acts = batch["actions"].flatten(0, 1)
    return {"action_min": acts.min(0).values, "action_max": acts.max(0).values}


def test_normalizers_round_trip_and_guard_zero_range() -> None:
    mm = MinMaxNormalizer(3)
    mm.set_stats(torch.tensor([-2.0, 0.0, 5.0]), torch.tensor([2.0, 1.0, 5.0]))
    x = torch.tensor([[-2.0, 0.0, 5.0], [2.0, 1.0, 5.0], [0.0, 0.5, 5.0]])
    torch.testing.assert_close(mm.normalize(x), torch.tensor([[-1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]]))
    torch.testing.assert_close(mm.unnormalize(mm.normalize(x)), x)
    sn = StandardNormalizer(2)
    sn.set_stats(torch.tensor([1.0, 2.0]), torch.tensor([2.0, 0.0]))
    y = torch.tensor([[3.0, 4.0]])
    torch.testing.assert_close(sn.normalize(y), torch.tensor([[1.0, 2.0]]))
    torch.testing.assert_close(sn.unnormalize(sn.normalize(y)), y)
    with pytest.raises(ValueError, match=r"\['action_min'\] must have shape \[3\]"):
        mm.set_stats(torch.zeros(2), torch.ones(2))


def test_shapes_history_proprio_target_and_errors(tiny_batch) -> None:  # noqa: ANN001
    batch = tiny_batch(num=3, horizon=4, proprio_dim=2, target_dim=3, history=2)
    pol = _policy(proprio_dim=2, target_dim=3, history=2)
    assert batch["obs"].batch_size == 6
    prefix = pol.condition(batch["obs"], batch["goal"])
    # goal + target token, 2 frames x 1 obs token, 2 proprio tokens
    assert prefix.shape == (3, 2 + 2 + 2, 32)
    assert pol.loss(batch["obs"], batch["actions"], batch["goal"]).ndim == 0
    assert pol.predict_action_chunk(batch["obs"], batch["goal"]).shape == (3, 4, 2)
    with pytest.raises(ValueError, match="obs.proprio must be"):
        pol.condition(batch["obs"].replace(proprio=None), batch["goal"])
    with pytest.raises(ValueError, match="not a multiple of history=2"):
        pol.condition(batch["obs"][0], batch["goal"][:1])
    with pytest.raises(ValueError, match=r"actions must be \[B, 4, 2\]"):
        pol.loss(batch["obs"], batch["actions"][:, :3], batch["goal"])
    with pytest.raises(ValueError, match="3 goal strings for a batch of 2"):
        pol.condition(batch["obs"][:4], batch["goal"])


def test_policy_call_runs_encoder_once_and_denoiser_per_step(tiny_batch) -> None:  # noqa: ANN001
    batch = tiny_batch(num=2, horizon=4)
    pol = _policy().eval()
    calls = {"enc": 0, "den": 0}
    pol.encoder.register_forward_hook(lambda *a: calls.__setitem__("enc", calls["enc"] + 1))
    pol.denoiser.action_out.register_forward_hook(lambda *a: calls.__setitem__("den", calls["den"] + 1))
    gen = torch.Generator().manual_seed(0)
    cached = pol.predict_action_chunk(batch["obs"], batch["goal"], generator=gen)
    assert calls == {"enc": 1, "den": 10}
    pol.cache_kv = False
    plain = pol.predict_action_chunk(batch["obs"], batch["goal"], generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(cached, plain, atol=1e-5, rtol=1e-5)


def test_concat_encoders_and_variable_tokens(tiny_batch) -> None:  # noqa: ANN001
    batch = tiny_batch(num=2, horizon=4)
    enc = ConcatEncoders([TinyEncoder(token_dim=32), TinyPatchEncoder(token_dim=16)])
    assert enc.token_dim == 32 and enc.num_tokens is None
    assert enc(batch["obs"]).shape == (2, 1 + 6, 32)
    pol = _policy(encoder=enc)
    assert pol.predict_action_chunk(batch["obs"], batch["goal"]).shape == (2, 4, 2)


def _denoising_error(pol: Policy, batch: dict, sigmas=(1.0, 10.0, 80.0)) -> float:  # noqa: ANN001
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        prefix = pol.condition(batch["obs"], batch["goal"])
        x0 = pol.action_norm.normalize(batch["actions"])
        errs = []
        for s in sigmas:
            x = x0 + s * torch.randn(x0.shape, generator=gen)
            d = pol.edm.denoise(lambda u, c: pol.denoiser(u, c, prefix), x, torch.full((x0.shape[0],), s))
            errs.append(float((d - x0).pow(2).mean()))
    return statistics.mean(errs)


@pytest.mark.slow
def test_tiny_model_overfits_a_few_chunks() -> None:
    torch.set_num_threads(1)
    samples = make_samples(4, 4, 2)
    batch, big = collate(samples), collate(samples * 8)
    pol = _policy()
    pol.set_normalization(_stats(batch))
    before = _denoising_error(pol, batch)
    opt = torch.optim.AdamW(pol.parameters(), lr=2e-3, weight_decay=0.0)
    losses = []
    for _ in range(500):
        loss = pol.loss(big["obs"], big["actions"], big["goal"])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    after = _denoising_error(pol, batch)
    # The weighted EDM loss has an irreducible floor at tiny sigma (predicting the noise itself), so the
    # orders-of-magnitude check is on the denoising error at sigma >= 1, where the chunk must be recalled.
    assert after < before / 30, (before, after)
    assert statistics.mean(losses[-50:]) < statistics.mean(losses[:10]) / 2.5
    pol.eval()
    chunk = pol.predict_action_chunk(batch["obs"], batch["goal"], generator=torch.Generator().manual_seed(0))
    rmse = float((chunk - batch["actions"]).pow(2).mean().sqrt())
    spread = float(batch["actions"].std())
    assert rmse < 0.25 * spread, (rmse, spread)


def test_select_action_queue_and_history() -> None:
    samples = make_samples(2, 4, 2, history=2)
    batch = collate(samples)
    pol = _policy(history=2, action_steps=3).eval()
    b = 2
    # the current frames of both envs and their previous frames
    prev = batch["obs"][torch.tensor([0, 2])]
    cur = batch["obs"][torch.tensor([1, 3])]
    pol.reset(seed=7)
    calls = {"n": 0}
    pol.encoder.register_forward_hook(lambda *a: calls.__setitem__("n", calls["n"] + 1))
    pol.select_action(prev, GOALS[:b])  # history is padded with the first frame
    pol.reset(seed=7)
    calls["n"] = 0
    a0 = pol.select_action(prev, list(GOALS))
    acts = [a0] + [pol.select_action(cur, list(GOALS)) for _ in range(3)]
    assert calls["n"] == 2  # re-planned after action_steps = 3 actions
    # the first chunk is the one predicted from [prev, prev]
    ref = pol.predict_action_chunk(
        Observation.collate([prev[0], prev[0], prev[1], prev[1]]),
        list(GOALS),
        generator=torch.Generator().manual_seed(7),
    )
    torch.testing.assert_close(torch.stack(acts[:3], 1), ref[:, :3])
    assert acts[0].shape == (b, 2)
    with pytest.raises(ValueError, match="batch changed"):
        pol.select_action(cur[0], GOALS[0])


@pytest.mark.parametrize("m", [0.0, 0.5, -0.5])
def test_temporal_ensemble_is_the_weighted_mean_of_every_chunk_covering_the_step(m: float) -> None:
    batch = collate(make_samples(2, 4, 2))
    pol = _policy(action_steps=1, temporal_ensemble=m).eval()
    obs, goals = batch["obs"], list(GOALS)
    pol.reset(seed=3)
    got = [pol.select_action(obs, goals) for _ in range(6)]
    gen = torch.Generator().manual_seed(3)
    chunks = [pol.predict_action_chunk(obs, goals, generator=gen) for _ in range(6)]  # the same noise draws
    for t in range(6):
        made = list(range(max(0, t - pol.horizon + 1), t + 1))  # chunks still covering step t, oldest first
        preds = torch.stack([chunks[c][:, t - c] for c in made], 1)
        w = torch.exp(-m * torch.arange(len(made), dtype=preds.dtype))
        torch.testing.assert_close(got[t], (preds * (w / w.sum())[None, :, None]).sum(1))
    # the first step has one chunk only: its first action, exactly
    torch.testing.assert_close(got[0], chunks[0][:, 0])
    with pytest.raises(ValueError, match="batch changed"):
        pol.select_action(obs[0], GOALS[0])


def test_ema_update_and_deployable_share_weights(tiny_batch) -> None:  # noqa: ANN001
    model = DiffusionPolicy(
        TinyEncoder(), LearnedGoalEmbedding(list(GOALS), dim=16), action_dim=2, horizon=4, ema_decay=0.9, **SMALL
    )
    w0 = {k: v.clone() for k, v in model.ema_model.state_dict().items()}
    with torch.no_grad():
        for p in model.model.parameters():
            p.add_(1.0)
    model.update_ema()
    for name, p in model.ema_model.named_parameters():
        torch.testing.assert_close(p, 0.9 * w0[name] + 0.1 * dict(model.model.named_parameters())[name])
    dep = model.deployable()
    assert dep is model.ema_model and not dep.training
    assert all(not p.requires_grad for p in dep.parameters())
    batch = tiny_batch(num=2, horizon=4)
    torch.testing.assert_close(
        model.sample_actions(batch["obs"], batch["goal"], seed=1),
        dep.predict_action_chunk(batch["obs"], batch["goal"], torch.Generator().manual_seed(1)),
    )


def _config(tmp_path, **model_kw) -> str:  # noqa: ANN001, ANN003
    cfg = {
        "model": {
            "class_path": "fourierpc.policy.DiffusionPolicy",
            "init_args": {
                "encoder": {"class_path": "_tiny.TinyEncoder", "init_args": {"token_dim": 16}},
                "goal_encoder": {"class_path": "fourierpc.goals.LearnedGoalEmbedding", "init_args": {"dim": 8}},
                "lr": 1e-3,
                "lr_schedule": "cosine",
                "warmup_steps": 2,
                **SMALL,
                **model_kw,
            },
        },
        "data": {"class_path": "_tiny.TinyDataModule", "init_args": {"horizon": 4, "proprio_dim": 2}},
        "trainer": {
            "max_steps": 6,
            "accelerator": "cpu",
            "logger": False,
            "enable_checkpointing": False,
            "enable_progress_bar": False,
            "enable_model_summary": False,
            "limit_val_batches": 1,
            "default_root_dir": str(tmp_path),
        },
    }
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return str(path)


def test_cli_checkpoint_loads_without_lightning_and_reproduces_actions(tmp_path) -> None:  # noqa: ANN001
    from fourierpc.cli.main import FourierCLI

    cli = FourierCLI(["--config", _config(tmp_path)], run=False, datamodule_class=TinyDataModule)
    model, dm = cli.model, cli.datamodule
    assert model.hparams.action_dim == 2 and model.hparams.proprio_dim == 2  # linked from the data
    cli.trainer.fit(model, datamodule=dm)
    assert "train/loss" in cli.trainer.callback_metrics
    cli.trainer.validate(model, datamodule=dm, verbose=False)
    assert {"val/loss", "val/action_mse"} <= set(cli.trainer.callback_metrics)
    ckpt = tmp_path / "tiny.ckpt"
    cli.trainer.save_checkpoint(ckpt)

    # the datamodule's statistics and vocabulary live in the checkpoint
    stats = dm.normalization_stats()
    torch.testing.assert_close(model.ema_model.action_norm.high, stats["action_max"])
    assert model.ema_model.goal_encoder.vocabulary == dm.goals
    # EMA and raw weights differ after training; load uses the EMA ones
    assert not torch.equal(model.model.denoiser.action_out.weight, model.ema_model.denoiser.action_out.weight)

    policy = load(ckpt)  # torch.load(weights_only=True)
    assert isinstance(policy, Policy) and not policy.training
    torch.testing.assert_close(policy.action_norm.high, stats["action_max"])
    torch.testing.assert_close(policy.proprio_norm.std, stats["proprio_std"])
    torch.testing.assert_close(policy.denoiser.action_out.weight, model.ema_model.denoiser.action_out.weight)

    batch = collate(dm.samples[:3])
    expected = model.sample_actions(batch["obs"], batch["goal"], seed=3)
    policy.reset(seed=3)
    got = torch.stack([policy.select_action(batch["obs"], batch["goal"]) for _ in range(4)], dim=1)
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=1e-6)

    # Lightning's own reload outside the CLI rebuilds the same module
    again = DiffusionPolicy.load_from_checkpoint(ckpt, weights_only=True)
    torch.testing.assert_close(again.sample_actions(batch["obs"], batch["goal"], seed=3), expected)


def test_python_built_checkpoint_needs_weights_only_false(tmp_path, tiny_batch) -> None:  # noqa: ANN001
    import lightning.pytorch as pl

    model = DiffusionPolicy(TinyEncoder(), LearnedGoalEmbedding(list(GOALS), dim=8), action_dim=2, horizon=4, **SMALL)
    trainer = pl.Trainer(max_steps=0, logger=False, enable_checkpointing=False, enable_progress_bar=False)
    trainer.strategy.connect(model)
    path = tmp_path / "py.ckpt"
    trainer.save_checkpoint(path)
    with pytest.raises(ValueError, match="pass weights_only=False"):
        load(path)
    policy = load(path, weights_only=False)
    batch = tiny_batch(num=2, horizon=4)
    torch.testing.assert_close(
        policy.predict_action_chunk(batch["obs"], batch["goal"], torch.Generator().manual_seed(0)),
        model.sample_actions(batch["obs"], batch["goal"], seed=0),
    )
    with pytest.raises(FileNotFoundError, match="no checkpoint file"):
        load(tmp_path / "missing.ckpt")


def test_deepcopy_and_default_goal_encoder_is_offline() -> None:
    model = DiffusionPolicy(TinyEncoder(), action_dim=2, horizon=4, **SMALL)
    assert type(model.model.goal_encoder).__name__ == "SentenceGoalEncoder"
    assert model.model.goal_proj.in_features == 384
    clone = copy.deepcopy(model.deployable())
    assert isinstance(clone, Policy)


def test_lognormal_noise_levels_follow_p_mean_and_p_std() -> None:
    enc = TinyEncoder()
    edm = EDM(noise_distribution="lognormal", p_mean=0.5, p_std=0.3)
    module = DiffusionPolicy(enc, LearnedGoalEmbedding(dim=4), action_dim=2, horizon=3, embed_dim=8, num_blocks=1,
                             num_heads=1, edm=edm)  # fmt: skip
    edm = module.model.edm
    assert (edm.p_mean, edm.p_std) == (0.5, 0.3)
    sig = edm.sample_sigma(20000, generator=torch.Generator().manual_seed(0))
    assert abs(float(sig.log().mean()) - 0.5) < 0.01 and abs(float(sig.log().std()) - 0.3) < 0.01


def test_proprio_fourier_maps_raw_proprio_and_resolves_millimetres(tiny_batch) -> None:  # noqa: ANN001
    batch = tiny_batch(num=3, horizon=4, proprio_dim=2)
    plain, mapped = _policy(proprio_dim=2), _policy(proprio_dim=2, proprio_fourier=True)
    assert plain.proprio_proj.in_features == 2 and not hasattr(plain, "proprio_features")
    # standardised values beside the paper's 2 x 16 bands per coordinate
    assert mapped.proprio_proj.in_features == 2 + 2 * 2 * 16
    assert mapped.condition(batch["obs"], batch["goal"]).shape == plain.condition(batch["obs"], batch["goal"]).shape
    assert mapped.loss(batch["obs"], batch["actions"], batch["goal"]).isfinite()
    # a 1 mm move of the end effector changes the Fourier part by O(1) (2 cm band), the standardised part by 1e-3
    p = torch.tensor([[0.100, -0.050], [0.101, -0.050]])
    feats = mapped.proprio_features(p)
    assert (feats[0] - feats[1]).abs().max() > 0.25
    # old checkpoints (no proprio_fourier) build the plain token
    assert (
        Policy(TinyEncoder(), LearnedGoalEmbedding(list(GOALS), dim=16), action_dim=2, proprio_dim=2).proprio_fourier
        is False
    )


def test_proprio_token_off_ignores_the_datas_proprioception(tiny_batch) -> None:  # noqa: ANN001
    batch = tiny_batch(num=3, horizon=4, proprio_dim=2, target_dim=3)
    with_token, without = (
        _policy(proprio_dim=2, target_dim=3),
        _policy(proprio_dim=2, target_dim=3, proprio_token=False),
    )
    assert without.proprio_dim == 0 and not hasattr(without, "proprio_proj")
    # goal + target token, 1 obs token, and the proprio token only where it is on
    assert with_token.condition(batch["obs"], batch["goal"]).shape == (3, 4, 32)
    assert without.condition(batch["obs"], batch["goal"]).shape == (3, 3, 32)
    # obs.proprio is not read: dropping it or changing it leaves the prefix as it was
    prefix = without.condition(batch["obs"], batch["goal"])
    torch.testing.assert_close(without.condition(batch["obs"].replace(proprio=None), batch["goal"]), prefix)
    moved = batch["obs"].replace(proprio=batch["obs"].proprio + 1.0)
    torch.testing.assert_close(without.condition(moved, batch["goal"]), prefix)
    assert not torch.allclose(
        with_token.condition(moved, batch["goal"]), with_token.condition(batch["obs"], batch["goal"])
    )
    without.set_normalization(_stats(batch))  # no proprioception statistics needed
    assert without.loss(batch["obs"], batch["actions"], batch["goal"]).isfinite()
    # the stored hyper-parameters rebuild the same policy (the data's proprio_dim kept, the token off)
    assert (without.init_args["proprio_dim"], without.init_args["proprio_token"]) == (2, False)
    rebuilt = Policy(TinyEncoder(), LearnedGoalEmbedding(list(GOALS), dim=16), **without.init_args)
    assert rebuilt.proprio_dim == 0 and not hasattr(rebuilt, "proprio_proj")


def test_memory_frame_keeps_the_episodes_first_frame_in_select_action(tiny_batch) -> None:  # noqa: ANN001
    batch = tiny_batch(num=4, horizon=4, proprio_dim=5, history=2)  # frames [memory, current] per sample
    obs = batch["obs"]
    mem = _policy(proprio_dim=5, history=2, memory_frame=True)
    # select_action keeps the episode's first frame first, and the latest frame second
    first, second, third = obs[torch.tensor([0])], obs[torch.tensor([1])], obs[torch.tensor([3])]
    mem.eval().reset(seed=0)
    for o in (first, second, third):
        mem.select_action(o, GOALS[0])
    assert mem._history._frames[0] is first and mem._history._frames[1] is third
    mem.reset()
    assert mem._history._frames == []
    with pytest.raises(ValueError, match="memory_frame needs history >= 2"):
        _policy(proprio_dim=5, memory_frame=True)
