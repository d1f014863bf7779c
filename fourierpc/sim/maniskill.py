"""Deprecated: moved to ``fourierpc.integrations.maniskill.frames, fourierpc.integrations.maniskill.env, fourierpc.integrations.maniskill.demos, fourierpc.cli.demos`` (this path works until fourierpc 0.3)."""

from fourierpc._deprecated import reexport

reexport(
    globals(),
    "fourierpc.sim.maniskill",
    [
        "fourierpc.integrations.maniskill.frames",
        "fourierpc.integrations.maniskill.env",
        "fourierpc.integrations.maniskill.demos",
        "fourierpc.cli.demos",
    ],
)
