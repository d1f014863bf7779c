"""`RoboCasaDataModule`: RoboCasa's robomimic-format HDF5 demonstrations to the episode cache.

RoboCasa (v0.2) files follow robomimic's layout: ``data.attrs["env_args"]`` (JSON with ``env_name`` and
``env_kwargs``), and per demo ``data/demo_N/{actions, states, obs/...}`` with attributes ``model_file``
(the MJCF XML) and ``ep_meta`` (JSON; ``lang`` is the goal text). They carry RGB but no depth, so
[`replay_to_depth`][fourierpc.integrations.robosuite.datamodule.replay_to_depth] replays ``states`` in the simulator with depth
cameras (RoboCasa's two agent-view cameras and the eye-in-hand camera; robosuite's ``agentview``,
``sideview`` and eye-in-hand for robosuite files) and writes a copy of the file with, per camera,
``obs/<cam>_depth`` ``(T, H, W, 1)`` float32 metres (top row first), ``obs/<cam>_intrinsics`` ``(T, 3, 3)``
and ``obs/<cam>_extrinsics`` ``(T, 4, 4)`` (camera-to-world, OpenCV axes), plus robomimic's
``camera_info`` attribute. Files that already hold depth are read directly (per-frame matrices, or
robomimic's static ``camera_info``). Each frame becomes a cloud via the shared
[`PointCloudPreprocessor.from_depth`][fourierpc.geometry.PointCloudPreprocessor] (10 m max depth, 32768
random points, 1 cm voxels).

robosuite demonstrations saved in the same layout
([`record_robosuite_demos`][fourierpc.integrations.robosuite.demos.record_robosuite_demos]) exercise the whole path
where RoboCasa itself cannot be installed.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from tqdm import tqdm

from fourierpc._io import atomic_path
from fourierpc.data.base import BaseDataModule
from fourierpc.data.dataset import resolve_sources
from fourierpc.data.episode import Episode, EpisodeWriter
from fourierpc.geometry import PointCloudPreprocessor
from fourierpc.integrations.robosuite.env import make_robosuite, render_depth, warm_up_numba
from fourierpc.integrations.robosuite.tasks import (
    PROPRIO_KEYS,
    ROBOCASA_CAMERAS,
    ROBOCASA_GOALS,
    ROBOCASA_PROPRIO_KEYS,
    ROBOSUITE_CAMERAS,
    import_robocasa,
    robocasa_goal,
    robocasa_preprocessor,
)

__all__ = ["RoboCasaDataModule", "demo_names", "has_depth", "read_env_args", "replay_to_depth"]


def read_env_args(f: h5py.File) -> dict[str, Any]:
    """``data.attrs["env_args"]`` of a robomimic file, parsed.

    Raises:
        ValueError: If the attribute is missing or lacks ``env_name``.
    """
    if "data" not in f or "env_args" not in f["data"].attrs:
        raise ValueError(f"{f.filename}: no data.attrs['env_args'] (not a robomimic/RoboCasa demonstration file)")
    args = json.loads(f["data"].attrs["env_args"])
    if "env_name" not in args:
        raise ValueError(f"{f.filename}: data.attrs['env_args'] has no 'env_name'")
    args.setdefault("env_kwargs", {})
    return args


def demo_names(f: h5py.File, filter_key: str | None = None) -> list[str]:
    """Demo group names in numeric order, optionally restricted to ``mask/<filter_key>``.

    Raises:
        KeyError: If the filter key does not exist.
    """
    names = sorted((k for k in f["data"] if k.startswith("demo_")), key=lambda k: int(k.split("_")[1]))
    if filter_key is not None:
        if f"mask/{filter_key}" not in f:
            raise KeyError(f"{f.filename}: no mask/{filter_key} (have: {list(f.get('mask', {}))})")
        keep = {n.decode() if isinstance(n, bytes) else str(n) for n in f[f"mask/{filter_key}"][()]}
        names = [n for n in names if n in keep]
    return names


def _is_robocasa(env_args: dict[str, Any]) -> bool:
    import robosuite

    kw = env_args.get("env_kwargs", {})
    return "layout_ids" in kw or "style_ids" in kw or env_args["env_name"] not in robosuite.ALL_ENVIRONMENTS


def default_cameras(env_args: dict[str, Any]) -> tuple[str, ...]:
    """RoboCasa's three cameras for RoboCasa files, robosuite's for robosuite files."""
    return ROBOCASA_CAMERAS if _is_robocasa(env_args) else ROBOSUITE_CAMERAS


def has_depth(f: h5py.File, cameras: Sequence[str]) -> bool:
    """Whether the first demo holds ``obs/<cam>_depth`` for every camera."""
    names = demo_names(f)
    return bool(names) and all(f"data/{names[0]}/obs/{c}_depth" in f for c in cameras)


def _replay_env(env_args: dict[str, Any]) -> Any:
    """An env with an offscreen renderer built from a file's ``env_args`` (after the numba warm-up)."""
    if _is_robocasa(env_args):
        import_robocasa()
    kwargs = dict(env_args.get("env_kwargs", {}))
    for key in ("has_renderer", "has_offscreen_renderer", "use_camera_obs", "camera_names", "camera_heights",
                "camera_widths", "camera_depths", "render_camera"):  # fmt: skip
        kwargs.pop(key, None)
    kwargs["ignore_done"] = True
    warm_up_numba(env_args["env_name"], **kwargs)
    return make_robosuite(env_args["env_name"], cameras=True, **kwargs)


