"""The built-in high-precision task: insert a held square peg into the slot the goal text names.

A dependency-free benchmark (torch and numpy only): a table, a fixture with square slots at a random pose,
and a floating end-effector holding a peg. Observations are point clouds made the real way (z-depth
images ray cast from virtual pinhole cameras, unprojected and preprocessed by
[`PointCloudPreprocessor`][fourierpc.geometry.PointCloudPreprocessor]); success needs the peg inside the
goal slot's opening, which is only ``clearance`` (default 4 mm) wider than the peg. See the user guide
page "Built-in precision task".

Here too: [`PrecisionDataModule`][fourierpc.integrations.precision.PrecisionDataModule] (`datamodule.py`),
the expert's demonstrations as an episode cache, generated on first use.
"""

from fourierpc.integrations.precision.datamodule import PrecisionDataModule, default_cache_root, demo_seeds
from fourierpc.integrations.precision.dynamics import (
    PegState,
    footprint_extent,
    is_free,
    overlaps_fixture,
    slot_containing,
    step_peg,
)
from fourierpc.integrations.precision.env import PrecisionEnv, make_preprocessor, torch_threads
from fourierpc.integrations.precision.expert import ExpertEpisode, PrecisionExpert, run_expert
from fourierpc.integrations.precision.raycast import Boxes, camera_rays, intrinsics_from_fov, look_at, raycast_boxes
from fourierpc.integrations.precision.scene import (
    PrecisionConfig,
    Scene,
    fixture_boxes,
    goal_texts,
    peg_boxes,
    sample_scene,
    slot_names,
    table_boxes,
)

__all__ = [
    "Boxes",
    "ExpertEpisode",
    "PegState",
    "PrecisionDataModule",
    "default_cache_root",
    "demo_seeds",
    "PrecisionConfig",
    "PrecisionEnv",
    "PrecisionExpert",
    "Scene",
    "camera_rays",
    "fixture_boxes",
    "footprint_extent",
    "goal_texts",
    "intrinsics_from_fov",
    "is_free",
    "look_at",
    "make_preprocessor",
    "overlaps_fixture",
    "peg_boxes",
    "raycast_boxes",
    "run_expert",
    "sample_scene",
    "slot_containing",
    "slot_names",
    "step_peg",
    "table_boxes",
    "torch_threads",
]
