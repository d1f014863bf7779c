"""Deprecated: moved to ``fourierpc.integrations.real.format, fourierpc.integrations.real.preprocess, fourierpc.integrations.real.check, fourierpc.integrations.real.convert, fourierpc.integrations.real.datamodule`` (this path works until fourierpc 0.3)."""

from fourierpc._deprecated import reexport

reexport(
    globals(),
    "fourierpc.data.real",
    [
        "fourierpc.integrations.real.format",
        "fourierpc.integrations.real.preprocess",
        "fourierpc.integrations.real.check",
        "fourierpc.integrations.real.recording",
        "fourierpc.integrations.real.writer",
        "fourierpc.integrations.real.convert",
        "fourierpc.integrations.real.datamodule",
    ],
)
