"""Deprecated: moved to ``fourierpc.cli.analysis`` (this path works until fourierpc 0.3)."""

from fourierpc._deprecated import reexport

reexport(
    globals(),
    "fourierpc.analysis.cli",
    ["fourierpc.cli.analysis"],
)
