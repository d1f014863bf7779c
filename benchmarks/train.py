"""Training speed, measured side by side in one run: every encoder with and without Fourier features.

Usage:
    python benchmarks/train.py [--quick | --paper] [--encoders PointPatch DP3 ...] [--repeats 5]
        [--batch B] [--points N] [--device cpu|cuda] [--threads T] [--precision 32|bf16-mixed]
        [--skip-pipeline] [--skip-fixes] [--skip-memory] [--json FILE]

Prints (medians over interleaved repeats A B A B ..., so load on a shared machine hits every variant alike):

* **Train step**: forward + backward + AdamW + EMA of a ``DiffusionPolicy`` for each encoder with
  ``CartesianFeatures`` ("no FF") and ``FourierFeatures`` ("+ FF"): median ms, samples/s, peak tensor memory
  and the ratio FF / no FF (target for PointPatch: at most 1.05).
* **Where the time goes**: the PointPatch + FF step split into its stages (profiler), top operators.
* **Input pipeline**: the built-in task's ``PrecisionDataModule`` with its default loader settings
  (``num_workers=2``, persistent workers): share of each step spent waiting for data, the workers'
  cache-read + collate throughput, the depth -> voxelised cloud preprocessing throughput per worker and the
  training consumption in frames/s.
* **Fixes**: before / after of the speed fixes made from this profile, in the same run.

Clouds are real observations of the built-in precision task (ray-cast depth from 3 cameras, preprocessed by
``PointCloudPreprocessor``), resampled to exactly ``--points`` points per cloud; point maps and RGB images
come from the same depth frames. The script prints its figures (and, with ``--json FILE``, writes the raw
numbers); it never edits a docs page.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import json
import os
import platform
import shlex
import statistics
import sys
import tempfile
import time
import weakref
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_leaves

from fourierpc import Observation
from fourierpc._io import atomic_write_text
from fourierpc.encoders import RGB, MultiModal, PointPatch, create_encoder
from fourierpc.features import CartesianFeatures, FourierFeatures
from fourierpc.geometry.projection import depth_to_points
from fourierpc.goals import LearnedGoalEmbedding
from fourierpc.policy import DiffusionPolicy

if os.path.dirname(os.path.abspath(__file__)) not in sys.path:  # the shared timing helper beside this script
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import median_time, round_robin, synchronize  # noqa: E402

ALL_ENCODERS = ("PointPatch", "PointPatchAttn", "PCM", "DP3", "PointTransformer", "PointMap", "RGB", "MultiModal")
NO_FF_HOOK = ("RGB",)  # encoders without a point feature map: one row, no ratio
HORIZON, ACTION_DIM, PROPRIO_DIM = 10, 4, 5
GOALS = (
    "insert the peg into the left slot",
    "insert the peg into the middle slot",
    "insert the peg into the right slot",
)


# ---------------------------------------------------------------------------------------------- settings


@dataclass
class Setting:
    """One benchmark configuration (printed with the results)."""

    name: str
    batch: int
    points: int
    image: int
    repeats: int
    pipeline_steps: int
    pipeline_batch: int
    encoders: tuple[str, ...]
    note: str = ""


PRESETS = {
    "quick": Setting(
        "quick",
        batch=2,
        points=512,
        image=32,
        repeats=3,
        pipeline_steps=4,
        pipeline_batch=8,
        encoders=ALL_ENCODERS,
        note="smoke-test sizes",
    ),  # fmt: skip
    "default": Setting(
        "default",
        batch=8,
        points=1024,
        image=64,
        repeats=5,
        pipeline_steps=8,
        pipeline_batch=16,
        encoders=ALL_ENCODERS,
        note="CPU-sized: the built-in task's clouds (about 1100 points after 5 mm voxels)",
    ),  # fmt: skip
    "paper": Setting(
        "paper",
        batch=64,
        points=8192,
        image=128,
        repeats=5,
        pipeline_steps=10,
        pipeline_batch=64,
        encoders=ALL_ENCODERS,
        note="paper-sized: batch 64 (the shipped configs), 32768 random -> 1 cm voxel clouds capped "
        "at 8192 points, 128x128 cameras",
    ),  # fmt: skip
}


# ---------------------------------------------------------------------------------------------- timing


class PeakTensorMemory(TorchDispatchMode):
    """Peak bytes of tensor storages allocated inside the context (CPU or GPU).

    Every storage an operator returns is counted once when it appears and released when it is freed, so
    ``peak`` is the largest amount of step-allocated tensor memory alive at once (activations, gradients,
    temporaries, optimiser state created in the step).
    """

    def __init__(self) -> None:
        super().__init__()
        self.live = 0
        self.peak = 0
        self._sizes: dict[int, int] = {}

    def _free(self, key: int) -> None:
        self.live -= self._sizes.pop(key, 0)

    def __torch_dispatch__(self, func: Any, types: Any, args: Any = (), kwargs: Any = None) -> Any:
        out = func(*args, **(kwargs or {}))
        for t in tree_leaves(out):
            if isinstance(t, Tensor) and t.device.type != "meta":
                st = t.untyped_storage()
                key, size = st.data_ptr(), st.nbytes()
                if size and key not in self._sizes:
                    self._sizes[key] = size
                    self.live += size
                    self.peak = max(self.peak, self.live)
                    weakref.finalize(st, self._free, key)
        return out


def state_bytes(module: DiffusionPolicy, opt: torch.optim.Optimizer) -> int:
    """Bytes of weights (model and EMA), buffers and optimiser state that live across steps."""
    total = sum(t.numel() * t.element_size() for t in [*module.parameters(), *module.buffers()])
    for state in opt.state.values():
        total += sum(v.numel() * v.element_size() for v in state.values() if isinstance(v, Tensor))
    return total


# ---------------------------------------------------------------------------------------------- data


def precision_frames(num: int, image: int, seed: int = 0) -> list[dict[str, Tensor]]:
    """Real observations of the precision task: cloud, point maps ``[V, 3, H, W]`` and depth-shaded RGB."""
    from fourierpc.integrations.precision import PrecisionEnv

    env = PrecisionEnv(image_size=image)
    k = torch.as_tensor(env.intrinsics, dtype=torch.float32)
    c2w = torch.as_tensor(env.cam2world, dtype=torch.float32)
    frames = []
    try:
        for i in range(num):
            obs = env.reset(seed=seed + i)
            depth = torch.as_tensor(env.render_depth())
            pts, _ = depth_to_points(depth, k, c2w)
            v = depth.shape[0]
            pmap = pts.reshape(v, image, image, 3).permute(0, 3, 1, 2)
            pmap = torch.where(depth[:, None] > 0, pmap, torch.zeros(()))
            shade = (255 * (1 - depth.clamp(0, 1.5) / 1.5)).to(torch.uint8)
            rgb = shade[:, None].expand(v, 3, image, image).contiguous()
            frames.append({"points": obs.points[0], "point_maps": pmap, "rgb": rgb, "proprio": obs.proprio[0]})
    finally:
        env.close()
    return frames


def make_batch(frames: list[dict[str, Tensor]], batch: int, points: int, seed: int = 0) -> dict[str, Any]:
    """A training batch of ``batch`` frames, each cloud resampled to exactly ``points`` points."""
    gen = torch.Generator().manual_seed(seed)
    clouds, maps, rgbs, prop = [], [], [], []
    for i in range(batch):
        f = frames[i % len(frames)]
        p = f["points"]
        if p.shape[0] >= points:
            idx = torch.randperm(p.shape[0], generator=gen)[:points]
            c = p[idx]
        else:  # upsample with 1 mm jitter: same geometry, more points
            idx = torch.randint(p.shape[0], (points,), generator=gen)
            c = p[idx] + 0.001 * torch.randn(points, 3, generator=gen)
        clouds.append(c)
        maps.append(f["point_maps"])
        rgbs.append(f["rgb"])
        prop.append(f["proprio"])
    obs = Observation(
        points=torch.stack(clouds),
        point_maps=torch.stack(maps),
        rgb=torch.stack(rgbs),
        proprio=torch.stack(prop),
    )
    actions = 0.01 * torch.randn(batch, HORIZON, ACTION_DIM, generator=gen)
    return {"obs": obs, "actions": actions, "goal": [GOALS[i % len(GOALS)] for i in range(batch)]}


# ---------------------------------------------------------------------------------------------- models


def build_encoder(name: str, ff: bool, cameras: int) -> nn.Module:
    """Encoder ``name`` with ``FourierFeatures`` (``ff``) or ``CartesianFeatures`` (the "no FF" baseline)."""
    pf: nn.Module = FourierFeatures() if ff else CartesianFeatures()
    if name == "RGB":
        return RGB(num_cameras=cameras)
    if name == "PointMap":
        return create_encoder("PointMap", point_features=pf, num_cameras=cameras)
    if name == "MultiModal":
        return MultiModal([PointPatch(point_features=pf), RGB(num_cameras=cameras)])
    return create_encoder(name, point_features=pf)


def build_policy(encoder: nn.Module, stats: dict[str, Tensor]) -> DiffusionPolicy:
    """The paper's policy (4 blocks, 4 heads, 256 wide, AdamW, EMA 0.995) around ``encoder``."""
    module = DiffusionPolicy(
        encoder=encoder,
        goal_encoder=LearnedGoalEmbedding(GOALS),
        action_dim=ACTION_DIM,
        proprio_dim=PROPRIO_DIM,
        horizon=HORIZON,
    )
    module.model.set_normalization(stats)
    module.ema_model.load_state_dict(module.model.state_dict())
    return module


