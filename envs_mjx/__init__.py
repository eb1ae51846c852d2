"""envs_mjx: Franka Panda touch tasks in MJX (GPU, fused) and C MuJoCo (CPU), from one MJCF.

    import envs_mjx
    env = envs_mjx.make("height", backend="mjx")        # pure reset(key) / step(state, action)
    cenv = envs_mjx.make("mass", backend="c", batch=64)  # numpy batch on CPU threads
    envs_mjx.register_gym(); gymnasium.make("activetouch/Height-v0")

The MJX-backed names load lazily (importing mujoco.mjx costs seconds and prints warnings).
"""

from envs_mjx.demo import demo_rollout
from envs_mjx.gym import register as register_gym
from envs_mjx.registry import BACKENDS, make, make_task
from envs_mjx.robot import RobotConfig
from envs_mjx.tasks.base import TASKS, Task, TaskConfig, register_task, task_names

_LAZY = {"MjxEnv": "envs_mjx.mjx_env", "State": "envs_mjx.mjx_env", "CBatchEnv": "envs_mjx.c_env"}

__all__ = ["BACKENDS", "CBatchEnv", "MjxEnv", "RobotConfig", "State", "TASKS", "Task",
           "TaskConfig", "demo_rollout", "make", "make_task", "register_gym", "register_task", "task_names"]


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'envs_mjx' has no attribute {name!r}")
