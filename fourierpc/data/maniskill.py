"""Deprecated: moved to ``fourierpc.integrations.maniskill.datamodule`` (this path works until fourierpc 0.3)."""

from fourierpc._deprecated import reexport

reexport(
    globals(),
    "fourierpc.data.maniskill",
    ["fourierpc.integrations.maniskill.datamodule"],
)
