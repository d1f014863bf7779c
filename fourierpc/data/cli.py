"""Deprecated: moved to ``fourierpc.cli.data`` (this path works until fourierpc 0.3)."""

from fourierpc._deprecated import reexport

reexport(
    globals(),
    "fourierpc.data.cli",
    ["fourierpc.cli.data"],
)
