"""Deprecated: moved to ``fourierpc.integrations.precision.datamodule`` (this path works until fourierpc 0.3)."""

from fourierpc._deprecated import reexport

reexport(
    globals(),
    "fourierpc.data.precision",
    ["fourierpc.integrations.precision.datamodule"],
)
