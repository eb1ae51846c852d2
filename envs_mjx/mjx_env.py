"""MJX backend: pure `reset(key) -> State`, `step(state, action) -> State`, `rollout`.

Batch with `jax.vmap(env.reset)(keys)` / `jax.vmap(env.step)(states, actions)`.  The mjx.Model is
closed over (unbatched); each State carries its episode's model overrides (full arrays of a few
fields, see tasks/base.py) that `step` applies with `model.replace(**overrides)`, so under vmap
only those fields are batched.  No auto-reset: after `episode_steps` steps `done` is True and the
physics simply continues if stepped further.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct
from mujoco import mjx

from envs_mjx.robot import SENSOR_FT
from envs_mjx.world import World, clean_obs, draw_episode, initial_ctrl, noise_std, servo_ctrl, split_reset_key


def _mjx_internals():
    """MJX's own code relies on implicit rank promotion; allow it inside MJX calls only (so callers
    may run with jax_numpy_rank_promotion='raise', as the tests do)."""
    return jax.numpy_rank_promotion("allow")


@struct.dataclass
class State:
    """One environment (batch it with vmap).

    obs: f32[13] noisy observation (7 joint angles rad, 3 force N, 3 torque N m; the F/T is the
        mean over the env step's physics steps unless RobotConfig.ft_reading = "last")
    prop: f32[] ground-truth property (physical units; NOT in obs)
    tip_pos: f32[3] measured fingertip position (m, world; the controller's reference)
    t: i32[] env steps taken this episode;  done: bool[] t >= episode_steps
    data: mjx.Data;  overrides: {model field: f32[...]} this episode's model fields;  key: PRNG key
    episode_params: {name: f32[...]} the parameters the task drew for this episode besides the
        property (tasks/base.py item 3; e.g. toppling's foot length and masses; {} for most tasks).
        Ground truth like `prop`, NOT in obs.  Last field, with a default, so positional
        construction of the earlier fields still works.
    """

    obs: jax.Array
    prop: jax.Array
    tip_pos: jax.Array
    t: jax.Array
    done: jax.Array
    data: mjx.Data
    overrides: dict
    key: jax.Array
    episode_params: dict = dataclasses.field(default_factory=dict)


class MjxEnv:
    """A task on MJX.  Build with envs_mjx.make(name, backend="mjx")."""

    backend = "mjx"

    def __init__(self, world: World):
        self.world = world
        self.task = world.task
        self.mjx_model = mjx.put_model(world.model)
        self._noise_std = noise_std(world)

    @property
    def episode_steps(self) -> int:
        return self.world.episode_steps

    def _model(self, overrides: dict) -> mjx.Model:
        return self.mjx_model.replace(**overrides) if overrides else self.mjx_model

    def _observe(self, sensordata: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        obs, tip = clean_obs(sensordata)
        return obs + self._noise_std * jax.random.normal(key, obs.shape, obs.dtype), tip

    def reset(self, key: jax.Array, place_key: jax.Array | None = None) -> State:
        """New episode: property, model overrides and object placement drawn from `key`; with
        `place_key` (another reset's key) the placement comes from that episode (its twin)."""
        key, k_ep, k_obs = split_reset_key(key)
        ep = draw_episode(self.world, k_ep, None if place_key is None else split_reset_key(place_key)[1])
        overrides = ep.overrides
        model = self._model(overrides)
        data = mjx.make_data(model)
        data = data.replace(qpos=ep.qpos, mocap_pos=ep.mocap_pos, mocap_quat=ep.mocap_quat,
                            ctrl=initial_ctrl(self.world))
        with _mjx_internals():
            data = mjx.forward(model, data)
        obs, tip = self._observe(data.sensordata, k_obs)
        return State(obs=obs, prop=ep.prop, tip_pos=tip, t=jnp.zeros((), jnp.int32),
                     done=jnp.zeros((), bool), data=data, overrides=overrides, key=key,
                     episode_params=ep.episode_params)

    def step(self, state: State, action: jax.Array) -> State:
        """One env step (1/control_hz s = `substeps` physics steps); action f32[3] target delta, m."""
        model = self._model(state.overrides)
        data = state.data.replace(ctrl=servo_ctrl(self.world, state.tip_pos, action))

        def physics(carry, _):
            d, ft_sum = carry
            d = mjx.step(model, d)
            return (d, ft_sum + d.sensordata[SENSOR_FT]), None

        ft0 = jnp.zeros(SENSOR_FT.stop - SENSOR_FT.start, data.sensordata.dtype)
        with _mjx_internals():
            (data, ft_sum), _ = jax.lax.scan(physics, (data, ft0), None, length=self.world.substeps)
        sensordata = data.sensordata
        if self.world.robot.ft_reading == "mean":  # RobotConfig.ft_reading
            sensordata = sensordata.at[SENSOR_FT].set(ft_sum / self.world.substeps)
        key, k_obs = jax.random.split(state.key)
        obs, tip = self._observe(sensordata, k_obs)
        t = state.t + 1
        return state.replace(obs=obs, tip_pos=tip, t=t, done=t >= self.episode_steps, data=data, key=key)

    def rollout(self, state: State, actions: jax.Array) -> tuple[State, jax.Array]:
        """Scan `step` over actions f32[T, 3]; returns (final State, obs f32[T, 13])."""

        def body(s, a):
            s = self.step(s, a)
            return s, s.obs

        return jax.lax.scan(body, state, actions)

    def policy(self, state: State) -> jax.Array:
        """The task's hand-engineered action f32[3] for this state."""
        return self.task.policy(state.t, state.tip_pos, state.obs)

    def policy_rollout(self, state: State, steps: int) -> tuple[State, jax.Array]:
        """Run the hand-engineered policy for `steps` env steps; returns (State, obs f32[steps, 13])."""

        def body(s, _):
            s = self.step(s, self.policy(s))
            return s, s.obs

        return jax.lax.scan(body, state, None, length=steps)
