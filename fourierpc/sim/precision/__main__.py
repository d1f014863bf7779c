"""Deprecated: ``python -m fourierpc.sim.precision`` is ``python -m fourierpc.integrations.precision`` now."""

import runpy
import warnings

warnings.warn(
    "python -m fourierpc.sim.precision moved to python -m fourierpc.integrations.precision; "
    "the old path keeps working in 0.2 and is removed in fourierpc 0.3",
    DeprecationWarning,
    stacklevel=1,
)
runpy.run_module("fourierpc.integrations.precision", run_name="__main__", alter_sys=True)