def batch_stats(batch: dict[str, Any]) -> dict[str, Tensor]:
    a = batch["actions"].reshape(-1, ACTION_DIM)
    p = batch["obs"].proprio
    return {
        "action_min": a.min(0).values - 1e-3,
        "action_max": a.max(0).values + 1e-3,
        "proprio_mean": p.mean(0),
        "proprio_std": p.std(0).clamp_min(1e-3),
    }


def make_optimizer(module: DiffusionPolicy, fused: bool | None) -> torch.optim.Optimizer:
    """The module's own optimiser (``fused=None``) or the same AdamW with ``fused`` forced on or off."""
    opt = module.configure_optimizers()["optimizer"]
    if fused is None:
        return opt
    groups = [{k: v for k, v in g.items() if k not in ("fused", "foreach")} for g in opt.param_groups]
    return torch.optim.AdamW(groups, fused=fused)


@dataclass
class Variant:
    """A model under test and its step function."""

    label: str
    encoder: str
    ff: bool | None
    module: DiffusionPolicy
    opt: torch.optim.Optimizer
    batch: dict[str, Any]
    autocast: Callable[[], contextlib.AbstractContextManager]
    times: list[float] = field(default_factory=list)
    cpu_times: list[float] = field(default_factory=list)
    peak_bytes: int | None = None

    def step(self) -> Tensor:
        m = self.module
        with self.autocast():
            loss = m.model.loss(self.batch["obs"], self.batch["actions"], self.batch["goal"])
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        m.update_ema()
        return loss


