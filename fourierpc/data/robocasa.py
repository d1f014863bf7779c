"""Deprecated: moved to ``fourierpc.integrations.robosuite.datamodule`` (this path works until fourierpc 0.3)."""

from fourierpc._deprecated import reexport

reexport(
    globals(),
    "fourierpc.data.robocasa",
    ["fourierpc.integrations.robosuite.datamodule"],
)
