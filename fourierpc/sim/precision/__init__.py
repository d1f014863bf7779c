"""Deprecated: moved to ``fourierpc.integrations.precision`` (this path works until fourierpc 0.3)."""

from fourierpc._deprecated import reexport

reexport(
    globals(),
    "fourierpc.sim.precision",
    ["fourierpc.integrations.precision"],
    {
        "fourierpc.sim.precision.dynamics": "fourierpc.integrations.precision.dynamics",
        "fourierpc.sim.precision.env": "fourierpc.integrations.precision.env",
        "fourierpc.sim.precision.expert": "fourierpc.integrations.precision.expert",
        "fourierpc.sim.precision.raycast": "fourierpc.integrations.precision.raycast",
        "fourierpc.sim.precision.scene": "fourierpc.integrations.precision.scene",
    },
)
