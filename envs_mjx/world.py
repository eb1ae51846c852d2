"""What both backends share: the compiled model of a task, per-episode sampling, the action ->
servo-target map and the observation read-out.  Pure JAX functions (the C backend calls them too,
so both backends draw the same properties and compute the same controls and observations)."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.robot import (OBS_DIM, SENSOR_FORCE, SENSOR_JOINTS, SENSOR_TIP, SENSOR_TORQUE,
                            RobotConfig, build_model)
from envs_mjx.tasks.base import Task


@dataclasses.dataclass(frozen=True, eq=False)
class World:
    """A task compiled with a robot config.  `model` is the C MjModel (host, shared, never mutated)."""

    task: Task
    robot: RobotConfig
    model: mujoco.MjModel
    start_qpos_arm: np.ndarray  # f64[7], rad

    @staticmethod
    def build(task: Task, robot: RobotConfig) -> "World":
        model, start_q = build_model(task, robot)
        if model.nsensordata != SENSOR_TIP.stop:
            raise ValueError(f"task {task.name!r} must not add sensors (got nsensordata={model.nsensordata})")
        return World(task, robot, model, start_q)

    @property
    def substeps(self) -> int:
        return self.robot.substeps

    @property
    def episode_steps(self) -> int:
        return int(self.task.config.episode_steps)

    @property
    def obs_dim(self) -> int:
        return OBS_DIM


def split_reset_key(key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(carried key, episode key, first-observation noise key) of a reset; both backends use it."""
    key, k_ep, k_obs = jax.random.split(key, 3)
    return key, k_ep, k_obs


def twin_keys(keys: jax.Array, twins: bool) -> jax.Array:
    """The placement keys of a batch's resets: `keys` itself, or with `twins` its first half twice
    (env i + B/2 is placed as env i is). keys: key[B], B even where twins."""
    if not twins:
        return keys
    if keys.shape[0] % 2:
        raise ValueError(f"twin episodes need an even batch, got {keys.shape[0]}")
    half = keys[: keys.shape[0] // 2]
    return jnp.concatenate([half, half])


class Episode(NamedTuple):
    """One episode's randomisation: prop f32[], episode_params {name: f32[...]}, model overrides
    {field: f32[...]}, reset qpos f32[nq], mocap_pos f32[nmocap,3], mocap_quat f32[nmocap,4]."""

    prop: jax.Array
    episode_params: dict
    overrides: dict
    qpos: jax.Array
    mocap_pos: jax.Array
    mocap_quat: jax.Array


def draw_episode(world: World, key: jax.Array, place_key: jax.Array | None = None) -> Episode:
    """One episode's randomisation (pure JAX; both backends vmap it over the batch's keys).
    place_key: another episode's key, whose object placement this one takes while its property
    (and the parameters drawn with it) come from `key`: that episode's twin (None = key)."""
    m = world.model
    k_prop, k_place = jax.random.split(key)
    if place_key is not None:
        k_place = jax.random.split(place_key)[1]
    prop, params = world.task.sample_episode(k_prop)
    prop = jnp.asarray(prop, jnp.float32)
    params = {k: jnp.asarray(v, jnp.float32) for k, v in params.items()}
    overrides = {k: jnp.asarray(v, jnp.float32) for k, v in world.task.model_overrides(m, prop, params).items()}
    qpos = jnp.asarray(m.qpos0, jnp.float32).at[:7].set(jnp.asarray(world.start_qpos_arm, jnp.float32))
    mocap_pos = jnp.asarray(m.body_pos[m.body_mocapid >= 0][np.argsort(m.body_mocapid[m.body_mocapid >= 0])],
                            jnp.float32).reshape(m.nmocap, 3)
    mocap_quat = jnp.asarray(m.body_quat[m.body_mocapid >= 0][np.argsort(m.body_mocapid[m.body_mocapid >= 0])],
                             jnp.float32).reshape(m.nmocap, 4)
    qpos, mocap_pos, mocap_quat = world.task.place_objects(m, k_place, prop, qpos, mocap_pos, mocap_quat, params)
    return Episode(prop, params, overrides, qpos, mocap_pos, mocap_quat)


def workspace_box(task_config, robot: RobotConfig) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(low, high) m, world frame: the box the fingertip target is clipped into, the task's safety
    box (TaskConfig.workspace_low_m/high_m) where it sets one, else the robot's workspace."""
    if task_config.workspace_low_m is not None:
        return tuple(map(float, task_config.workspace_low_m)), tuple(map(float, task_config.workspace_high_m))
    return tuple(robot.workspace_low_m), tuple(robot.workspace_high_m)


def executed_action(world: World, tip_pos, action, xp=jnp):
    """f32[..., 3]: the target delta the robot executes for `action` (m) at tip `tip_pos` (m, world):
    clip(tip + clip(action, +-max_delta), workspace_box) - tip. `xp`: jnp, or np (the C backend)."""
    r = world.robot
    low, high = workspace_box(world.task.config, r)
    delta = xp.clip(action, -r.max_delta_m, r.max_delta_m)
    target = tip_pos + delta
    low, high = (xp.broadcast_to(xp.asarray(b, target.dtype), target.shape) for b in (low, high))
    return xp.clip(target, low, high) - tip_pos


def servo_ctrl(world: World, tip_pos, action, xp=jnp):
    """f32[..., 6] servo targets: tip + executed_action (see there), rotation 0.

    tip_pos: f32[..., 3] measured fingertip position (m, world); action: f32[..., 3] target delta (m)."""
    target = tip_pos + executed_action(world, tip_pos, action, xp)
    return xp.concatenate([target, xp.zeros(target.shape[:-1] + (3,), target.dtype)], axis=-1)


def initial_ctrl(world: World) -> jax.Array:
    """f32[6] servo targets at reset: hold the start tip position (the IK posture puts it there)."""
    return jnp.concatenate([jnp.asarray(world.task.config.start_tip_pos_m, jnp.float32), jnp.zeros(3, jnp.float32)])


def noise_std(world: World) -> jax.Array:
    """f32[13] observation noise standard deviations (rad, N, N m)."""
    c = world.task.config
    return jnp.concatenate([jnp.full(7, c.joint_noise_std_rad), jnp.full(3, c.force_noise_std_n),
                            jnp.full(3, c.torque_noise_std_nm)]).astype(jnp.float32)


def clean_obs(sensordata: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(obs f32[13] = joint angles rad, F/T force N, torque N m; tip_pos f32[3] m) from sensordata.

    F/T is the wrench the flange exerts on everything beyond the wrist, in a frame aligned with the
    world when the finger points down: at rest it reads +(m_ft + m_finger) g along z."""
    obs = jnp.concatenate([sensordata[..., SENSOR_JOINTS], sensordata[..., SENSOR_FORCE],
                           sensordata[..., SENSOR_TORQUE]], axis=-1)
    return obs, sensordata[..., SENSOR_TIP]
