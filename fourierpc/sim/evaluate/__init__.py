"""Batched, seeded policy evaluation: [`evaluate`][fourierpc.sim.evaluate.loop.evaluate] and its env pools.

* `envs.py`: env specs, building envs, checking what they return.
* `pools.py`: three ways to step many envs (in-process, one batched env, worker processes).
* `loop.py`: [`evaluate`][fourierpc.sim.evaluate.loop.evaluate], the rollout loop over episodes and waves.
"""

from fourierpc.sim.evaluate.envs import EnvBuildError, EnvSpec, resolve_env_spec
from fourierpc.sim.evaluate.loop import evaluate

__all__ = ["EnvBuildError", "EnvSpec", "evaluate", "resolve_env_spec"]
