"""Coordinate frames as a component: the transforms, the policy's use of them, statistics in the frame, loading."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from _tiny import GOALS, TinyEncoder

from fourierpc import Observation
from fourierpc.data import BaseDataModule, Episode, EpisodeWriter
from fourierpc.diffusion import EDM
from fourierpc.frames import BaseFrame, EndEffectorFrame, WorldFrame, quaternion_matrix, yaw_quaternion
from fourierpc.goals import LearnedGoalEmbedding
from fourierpc.policy import DiffusionPolicy, Policy, load, policy_arguments

SMALL = dict(embed_dim=32, num_blocks=2, num_heads=2, attn_dropout=0.0, resid_dropout=0.0, mlp_dropout=0.0)


def _random_quaternion(n: int, gen: torch.Generator) -> torch.Tensor:
    q = torch.randn(n, 4, generator=gen)
    return q / q.norm(dim=-1, keepdim=True)


def _obs(b: int = 3, n: int = 20, target_dim: int = 0, seed: int = 0, yaw_only: bool = False) -> Observation:
    gen = torch.Generator().manual_seed(seed)
    pos = torch.rand(b, 3, generator=gen) - 0.5
    quat = yaw_quaternion(torch.rand(b, generator=gen) * 6 - 3) if yaw_only else _random_quaternion(b, gen)
    return Observation(
        points=torch.rand(b, n, 3, generator=gen) - 0.5,
        target=torch.rand(b, target_dim, generator=gen) if target_dim else None,
        ee_pose=torch.cat([pos, quat], dim=-1),
    )


def test_quaternion_matrix_is_scalar_first_and_a_rotation() -> None:
    rot = quaternion_matrix(torch.tensor([[math.cos(0.25), 0.0, 0.0, math.sin(0.25)]]))[0]  # 0.5 rad about z
    torch.testing.assert_close(rot[:2, 0], torch.tensor([math.cos(0.5), math.sin(0.5)]))
    q = _random_quaternion(5, torch.Generator().manual_seed(1))
    r = quaternion_matrix(q)
    torch.testing.assert_close(r @ r.transpose(1, 2), torch.eye(3).expand(5, 3, 3), atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.linalg.det(r), torch.ones(5))


def test_yaw_frame_translates_then_turns_cloud_target_and_planar_actions() -> None:
    obs = _obs(target_dim=3, yaw_only=True)
    frame = EndEffectorFrame(rotation="yaw", action_dims=[0, 1], target_dims=2, target_yaw_dim=2)
    yaw = 2 * torch.atan2(obs.ee_pose[:, 6], obs.ee_pose[:, 3])
    got = frame.observation(obs)
    rel = obs.points - obs.ee_pose[:, None, :3]
    c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
    torch.testing.assert_close(got.points[..., 0], c * rel[..., 0] + s * rel[..., 1])
    torch.testing.assert_close(got.points[..., 1], -s * rel[..., 0] + c * rel[..., 1])
    torch.testing.assert_close(got.points[..., 2], rel[..., 2])
    t_rel = obs.target[:, :2] - obs.ee_pose[:, :2]
    torch.testing.assert_close(got.target[:, 0], c[:, 0] * t_rel[:, 0] + s[:, 0] * t_rel[:, 1])
    angle = torch.atan2(
        torch.sin(got.target[:, 2] - obs.target[:, 2] + yaw), torch.cos(got.target[:, 2] - obs.target[:, 2] + yaw)
    )
    torch.testing.assert_close(angle, torch.zeros(3), atol=1e-5, rtol=0)
    # a world action along the heading is +x in the frame; dz and dyaw are left alone; the round trip is exact
    actions = torch.zeros(3, 4, 4)
    actions[..., 0], actions[..., 1], actions[..., 2:] = c, s, 0.3
    pose = frame.current_pose(obs)
    turned = frame.actions_to_frame(actions, pose)
    torch.testing.assert_close(turned[..., 0], torch.ones(3, 4))
    torch.testing.assert_close(turned[..., 1], torch.zeros(3, 4), atol=1e-6, rtol=0)
    torch.testing.assert_close(turned[..., 2:], actions[..., 2:])
    torch.testing.assert_close(frame.actions_to_world(turned, pose), actions)


def test_full_frame_is_invariant_to_moving_scene_and_end_effector_together() -> None:
    obs = _obs(target_dim=3)
    frame = EndEffectorFrame(rotation="full", action_dims=[0, 1, 2], target_dims=3)
    rot = quaternion_matrix(obs.ee_pose[:, 3:])
    got = frame.observation(obs)
    expected = torch.einsum("bij,bni->bnj", rot, obs.points - obs.ee_pose[:, None, :3])  # R^T (p - o)
    torch.testing.assert_close(got.points, expected)
    # one rigid motion of the whole world (scene, end effector, target) leaves the frame's view unchanged
    g = quaternion_matrix(torch.tensor([[0.8, 0.2, -0.4, 0.4]]))[0]
    shift = torch.tensor([0.3, -0.1, 0.05])
    w, x, y, z = obs.ee_pose[:, 3:].unbind(-1)
    gq = torch.tensor([0.8, 0.2, -0.4, 0.4]) / torch.tensor([0.8, 0.2, -0.4, 0.4]).norm()
    gw, gx, gy, gz = gq.unbind(-1)
    quat = torch.stack(  # gq * q
        [gw * w - gx * x - gy * y - gz * z, gw * x + gx * w + gy * z - gz * y,
         gw * y - gx * z + gy * w + gz * x, gw * z + gx * y - gy * x + gz * w], dim=-1)  # fmt: skip
    moved = Observation(
        points=obs.points @ g.T + shift,
        target=obs.target @ g.T + shift,
        ee_pose=torch.cat([obs.ee_pose[:, :3] @ g.T + shift, quat], dim=-1),
    )
    again = frame.observation(moved)
    torch.testing.assert_close(again.points, got.points, atol=1e-5, rtol=0)
    torch.testing.assert_close(again.target, got.target, atol=1e-5, rtol=0)
    # displacements in the world turn with the frame; absolute targets also move with its origin
    actions = torch.randn(3, 5, 4)
    pose = frame.current_pose(obs)
    torch.testing.assert_close(frame.actions_to_world(frame.actions_to_frame(actions, pose), pose), actions)
    absolute = EndEffectorFrame(rotation="full", action_dims=[0, 1, 2], absolute_actions=True)
    at_origin = actions.clone()
    at_origin[..., :3] = obs.ee_pose[:, None, :3]
    torch.testing.assert_close(
        absolute.actions_to_frame(at_origin, pose)[..., :3], torch.zeros(3, 5, 3), atol=1e-6, rtol=0
    )
    torch.testing.assert_close(absolute.actions_to_world(absolute.actions_to_frame(actions, pose), pose), actions)


def test_history_frames_are_all_expressed_in_the_current_frame() -> None:
    obs = _obs(b=4)  # 2 samples x 2 frames, sample-major
    frame = EndEffectorFrame(rotation="full")
    got = frame.observation(obs, history=2)
    for sample in range(2):
        cur = obs[torch.tensor([2 * sample + 1])]
        for t in range(2):
            one = obs[torch.tensor([2 * sample + t])].replace(ee_pose=cur.ee_pose)
            torch.testing.assert_close(got.points[2 * sample + t], frame.observation(one).points[0])


def test_frames_validate_their_inputs() -> None:
    with pytest.raises(ValueError, match=r"needs obs.ee_pose \[B\*T, 7\]"):
        EndEffectorFrame().observation(Observation(points=torch.zeros(1, 2, 3)))
    with pytest.raises(ValueError, match=r"needs obs.base_pose"):
        BaseFrame().observation(_obs())
    with pytest.raises(ValueError, match="rotation must be one of"):
        EndEffectorFrame(rotation="roll")
    with pytest.raises(ValueError, match="must name x, y and z"):
        EndEffectorFrame(rotation="full", action_dims=[0, 1])
    with pytest.raises(ValueError, match="target_yaw_dim needs rotation='yaw'"):
        EndEffectorFrame(rotation="full", target_yaw_dim=0)
    with pytest.raises(ValueError, match=r"action_dims \[0, 1, 2\] must be below action_dim=2"):
        Policy(TinyEncoder(), LearnedGoalEmbedding(list(GOALS), dim=16), action_dim=2, horizon=4,
               reference_frame=EndEffectorFrame(action_dims=[0, 1, 2]), **SMALL)  # fmt: skip
    with pytest.raises(ValueError, match="Observation.ee_pose must have shape"):
        Observation(points=torch.zeros(1, 2, 3), ee_pose=torch.zeros(1, 4))
    assert WorldFrame().observation(_obs()).points is not None and not WorldFrame().moves_actions


def test_policy_sees_the_frame_and_needs_no_proprio_token() -> None:
    obs = _obs(b=3, target_dim=3)
    frame = EndEffectorFrame(rotation="full", action_dims=[0, 1, 2], target_dims=3)
    torch.manual_seed(0)
    pol = Policy(TinyEncoder(), LearnedGoalEmbedding(list(GOALS), dim=16), action_dim=4, horizon=4, target_dim=3,
                 reference_frame=frame, **SMALL).eval()  # fmt: skip
    assert pol.proprio_dim == 0 and obs.proprio is None
    goals = [GOALS[0]] * 3
    actions = torch.randn(3, 4, 4)
    assert pol.loss(obs, actions, goals).isfinite()
    # the network's labels are the frame's; what leaves the policy is back in the world frame
    pose = frame.current_pose(obs)
    torch.testing.assert_close(pol.labels(actions, obs), frame.actions_to_frame(actions, pose))
    torch.testing.assert_close(pol.to_world(pol.labels(actions, obs), obs), actions, atol=1e-5, rtol=0)
    chunk = pol.predict_action_chunk(obs, goals, generator=torch.Generator().manual_seed(0))
    raw = pol.action_norm.unnormalize(pol.sample(obs, goals, generator=torch.Generator().manual_seed(0)).float())
    torch.testing.assert_close(chunk, frame.actions_to_world(raw, pose))


class _FramedData(BaseDataModule):
    """Episodes that drive along the world's +x while the end effector's heading turns a full circle."""

    def __init__(self, cache_dir: str) -> None:
        super().__init__(cache_dir, horizon=3, batch_size=8, num_workers=0, val_fraction=0.0)

    def cache_params(self) -> dict:
        return {"source": "framed-test"}

    def build_cache(self, writer: EpisodeWriter) -> None:
        for ep in range(4):
            yaw = np.linspace(0, 2 * np.pi, 30, dtype=np.float32) + ep
            speed = np.linspace(0.005, 0.01, 30, dtype=np.float32)
            side = 0.001 * np.sin(7 * yaw)
            actions = np.stack([speed, side, np.full_like(yaw, 0.002 * ep)], 1)
            half = yaw / 2
            zero = np.zeros_like(yaw)
            pose = np.stack([zero, zero, zero, np.cos(half), zero, zero, np.sin(half)], 1)
            points = [np.random.default_rng(t).random((16, 3), dtype=np.float32) for t in range(30)]
            writer.add(Episode(points=points, actions=actions, ee_pose=pose, goal="drive", task="framed"))


def test_action_statistics_are_computed_in_the_frame_so_labels_stay_in_range(tmp_path: Path) -> None:
    dm = _FramedData(str(tmp_path / "cache"))
    dm.prepare_data()
    dm.setup("fit")
    frame = EndEffectorFrame(rotation="yaw", action_dims=[0, 1])
    world, framed = dm.normalization_stats(), dm.normalization_stats(frame=frame)
    # in the world dx is 5..10 mm and dy within 1 mm; in the turning frame both cover about +-1 cm
    assert world["action_min"][0] > 0.004 and framed["action_min"][0] < -0.009 and framed["action_max"][1] > 0.009
    torch.testing.assert_close(framed["action_min"][2], world["action_min"][2])  # dz does not turn
    batch = next(iter(dm.train_dataloader()))
    pol = Policy(
        TinyEncoder(), LearnedGoalEmbedding(["drive"], dim=16), action_dim=3, horizon=3, reference_frame=frame, **SMALL
    )
    peak = {}
    for name, stats in (("framed", framed), ("world", world)):
        pol.set_normalization(stats)
        peak[name] = float(pol.action_norm.normalize(pol.labels(batch["actions"], batch["obs"])).abs().max())
    assert peak["framed"] <= 1.0 + 1e-5 < 2.0 < peak["world"]  # world statistics let labels leave [-1, 1]
    # the datamodule's statistics reach the policy through DiffusionPolicy.setup, in the policy's frame
    with pytest.raises(ValueError, match="needs the pose field 'base_pose'"):
        dm.normalization_stats(frame=BaseFrame(action_dims=[0, 1]))


def test_load_keeps_every_policy_argument(tmp_path: Path) -> None:
    values = dict(
        horizon=3, history=2, memory_frame=True, embed_dim=16, num_blocks=1, num_heads=2, attn_dropout=0.05,
        resid_dropout=0.02, mlp_dropout=0.01, attention="prefix", num_steps=3, sampler="euler", action_steps=2,
        temporal_ensemble=0.1, cache_kv=False, proprio_fourier=True, proprio_dim=5, proprio_token=False, target_dim=3,
        reference_frame=EndEffectorFrame(rotation="yaw", action_dims=[0, 1], target_dims=2),
        edm=EDM(sigma_max=40.0, noise_distribution="uniform"),
    )  # fmt: skip
    assert set(values) | {"action_dim"} == set(policy_arguments()), "a new Policy argument needs a value here"
    module = DiffusionPolicy(TinyEncoder(), LearnedGoalEmbedding(list(GOALS), dim=16), action_dim=2, **values)
    ckpt = tmp_path / "x.ckpt"
    torch.save({"hyper_parameters": dict(module.hparams), "state_dict": module.state_dict()}, ckpt)
    loaded = load(ckpt, weights_only=False)
    for name in policy_arguments():
        want, got = module.model.init_args[name], loaded.init_args[name]
        if isinstance(want, torch.nn.Module):
            assert repr(got) == repr(want), name
        else:
            assert got == want, name
