"""Gymnasium wrappers over the C backend: `gymnasium.make("activetouch/Mass-v0")` and a VectorEnv.

Call `register()` once (envs_mjx/__init__.py does).  Observation f32[13] (7 joint angles rad,
3 force N, 3 torque N m); action f32[3] fingertip target delta in metres, in [-max_delta, max_delta].
Reward is 0: these are perception tasks (the paper scores the property estimate; the TD3 baseline
builds its own reward from an augmented action).  `info["property"]` holds the ground truth
(not in the observation), `info["episode_params"]` the task's other drawn parameters ({} for most).  Episodes truncate after the task's `episode_steps`.
"""

from __future__ import annotations

import gymnasium
import jax
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from envs_mjx.registry import make

GYM_IDS = {"activetouch/Mass-v0": "mass", "activetouch/Height-v0": "height",
           "activetouch/HeightReal-v0": "height_real", "activetouch/Toppling-v0": "toppling",
           "activetouch/Friction-v0": "friction", "activetouch/Com-v0": "com"}


def _spaces(env):
    max_delta = env.world.robot.max_delta_m
    obs = spaces.Box(-np.inf, np.inf, shape=(env.world.obs_dim,), dtype=np.float32)
    act = spaces.Box(-max_delta, max_delta, shape=(3,), dtype=np.float32)
    return obs, act


class ActiveTouchEnv(gymnasium.Env):
    """One env of task `task` on C MuJoCo; `overrides` as for envs_mjx.make."""

    metadata = {"render_modes": []}

    def __init__(self, task: str = "mass", **overrides):
        self._env = make(task, backend="c", batch=1, nthread=1, **overrides)
        self.observation_space, self.action_space = _spaces(self._env)
        self.task_name = task

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs = self._env.reset(jax.random.key(int(self.np_random.integers(2**31 - 1))))
        return obs[0].astype(np.float32), self._info()

    def step(self, action):
        obs = self._env.step(np.asarray(action, np.float64).reshape(1, 3))
        return obs[0].astype(np.float32), 0.0, False, bool(self._env.done), self._info()

    def _info(self) -> dict:
        return {"property": float(self._env.prop[0]), "tip_pos": self._env.tip_pos[0].copy(), "t": self._env.t,
                "episode_params": {k: float(v[0]) for k, v in self._env.episode_params.items()}}

    def close(self):
        self._env.close()


class ActiveTouchVectorEnv(VectorEnv):
    """`num_envs` envs of one task stepped together by the C backend (mujoco.rollout threads).

    All envs share the episode clock, so they truncate together; autoreset NEXT_STEP (the step
    after a truncation resets every env and ignores its actions)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, task: str = "mass", num_envs: int = 8, nthread: int | None = None, **overrides):
        self._env = make(task, backend="c", batch=num_envs, nthread=nthread, **overrides)
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces(self._env)
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, num_envs)
        self._needs_reset = True
        self._seed_rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._seed_rng = np.random.default_rng(seed)
        obs = self._env.reset(jax.random.key(int(self._seed_rng.integers(2**31 - 1))))
        self._needs_reset = False
        return obs.astype(np.float32), self._info()

    def step(self, actions):
        zeros = np.zeros(self.num_envs, bool)
        if self._needs_reset:
            obs, info = self.reset()
            return obs, np.zeros(self.num_envs), zeros, zeros, info
        obs = self._env.step(np.asarray(actions, np.float64).reshape(self.num_envs, 3))
        self._needs_reset = bool(self._env.done)
        return (obs.astype(np.float32), np.zeros(self.num_envs), zeros,
                np.full(self.num_envs, self._env.done), self._info())

    def _info(self) -> dict:
        return {"property": self._env.prop.copy(), "tip_pos": self._env.tip_pos.copy(),
                "episode_params": {k: v.copy() for k, v in self._env.episode_params.items()}}

    def close_extras(self, **kwargs):
        self._env.close()


def register() -> None:
    """Register the activetouch/* ids with gymnasium (idempotent)."""
    for gym_id, task in GYM_IDS.items():
        if gym_id not in gymnasium.registry:
            gymnasium.register(id=gym_id, entry_point="envs_mjx.gym:ActiveTouchEnv", kwargs={"task": task},
                               vector_entry_point="envs_mjx.gym:ActiveTouchVectorEnv")
