"""Depth to clouds for real-robot recordings: the paper's real-robot preprocessing, applied per frame."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from fourierpc.geometry import EmptyCloudError, PointCloudPreprocessor, depth_to_points
from fourierpc.integrations.real.format import EpisodeSource, RecordingError

__all__ = ["PREPROCESS_DEFAULTS", "default_preprocessor", "preprocess_frame"]


# --------------------------------------------------------------------------------------------------------
# Preprocessing one frame
# --------------------------------------------------------------------------------------------------------
def _depth_metres(depth_mm: np.ndarray) -> np.ndarray:
    d = np.asarray(depth_mm).astype(np.float32) / np.float32(1000.0)
    return d


def preprocess_frame(
    source: EpisodeSource,
    t: int,
    preprocessor: PointCloudPreprocessor,
    cameras: Sequence[str] | None = None,
    generator: torch.Generator | None = None,
) -> tuple[np.ndarray, dict[str, int]]:
    """Unproject and fuse the depth images of frame ``t`` and preprocess the cloud.

    Cameras may have different resolutions. The intrinsics' pixel-centre convention is honoured.

    Args:
        source: The episode.
        t: Frame index.
        preprocessor: The paper's preprocessing (max depth, crop, table removal, random + voxel downsampling).
        cameras: Cameras to fuse (default: all).
        generator: Generator of the random-downsampling stage.

    Returns:
        ``(points (N, 3) float32, stats)`` with ``stats["nonfinite_depth"]`` the NaN/inf depth pixels dropped.

    Raises:
        RecordingError: On a malformed depth image or calibration.
        EmptyCloudError: If a preprocessing stage leaves no points (the message names file and frame).
    """
    pts, depths = [], []
    if source.has_points():
        given = torch.from_numpy(np.ascontiguousarray(source.points(t)[:, :3], dtype=np.float32))
        pts.append(given)
        depths.append(torch.full((given.shape[0],), 1e-6))  # already-made clouds: never cut by max_depth
    for cam in cameras if cameras is not None else source.cameras():
        d = source.depth(cam, t)
        if d.ndim != 2 or not np.issubdtype(d.dtype, np.number):
            raise RecordingError(
                f"{source.where('depth', cam, t)}: depth of camera {cam!r}, frame {t} must be a 2-D numeric image, "
                f"got shape {d.shape} dtype {d.dtype}"
            )
        k = source.intrinsics(cam).copy()
        k[0, 2] += 0.5 - source.pixel_center(cam)  # depth_to_points puts pixel centres at u + 0.5
        k[1, 2] += 0.5 - source.pixel_center(cam)
        dm = torch.from_numpy(_depth_metres(d))
        p, _ = depth_to_points(dm, torch.from_numpy(k), torch.from_numpy(source.cam2world(cam, t)))
        pts.append(p.reshape(-1, 3))
        depths.append(dm.reshape(-1))
    try:
        cloud = preprocessor.from_points(torch.cat(pts), depth=torch.cat(depths), generator=generator)
    except EmptyCloudError as err:
        raise EmptyCloudError(f"{source.name}, frame {t}: {err}") from err
    stats = dict(preprocessor.last_stats)
    return cloud.cpu().numpy().astype(np.float32), stats


def _resize(images: np.ndarray, size: int | None, mode: str) -> np.ndarray:
    """``(H, W, C)`` to ``(size, size, C)`` (area for colour, nearest for point maps)."""
    if size is None or images.shape[:2] == (size, size):
        return images
    x = torch.from_numpy(np.ascontiguousarray(images)).permute(2, 0, 1)[None].float()
    if mode == "area":
        y = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
        return y[0].permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()
    y = F.interpolate(x, size=(size, size), mode="nearest")
    return y[0].permute(1, 2, 0).numpy()


PREPROCESS_DEFAULTS: dict[str, Any] = {
    "max_depth": 2.0,
    "crop_min": None,
    "crop_max": None,
    "table_height": None,
    "num_random": 32768,
    "voxel_size": 0.01,
}
"""The preprocessing defaults of [`RealRobotDataModule`][fourierpc.integrations.real.RealRobotDataModule] (a test
keeps its signature equal to these)."""


def default_preprocessor(**overrides: Any) -> PointCloudPreprocessor:
    """The preprocessing a ``RealRobotDataModule`` builds, from its default arguments (what ``data check`` uses).

    Args:
        **overrides: Any of ``max_depth``, ``crop_min``, ``crop_max``, ``table_height``, ``num_random``,
            ``voxel_size`` (e.g. a config's ``data.init_args``); other keys are ignored.

    Returns:
        The preprocessor.
    """
    args = {k: overrides.get(k, v) for k, v in PREPROCESS_DEFAULTS.items()}
    return PointCloudPreprocessor(**args)
