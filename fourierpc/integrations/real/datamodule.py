"""[`RealRobotDataModule`][fourierpc.integrations.real.RealRobotDataModule]: real-robot recordings (or imported sources) to the episode cache."""

from __future__ import annotations

import warnings
import zlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fourierpc.data.base import BaseDataModule
from fourierpc.data.episode import Episode, EpisodeWriter
from fourierpc.geometry import EmptyCloudError, PointCloudPreprocessor, depth_to_points
from fourierpc.integrations.real.check import check_episode
from fourierpc.integrations.real.format import REAL_FORMAT, EpisodeSource, RecordingError
from fourierpc.integrations.real.preprocess import PREPROCESS_DEFAULTS, _depth_metres, _resize, preprocess_frame
from fourierpc.integrations.real.recording import open_recording

__all__ = ["RealRobotDataModule"]


class RealRobotDataModule(BaseDataModule):
    """Train on real-robot recordings (either layout), preprocessed with the paper's settings.

    Args:
        recording_dir: The recording (folder of ``.h5`` episodes or a frame-folder root), or an imported
            source: a ROS bag or folder of bags, a DP3 zarr store, a LeRobot v3 folder (with ``mapping``).
        paths: Several recordings or sources, trained on together (instead of ``recording_dir``).
        mapping: The mapping YAML of imported sources (see [`fourierpc.integrations.real.imports`][fourierpc.integrations.real.imports]).
        source_format: ``"rosbag"``, ``"dp3"`` or ``"lerobot"`` (default: detected per path).
        cache_dir: Episode cache folder (default: ``<recording_dir>.cache`` beside the (first) recording; the
            recording itself is never written to).
        cameras: Cameras to use (default: all, in the recording's order).
        preprocessor: The point-cloud preprocessing, as every other source takes it; ``None`` builds it from
            the six arguments below (``max_depth`` ... ``voxel_size``), which must then stay at their
            defaults when it is given.
        max_depth: Drop points farther than this camera depth (m).
        crop_min: Workspace box lower corner (m, world frame), or ``None``.
        crop_max: Workspace box upper corner (m, world frame), or ``None``.
        table_height: Remove the table plane at this world z (m), or ``None``.
        num_random: Random downsampling size before voxelisation.
        voxel_size: Voxel edge (m).
        skip_empty: Skip (with a warning) frames whose cloud is empty after cropping instead of failing.
        use_rgb: Store camera images for RGB encoders.
        use_point_maps: Store per-camera world-frame point maps for point-map encoders.
        use_states: Give the recorded ``states`` to the policy as proprioception (``False``: none, as the
            paper's policies; ``real.yaml`` sets that).
        image_size: Resize images and point maps to ``image_size x image_size`` (``None`` keeps them).
        preprocess_seed: Seed of the random downsampling (per episode and frame).
        horizon: See [`BaseDataModule`][fourierpc.data.base.BaseDataModule].
        **kwargs: The other [`BaseDataModule`][fourierpc.data.base.BaseDataModule] arguments (``history``,
            ``batch_size``, ``num_workers``, ``val_fraction``, ``split_seed``, ``train_transform``, ``max_points``,
            ``pin_memory``, ``persistent_workers``).
    """

    def __init__(
        self,
        recording_dir: str | None = None,
        paths: list[str] | None = None,
        mapping: str | None = None,
        source_format: str | None = None,
        cache_dir: str | None = None,
        cameras: list[str] | None = None,
        preprocessor: PointCloudPreprocessor | None = None,
        max_depth: float | None = 2.0,
        crop_min: list[float] | None = None,
        crop_max: list[float] | None = None,
        table_height: float | None = None,
        num_random: int | None = 32768,
        voxel_size: float | None = 0.01,
        skip_empty: bool = False,
        use_rgb: bool = True,
        use_point_maps: bool = False,
        use_states: bool = True,
        image_size: int | None = 224,
        preprocess_seed: int = 0,
        horizon: int = 20,
        **kwargs: Any,
    ) -> None:
        if (recording_dir is None) == (not paths):
            raise ValueError(
                "RealRobotDataModule: give exactly one of recording_dir (one recording) and paths (a list), "
                f"got recording_dir={recording_dir!r}, paths={paths!r}"
            )
        self.paths = [str(recording_dir)] if recording_dir is not None else [str(x) for x in paths or []]
        self.mapping = mapping
        self.source_format = source_format
        recording = Path(self.paths[0])
        super().__init__(
            cache_dir or str(recording.parent / (recording.name + ".cache")),
            horizon=horizon,
            **kwargs,
        )
        self.recording_dir = str(recording)  # the first source (cache location, messages)
        flat = dict(
            max_depth=max_depth,
            crop_min=crop_min,
            crop_max=crop_max,
            table_height=table_height,
            num_random=num_random,
            voxel_size=voxel_size,
        )
        if preprocessor is not None:
            both = sorted(k for k, v in flat.items() if v != PREPROCESS_DEFAULTS[k])
            if both:
                raise ValueError(
                    f"RealRobotDataModule: give the preprocessing either as preprocessor or as {both}, not both"
                )
        self.preprocessor = preprocessor if preprocessor is not None else PointCloudPreprocessor(**flat)
        self.camera_names = list(cameras) if cameras else None
        self.skip_empty = skip_empty
        self.use_rgb = use_rgb
        self.use_point_maps = use_point_maps
        self.use_states = bool(use_states)
        self.image_size = image_size
        self.preprocess_seed = preprocess_seed
        self.depth_stats: dict[str, int] = {}
        with self._open()[0] as first:
            self.action_dim = first.shape("actions")[1] if len(first.shape("actions")) == 2 else 0
            states = first.shape("states")
            self.proprio_dim = states[1] if len(states) == 2 and self.use_states else 0
            self.target_dim = 0
            if self.camera_names is not None:
                missing = sorted(set(self.camera_names) - set(first.cameras()))
                if missing:
                    raise RecordingError(f"{first.name}: cameras {missing} not in the recording {first.cameras()}")

    def cache_params(self) -> dict[str, Any]:
        """Stamp: source fingerprint, preprocessing parameters and image options."""
        eps = self._open()
        sigs = [e.signature() for e in eps]
        for e in eps:
            e.close()
        params: dict[str, Any] = {
            "source": "real",
            "format": REAL_FORMAT,
            "recording": [str(Path(p).resolve()) for p in self.paths]
            if len(self.paths) > 1
            else str(Path(self.recording_dir).resolve()),
            "files": sigs,
            "preprocess": self.preprocessor.params(),
            "cameras": self.camera_names,
            "skip_empty": self.skip_empty,
            "use_rgb": self.use_rgb,
            "use_point_maps": self.use_point_maps,
            "use_states": self.use_states,
            "image_size": self.image_size,
            "preprocess_seed": self.preprocess_seed,
        }
        if self.mapping is not None or self.source_format is not None:  # imported sources only: old stamps hold
            mapping = self.mapping
            if mapping is not None and Path(mapping).is_file():
                mapping = Path(mapping).read_text()
            params.update(mapping=mapping, source_format=self.source_format)
        return params

    def _open(self) -> list[EpisodeSource]:
        """Every episode of every source (lazily opened)."""
        return [ep for p in self.paths for ep in open_recording(p, self.mapping, self.source_format)]

    def _episodes(self) -> Iterator[tuple[int, EpisodeSource]]:
        for i, ep in enumerate(self._open()):
            with ep:
                yield i, ep

    def build_cache(self, writer: EpisodeWriter) -> None:
        """Preprocess every frame of every episode into ``writer`` (progress bar over frames).

        Raises:
            RecordingError: On a malformed episode (file, frame and key named).
            EmptyCloudError: If a frame's cloud is empty after cropping (unless ``skip_empty``).
        """
        from tqdm.auto import tqdm

        totals = {"nonfinite_depth": 0, "nonpositive_depth": 0, "skipped_frames": 0}
        from fourierpc.integrations.real.imports import LazyEpisode

        episodes = self._open()
        # a bag is only read to be converted: counting its frames first would read every bag twice
        num = None if any(isinstance(e, LazyEpisode) for e in episodes) else sum(e.num_frames for e in episodes)
        for e in episodes:
            e.close()
        with tqdm(total=num, desc="real-robot cache", unit="frame") as bar:
            for i, ep in self._episodes():
                episode, counts = self._convert(i, ep, bar)
                for k in totals:
                    totals[k] += counts[k]
                if episode is not None:
                    writer.add(episode)
        self.depth_stats = totals
        if totals["nonfinite_depth"] or totals["skipped_frames"]:
            warnings.warn(
                f"{self.recording_dir}: dropped {totals['nonfinite_depth']} NaN/inf depth pixels and skipped "
                f"{totals['skipped_frames']} empty frames",
                stacklevel=2,
            )

    def _convert(self, i: int, ep: EpisodeSource, bar: Any) -> tuple[Episode | None, dict[str, int]]:
        problems = [p for p in check_episode(ep) if p.severity == "error"]
        if problems:
            raise RecordingError(f"episode {i} ({ep.name}): " + "; ".join(str(p) for p in problems[:10]))
        cams = self.camera_names or ep.cameras()
        actions = np.asarray(ep.array("actions"), dtype=np.float32)
        states = np.asarray(ep.array("states"), dtype=np.float32)
        counts = {"nonfinite_depth": 0, "nonpositive_depth": 0, "skipped_frames": 0}
        keep, clouds, rgbs, maps, skipped = [], [], [], [], []
        for t in range(ep.num_frames):
            bar.update(1)
            gen = torch.Generator().manual_seed(zlib.crc32(f"{self.preprocess_seed}:{i}:{t}".encode()))
            try:
                cloud, stats = preprocess_frame(ep, t, self.preprocessor, cams, gen)
            except EmptyCloudError as err:
                if not self.skip_empty:
                    raise EmptyCloudError(f"episode {i}: {err}") from err
                warnings.warn(f"episode {i}: skipping empty frame: {err}", stacklevel=3)
                counts["skipped_frames"] += 1
                skipped.append(t)
                continue
            counts["nonfinite_depth"] += stats.get("nonfinite_depth", 0)
            counts["nonpositive_depth"] += stats.get("nonpositive_depth", 0)
            keep.append(t)
            clouds.append(cloud)
            if self.use_rgb:
                rgbs.append(self._stack_images(ep, cams, t, "rgb"))
            if self.use_point_maps:
                maps.append(self._stack_images(ep, cams, t, "point_maps"))
        if not keep:
            warnings.warn(f"episode {i} ({ep.name}): every frame was empty; episode skipped", stacklevel=3)
            return None, counts
        meta = dict(ep.meta())
        goal, task = str(meta.pop("goal", "")), str(meta.pop("task", ""))
        meta.update(source=ep.name, skipped_frames=skipped, nonfinite_depth=counts["nonfinite_depth"])
        return (
            Episode(
                points=clouds,
                actions=actions[keep],
                proprio=states[keep] if states.shape[1] and self.use_states else None,
                rgb=np.stack(rgbs) if rgbs else None,
                point_maps=np.stack(maps) if maps else None,
                goal=goal,
                task=task,
                meta=meta,
            ),
            counts,
        )

    def _stack_images(self, ep: EpisodeSource, cams: Sequence[str], t: int, kind: str) -> np.ndarray:
        out = []
        for cam in cams:
            if kind == "rgb":
                if not ep.has_rgb(cam):
                    raise RecordingError(f"{ep.name}: camera {cam!r} has no rgb images (set use_rgb=False)")
                out.append(_resize(ep.rgb(cam, t), self.image_size, "area"))
            else:
                k = ep.intrinsics(cam).copy()
                k[:2, 2] += 0.5 - ep.pixel_center(cam)
                d = ep.depth(cam, t)
                pts, valid = depth_to_points(
                    torch.from_numpy(_depth_metres(d)), torch.from_numpy(k), torch.from_numpy(ep.cam2world(cam, t))
                )
                pm = pts[0].reshape(*d.shape, 3).numpy()
                if self.preprocessor.max_depth is not None:
                    pm = np.where((_depth_metres(d) <= self.preprocessor.max_depth)[..., None], pm, 0.0)
                out.append(_resize(pm.astype(np.float32), self.image_size, "nearest"))
        shapes = {o.shape for o in out}
        if len(shapes) > 1:
            raise RecordingError(
                f"{ep.name}, frame {t}: {kind} of cameras {list(cams)} differ in size {sorted(shapes)}; set image_size"
            )
        return np.stack(out)
