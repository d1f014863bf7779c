"""The checks of one recorded episode: every problem as a [`Problem`][fourierpc.integrations.real.Problem] naming file, key and frame.

[`check_recording`][fourierpc.integrations.real.check_recording] runs them over a whole recording (what ``fourierpc data check``
prints); the datamodule refuses episodes with errors before it builds a cache.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from fourierpc.geometry import EmptyCloudError, PointCloudPreprocessor
from fourierpc.integrations.real.format import EpisodeSource, RecordingError
from fourierpc.integrations.real.preprocess import preprocess_frame

__all__ = ["CheckRefused", "Problem", "RecordingCheck", "check_clouds", "check_episode"]


@dataclass(frozen=True)
class Problem:
    """One problem found by [`check_recording`][fourierpc.integrations.real.check_recording].

    Attributes:
        file: The file (or folder) concerned.
        key: The key or field concerned.
        message: What is wrong.
        frame: The frame index, when the problem is about one frame.
        severity: ``"error"`` (the episode cannot be used) or ``"warning"`` (it can, with losses).
    """

    file: str
    key: str
    message: str
    frame: int | None = None
    severity: str = "error"

    def __str__(self) -> str:
        where = self.file + (f" frame {self.frame}" if self.frame is not None else "")
        return f"{self.severity}: {where}: {self.key}: {self.message}"


# --------------------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------------------
def _is_rigid(m: np.ndarray) -> bool:
    r = m[..., :3, :3]
    eye = np.eye(3)
    ortho = np.abs(r @ np.swapaxes(r, -1, -2) - eye).max() < 1e-3
    bottom = np.abs(m[..., 3, :] - np.array([0, 0, 0, 1.0])).max() < 1e-6
    return bool(ortho and bottom and np.all(np.isfinite(m)))


def check_episode(source: EpisodeSource) -> list[Problem]:
    """Every problem of one episode (missing files or keys, shapes, dtypes, non-finite values, frames).

    Args:
        source: The episode.

    Returns:
        The problems (empty when the episode is clean). NaN/inf depth pixels are counted as warnings.
    """
    problems: list[Problem] = []

    def add(key: str, message: str, file: str | None = None, frame: int | None = None, severity: str = "error"):
        problems.append(Problem(file or source.where(key), key, message, frame, severity))

    try:
        meta = source.meta()
        if not isinstance(meta.get("goal"), str) or not meta.get("goal"):
            add("goal", "missing or empty goal text")
        if "task" in meta and not isinstance(meta["task"], str):
            add("task", f"must be a string, got {type(meta['task']).__name__}")
    except RecordingError as err:
        add("meta", str(err))
    lengths: dict[str, int] = {}
    for key, ndim in (("actions", 2), ("states", 2), ("timestamps", 1)):
        try:
            arr = source.array(key)
        except RecordingError as err:
            add(key, str(err))
            continue
        if arr.ndim != ndim or not np.issubdtype(arr.dtype, np.number):
            add(key, f"must be a numeric array with {ndim} dims, got shape {arr.shape} dtype {arr.dtype}")
            continue
        lengths[key] = arr.shape[0]
        bad = np.nonzero(~np.isfinite(arr.reshape(arr.shape[0], -1)).all(1))[0]
        for t in bad[:20]:
            add(key, "holds NaN or inf", frame=int(t))
        if key == "timestamps" and arr.shape[0] > 1:
            for t in np.nonzero(np.diff(arr) <= 0)[0][:20]:
                add(key, f"not strictly increasing ({arr[t]} then {arr[t + 1]})", frame=int(t + 1))
    if lengths and len(set(lengths.values())) > 1:
        add("actions", f"frame counts differ: {lengths}")
    t_len = lengths.get("actions", max(lengths.values(), default=0))
    if t_len == 0 and "actions" in lengths:
        add("actions", "episode has no frames")
    try:
        cams = source.cameras()
    except RecordingError as err:
        add("cameras", str(err))
        return problems
    if source.has_points():
        for t in range(t_len):
            try:
                pts = source.points(t)
            except RecordingError as err:
                add("points", str(err), frame=t)
                break
            if pts.ndim != 2 or pts.shape[1] < 3 or not np.issubdtype(pts.dtype, np.number):
                add("points", f"must be (N, 3) numbers, got shape {pts.shape} dtype {pts.dtype}", frame=t)
            elif not np.isfinite(pts[:, :3]).all():
                add("points", f"{int((~np.isfinite(pts[:, :3])).any(1).sum())} points hold NaN or inf", frame=t)
            elif pts.shape[0] == 0:
                add("points", "empty cloud", frame=t, severity="warning")
            if len(problems) > 200:
                break
    elif not cams:
        add("cameras", "no cameras and no point clouds: nothing to make a cloud from")
    for cam in cams:
        try:
            k = source.intrinsics(cam)
            if not (np.all(np.isfinite(k)) and k[0, 0] > 0 and k[1, 1] > 0 and abs(k[2, 2] - 1) < 1e-9):
                add("intrinsics", f"camera {cam!r}: not a pinhole matrix (fx, fy > 0, K[2,2] = 1): {k.tolist()}")
        except RecordingError as err:
            add("intrinsics", str(err))
        try:
            e = source.extrinsics(cam)
            if e.ndim == 3 and e.shape[0] != t_len:
                add("extrinsics", f"camera {cam!r}: {e.shape[0]} per-frame extrinsics for {t_len} frames")
            mats = e[None] if e.ndim == 2 else e
            for t, m in enumerate(mats):
                if not _is_rigid(m):
                    add(
                        "extrinsics",
                        f"camera {cam!r}: not a rigid camera-to-world transform",
                        frame=t if e.ndim == 3 else None,
                    )
                    if len(problems) > 200:
                        break
        except RecordingError as err:
            add("extrinsics", str(err))
        depth_shape = None
        for t in range(t_len):
            try:
                d = source.depth(cam, t)
            except RecordingError as err:
                add("depth", str(err), file=source.where("depth", cam, t), frame=t)
                continue
            file = source.where("depth", cam, t)
            if d.ndim != 2 or not np.issubdtype(d.dtype, np.number):
                add("depth", f"camera {cam!r}: must be a 2-D numeric image in mm, got {d.shape} {d.dtype}", file, t)
                continue
            if np.issubdtype(d.dtype, np.integer) and d.dtype != np.uint16:
                add("depth", f"camera {cam!r}: integer depth must be uint16 millimetres, got {d.dtype}", file, t)
            if depth_shape is None:
                depth_shape = d.shape
            elif d.shape != depth_shape:
                add("depth", f"camera {cam!r}: shape {d.shape} differs from frame 0's {depth_shape}", file, t)
            nonfinite = int((~np.isfinite(d)).sum()) if np.issubdtype(d.dtype, np.floating) else 0
            if nonfinite:
                add("depth", f"camera {cam!r}: {nonfinite} NaN/inf pixels (dropped)", file, t, "warning")
            finite = d[np.isfinite(d)] if nonfinite else d
            if not np.any(finite > 0):
                add("depth", f"camera {cam!r}: no valid depth pixel", file, t, "warning")
        if source.has_rgb(cam):
            rgb_shape = None
            for t in range(t_len):
                try:
                    img = source.rgb(cam, t)
                except RecordingError as err:
                    add("rgb", str(err), file=source.where("rgb", cam, t), frame=t)
                    continue
                file = source.where("rgb", cam, t)
                if img.ndim != 3 or img.shape[-1] != 3 or img.dtype != np.uint8:
                    add("rgb", f"camera {cam!r}: must be (H, W, 3) uint8, got {img.shape} {img.dtype}", file, t)
                    continue
                if rgb_shape is None:
                    rgb_shape = img.shape
                elif img.shape != rgb_shape:
                    add("rgb", f"camera {cam!r}: shape {img.shape} differs from frame 0's {rgb_shape}", file, t)
    return problems


def check_clouds(
    source: EpisodeSource, preprocessor: PointCloudPreprocessor, cameras: Sequence[str] | None = None
) -> list[Problem]:
    """Run the preprocessing a datamodule would run on every frame; a frame left without points is an error.

    Args:
        source: The episode.
        preprocessor: The preprocessing of the config that will train on the recording.
        cameras: Cameras to fuse (default: all).

    Returns:
        One error per frame whose cloud is empty after a stage (naming the stage), e.g. a frame whose depth
        images are all zero or NaN, or whose points all lie outside the crop box.
    """
    problems = []
    try:
        t_len = source.shape("actions")[0]
    except (RecordingError, IndexError):
        return problems
    gen = torch.Generator().manual_seed(0)
    try:
        cams = [] if source.has_points() else list(cameras if cameras is not None else source.cameras())
    except RecordingError:
        cams = []

    def files(t: int) -> str:  # the frame's depth files (or cloud), every camera fused into the cloud
        return ", ".join(source.where("depth", c, t) for c in cams) if cams else source.where("points", None, t)

    for t in range(t_len):
        try:
            preprocess_frame(source, t, preprocessor, cameras, gen)
        except EmptyCloudError as err:
            problems.append(Problem(files(t), "depth", f"no point left after preprocessing: {err}", t))
        except RecordingError:
            continue  # reported by check_episode
        if len(problems) > 200:
            break
    return problems


class CheckRefused(RecordingError):
    """A source refused because ``data check`` finds errors in it; nothing was written.

    Args:
        source: The source refused.
        problems: Every problem found (errors and warnings); the message lists the errors.
        shown: How many errors the message lists.

    Attributes:
        problems: Every problem found.
        errors: The errors among them.
    """

    def __init__(self, source: str, problems: Sequence[Problem], shown: int = 20) -> None:
        self.problems = list(problems)
        self.errors = [p for p in self.problems if p.severity == "error"]
        lines = [f"{source}: {len(self.errors)} error(s) found by `fourierpc data check`; nothing written:"]
        lines += [f"  {p}" for p in self.errors[:shown]]
        if len(self.errors) > shown:
            lines.append(f"  ... and {len(self.errors) - shown} more (`fourierpc data check {source}` lists them all)")
        super().__init__("\n".join(lines))


class RecordingCheck:
    """``data check``'s checks, episode by episode: what ``data check`` reports and ``data convert`` refuses on.

    Each episode gets [`check_episode`][fourierpc.integrations.real.check_episode], then (when it has no
    error and a preprocessor is given) [`check_clouds`][fourierpc.integrations.real.check.check_clouds],
    then the check that it agrees with the first episode on cameras and action and state sizes.

    Args:
        preprocessor: The preprocessing to check the frames with, or ``None`` to skip that check.

    Attributes:
        problems: Every problem found so far, in order.
    """

    def __init__(self, preprocessor: PointCloudPreprocessor | None) -> None:
        self.preprocessor = preprocessor
        self.problems: list[Problem] = []
        self._ref: dict[str, Any] | None = None

    @property
    def errors(self) -> list[Problem]:
        """The errors among [`problems`][fourierpc.integrations.real.check.RecordingCheck]."""
        return [p for p in self.problems if p.severity == "error"]

    def add(self, problem: Problem) -> None:
        """Record a problem found elsewhere (e.g. a source that cannot be read)."""
        self.problems.append(problem)

    def episode(self, source: EpisodeSource) -> list[Problem]:
        """Check one episode (open) and record its problems.

        Args:
            source: The episode.

        Returns:
            The episode's problems (also appended to ``problems``).
        """
        found = check_episode(source)
        if self.preprocessor is not None and not any(p.severity == "error" for p in found):
            found += check_clouds(source, self.preprocessor)
        try:
            sig = {
                "cameras": source.cameras(),
                "action_dim": source.shape("actions")[1:],
                "state_dim": source.shape("states")[1:],
            }
        except (RecordingError, IndexError):
            sig = None
        if sig is not None and self._ref is None:
            self._ref = sig
        elif sig is not None and self._ref is not None:
            for key, value in sig.items():
                if value != self._ref[key]:
                    found.append(
                        Problem(source.name, key, f"{value} differs from the first episode's {self._ref[key]}")
                    )
        self.problems += found
        return found
