"""Deprecated: moved to ``fourierpc.cli.demos`` (this path works until fourierpc 0.3)."""

from fourierpc._deprecated import reexport

reexport(
    globals(),
    "fourierpc.sim.demos",
    ["fourierpc.cli.demos"],
)