def _restore(env: Any, model_xml: str, ep_meta: dict[str, Any]) -> None:
    """Load an episode's model (and RoboCasa episode metadata) into ``env``."""
    if hasattr(env, "set_ep_meta"):
        env.set_ep_meta(ep_meta)
    env.reset()
    xml = env.edit_model_xml(model_xml) if hasattr(env, "edit_model_xml") else model_xml
    env.reset_from_xml_string(xml)
    env.sim.reset()


def replay_to_depth(
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    cameras: Sequence[str] | None = None,
    height: int = 128,
    width: int = 128,
    demos: Sequence[str] | None = None,
) -> Path:
    """Replay a robomimic/RoboCasa file's ``states`` with depth cameras and write a copy holding depth.

    For every demo: load ``model_file`` (and ``ep_meta``), then for each ``states[t]`` set the MuJoCo
    state, render each camera's depth and record its intrinsics and extrinsics. Written to a temporary
    file beside ``dst`` and renamed.

    Args:
        src: Source HDF5.
        dst: Output HDF5 (everything of ``src`` plus the depth datasets).
        cameras: Cameras (default: RoboCasa's three for RoboCasa files, robosuite's for robosuite files).
        height: Render height.
        width: Render width.
        demos: Demo names to convert (default all).

    Returns:
        ``dst``.

    Raises:
        ValueError: If a demo lacks ``states`` or ``model_file``.
    """
    src, dst = Path(src), Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)
        with h5py.File(tmp, "r+") as f:
            env_args = read_env_args(f)
            cams = tuple(cameras) if cameras is not None else default_cameras(env_args)
            env = _replay_env(env_args)
            try:
                for name in tqdm(
                    list(demos) if demos is not None else demo_names(f), desc="replay to depth", disable=None
                ):
                    g = f[f"data/{name}"]
                    where = f"{src}:data/{name}"
                    if "states" not in g or "model_file" not in g.attrs:
                        raise ValueError(f"{where}: needs 'states' and attribute 'model_file' to replay")
                    ep_meta = json.loads(g.attrs.get("ep_meta", "{}") or "{}")
                    _restore(env, g.attrs["model_file"], ep_meta)
                    states = np.asarray(g["states"])
                    t_len = states.shape[0]
                    depth = np.zeros((len(cams), t_len, height, width, 1), np.float32)
                    ks = np.zeros((len(cams), t_len, 3, 3), np.float32)
                    ts = np.zeros((len(cams), t_len, 4, 4), np.float32)
                    for t in range(t_len):
                        env.sim.set_state_from_flattened(states[t])
                        env.sim.forward()
                        d, k, e = render_depth(env.sim, cams, height, width)
                        depth[:, t, ..., 0], ks[:, t], ts[:, t] = d, k, e
                    for i, cam in enumerate(cams):
                        for suffix, value in (("depth", depth[i]), ("intrinsics", ks[i]), ("extrinsics", ts[i])):
                            key = f"obs/{cam}_{suffix}"
                            if key in g:
                                del g[key]
                            g.create_dataset(key, data=value, compression="gzip" if suffix == "depth" else None)
                    g.attrs["camera_info"] = json.dumps(
                        {
                            c: {"intrinsics": ks[i, 0].tolist(), "extrinsics": ts[i, 0].tolist()}
                            for i, c in enumerate(cams)
                        }
                    )
            finally:
                env.close()
    return dst