def autocast_factory(precision: str, device: torch.device) -> Callable[[], contextlib.AbstractContextManager]:
    if precision == "bf16-mixed":
        return lambda: torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext


def time_variants(variants: list[Variant], repeats: int, device: torch.device, warmup: int = 1) -> None:
    """Interleave the variants (A B C ... A B C ...) and record each step's wall and process CPU time."""
    fns = {f"{i}: {v.label}": v.step for i, v in enumerate(variants)}
    timings = round_robin(fns, repeats, device, warmup, cpu=True)
    for key, v in zip(fns, variants):
        v.times.extend(timings.wall[key])
        v.cpu_times.extend(timings.cpu[key])


def measure_memory(v: Variant, device: torch.device) -> int:
    if device.type == "cuda":
        synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
        v.step()
        synchronize(device)
        return int(torch.cuda.max_memory_allocated(device))
    base = state_bytes(v.module, v.opt)
    with PeakTensorMemory() as tracker:
        v.step()
    return base + tracker.peak


# ---------------------------------------------------------------------------------------------- sections


def machine_line(device: torch.device) -> str:
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    gpu = f", GPU {torch.cuda.get_device_name(device)}" if device.type == "cuda" else ""
    return (
        f"{cpu} ({os.cpu_count()} logical cores, torch threads {torch.get_num_threads()}){gpu}; "
        f"Python {platform.python_version()}, torch {torch.__version__}, {platform.system()} {platform.release()}"
    )


