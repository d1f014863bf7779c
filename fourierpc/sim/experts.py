"""Deprecated: moved to ``fourierpc.integrations.maniskill.experts, fourierpc.integrations.robosuite.experts`` (this path works until fourierpc 0.3)."""

from fourierpc._deprecated import reexport

reexport(
    globals(),
    "fourierpc.sim.experts",
    ["fourierpc.integrations.maniskill.experts", "fourierpc.integrations.robosuite.experts"],
)
