"""Batched point-cloud geometry: unprojection, filters, downsampling, FPS, kNN, patches, preprocessing.

All ops take a single cloud ``[N, 3]`` or padded ``[B, N, 3]`` clouds with optional per-cloud
``lengths``; padding never leaks into results (a padded point is never a neighbour, a centre or a voxel).
"""

from fourierpc.geometry.batching import compact, lengths_mask
from fourierpc.geometry.downsample import random_downsample, voxel_downsample, voxel_keys
from fourierpc.geometry.filters import (
    box_mask,
    crop_box,
    max_depth_filter,
    plane_mask,
    remove_invalid,
    remove_plane,
)
from fourierpc.geometry.preprocess import EmptyCloudError, PointCloudPreprocessor
from fourierpc.geometry.projection import depth_to_points
from fourierpc.geometry.rotations import quat_to_matrix
from fourierpc.geometry.sampling import farthest_point_sample, group_patches, knn, valid_mask

__all__ = [
    "EmptyCloudError",
    "PointCloudPreprocessor",
    "box_mask",
    "compact",
    "crop_box",
    "depth_to_points",
    "farthest_point_sample",
    "group_patches",
    "knn",
    "lengths_mask",
    "max_depth_filter",
    "plane_mask",
    "quat_to_matrix",
    "random_downsample",
    "remove_invalid",
    "remove_plane",
    "valid_mask",
    "voxel_downsample",
    "voxel_keys",
]