def train_step_section(args: argparse.Namespace, setting: Setting, device: torch.device, out: dict) -> list[str]:
    frames = precision_frames(8, setting.image)
    batch = make_batch(frames, setting.batch, setting.points)
    stats = batch_stats(batch)
    batch = {**batch, "obs": batch["obs"].to(device), "actions": batch["actions"].to(device)}
    cameras = batch["obs"].rgb.shape[1]
    variants: list[Variant] = []
    for name in setting.encoders:
        for ff in (False, True) if name not in NO_FF_HOOK else (None,):
            torch.manual_seed(0)
            module = build_policy(build_encoder(name, bool(ff), cameras), stats).to(device).train()
            opt = make_optimizer(module, None)
            label = name if ff is None else f"{name}{' + FF' if ff else ''}"
            variants.append(Variant(label, name, ff, module, opt, batch, autocast_factory(args.precision, device)))
    time_variants(variants, setting.repeats, device)
    if not args.skip_memory:
        for v in variants:
            v.peak_bytes = measure_memory(v, device)
    # On a CPU the ratio uses process CPU time, which other processes on a shared machine do not inflate.
    key = "cpu" if device.type == "cpu" else "wall"
    lines = [
        f"{'encoder':<20} {'wall ms':>9} {'CPU ms':>9} {'samples/s':>10} {'peak MB':>8} {'FF / no FF':>11}  target",
    ]
    rows = []
    base: dict[str, float] = {}
    for v in variants:
        t = statistics.median(v.times)
        c = statistics.median(v.cpu_times)
        m = c if key == "cpu" else t
        ratio = ""
        target = ""
        if v.ff is False:
            base[v.encoder] = m
        elif v.ff:
            r = m / base[v.encoder]
            ratio = f"{r:.3f}"
            if v.encoder == "PointPatch":
                target = f"<= 1.05 {'ok' if r <= 1.05 else 'MISSED'}"
        mem = f"{v.peak_bytes / 2**20:8.0f}" if v.peak_bytes is not None else f"{'n/a':>8}"
        lines.append(
            f"{v.label:<20} {t * 1e3:9.1f} {c * 1e3:9.1f} {setting.batch / t:10.2f} {mem} {ratio:>11}  {target}"
        )
        rows.append({"variant": v.label, "encoder": v.encoder, "ff": v.ff, "median_s": t, "times_s": v.times,
                     "median_cpu_s": c, "cpu_times_s": v.cpu_times, "samples_per_s": setting.batch / t,
                     "peak_bytes": v.peak_bytes, "ratio": float(ratio) if ratio else None})  # fmt: skip
    lines.append(f"FF / no FF from median {'process CPU' if key == 'cpu' else 'wall'} time; samples/s from wall time; "
                 "peak MB: tensor memory (weights, EMA copy, AdamW state and the step's peak allocations)")  # fmt: skip
    out["train_step"] = rows
    out["_variants"] = variants  # reused by the profile and fixes sections (dropped before JSON)
    return lines


