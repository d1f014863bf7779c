"""Environments: the [`Env`][fourierpc.sim.Env] protocol, the env registry and the built-in precision task.

Every environment (the built-in [`precision`][fourierpc.integrations.precision] task, simulator adapters, a real
robot) implements [`Env`][fourierpc.sim.Env] and is built by name with
[`make_env`][fourierpc.sim.make_env]; [`list_envs`][fourierpc.sim.list_envs] lists the names.
"""

from fourierpc.sim.base import Env, EnvFactory, list_envs, make_env, register_env, resolve_factory

# Lazy registrations: a simulator is imported only when its env is built.
register_env("precision", "fourierpc.integrations.precision:PrecisionEnv")
register_env("maniskill", "fourierpc.integrations.maniskill:ManiSkillEnv")
register_env("robosuite", "fourierpc.integrations.robosuite:RobosuiteEnv")
register_env("robocasa", "fourierpc.integrations.robosuite:RoboCasaEnv")

__all__ = ["Env", "EnvFactory", "list_envs", "make_env", "register_env", "resolve_factory"]
