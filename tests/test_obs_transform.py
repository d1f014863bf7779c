"""Rollout-time observation transforms (the paper's Gaussian-jitter ablation jitters rollouts too)."""

from __future__ import annotations

import torch

from fourierpc.cli.rollout import _jitter
from fourierpc.sim.evaluate import evaluate
from fourierpc.transforms import GaussianJitter


class _Recorder:
    action_dim = 4

    def reset(self, seed=None):
        self.seen = []

    def select_action(self, obs, goal):
        self.seen.append(obs.points[obs.mask()].clone())
        return torch.zeros(obs.batch_size, 4)


def test_obs_transform_reaches_the_policy_and_is_seeded():
    p = _Recorder()
    evaluate(p, "precision", episodes=1, max_steps=1, progress=False)
    clean = p.seen[0]
    jitter = GaussianJitter(0.05, train_only=False).eval()
    evaluate(p, "precision", episodes=1, max_steps=1, progress=False, obs_transform=jitter)
    noisy = p.seen[0]
    assert noisy.shape == clean.shape
    assert abs(float((noisy - clean).std()) - 0.05) < 0.01
    evaluate(p, "precision", episodes=1, max_steps=1, progress=False, obs_transform=jitter)
    assert torch.equal(p.seen[0], noisy), "the transform's noise must follow evaluate's seed"


def test_cli_jitter_option():
    assert _jitter(0.0) is None
    j = _jitter(0.05)
    assert isinstance(j, GaussianJitter) and not j.training
