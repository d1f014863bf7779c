"""Deprecated: moved to ``fourierpc.integrations.real.imports`` (this path works until fourierpc 0.3)."""

from fourierpc._deprecated import reexport

reexport(
    globals(),
    "fourierpc.data.imports",
    ["fourierpc.integrations.real.imports"],
    {
        "fourierpc.data.imports._common": "fourierpc.integrations.real.imports._common",
        "fourierpc.data.imports.dp3": "fourierpc.integrations.real.imports.dp3",
        "fourierpc.data.imports.lerobot": "fourierpc.integrations.real.imports.lerobot",
        "fourierpc.data.imports.rosbag": "fourierpc.integrations.real.imports.rosbag",
    },
)
