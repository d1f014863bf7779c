"""Deprecated: moved to ``fourierpc.cli.rollout`` (this path works until fourierpc 0.3)."""

from fourierpc._deprecated import reexport

reexport(
    globals(),
    "fourierpc.sim.rollout_cli",
    ["fourierpc.cli.rollout"],
)
