"""Environments: ``make_env(EnvConfig)`` and the run seed rule (``derive_seed``)."""

from __future__ import annotations

from rtrl.envs import driving
from rtrl.envs.make import EnvConfig, EnvError, check_env_id, env_action_space, make_env
from rtrl.envs.quiet import MujocoWarning
from rtrl.envs.seeding import derive_seed

driving.register()  # rtrl/Driving-v0 (its Box2D is imported only when it is made)

__all__ = [
    "EnvConfig",
    "EnvError",
    "MujocoWarning",
    "check_env_id",
    "derive_seed",
    "env_action_space",
    "make_env",
]