def profile_section(args: argparse.Namespace, variants: list[Variant], device: torch.device, out: dict) -> list[str]:
    """Split the PointPatch + FF step into stages with the profiler; list the top operators."""
    from torch.profiler import ProfilerActivity, profile, record_function

    v = next((x for x in variants if x.encoder == "PointPatch" and x.ff), variants[-1])
    m = v.module
    enc = m.model.encoder
    ff_mod = getattr(enc, "point_features", None)
    handles = []

    def timed(name: str, module: nn.Module) -> None:
        ctx: dict[str, Any] = {}

        def pre(_mod: nn.Module, _inp: Any) -> None:
            ctx["r"] = record_function(name)
            ctx["r"].__enter__()

        def post(_mod: nn.Module, _inp: Any, _out: Any) -> None:
            ctx["r"].__exit__(None, None, None)

        handles.append(module.register_forward_pre_hook(pre))
        handles.append(module.register_forward_hook(post))

    timed("forward: encoder", enc)
    if ff_mod is not None:
        timed("forward: Fourier features", ff_mod)
    timed("forward: denoiser", m.model.denoiser)

    def step() -> None:
        with record_function("forward (total)"), v.autocast():
            loss = m.model.loss(v.batch["obs"], v.batch["actions"], v.batch["goal"])
        v.opt.zero_grad(set_to_none=True)
        with record_function("backward"):
            loss.backward()
        with record_function("optimizer (AdamW)"):
            v.opt.step()
        with record_function("EMA update"):
            m.update_ema()

    acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.type == "cuda" else [])
    steps = 2
    try:
        step()
        with profile(activities=acts) as prof:
            for _ in range(steps):
                step()
                synchronize(device)
    finally:
        for h in handles:
            h.remove()
    events = prof.key_averages()
    labels = ["forward (total)", "forward: encoder", "forward: Fourier features", "forward: denoiser", "backward",
              "optimizer (AdamW)", "EMA update"]  # fmt: skip
    by_name = {e.key: e for e in events}
    total = sum(by_name[k].cpu_time_total for k in ("forward (total)", "backward", "optimizer (AdamW)", "EMA update")
                if k in by_name)  # fmt: skip
    lines = [f"stage ({v.label}, {len(v.batch['goal'])} samples)          ms/step   share"]
    stages = {}
    for k in labels:
        if k in by_name:
            ms = by_name[k].cpu_time_total / steps / 1e3
            stages[k] = ms
            lines.append(f"  {k:<36} {ms:8.1f}  {100 * by_name[k].cpu_time_total / total:5.1f}%")
    ops = sorted((e for e in events if e.key.startswith("aten::")), key=lambda e: e.self_cpu_time_total, reverse=True)[
        :6
    ]
    lines.append("top operators (self CPU time): " + ", ".join(
        f"{e.key[6:]} {100 * e.self_cpu_time_total / total:.0f}%" for e in ops))  # fmt: skip
    out["profile"] = {"variant": v.label, "stages_ms": stages}
    return lines


def _fresh_cache_dir() -> str:
    root = Path(os.environ.get("FOURIERPC_BENCH_DIR", Path(tempfile.gettempdir()) / "fourierpc-bench"))
    root.mkdir(parents=True, exist_ok=True)
    return str(root / "precision-pipeline")


def preprocess_rate(pre: Any, depths: list[Tensor], k: Tensor, c2w: Tensor, repeats: int = 12) -> float:
    """Depth frames -> voxelised clouds per second of one thread: ``1 /`` the median seconds of a frame."""
    gen = torch.Generator().manual_seed(0)
    frames = itertools.cycle(depths)
    return 1.0 / median_time(lambda: pre.from_depth(next(frames), k, c2w, generator=gen), repeats)


