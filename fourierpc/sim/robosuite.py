"""Deprecated: moved to ``fourierpc.integrations.robosuite.tasks, fourierpc.integrations.robosuite.env, fourierpc.integrations.robosuite.demos, fourierpc.cli.demos`` (this path works until fourierpc 0.3)."""

from fourierpc._deprecated import reexport

reexport(
    globals(),
    "fourierpc.sim.robosuite",
    [
        "fourierpc.integrations.robosuite.tasks",
        "fourierpc.integrations.robosuite.env",
        "fourierpc.integrations.robosuite.demos",
        "fourierpc.cli.demos",
    ],
)
