"""The ``fourierpc`` command: LightningCLI's verbs and the project's own, one module per verb.

* [`fourierpc.cli.main`][fourierpc.cli.main]: the entry point `main`, the verb table `COMMANDS`, config
  lookup and `FourierCLI` (LightningCLI with the project's defaults).
* `rollout.py`, `demos.py`, `data.py`, `analysis.py` (``spectrum``, ``report``): the project's verbs, each
  a function of the remaining argv, imported only when its verb runs.
* [`fourierpc.cli.checkpoint`][fourierpc.cli.checkpoint]: what the verbs read from a checkpoint (the
  deployable policy, the env it was trained for).

The CLI sits on top of everything: it may import any package, and no package imports it.
"""

from fourierpc.cli.main import COMMANDS, FourierCLI, list_configs, main

__all__ = ["COMMANDS", "FourierCLI", "list_configs", "main"]