def pipeline_section(args: argparse.Namespace, setting: Setting, device: torch.device, out: dict) -> list[str]:
    """Data-wait share of real training steps with the default loader, plus producer / consumer rates."""
    from fourierpc.data.dataset import collate_samples
    from fourierpc.integrations.precision import PrecisionEnv, make_preprocessor, torch_threads
    from fourierpc.integrations.precision.datamodule import PrecisionDataModule

    dm = PrecisionDataModule(num_demos=6, cache_dir=_fresh_cache_dir(), progress=False,
                             batch_size=setting.pipeline_batch)  # fmt: skip
    dm.prepare_data()
    dm.setup("fit")
    first = collate_samples([dm.train_dataset[i] for i in range(4)])
    module = build_policy(PointPatch(), dm.normalization_stats()).to(device).train()
    module.model.goal_encoder.set_vocabulary(dm.goals)
    opt = make_optimizer(module, None)
    cast = autocast_factory(args.precision, device)
    del first

    def train_step(batch: dict[str, Any]) -> None:
        obs = batch["obs"].to(device, non_blocking=True)
        actions = batch["actions"].to(device, non_blocking=True)
        with cast():
            loss = module.model.loss(obs, actions, batch["goal"])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        module.update_ema()
        synchronize(device)

    loader = dm.train_dataloader()
    waits, computes = [], []
    t_start = time.perf_counter()
    it = iter(loader)
    startup = None
    frames_seen = 0
    steps = min(setting.pipeline_steps, len(loader))
    for s in range(steps):
        t0 = time.perf_counter()
        batch = next(it)
        t1 = time.perf_counter()
        if s == 0:
            startup = t1 - t_start
        else:
            waits.append(t1 - t0)
        train_step(batch)
        t2 = time.perf_counter()
        if s > 0:
            computes.append(t2 - t1)
            frames_seen += batch["obs"].batch_size
    del it
    wait_share = sum(waits) / max(sum(waits) + sum(computes), 1e-12)
    consume = frames_seen / max(sum(computes), 1e-12)

    # producers, one thread each (what one DataLoader worker does)
    ds = dm.train_dataset
    with torch_threads(1):
        n_read = min(len(ds), 4 * setting.pipeline_batch)
        t0 = time.perf_counter()
        samples = [ds[i] for i in range(n_read)]
        for s in range(0, n_read, setting.pipeline_batch):
            collate_samples(samples[s : s + setting.pipeline_batch])
        read_rate = n_read / (time.perf_counter() - t0)
        rates = {}
        paper = dataclasses.replace(dm.env_config, max_depth=2.0, num_random=32768, voxel_size=0.01)
        for label, image, pre in (
            (f"task: 3 x {dm.env_config.image_size}^2 px, 5 mm voxels", dm.env_config.image_size,
             make_preprocessor(dm.env_config)),
            ("paper: 3 x 128^2 px, 32768 random, 1 cm", 128, make_preprocessor(paper)),
        ):  # fmt: skip
            env = PrecisionEnv(dm.env_config, image_size=image)
            k = torch.as_tensor(env.intrinsics, dtype=torch.float32)
            c2w = torch.as_tensor(env.cam2world, dtype=torch.float32)
            depths = []
            for i in range(6):
                env.reset(seed=i)
                depths.append(torch.as_tensor(env.render_depth()))
            rates[label] = preprocess_rate(pre, depths, k, c2w)
            env.close()
    workers = dm.num_workers
    lines = [
        f"loader: PrecisionDataModule defaults (num_workers={workers}, persistent_workers={dm.persistent_workers}, "
        f"pin_memory={dm.pin_memory}), batch {setting.pipeline_batch}, {steps} steps of PointPatch + FF",
        f"  waiting for data: {100 * wait_share:.1f}% of each step (target < 10%: "
        f"{'ok' if wait_share < 0.10 else 'MISSED'}); first batch after {startup:.2f} s (worker start-up, once)",
        f"  training consumes            {consume:8.1f} frames/s",
        f"  cache read + collate         {read_rate:8.1f} frames/s per worker  (x{workers} workers: "
        f"{read_rate * max(workers, 1):.0f} frames/s)",
    ]
    for label, r in rates.items():
        lines.append(f"  depth -> cloud, {label:<40} {r:7.1f} frames/s per worker (once, at cache build)")
    out["pipeline"] = {"wait_share": wait_share, "startup_s": startup, "consume_fps": consume,
                       "read_fps_per_worker": read_rate, "preprocess_fps_per_worker": rates,
                       "num_workers": workers, "batch": setting.pipeline_batch, "steps": steps}  # fmt: skip
    return lines


def fixes_section(args: argparse.Namespace, variants: list[Variant], setting: Setting, device: torch.device,
                  out: dict) -> list[str]:  # fmt: skip
    """Before / after of the fixes, interleaved in this run."""
    lines = []
    v = next((x for x in variants if x.encoder == "PointPatch" and x.ff), variants[-1])
    # Fix 1: fused AdamW (one kernel over all parameters) instead of the per-parameter loop.
    params = [p for p in v.module.model.parameters() if p.requires_grad]
    opts = {
        "before: AdamW for-loop": make_optimizer(v.module, False),
        "after: AdamW fused": make_optimizer(v.module, True),
    }
    saved = [p.detach().clone() for p in params]
    for p in params:
        p.grad = torch.randn_like(p) * 1e-3
    timings = round_robin({k: o.step for k, o in opts.items()}, 2 * setting.repeats, device, warmup=1)
    with torch.no_grad():
        for p, s in zip(params, saved):
            p.copy_(s)
            p.grad = None
    before, after = (timings.medians()[k] for k in opts)
    step = statistics.median(v.times)
    lines.append(
        f"optimizer step ({sum(p.numel() for p in params) / 1e6:.1f} M params): for-loop {before * 1e3:.1f} ms -> "
        f"fused {after * 1e3:.1f} ms ({before / after:.1f}x; {100 * (before - after) / step:.1f}% of the "
        f"{v.label} step)"
    )
    current = next(iter(v.opt.param_groups)).get("fused")
    lines.append(f"  DiffusionPolicy.configure_optimizers now builds fused AdamW: fused={current}")
    out["fixes"] = {"adamw_forloop_s": before, "adamw_fused_s": after, "module_uses_fused": bool(current)}
    return lines


