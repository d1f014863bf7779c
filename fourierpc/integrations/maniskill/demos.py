"""ManiSkill3 demonstrations: motion-planning solutions and scripted experts replayed to point clouds."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from fourierpc.integrations.maniskill.frames import MOTION_PLANNING_TASKS

__all__ = ["demo_path", "make_maniskill_demos"]


def _sim_subprocess_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _run(cmd: list[str], what: str) -> None:
    proc = subprocess.run(cmd, env=_sim_subprocess_env(), capture_output=True, text=True)
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-20:])
        raise RuntimeError(f"{what} failed (exit {proc.returncode}): {' '.join(cmd)}\n{tail}")


def demo_path(out_dir: str | os.PathLike[str], env_id: str, control_mode: str = "pd_ee_delta_pos") -> Path:
    """Where [`make_maniskill_demos`][fourierpc.integrations.maniskill.demos.make_maniskill_demos] writes a task's replayed demos.

    ``<out_dir>/<env_id>/motionplanning/...`` for the tasks of ManiSkill's motion-planning solvers,
    ``<out_dir>/<env_id>/scripted/...`` for the others; the file is
    ``trajectory.pointcloud.<control_mode>.physx_cpu.h5``.

    Args:
        out_dir: The demos' root folder (``fourierpc demos maniskill --out``).
        env_id: ManiSkill env id.
        control_mode: Control mode of the replay.

    Returns:
        The path of the replayed point-cloud trajectory file.
    """
    kind = "motionplanning" if env_id in MOTION_PLANNING_TASKS else "scripted"
    return Path(out_dir) / env_id / kind / f"trajectory.pointcloud.{control_mode}.physx_cpu.h5"


def make_maniskill_demos(
    env_id: str,
    num: int,
    out_dir: str | os.PathLike[str],
    num_procs: int = 1,
    seed: int = 0,
    control_mode: str = "pd_ee_delta_pos",
    max_episode_steps: int = 100,
) -> dict[str, Any]:
    """Make ``num`` successful demonstrations of a task and replay them to point clouds.

    Tasks in [`MOTION_PLANNING_TASKS`][fourierpc.integrations.maniskill.frames.MOTION_PLANNING_TASKS] use ManiSkill's
    motion-planning solvers (recorded in ``pd_joint_pos``); PokeCube and RollBall use the scripted experts
    of [`fourierpc.integrations.maniskill.experts`][fourierpc.integrations.maniskill] (recorded in ``pd_ee_delta_pos``). Either way
    ``mani_skill.trajectory.replay_trajectory`` then replays them with point-cloud observations in
    ``control_mode``.

    Args:
        env_id: ManiSkill env id.
        num: Number of successful demonstrations.
        out_dir: Output folder (``<out_dir>/<env_id>/...``).
        num_procs: Worker processes of ManiSkill's tools.
        seed: First episode seed of the scripted experts.
        control_mode: Controller of the replayed demos.
        max_episode_steps: Step limit of the scripted experts.

    Returns:
        ``{"source": raw h5, "replayed": point-cloud h5, "success_rate": float, "attempts": int}``.
    """
    out = Path(out_dir) / env_id
    out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    info: dict[str, Any] = {}
    if env_id in MOTION_PLANNING_TASKS:
        record = out / "motionplanning"
        cmd = [py, "-m", "mani_skill.examples.motionplanning.panda.run", "-e", env_id, "-n", str(num), "-b", "cpu"]
        cmd += ["--record-dir", str(out.parent), "--traj-name", "trajectory", "--only-count-success"]
        cmd += ["--num-procs", str(num_procs)]
        _run(cmd, f"motion planning for {env_id}")
        source = record / "trajectory.h5"
        meta = json.loads(source.with_suffix(".json").read_text())
        info["attempts"] = len(meta.get("episodes", []))
        info["success_rate"] = 1.0
    else:
        from fourierpc.integrations.maniskill.experts import record_scripted_demos

        source = out / "scripted" / "trajectory.h5"
        stats = record_scripted_demos(env_id, num, source, seed=seed, max_episode_steps=max_episode_steps)
        info.update(attempts=stats["attempts"], success_rate=stats["success_rate"])
    cmd = [py, "-m", "mani_skill.trajectory.replay_trajectory", "--traj-path", str(source), "-o", "pointcloud"]
    cmd += ["-c", control_mode, "--shader", "minimal", "--save-traj", "-b", "physx_cpu", "--use-first-env-state"]
    cmd += ["--num-envs", str(num_procs)]
    _run(cmd, f"replaying {source} to point clouds")
    replayed = demo_path(out_dir, env_id, control_mode)
    if not replayed.is_file():
        raise FileNotFoundError(f"the replay tool did not write {replayed}")
    info.update(source=str(source), replayed=str(replayed))
    return info
