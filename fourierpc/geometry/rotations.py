"""Rotation helpers shared by the simulator adapters and the recording importers."""

from __future__ import annotations

import numpy as np

__all__ = ["quat_to_matrix"]


def quat_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """The rotation matrix of a quaternion in ``(x, y, z, w)`` order (normalised first).

    Args:
        q_xyzw: Quaternion ``[4]``, scalar last (ROS, robosuite; ManiSkill's ``(w, x, y, z)`` must be reordered).

    Returns:
        The ``[3, 3]`` rotation matrix (float64).

    Raises:
        ValueError: If the quaternion is not 4 finite numbers with a non-zero norm.
    """
    q = np.asarray(q_xyzw, dtype=np.float64)
    norm = float(np.linalg.norm(q)) if q.shape == (4,) else 0.0
    if q.shape != (4,) or not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"quat_to_matrix: expected 4 finite numbers with a non-zero norm, got {q_xyzw!r}")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