def _camera_matrices(g: h5py.Group, cam: str, t_len: int, where: str) -> tuple[np.ndarray, np.ndarray]:
    obs = g["obs"]
    if f"{cam}_intrinsics" in obs and f"{cam}_extrinsics" in obs:
        return np.asarray(obs[f"{cam}_intrinsics"], np.float32), np.asarray(obs[f"{cam}_extrinsics"], np.float32)
    if "camera_info" in g.attrs:
        info = json.loads(g.attrs["camera_info"])
        if cam in info:
            k = np.asarray(info[cam]["intrinsics"], np.float32)
            e = np.asarray(info[cam]["extrinsics"], np.float32)
            return np.broadcast_to(k, (t_len, 3, 3)), np.broadcast_to(e, (t_len, 4, 4))
    raise KeyError(f"{where}: no intrinsics/extrinsics for camera {cam!r} (obs/{cam}_intrinsics or attrs camera_info)")


class RoboCasaDataModule(BaseDataModule):
    """RoboCasa (or robosuite) robomimic-format demonstrations as an episode cache.

    Train on several tasks by naming them: ``tasks`` with ``root`` reads ``<root>/<task>/demo.hdf5`` (the
    layout ``fourierpc demos robosuite`` writes; link RoboCasa's downloaded files there), and a
    ``RolloutCallback`` without ``envs`` evaluates exactly those tasks
    ([`eval_envs`][fourierpc.integrations.robosuite.datamodule.RoboCasaDataModule.eval_envs]).

    Args:
        paths: HDF5 demonstration files; ``None`` with ``tasks``.
        tasks: Task names whose ``<root>/<task>/demo.hdf5`` to train on (e.g.
            [`ROBOCASA_TASKS`][fourierpc.integrations.robosuite.tasks.ROBOCASA_TASKS]); ``None`` with ``paths``.
        root: Folder that ``tasks`` are looked up in.
        cache_dir: Folder of the episode cache (default ``<root>/cache`` with ``tasks``, else
            ``<first file>.cache``).
        cameras: Depth cameras (default: RoboCasa's three, or robosuite's for robosuite files).
        camera_size: Square depth render size of the replay.
        num_demos: Demos used per file (the first ``num_demos``; ``None``: all). The paper uses 50.
        filter_key: Use only the demos listed in ``mask/<filter_key>``.
        preprocessor: Point-cloud preprocessing (default [`robocasa_preprocessor`][fourierpc.integrations.robosuite.tasks.robocasa_preprocessor]).
        action_dims: Keep the first ``action_dims`` action entries (7 for RoboCasa: eef position,
            rotation, gripper; ``None``: all).
        proprio_keys: ``obs`` keys concatenated into ``proprio`` (default ``None``: RoboCasa's base-relative
            keys where present, else robosuite's; ``[]``: no proprioception, as the paper's policies).
        depth_dir: Folder of the replayed files with depth (default ``<cache_dir>.depth``).
        goal: Goal text for every demo (default: see ``goal_source``).
        goal_source: Without ``goal``: ``"paper"`` (the paper's table text per task, the episode's own for
            the tasks whose goal varies per episode) or ``"episode"`` (``ep_meta["lang"]``); see
            [`robocasa_goal`][fourierpc.integrations.robosuite.tasks.robocasa_goal].
        horizon: Action chunk length (the paper: 20 for RoboCasa).
        **kwargs: The other [`BaseDataModule`][fourierpc.data.base.BaseDataModule] arguments (``history``,
            ``batch_size``, ``num_workers``, ``val_fraction``, ``split_seed``, ``train_transform``, ``max_points``,
            ``pin_memory``, ``persistent_workers``).
    """

    def __init__(
        self,
        paths: str | Sequence[str] | None = None,
        tasks: Sequence[str] | None = None,
        root: str = "data/robocasa",
        cache_dir: str | None = None,
        cameras: Sequence[str] | None = None,
        camera_size: int = 128,
        num_demos: int | None = None,
        filter_key: str | None = None,
        preprocessor: PointCloudPreprocessor | None = None,
        action_dims: int | None = 7,
        proprio_keys: Sequence[str] | None = None,
        depth_dir: str | None = None,
        goal: str | None = None,
        goal_source: str = "paper",
        horizon: int = 20,
        **kwargs: Any,
    ) -> None:
        self.task_names, self.paths = resolve_sources(
            "RoboCasaDataModule", paths, tasks, lambda t: Path(root) / t / "demo.hdf5"
        )
        if goal_source not in ("paper", "episode"):
            raise ValueError(f"RoboCasaDataModule: goal_source must be 'paper' or 'episode', got {goal_source!r}")
        self.goal_source = goal_source
        self.root = str(root)
        cache_dir = cache_dir or (str(Path(root) / "cache") if tasks is not None else self.paths[0] + ".cache")
        super().__init__(
            cache_dir=cache_dir,
            horizon=horizon,
            **kwargs,
        )
        if num_demos is not None and num_demos < 1:
            raise ValueError(f"RoboCasaDataModule: num_demos must be >= 1 or None, got {num_demos}")
        self.cameras = None if cameras is None else tuple(cameras)
        self.camera_size = int(camera_size)
        self.num_demos = num_demos
        self.filter_key = filter_key
        self.preprocessor = preprocessor if preprocessor is not None else robocasa_preprocessor()
        self.action_dims = action_dims
        self.proprio_keys = None if proprio_keys is None else tuple(proprio_keys)
        self.depth_dir = depth_dir or cache_dir.rstrip("/") + ".depth"
        self.goal = goal
        if os.path.isfile(self.paths[0]):
            with h5py.File(self.paths[0], "r") as f:
                names = demo_names(f)
                if not names:
                    raise ValueError(f"{self.paths[0]}: no data/demo_N groups")
                g = f[f"data/{names[0]}"]
                a = int(g["actions"].shape[1])
                self.action_dim = min(a, action_dims) if action_dims is not None else a
                self.proprio_dim = int(
                    sum(np.prod(g["obs"][k].shape[1:]) for k in self._proprio_keys(g, self.paths[0]))
                )
                self.target_dim = 0

    def _proprio_keys(self, g: h5py.Group, where: str) -> tuple[str, ...]:
        obs = g["obs"] if "obs" in g else {}
        if self.proprio_keys is not None:
            missing = [k for k in self.proprio_keys if k not in obs]
            if missing:
                raise KeyError(f"{where}:{g.name}/obs lacks proprio keys {missing}")
            return self.proprio_keys
        for keys in (ROBOCASA_PROPRIO_KEYS, PROPRIO_KEYS):
            if all(k in obs for k in keys):
                return keys
        return ()

    def cache_params(self) -> dict[str, Any]:
        """Stamp: source files, selection, cameras and preprocessing parameters."""
        files = []
        for p in self.paths:
            if not os.path.isfile(p):
                raise FileNotFoundError(f"RoboCasaDataModule: demonstration file {p} does not exist")
            st = os.stat(p)
            files.append([os.path.abspath(p), st.st_size, int(st.st_mtime)])
        return {
            "source": "robocasa",
            "version": 2,  # 2: RoboCasa's base pose is stored as base_pose
            "files": files,
            "cameras": None if self.cameras is None else list(self.cameras),
            "camera_size": self.camera_size,
            "num_demos": self.num_demos,
            "filter_key": self.filter_key,
            "preprocessor": self.preprocessor.params(),
            "action_dims": self.action_dims,
            "proprio_keys": None if self.proprio_keys is None else list(self.proprio_keys),
            "goal": self.goal,
            "goal_source": self.goal_source,
        }

    def train_tasks(self) -> list[str]:
        """The tasks trained on: ``tasks``, else each file's ``env_args`` task (or its folder's name).

        Returns:
            Task names in file order, without repeats.
        """
        if self.task_names is not None:
            return list(self.task_names)
        out: list[str] = []
        for p in self.paths:
            name = Path(p).parent.name
            if os.path.isfile(p):
                with h5py.File(p, "r") as f:
                    name = read_env_args(f)["env_name"]
            if name not in out:
                out.append(str(name))
        return out

    def state_dict(self) -> dict[str, Any]:
        """Training progress (see ``BaseDataModule``) plus ``eval_envs``: one env spec per task trained on.

        Checkpoints thereby say which envs evaluate them (``fourierpc rollout CKPT --env-kwargs
        '{"env_id": ...}'`` picks one task; see [`checkpoint_env`][fourierpc.cli.checkpoint.checkpoint_env]).
        """
        return {**super().state_dict(), "eval_envs": self.eval_envs()}

    def eval_envs(self) -> list[dict[str, Any]]:
        """Env specs of the tasks trained on, for a ``RolloutCallback`` without ``envs`` (one per task).

        RoboCasa tasks (those of [`ROBOCASA_GOALS`][fourierpc.integrations.robosuite.tasks.ROBOCASA_GOALS]) are evaluated
        in ``robocasa``, others in ``robosuite``; each observes what the demonstrations observed (cameras,
        render size, proprioception keys, goal texts).

        Returns:
            ``[{"name": "robocasa", "env_name": ..., ...}, ...]``.
        """
        specs: list[dict[str, Any]] = []
        for task in self.train_tasks():
            spec: dict[str, Any] = {
                "name": "robocasa" if task in ROBOCASA_GOALS else "robosuite",
                "env_name": task,
                "camera_size": self.camera_size,
            }
            if self.cameras is not None:
                spec["cameras"] = list(self.cameras)
            if self.proprio_keys is not None:
                spec["proprio_keys"] = list(self.proprio_keys)
            if self.goal is not None:
                spec["goal"] = self.goal
            elif spec["name"] == "robocasa":
                spec["goal_source"] = self.goal_source
            specs.append(spec)
        return specs

    def depth_file(self, path: str) -> tuple[str, tuple[str, ...]]:
        """The file to read depth from for source ``path`` (replaying it first when it has none).

        Args:
            path: Source HDF5.

        Returns:
            ``(file with depth, cameras)``.
        """
        with h5py.File(path, "r") as f:
            env_args = read_env_args(f)
            cams = self.cameras if self.cameras is not None else default_cameras(env_args)
            if has_depth(f, cams):
                return path, cams
            names = demo_names(f, self.filter_key)
            demos = names[: self.num_demos] if self.num_demos is not None else names
        st = os.stat(path)
        tag = f"{Path(path).stem}-{st.st_size}-{int(st.st_mtime)}-{self.camera_size}-{'_'.join(cams)}-{len(demos)}"
        out = Path(self.depth_dir) / f"{tag}.hdf5"
        if not out.is_file():
            replay_to_depth(path, out, cams, self.camera_size, self.camera_size, demos=demos)
        return str(out), cams

    def load_episode(self, f: h5py.File, name: str, cams: Sequence[str], env_name: str) -> Episode:
        """Read one demo with depth and build its clouds.

        Args:
            f: Open file holding depth.
            name: Demo group name.
            cams: Cameras to fuse.
            env_name: Task name.

        Returns:
            The episode.
        """
        where = f"{f.filename}:data/{name}"
        g = f[f"data/{name}"]
        actions = np.asarray(g["actions"], dtype=np.float32)
        if self.action_dims is not None:
            actions = actions[:, : self.action_dims]
        t_len = actions.shape[0]
        depth, ks, ts = [], [], []
        for cam in cams:
            key = f"obs/{cam}_depth"
            if key not in g:
                raise KeyError(f"{where}: no {key} (replay the file to depth first)")
            d = np.asarray(g[key], dtype=np.float32)
            depth.append(d[..., 0] if d.ndim == 4 else d)
            k, e = _camera_matrices(g, cam, t_len, where)
            ks.append(k)
            ts.append(e)
        depth_v = np.stack(depth, 1)  # [T, V, H, W]
        k_v, t_v = np.stack(ks, 1), np.stack(ts, 1)
        if depth_v.shape[0] < t_len:
            raise ValueError(f"{where}: depth has {depth_v.shape[0]} frames but 'actions' has {t_len}")
        ep_meta = json.loads(g.attrs.get("ep_meta", "{}") or "{}")
        gen = torch.Generator().manual_seed(int(name.split("_")[1]))
        clouds = []
        for t in range(t_len):
            cloud = self.preprocessor.from_depth(
                torch.from_numpy(depth_v[t]), torch.from_numpy(k_v[t]), torch.from_numpy(t_v[t]), generator=gen
            )
            if cloud.shape[0] == 0:
                raise ValueError(f"{where}, frame {t}: preprocessing left no points ({self.preprocessor.last_stats})")
            clouds.append(cloud.numpy())
        keys = self._proprio_keys(g, where)
        proprio = (
            np.concatenate([np.asarray(g["obs"][k][:t_len], np.float32).reshape(t_len, -1) for k in keys], 1)
            if keys
            else None
        )
        goal = self.goal or robocasa_goal(env_name, ep_meta.get("lang"), self.goal_source)
        pose = None
        if "robot0_base_pos" in g["obs"] and "robot0_base_quat" in g["obs"]:  # RoboCasa's mobile base
            quat = np.asarray(g["obs"]["robot0_base_quat"][:t_len], np.float32)[:, [3, 0, 1, 2]]  # xyzw -> wxyz
            pose = np.concatenate([np.asarray(g["obs"]["robot0_base_pos"][:t_len], np.float32), quat], axis=1)
        return Episode(
            points=clouds,
            actions=actions,
            proprio=proprio,
            base_pose=pose,
            goal=str(goal),
            task=env_name,
            meta={"source": os.path.abspath(f.filename), "demo": name},
        )

    def build_cache(self, writer: EpisodeWriter) -> None:
        """Replay sources without depth, then convert every selected demo (with a progress bar)."""
        for path in self.paths:
            depth_path, cams = self.depth_file(path)
            with h5py.File(depth_path, "r") as f:
                env_name = read_env_args(f)["env_name"]
                names = demo_names(f, self.filter_key)
                names = names[: self.num_demos] if self.num_demos is not None else names
                for name in tqdm(names, desc=f"{Path(path).name} -> cache", disable=None):
                    writer.add(self.load_episode(f, name, cams, env_name))