# ---------------------------------------------------------------------------------------------- main


@contextlib.contextmanager
def section(title: str) -> Iterator[None]:
    print(f"\n## {title}", flush=True)
    t0 = time.perf_counter()
    yield
    print(f"({time.perf_counter() - t0:.0f} s)", flush=True)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    size = p.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="smoke-test sizes (seconds per variant)")
    size.add_argument("--paper", action="store_true", help="the paper's batch and cloud sizes (GPU)")
    p.add_argument("--encoders", nargs="+", choices=ALL_ENCODERS, help="encoders to time (default: all)")
    p.add_argument("--repeats", type=int, help="interleaved timed steps per variant")
    p.add_argument("--batch", type=int, help="override the preset's batch size")
    p.add_argument("--points", type=int, help="override the preset's points per cloud")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu", choices=["cpu", "cuda"])
    p.add_argument("--threads", type=int, help="torch intra-op threads (default: 1 on CPU, so CPU time is work)")
    p.add_argument("--precision", default="32", choices=["32", "bf16-mixed"])
    p.add_argument("--skip-pipeline", action="store_true")
    p.add_argument("--skip-fixes", action="store_true")
    p.add_argument("--skip-memory", action="store_true")
    p.add_argument("--json", type=Path, help="also write the raw numbers as JSON")
    args = p.parse_args(argv)
    if args.repeats is not None and args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    preset = "quick" if args.quick else "paper" if args.paper else "default"
    base = PRESETS[preset]
    setting = Setting(
        name=preset,
        batch=args.batch or base.batch,
        points=args.points or base.points,
        image=base.image,
        repeats=args.repeats or base.repeats,
        pipeline_steps=base.pipeline_steps,
        pipeline_batch=args.batch or base.pipeline_batch,
        encoders=tuple(args.encoders) if args.encoders else base.encoders,
        note=base.note,
    )
    device = torch.device(args.device)
    threads = args.threads or (1 if device.type == "cpu" else None)
    if threads:
        torch.set_num_threads(threads)
    command = "python " + " ".join(shlex.quote(a) for a in ["benchmarks/train.py", *sys.argv[1:]])
    machine = machine_line(device)
    header = [
        f"preset `{setting.name}` ({setting.note})",
        f"train step: batch {setting.batch}, {setting.points} points per cloud, 3 cameras at {setting.image}x"
        f"{setting.image} (PointMap / RGB), horizon {HORIZON}, action {ACTION_DIM}, proprio {PROPRIO_DIM}; "
        "denoiser 4 blocks x 4 heads x 256, AdamW, EMA 0.995 (the paper's)",
        f"precision {args.precision}, device {device}; {setting.repeats} interleaved repeats per variant, medians",
    ]
    print("# fourierpc training benchmark")
    print(f"machine: {machine}")
    for h in header:
        print(h)
    out: dict[str, Any] = {"command": command, "machine": machine, "setting": setting.__dict__,
                           "precision": args.precision, "device": str(device)}  # fmt: skip

    def run(title: str, fn: Callable[[], list[str]]) -> None:
        with section(title):
            print("\n".join(fn()), flush=True)

    run("Train step: forward + backward + AdamW + EMA", lambda: train_step_section(args, setting, device, out))
    variants = out.pop("_variants")
    run("Where the time goes", lambda: profile_section(args, variants, device, out))
    if not args.skip_fixes:
        run("Fixes, before / after in this run", lambda: fixes_section(args, variants, setting, device, out))
    variants.clear()  # free the models before the pipeline section
    if not args.skip_pipeline:
        run("Input pipeline", lambda: pipeline_section(args, setting, device, out))
    if args.json:
        atomic_write_text(args.json, json.dumps(out, indent=1, default=str) + "\n")
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
