"""A synthetic, CPU-cheap stand-in for the height task, to test that TD3 learns in seconds.

A fingertip (a point, no arm) starts at `start_tip_pos_m`; a block whose top is at the unknown
height `prop` (m, uniform in `property_range`) covers the footprint `block_xy_m +- block_half_xy_m`
(by default the whole workspace, making the problem one-dimensional: go down and feel).  The
tip follows its target exactly except that it cannot enter the block or the table; pushing into a
surface reads a vertical force `stiffness_n_per_m * penetration of the target` (N).

Observation f32[13] laid out like the real envs: [tip position (3, stands in for the joint
angles), 0 (4), force (3), 0 (3)] plus Gaussian noise.  Same pure interface as envs_mjx.MjxEnv:
`reset(key) -> ToyState`, `step(state, action f32[3] m) -> ToyState`, no auto-reset.
The property is only observable through contact, so a policy that does not move learns nothing.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from activetouch.baselines.augmented_env import EnvSpec


@dataclasses.dataclass(frozen=True)
class ToyConfig:
    property_range: tuple[float, float] = (0.01, 0.15)  # block top height above the table, m
    episode_steps: int = 10
    start_tip_pos_m: tuple[float, float, float] = (0.45, 0.0, 0.17)
    block_xy_m: tuple[float, float] = (0.45, 0.0)
    block_half_xy_m: tuple[float, float] = (1.0, 1.0)  # 1 m: covers the workspace
    max_delta_m: float = 0.05
    workspace_low_m: tuple[float, float, float] = (0.20, -0.40, 0.0)
    workspace_high_m: tuple[float, float, float] = (0.80, 0.40, 0.20)
    stiffness_n_per_m: float = 200.0
    position_noise_std_m: float = 1e-3
    force_noise_std_n: float = 0.1

    def validate(self) -> None:
        lo, hi = self.property_range
        if not 0 < lo < hi < self.start_tip_pos_m[2]:
            raise ValueError(f"property_range must satisfy 0 < low < high < start z, got {self.property_range}")
        if int(self.episode_steps) != self.episode_steps or self.episode_steps < 1:
            raise ValueError(f"episode_steps must be a positive integer, got {self.episode_steps}")
        if not self.max_delta_m > 0:
            raise ValueError(f"max_delta_m must be > 0, got {self.max_delta_m}")


@struct.dataclass
class ToyState:
    """obs f32[13]; prop f32[] block top (m); tip_pos f32[3] (m); t i32[]; done bool[]; key."""

    obs: jax.Array
    prop: jax.Array
    tip_pos: jax.Array
    t: jax.Array
    done: jax.Array
    key: jax.Array


class ToyEnv:
    backend = "toy"

    def __init__(self, config: ToyConfig = ToyConfig()):
        config.validate()
        self.config = config
        self.spec = EnvSpec(property_low=float(config.property_range[0]),
                            property_high=float(config.property_range[1]),
                            max_delta_m=float(config.max_delta_m), episode_steps=int(config.episode_steps),
                            obs_dim=13)

    @property
    def episode_steps(self) -> int:
        return self.config.episode_steps

    def _floor_z(self, tip_xy: jax.Array, prop: jax.Array) -> jax.Array:
        c = self.config
        inside = jnp.all(jnp.abs(tip_xy - jnp.asarray(c.block_xy_m)) <= jnp.asarray(c.block_half_xy_m))
        return jnp.where(inside, prop, 0.0)

    def _observe(self, tip: jax.Array, force_z: jax.Array, key: jax.Array) -> jax.Array:
        c = self.config
        clean = jnp.concatenate([tip, jnp.zeros(4), jnp.stack([0.0, 0.0, force_z]), jnp.zeros(3)])
        std = jnp.concatenate([jnp.full(3, c.position_noise_std_m), jnp.zeros(4),
                               jnp.full(3, c.force_noise_std_n), jnp.zeros(3)])
        return (clean + std * jax.random.normal(key, (13,))).astype(jnp.float32)

    def reset(self, key: jax.Array) -> ToyState:
        c = self.config
        key, k_prop, k_obs = jax.random.split(key, 3)
        prop = jax.random.uniform(k_prop, (), jnp.float32, *c.property_range)
        tip = jnp.asarray(c.start_tip_pos_m, jnp.float32)
        return ToyState(obs=self._observe(tip, jnp.zeros(()), k_obs), prop=prop, tip_pos=tip,
                        t=jnp.zeros((), jnp.int32), done=jnp.zeros((), bool), key=key)

    def step(self, state: ToyState, action: jax.Array) -> ToyState:
        c = self.config
        delta = jnp.clip(action, -c.max_delta_m, c.max_delta_m)
        target = jnp.clip(state.tip_pos + delta, jnp.asarray(c.workspace_low_m), jnp.asarray(c.workspace_high_m))
        floor = self._floor_z(target[:2], state.prop)
        tip = target.at[2].set(jnp.maximum(target[2], floor))
        force_z = c.stiffness_n_per_m * jnp.maximum(floor - target[2], 0.0)
        key, k_obs = jax.random.split(state.key)
        t = state.t + 1
        return ToyState(obs=self._observe(tip, force_z, k_obs), prop=state.prop, tip_pos=tip.astype(jnp.float32),
                        t=t, done=t >= c.episode_steps, key=key)
