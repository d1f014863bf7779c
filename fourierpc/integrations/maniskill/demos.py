"""ManiSkill3 demonstrations on every core: expert episodes in seed shards, replayed to point clouds.

A task's episode seeds are cut into shards of ``shard_size`` consecutive seeds (``seed + k * shard_size``
onwards). A worker process records the expert on each seed of a shard (ManiSkill's motion-planning
solvers for the tasks that have them, the scripted experts of
[`fourierpc.integrations.maniskill.experts`][fourierpc.integrations.maniskill] for the others), keeps the
successful episodes, replays them to point clouds with ManiSkill's replay tool and marks the shard done.
The demonstrations of a task are the first ``num`` successes in seed order, taken from the shortest run
of completed shards that holds them, so they are the same whatever the number of workers. A shard marked
done is never redone: an interrupted run resumes where it stopped.

Layout under ``<out>/<env_id>/``: ``shards/`` (the per-shard files and ``shard_KKKK.done.json``) and the
merged trajectory at [`demo_path`][fourierpc.integrations.maniskill.demos.demo_path], ManiSkill's own
``.h5`` + ``.json`` format.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import math
import multiprocessing as mp
import os
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fourierpc._io import atomic_path, atomic_write_text
from fourierpc._notices import inherit_quiet_notices
from fourierpc.integrations.maniskill.frames import MOTION_PLANNING_TASKS

__all__ = ["SHARD_SIZE", "demo_path", "make_maniskill_demos", "make_maniskill_demos_many", "record_seeds"]

SHARD_SIZE = 10
"""Consecutive episode seeds per shard (the unit of work, of resuming and of the progress bar)."""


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


def record_seeds(
    env_id: str, seeds: Sequence[int], path: str | os.PathLike[str], max_episode_steps: int = 100
) -> list[int]:
    """Run the task's expert once on each seed and record the successful episodes (ManiSkill's format).

    Motion-planning tasks are recorded in ``pd_joint_pos`` (as ManiSkill's own solver script does), the
    scripted ones in ``pd_ee_delta_pos``; both without observations (replay them for point clouds).

    Args:
        env_id: ManiSkill env id.
        seeds: Episode seeds to attempt, in order.
        path: Output ``.h5`` path (its ``.json`` sidecar is written beside it).
        max_episode_steps: Step limit of the scripted experts.

    Returns:
        The seeds whose episode succeeded (recorded in this order).

    Raises:
        KeyError: If the task has neither a motion-planning solver nor a scripted expert.
    """
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401
    from mani_skill.utils.wrappers.record import RecordEpisode

    from fourierpc.integrations.maniskill.experts import SCRIPTED_MANISKILL, _np

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    planned = env_id in MOTION_PLANNING_TASKS
    if not planned and env_id not in SCRIPTED_MANISKILL:
        known = sorted([*MOTION_PLANNING_TASKS, *SCRIPTED_MANISKILL])
        raise KeyError(f"no motion-planning solver or scripted expert for {env_id!r} (have: {known})")
    kwargs: dict[str, Any] = dict(obs_mode="none", sim_backend="physx_cpu", render_backend="cpu")
    if planned:
        from mani_skill.examples.motionplanning.panda.run import MP_SOLUTIONS

        env = gym.make(env_id, control_mode="pd_joint_pos", **kwargs)
    else:
        env = gym.make(env_id, control_mode="pd_ee_delta_pos", max_episode_steps=max_episode_steps, **kwargs)
    env = RecordEpisode(
        env,
        output_dir=str(path.parent),
        trajectory_name=path.stem,
        save_video=False,
        source_type="motionplanning" if planned else "scripted",
        source_desc="ManiSkill's motion-planning solution" if planned else "fourierpc scripted expert",
        record_reward=False,
        save_on_reset=False,
    )
    ok: list[int] = []
    try:
        for seed in seeds:
            if planned:
                try:
                    res = MP_SOLUTIONS[env_id](env, seed=int(seed), debug=False, vis=False)
                except Exception:  # noqa: BLE001 - a planner failure is a failed attempt, as in ManiSkill's script
                    res = -1
                success = res != -1 and bool(_np(res[-1]["success"]).reshape(-1)[0])
            else:
                env.reset(seed=int(seed))
                expert = SCRIPTED_MANISKILL[env_id]()
                expert.reset(env)
                success = False
                for _ in range(max_episode_steps):
                    _, _, terminated, truncated, info = env.step(expert.act(env))
                    success = bool(_np(info["success"])[0])
                    if bool(_np(terminated)[0]) or bool(_np(truncated)[0]):
                        break
            env.flush_trajectory(save=success)
            if success:
                ok.append(int(seed))
    finally:
        env.close()
    return ok


def _replay(source: Path, control_mode: str) -> Path:
    """Replay a recorded trajectory file to point clouds in ``control_mode`` (ManiSkill's replay tool)."""
    cmd = [sys.executable, "-m", "mani_skill.trajectory.replay_trajectory", "--traj-path", str(source)]
    cmd += ["-o", "pointcloud", "-c", control_mode, "--shader", "minimal", "--save-traj", "-b", "physx_cpu"]
    cmd += ["--use-first-env-state", "--num-envs", "1"]
    _run(cmd, f"replaying {source} to point clouds")
    replayed = source.with_name(f"{source.stem}.pointcloud.{control_mode}.physx_cpu.h5")
    if not replayed.is_file():
        raise FileNotFoundError(f"the replay tool did not write {replayed}")
    return replayed


def _run_shard(env_id: str, index: int, seeds: list[int], folder: str, control_mode: str, max_steps: int) -> dict:
    """One shard in a worker process: record, replay, mark done (a half-done shard is redone whole)."""
    inherit_quiet_notices()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    root = Path(folder)
    stem = f"shard_{index:04d}"
    for old in root.glob(f"{stem}.*"):
        old.unlink()
    ok = record_seeds(env_id, seeds, root / f"{stem}.h5", max_episode_steps=max_steps)
    replayed = str(_replay(root / f"{stem}.h5", control_mode)) if ok else None
    done = {"index": index, "seeds": seeds, "successes": ok, "replayed": replayed}
    done["replayed_seeds"] = _replayed_seeds(done)
    atomic_write_text(root / f"{stem}.done.json", json.dumps(done) + "\n")
    return done


def _replayed_seeds(record: dict[str, Any]) -> list[int]:
    """Seeds of the episodes a shard's replayed file holds.

    ManiSkill's replay tool drops an episode whose conversion to the replay's controller fails (a
    motion-planned ``pd_joint_pos`` episode that ``pd_ee_delta_pos`` does not reproduce), so a shard can
    hold fewer demonstrations than its expert's successes; only these count.
    """
    if "replayed_seeds" in record:
        return [int(s) for s in record["replayed_seeds"]]
    if not record.get("replayed") or not Path(record["replayed"]).with_suffix(".json").is_file():
        return []
    meta = json.loads(Path(record["replayed"]).with_suffix(".json").read_text())
    return [int(e["episode_seed"]) for e in meta["episodes"]]


def _merge(env_id: str, shards: list[dict], num: int, target: Path) -> None:
    """Write the first ``num`` successful episodes of ``shards`` (in seed order) as one trajectory file."""
    import h5py

    meta: dict[str, Any] | None = None
    episodes: list[dict[str, Any]] = []
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(target) as tmp_h5, h5py.File(tmp_h5, "w") as out:
        for shard in shards:
            if not shard["replayed"] or len(episodes) >= num:
                continue
            src_path = Path(shard["replayed"])
            shard_meta = json.loads(src_path.with_suffix(".json").read_text())
            meta = meta or {k: v for k, v in shard_meta.items() if k != "episodes"}
            with h5py.File(src_path, "r") as src:
                for entry in shard_meta["episodes"]:
                    if len(episodes) >= num:
                        break
                    j = len(episodes)
                    src.copy(src[f"traj_{entry['episode_id']}"], out, name=f"traj_{j}")
                    episodes.append({**entry, "episode_id": j})
        if len(episodes) < num:
            raise RuntimeError(f"{env_id}: the shards hold {len(episodes)} replayed demos, {num} were needed")
    atomic_write_text(target.with_suffix(".json"), json.dumps({**(meta or {}), "episodes": episodes}, indent=1))


def _stamp(seed: int, shard_size: int, control_mode: str, max_steps: int) -> dict[str, Any]:
    return {"seed": seed, "shard_size": shard_size, "control_mode": control_mode, "max_episode_steps": max_steps}


def make_maniskill_demos_many(
    env_ids: Sequence[str],
    num: int,
    out_dir: str | os.PathLike[str],
    workers: int | None = None,
    seed: int = 0,
    control_mode: str = "pd_ee_delta_pos",
    max_episode_steps: int = 100,
    shard_size: int = SHARD_SIZE,
    progress: bool = True,
) -> dict[str, dict[str, Any]]:
    """Make ``num`` successful demonstrations of each task on ``workers`` processes, replayed to point clouds.

    Deterministic whatever ``workers`` is (see the module's description); resumes from the shards a
    previous, interrupted call completed with the same settings.

    Args:
        env_ids: ManiSkill env ids.
        num: Successful demonstrations per task.
        out_dir: Output folder (``<out_dir>/<env_id>/...``).
        workers: Worker processes (default: every core).
        seed: First episode seed.
        control_mode: Controller of the replayed demos.
        max_episode_steps: Step limit of the scripted experts.
        shard_size: Consecutive seeds per shard.
        progress: Show one progress bar over every task.

    Returns:
        Per task: ``{"replayed": path, "attempts": int, "successes": int, "success_rate": float,
        "replay_dropped": int, "shards": int, "resumed_shards": int}`` (over the shards the demos come from;
        ``successes`` are the expert's, ``replay_dropped`` the successes the replay tool could not convert).

    Raises:
        ValueError: On ``num < 1``, ``workers < 1`` or ``shard_size < 1``.
        RuntimeError: If an expert fails far more often than expected.
    """
    from tqdm.auto import tqdm

    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if num < 1 or workers < 1 or shard_size < 1:
        raise ValueError(f"need num, workers and shard_size >= 1, got {num}, {workers}, {shard_size}")
    stamp = _stamp(seed, shard_size, control_mode, max_episode_steps)
    done: dict[str, dict[int, dict]] = {}
    resumed: dict[str, int] = {}
    for env_id in env_ids:
        folder = Path(out_dir) / env_id / "shards"
        stamp_file = folder / "settings.json"
        if folder.is_dir() and (not stamp_file.is_file() or json.loads(stamp_file.read_text()) != stamp):
            shutil.rmtree(folder)  # shards made with other settings are other episodes
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(stamp_file, json.dumps(stamp) + "\n")
        done[env_id] = {}
        for f in sorted(folder.glob("shard_*.done.json")):
            record = json.loads(f.read_text())
            record["replayed_seeds"] = _replayed_seeds(record)  # shards marked before it was recorded
            done[env_id][int(record["index"])] = record
        resumed[env_id] = len(done[env_id])

    def prefix(env_id: str) -> tuple[int, int]:
        """Replayed demonstrations in the contiguous completed shards 0..k-1, and k."""
        total, k = 0, 0
        while k in done[env_id] and total < num:
            total += len(done[env_id][k]["replayed_seeds"])
            k += 1
        return total, k

    def satisfied(env_id: str) -> bool:
        return prefix(env_id)[0] >= num

    submitted = {e: set(done[e]) for e in env_ids}
    # Shards finish in bursts of up to shard_size demos after minutes of nothing: tqdm's moving-average
    # rate then reads "120 demo/s, 4 s left" after the first shard. smoothing=0 gives the run's average
    # rate, and initial= keeps resumed demos out of it.
    bar = tqdm(
        total=num * len(env_ids),
        initial=sum(min(num, prefix(e)[0]) for e in env_ids),
        desc="maniskill demos",
        unit="demo",
        smoothing=0,
        disable=not progress,
    )
    ctx = mp.get_context("spawn")
    running: dict[cf.Future, tuple[str, int]] = {}
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        while True:
            for env_id in env_ids:
                if satisfied(env_id):
                    continue
                got = sum(len(r["replayed_seeds"]) for r in done[env_id].values())
                tried = sum(len(r["seeds"]) for r in done[env_id].values())
                rate = max(got / tried, 0.05) if tried else 1.0
                if tried > 20 * num + 10 * shard_size:
                    raise RuntimeError(
                        f"{env_id}: the expert succeeded {got} times in {tried} attempts; check the task"
                    )
                wanted = len(done[env_id]) + math.ceil(max(num - got, 0) / (shard_size * rate))
                k = 0
                while len(running) < 2 * workers and len(submitted[env_id]) < max(wanted, 1):
                    while k in submitted[env_id]:
                        k += 1
                    seeds = list(range(seed + k * shard_size, seed + (k + 1) * shard_size))
                    folder = str(Path(out_dir) / env_id / "shards")
                    fut = pool.submit(_run_shard, env_id, k, seeds, folder, control_mode, max_episode_steps)
                    running[fut] = (env_id, k)
                    submitted[env_id].add(k)
            if not running:
                break
            finished, _ = cf.wait(list(running), return_when=cf.FIRST_COMPLETED)
            for fut in finished:
                env_id, k = running.pop(fut)
                before = min(num, prefix(env_id)[0])
                done[env_id][k] = fut.result()
                bar.update(min(num, prefix(env_id)[0]) - before)
                bar.set_postfix_str(", ".join(f"{e.split('-')[0]} {min(num, prefix(e)[0])}" for e in env_ids))
            if all(satisfied(e) for e in env_ids):
                break  # shards still running finish (and stay on disk for a later, larger run)
    bar.close()
    out: dict[str, dict[str, Any]] = {}
    for env_id in env_ids:
        _, k = prefix(env_id)
        used = [done[env_id][i] for i in range(k)]
        target = demo_path(out_dir, env_id, control_mode)
        _merge(env_id, used, num, target)
        attempts = sum(len(r["seeds"]) for r in used)
        successes = sum(len(r["successes"]) for r in used)
        out[env_id] = {
            "replayed": str(target),
            "attempts": attempts,
            "successes": successes,
            "success_rate": successes / max(attempts, 1),
            "replay_dropped": successes - sum(len(r["replayed_seeds"]) for r in used),
            "shards": k,
            "resumed_shards": resumed[env_id],
        }
    return out


def make_maniskill_demos(
    env_id: str,
    num: int,
    out_dir: str | os.PathLike[str],
    workers: int | None = None,
    seed: int = 0,
    control_mode: str = "pd_ee_delta_pos",
    max_episode_steps: int = 100,
) -> dict[str, Any]:
    """Make ``num`` successful demonstrations of one task, replayed to point clouds (on every core).

    One task of [`make_maniskill_demos_many`][fourierpc.integrations.maniskill.demos.make_maniskill_demos_many].

    Args:
        env_id: ManiSkill env id.
        num: Number of successful demonstrations.
        out_dir: Output folder (``<out_dir>/<env_id>/...``).
        workers: Worker processes (default: every core).
        seed: First episode seed.
        control_mode: Controller of the replayed demos.
        max_episode_steps: Step limit of the scripted experts.

    Returns:
        ``{"replayed": point-cloud h5, "success_rate": float, "attempts": int, ...}``.
    """
    info = make_maniskill_demos_many(
        [env_id], num, out_dir, workers=workers, seed=seed, control_mode=control_mode,
        max_episode_steps=max_episode_steps, progress=False,
    )  # fmt: skip
    return info[env_id]
