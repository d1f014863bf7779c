"""The built-in precision task: ray casting, observations, contact dynamics, expert and env protocol."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fourierpc.geometry import PointCloudPreprocessor
from fourierpc.integrations.precision import (
    Boxes,
    PegState,
    PrecisionConfig,
    PrecisionEnv,
    PrecisionExpert,
    camera_rays,
    goal_texts,
    intrinsics_from_fov,
    is_free,
    look_at,
    overlaps_fixture,
    raycast_boxes,
    run_expert,
    slot_containing,
    step_peg,
)
from fourierpc.sim import Env, list_envs, make_env, register_env


@pytest.fixture(scope="module")
def env() -> PrecisionEnv:
    return PrecisionEnv(seed=0)


def _unproject(depth: np.ndarray, k: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """Independent float64 unprojection with pixel centres at +0.5 (row-major per view)."""
    out = []
    for d, kk, t in zip(depth, k, c2w):
        h, w = d.shape
        v, u = np.mgrid[0:h, 0:w]
        x = (u + 0.5 - kk[0, 2]) / kk[0, 0] * d
        y = (v + 0.5 - kk[1, 2]) / kk[1, 1] * d
        cam = np.stack([x, y, d], -1).reshape(-1, 3)
        world = cam @ t[:3, :3].T + t[:3, 3]
        out.append(world[d.reshape(-1) > 0])
    return np.concatenate(out)


def _filter(points: np.ndarray, cfg: PrecisionConfig) -> np.ndarray:
    lo, hi = np.array(cfg.crop_low), np.array(cfg.crop_high)
    keep = np.all((points >= lo) & (points <= hi), axis=1) & (points[:, 2] > cfg.table_margin)
    return points[keep]


# ----- ray casting -----
def test_raycast_single_box_analytic() -> None:
    boxes = Boxes(np.array([[0.0, 0.0, 0.5]]), np.array([[0.1, 0.2, 0.5]]), np.array([0.3]))
    origins = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0], [5.0, 5.0, 2.0]])
    dirs = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, -2.0], [0.0, 0.0, -1.0]])
    t, idx = raycast_boxes(origins, dirs, boxes)
    assert t[0].item() == pytest.approx(1.0, abs=1e-6)  # top face at z = 1
    assert t[1].item() == pytest.approx(0.5, abs=1e-6)  # parameter scales with 1/|d|
    assert math.isinf(t[2].item()) and idx.tolist() == [0, 0, -1]
    # A horizontal ray along the box's own x axis enters at the rotated face x' = -0.1.
    c, s = math.cos(0.3), math.sin(0.3)
    t, _ = raycast_boxes(torch.tensor([-c, -s, 0.5]), torch.tensor([[c, s, 0.0]]), boxes)
    assert t[0].item() == pytest.approx(1.0 - 0.1, abs=1e-6)


def test_rendered_depth_lies_on_box_surfaces(env: PrecisionEnv) -> None:
    env.reset(seed=5)
    env.step(np.array([0.01, 0.0, -0.01, 0.05]))
    depth = env.render_depth()
    assert depth.shape == (3, env.config.image_size, env.config.image_size)
    pts = _unproject(depth.astype(np.float64), env.intrinsics, env.cam2world)
    sd = env.scene_boxes().signed_distance(pts)  # [N, K]
    assert np.abs(sd).min(axis=1).max() < 2e-5  # every hit is on some surface
    assert sd.min() > -2e-5  # and inside no solid
    # Every solid that faces a camera is seen, including the peg.
    seen = np.abs(sd).argmin(axis=1)
    assert {len(env.scene_boxes()) - 2, len(env.scene_boxes()) - 1} <= set(seen.tolist())


def test_pixel_jitter_moves_the_sampling_grid_and_points_stay_on_surfaces() -> None:
    cfg = PrecisionConfig()
    pre = PointCloudPreprocessor(
        max_depth=cfg.max_depth, crop_min=cfg.crop_low, crop_max=cfg.crop_high, table_height=0.0,
        table_margin=cfg.table_margin, num_random=None, voxel_size=None,
    )  # fmt: skip
    env = PrecisionEnv(cfg, preprocessor=pre, pixel_jitter=0.5)
    first = env.reset(seed=5).points[0].double().numpy()
    grids = []
    for _ in range(3):
        obs = env.step(np.array([0.005, 0.0, -0.005, 0.02]))[0]
        k = env._k_t.double().numpy()  # the shifted intrinsics of this frame
        shift = k[:, :2, 2] - env.intrinsics[:, :2, 2]
        assert np.all(np.abs(shift) <= 0.5) and np.abs(shift).max() > 1e-3
        grids.append(shift)
        pts = obs.points[0].double().numpy()
        sd = env.scene_boxes().signed_distance(pts)
        assert np.abs(sd).min(axis=1).max() < 3e-5  # the unprojection used the same shifted grid
        # an independent unprojection through the grid render_depth drew (a new one) lies on the surfaces too
        depth = env.render_depth().astype(np.float64)
        ref = _filter(_unproject(depth, env._k_t.double().numpy(), env.cam2world), cfg)
        assert ref.shape[0] > 0.9 * pts.shape[0]
        assert np.abs(env.scene_boxes().signed_distance(ref)).min(axis=1).max() < 3e-5
    assert not np.allclose(grids[0], grids[1])
    # same episode seed, same grids (episodes stay reproducible)
    again = PrecisionEnv(cfg, preprocessor=pre, pixel_jitter=0.5)
    np.testing.assert_array_equal(again.reset(seed=5).points[0].double().numpy(), first)
    # a vanishing jitter renders what the fixed grid renders
    fixed, tiny = PrecisionEnv(seed=0), PrecisionEnv(seed=0, pixel_jitter=1e-7)
    fixed.reset(seed=5), tiny.reset(seed=5)
    for e in (fixed, tiny):
        e.step(np.array([0.01, 0.0, -0.005, 0.02]))
    assert np.abs(fixed.render_depth() - tiny.render_depth()).max() < 1e-6
    with pytest.raises(ValueError, match="pixel_jitter"):
        PrecisionConfig(pixel_jitter=0.7)


def test_camera_rays_have_unit_camera_z() -> None:
    k = intrinsics_from_fov(8, 6, 60.0)[None]
    c2w = look_at((1.0, 0.5, 1.0), (0.0, 0.0, 0.0))[None]
    o, d = camera_rays(k, c2w, 6, 8)
    cam_z = (d.double().numpy() @ c2w[0, :3, :3])[:, 2]
    assert np.allclose(cam_z, 1.0, atol=1e-6)
    forward = c2w[0, :3, 2]
    assert np.allclose(forward, -np.array([1.0, 0.5, 1.0]) / np.linalg.norm([1.0, 0.5, 1.0]))
    assert np.allclose(o.numpy(), [1.0, 0.5, 1.0])


# ----- observations -----
def test_cloud_equals_independent_unprojection_without_voxels() -> None:
    cfg = PrecisionConfig()
    pre = PointCloudPreprocessor(
        max_depth=cfg.max_depth,
        crop_min=cfg.crop_low,
        crop_max=cfg.crop_high,
        table_height=0.0,
        table_margin=cfg.table_margin,
        num_random=None,
        voxel_size=None,
    )
    env = PrecisionEnv(cfg, preprocessor=pre)
    obs = env.reset(seed=2)
    ref = _filter(_unproject(env.render_depth().astype(np.float64), env.intrinsics, env.cam2world), cfg)
    got = obs.points[0].double().numpy()
    assert got.shape == ref.shape
    assert np.abs(got - ref).max() < 5e-6


def test_cloud_matches_independent_voxel_grid(env: PrecisionEnv) -> None:
    obs = env.reset(seed=4)
    cfg = env.config
    ref = _filter(_unproject(env.render_depth().astype(np.float64), env.intrinsics, env.cam2world), cfg)
    keys = np.floor(ref / cfg.voxel_size).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    centroids = np.zeros((len(counts), 3))
    np.add.at(centroids, inverse.reshape(-1), ref)
    centroids /= counts[:, None]
    got = obs.points[0].double().numpy()
    assert abs(len(got) - len(centroids)) <= max(2, 0.01 * len(centroids))
    # Observed points are the independent voxel centroids, except where float32 rounding puts a point
    # that lies exactly on a voxel border (the fixture top z = 0.05 m is one) into the neighbouring voxel.
    d = np.sqrt(((got[:, None, :] - centroids[None]) ** 2).sum(-1)).min(1)
    assert np.mean(d < 1e-5) > 0.95
    to_ref = np.sqrt(((got[:, None, :] - ref[None]) ** 2).sum(-1)).min(1)
    assert to_ref.max() < cfg.voxel_size * math.sqrt(3)
    assert 500 < len(got) < 3000
    assert obs.proprio is not None and obs.proprio.shape == (1, 5)


def test_determinism_per_seed() -> None:
    a, b = PrecisionEnv(), PrecisionEnv()
    oa, ob = a.reset(seed=11), b.reset(seed=11)
    assert torch.equal(oa.points, ob.points) and torch.equal(oa.proprio, ob.proprio) and a.goal == b.goal
    act = np.array([0.004, -0.003, -0.01, 0.02])
    for _ in range(3):
        oa, *_ = a.step(act)
        ob, *_ = b.step(act)
    assert torch.equal(oa.points, ob.points)
    oc = a.reset(seed=12)
    assert oc.points.shape != oa.points.shape or not torch.equal(oc.points, oa.points)
    # reset(None) draws episode seeds from the constructor seed.
    s1 = [PrecisionEnv(seed=3).reset().proprio for _ in range(2)]
    assert torch.equal(s1[0], s1[1])


# ----- contact geometry -----
def _corners(cfg: PrecisionConfig, x: float, y: float, yaw: float) -> np.ndarray:
    p = cfg.peg_size / 2
    local = np.array([[-p, -p], [p, -p], [p, p], [-p, p]])
    c, s = math.cos(yaw), math.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def test_slot_fit_and_overlap_against_corner_reference() -> None:
    cfg = PrecisionConfig()
    env = PrecisionEnv(cfg)
    env.reset(seed=1)
    scene = env.scene
    rng = np.random.default_rng(0)
    half = cfg.opening / 2
    checked = 0
    for _ in range(600):
        i = int(rng.integers(cfg.num_slots))
        gx, gy = scene.slot_world(i)
        x, y = gx + rng.uniform(-0.006, 0.006), gy + rng.uniform(-0.006, 0.006)
        yaw = scene.fixture_yaw + rng.uniform(-0.4, 0.4)
        local = np.array([scene.to_local(*c) for c in _corners(cfg, x, y, yaw)])
        margin = np.concatenate([half - np.abs(local[:, 0]), half - np.abs(local[:, 1] - scene.slot_offsets[i])])
        if np.abs(margin).min() < 1e-7:
            continue  # touching: either answer is fine
        assert (slot_containing(cfg, scene, x, y, yaw) == i) == bool(margin.min() > 0)
        checked += 1
    assert checked > 500
    # Overlap with the fixture footprint: a dense sample of the peg's footprint against the rectangle.
    hx, hy = scene.fixture_half
    u, v = np.meshgrid(np.linspace(-1, 1, 41), np.linspace(-1, 1, 41))
    for _ in range(200):
        x = scene.fixture_xy[0] + rng.uniform(-0.08, 0.08)
        y = scene.fixture_xy[1] + rng.uniform(-hy - 0.03, hy + 0.03)
        yaw = rng.uniform(-math.pi, math.pi)
        c, s = math.cos(yaw), math.sin(yaw)
        px = x + cfg.peg_size / 2 * (c * u - s * v)
        py = y + cfg.peg_size / 2 * (s * u + c * v)
        loc = np.array([scene.to_local(a, b) for a, b in zip(px.ravel(), py.ravel())])
        inside = (np.abs(loc[:, 0]) < hx - 1e-4) & (np.abs(loc[:, 1]) < hy - 1e-4)
        near = (np.abs(loc[:, 0]) < hx + 1e-3) & (np.abs(loc[:, 1]) < hy + 1e-3)
        if inside.any():
            assert overlaps_fixture(cfg, scene, x, y, yaw)
        elif not near.any():
            assert not overlaps_fixture(cfg, scene, x, y, yaw)


def _above_slot(env: PrecisionEnv, index: int, du: float = 0.0, dyaw: float = 0.0) -> PegState:
    scene, cfg = env.scene, env.config
    gx, gy = scene.slot_world(index)
    c, s = math.cos(scene.fixture_yaw), math.sin(scene.fixture_yaw)
    return PegState(gx + c * du, gy + s * du, cfg.fixture_height + 0.005, scene.fixture_yaw + dyaw)


def test_clearance_gates_insertion_and_walls_hold() -> None:
    env = PrecisionEnv(clearance=0.004)
    env.reset(seed=7)
    cfg, scene = env.config, env.scene
    down = np.array([0.0, 0.0, -0.01, 0.0])
    top = cfg.fixture_height
    for du, dyaw, enters in ((0.0, 0.0, True), (0.0016, 0.0, True), (0.0024, 0.0, False),
                             (0.0, math.radians(5), True), (0.0, math.radians(20), False)):  # fmt: skip
        s = _above_slot(env, 1, du, dyaw)
        for _ in range(3):
            s = step_peg(cfg, scene, s, down)
        assert (s.z < top - 0.01) == enters, (du, dyaw, s)
        if not enters:
            assert s.z == pytest.approx(top, abs=1e-4)  # resting on the fixture top
    # Inside the slot the walls stop lateral motion and the floor stops the descent.
    s = _above_slot(env, 0)
    for _ in range(6):
        s = step_peg(cfg, scene, s, down)
    assert s.z == pytest.approx(top - cfg.slot_depth, abs=1e-4)
    for push in ([0.01, 0, 0, 0], [0, -0.01, 0, 0], [0, 0, 0, 0.08], [-0.01, 0.01, 0, -0.08]):
        for _ in range(3):
            s = step_peg(cfg, scene, s, np.array(push))
            assert slot_containing(cfg, scene, s.x, s.y, s.yaw) == 0
            assert is_free(cfg, scene, s.x, s.y, s.z, s.yaw)


def test_success_only_in_goal_slot() -> None:
    env = PrecisionEnv()
    env.reset(seed=3, goal_index=2)
    assert env.goal == goal_texts(3)[2] == "insert the peg into the left slot"
    for index, expect in ((0, False), (2, True)):
        env.reset(seed=3, goal_index=2)
        env.state = _above_slot(env, index)
        info = {}
        for _ in range(4):
            _, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0, -0.01, 0.0]))
            if terminated:
                break
        assert info["slot"] == index and info["success"] is expect and terminated is expect
        assert reward == float(expect)


def test_actions_are_clipped_and_validated(env: PrecisionEnv) -> None:
    env.reset(seed=0)
    before = env.state.as_array()
    env.step(np.array([1.0, -1.0, 1.0, 1.0]))
    delta = env.state.as_array() - before
    assert np.allclose(np.abs(delta), [0.01, 0.01, 0.01, 0.08], atol=1e-9)
    with pytest.raises(ValueError, match="4 values"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0, 0, 0]))
    with pytest.raises(RuntimeError, match="reset"):
        PrecisionEnv().step(np.zeros(4))


def test_truncation_at_step_limit() -> None:
    env = PrecisionEnv(max_episode_steps=3)
    env.reset(seed=0)
    flags = [env.step(np.zeros(4))[3] for _ in range(3)]
    assert flags == [False, False, True]


# ----- expert -----
def test_expert_succeeds_near_always_at_default_clearance(env: PrecisionEnv) -> None:
    results = [run_expert(env, seed, observe=False) for seed in range(40)]
    rate = np.mean([r.success for r in results])
    assert rate >= 0.95
    assert max(len(r.actions) for r in results) < env.max_episode_steps
    # Noise makes the demonstrations differ from the noiseless expert's.
    clean = run_expert(env, 0, PrecisionExpert(noise=0.0), observe=False)
    assert clean.success and not np.allclose(clean.actions[:5], results[0].actions[:5])


def test_expert_records_clean_labels_at_perturbed_states(env: PrecisionEnv) -> None:
    """DART-style demonstrations: the noise perturbs the executed action, the label is the noise-free one."""
    expert, clean_expert = PrecisionExpert(), PrecisionExpert(noise=0.0)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    style = expert.begin(env, rng)
    offsets, near = [], []
    for _ in range(env.max_episode_steps):
        gx, gy = env.scene.slot_world(env.scene.goal_index)
        close = math.hypot(gx - env.state.x, gy - env.state.y) < 0.01 and env.state.z >= env.config.fixture_height
        executed, label = expert.act_and_label(env, rng, style)
        # the label is the noise-free expert's action at this very state (same style)
        np.testing.assert_allclose(label, clean_expert.act_and_label(env, rng, style)[0], atol=1e-7)
        offsets.append(float(np.abs(executed - label)[:2].max()))
        if close:
            near.append(offsets[-1])
        if env.step(executed)[2]:
            break
    assert max(offsets) > 1e-3  # far from the slot the executed actions are perturbed by millimetres
    # near the slot (but not inside it) the perturbation keeps a floor of near_noise x the far-field noise
    assert near and min(near) > 0, "within 1 cm of the slot the expert is still perturbed (near_noise floor)"
    executed_labels = run_expert(env, 5, PrecisionExpert(label="executed"), observe=False)
    clean_labels = run_expert(env, 5, PrecisionExpert(), observe=False)
    # same seed, same executed trajectory; only the recorded labels differ
    assert len(executed_labels.actions) == len(clean_labels.actions)
    assert not np.allclose(executed_labels.actions, clean_labels.actions)
    with pytest.raises(ValueError, match="label must be"):
        PrecisionExpert(label="noisy")
    with pytest.raises(ValueError, match="near_noise"):
        PrecisionExpert(near_noise=1.5)


@pytest.mark.parametrize("miss_range", [(0.004, 0.012), (0.0025, 0.004)])
def test_expert_misses_on_purpose_then_recovers(env: PrecisionEnv, miss_range: tuple[float, float]) -> None:
    """With miss_prob=1 every episode sets the peg down off the slot, then lifts, corrects and succeeds;
    also for misses of a few millimetres, the ones a policy makes."""
    expert = PrecisionExpert(miss_prob=1.0, miss_range=miss_range)
    top = env.config.fixture_height
    rested = 0
    for seed in range(6):
        ep = run_expert(env, seed, expert, observe=False)
        assert ep.success, seed
        style = ep.meta["style"]
        assert miss_range[0] <= math.hypot(style["miss_x"], style["miss_y"]) <= miss_range[1]
        # the peg rested on the fixture top (not in a slot) at some step, and later labels lift it (dz > 0);
        # a miss of barely more than half the clearance sometimes drops in anyway (the executed noise)
        resting = np.flatnonzero(np.abs(ep.proprio[:, 2] - top) < 5e-4)
        if resting.size:
            rested += 1
            assert (ep.actions[resting[0] :, 2] > 0).any(), seed
    assert rested >= (6 if miss_range[0] >= 0.004 else 4), rested
    # miss_prob=0 keeps the episodes of the plain expert exactly (same random draws)
    plain = run_expert(env, 4, PrecisionExpert(), observe=False)
    zero = run_expert(env, 4, PrecisionExpert(miss_prob=0.0), observe=False)
    np.testing.assert_array_equal(plain.actions, zero.actions)


def test_expert_episode_records_observations(env: PrecisionEnv) -> None:
    ep = run_expert(env, 21)
    assert ep.success and len(ep.points) == len(ep.actions) == len(ep.proprio)
    assert all(p.ndim == 2 and p.shape[1] == 3 and p.dtype == np.float32 for p in ep.points)
    assert np.all(np.abs(ep.actions[:, :3]) <= env.config.max_step + 1e-7)


def test_expert_rate_degrades_gracefully_at_tight_clearance() -> None:
    tight = PrecisionEnv(clearance=0.002)
    rate = np.mean([run_expert(tight, s, observe=False).success for s in range(15)])
    assert rate >= 0.8


# ----- protocol and registry -----
def test_protocol_and_registry() -> None:
    assert "precision" in list_envs()
    env = make_env("precision", clearance=0.003, seed=1)
    assert isinstance(env, Env) and env.config.clearance == 0.003
    assert isinstance(make_env("fourierpc.integrations.precision.PrecisionEnv"), PrecisionEnv)
    assert isinstance(make_env("fourierpc.integrations.precision:PrecisionEnv"), PrecisionEnv)
    assert (env.action_dim, env.proprio_dim, env.max_episode_steps) == (4, 5, 80)
    with pytest.raises(KeyError, match="unknown env 'nope'"):
        make_env("nope")
    with pytest.raises(ValueError, match="already registered"):
        register_env("precision", lambda **kw: PrecisionEnv(**kw))
    with pytest.raises(TypeError, match="unknown config fields"):
        PrecisionEnv(clearence=0.01)
    with pytest.raises(ValueError, match="clearance"):
        PrecisionConfig(clearance=-1.0)
    with pytest.raises(TypeError, match="lacking"):
        make_env("builtins.dict")


def test_render_frame(env: PrecisionEnv) -> None:
    env.reset(seed=0)
    img = env.render_frame(camera=2, size=48)
    assert img.shape == (48, 48, 3) and img.dtype == np.uint8
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 5
