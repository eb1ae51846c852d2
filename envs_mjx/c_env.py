"""C-MuJoCo backend: a batch of envs on the CPU, numpy in/out, same observations as MJX.

Each env has its own MjModel copy carrying its episode's overrides (the same arrays the MJX
backend applies with model.replace).  One env step = one call of a persistent
`mujoco.rollout.Rollout` over the whole batch for `substeps` physics steps with the servo targets
held (the controller lives in the MJCF, so no Python runs per physics step); threads = `nthread`.
The rollout returns every physics step's sensordata, so the observed F/T is their mean over the
env step (RobotConfig.ft_reading = "mean", the default; "last" keeps the last sample).
Properties, placements, servo targets and observations come from the same JAX functions as the
MJX backend (envs_mjx/world.py), jitted once per env.
Difference from MJX: mujoco.rollout starts each call from the mjSTATE_FULLPHYSICS state, so the
solver's warm start is not carried across env steps (MJX's Data carries qacc_warmstart); with
10 Newton iterations this is invisible in the agreement test (tests/test_envs_mjx.py).
"""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from envs_mjx.robot import SENSOR_FT, SENSOR_JOINTS, SENSOR_TIP
from envs_mjx.world import (World, draw_episode, executed_action, initial_ctrl, noise_std, servo_ctrl, split_reset_key,
                            twin_keys)

_STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


class CBatchEnv:
    """`batch` envs of one task on C MuJoCo.

    reset(key) -> obs f64[B, 13];  step(actions f[B, 3]) -> obs f64[B, 13].
    After each call: .prop f64[B], .tip_pos f64[B, 3], .t int, .done bool, .sensordata f64[B, 16]
    (raw, at the last physics step; .obs's F/T is the env-step mean unless RobotConfig.ft_reading
    = "last").
    After reset: .episode_params {name: f64[B, ...]} (the task's drawn parameters besides the
    property, tasks/base.py item 3; {} for most tasks), .overrides {model field: f32[B, ...]}.
    Keys: reset(key) draws env i's episode from jax.random.split(key, batch)[i], exactly like
    jax.vmap(MjxEnv.reset)(jax.random.split(key, batch)), so both backends see the same properties.
    Observation noise uses a numpy generator seeded from the key (not bit-identical to MJX's).
    """

    backend = "c"

    def __init__(self, world: World, batch: int = 1, nthread: int | None = None):
        if int(batch) != batch or batch < 1:
            raise ValueError(f"batch must be a positive integer, got {batch}")
        nthread = min(2, batch) if nthread is None else nthread
        if int(nthread) != nthread or nthread < 1:
            raise ValueError(f"nthread must be a positive integer, got {nthread}")
        self.world, self.task, self.batch, self.nthread = world, world.task, int(batch), int(nthread)
        m = world.model
        self.models = [copy.deepcopy(m) for _ in range(self.batch)]
        self.datas = [mujoco.MjData(m) for _ in range(self.nthread)]
        self._scratch = mujoco.MjData(m)
        mujoco.mj_resetData(m, self._scratch)
        self.nstate = mujoco.mj_stateSize(m, _STATE_SPEC)
        self.substeps = world.substeps
        self._state_out = np.zeros((self.batch, self.substeps, self.nstate))
        self._sens_out = np.zeros((self.batch, self.substeps, m.nsensordata))
        self._ctrl = np.zeros((self.batch, self.substeps, m.nu))
        self._sample = jax.jit(jax.vmap(lambda k, kp: draw_episode(world, split_reset_key(k)[1], split_reset_key(kp)[1])))
        self._noise_std = np.asarray(noise_std(world), np.float64)
        self._runner = mj_rollout.Rollout(nthread=self.nthread)
        self.state = np.zeros((self.batch, self.nstate))
        self.t, self.done = 0, False

    # -- lifecycle -------------------------------------------------------------------------------
    def close(self) -> None:
        if self._runner is not None:
            self._runner.close()
            self._runner = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    # -- API -------------------------------------------------------------------------------------
    def reset(self, key: jax.Array, twins: bool = False) -> np.ndarray:
        """New episodes for the whole batch; returns obs f64[B, 13]. twins: env i + B/2 takes env
        i's object placement, with its own property (B even; MjxEnv.reset's place_key)."""
        keys = jax.random.split(key, self.batch)
        prop, params, overrides, qpos, mocap_pos, mocap_quat = jax.device_get(self._sample(keys, twin_keys(keys, twins)))
        base = self.world.model
        if base.nmocap and not (np.allclose(mocap_pos, self._scratch.mocap_pos, atol=1e-6)
                                and np.allclose(mocap_quat, self._scratch.mocap_quat, atol=1e-6)):
            raise ValueError(f"task {self.task.name!r} moves mocap bodies at reset; the C backend's batched rollout "
                             "carries no per-env mocap state: use a static body with a body_pos override instead")
        ctrl0 = np.asarray(initial_ctrl(self.world), np.float64)
        sens = np.zeros((self.batch, base.nsensordata))
        d = self._scratch
        for i, mi in enumerate(self.models):
            for field, value in overrides.items():
                getattr(mi, field)[...] = value[i]
            mujoco.mj_resetData(mi, d)
            d.qpos[:] = qpos[i]
            d.mocap_pos[:] = mocap_pos[i]
            d.mocap_quat[:] = mocap_quat[i]
            d.ctrl[:] = ctrl0
            mujoco.mj_forward(mi, d)
            mujoco.mj_getState(mi, d, self.state[i], _STATE_SPEC)
            sens[i] = d.sensordata
        self.prop = np.asarray(prop, np.float64)
        self.overrides = {k: np.asarray(v) for k, v in overrides.items()}
        self.episode_params = {k: np.asarray(v, np.float64) for k, v in params.items()}
        self._rng = np.random.default_rng(int(jax.random.randint(key, (), 0, 2**31 - 1)))
        self.t, self.done = 0, False
        return self._observe(sens)

    def _observe(self, sens: np.ndarray, ft: np.ndarray | None = None) -> np.ndarray:
        """obs from sensordata f64[B, 16] (last physics step); ft f64[B, 6]: the F/T to observe
        instead of sens's (the env-step mean, RobotConfig.ft_reading)."""
        self.sensordata = sens
        ft = sens[:, SENSOR_FT] if ft is None else ft
        obs = np.concatenate([sens[:, SENSOR_JOINTS], ft], axis=1)
        self.tip_pos = sens[:, SENSOR_TIP].copy()
        if self._noise_std.any():
            obs += self._rng.standard_normal(obs.shape) * self._noise_std
        self.obs = obs
        return self.obs

    def servo_ctrl(self, actions: np.ndarray) -> np.ndarray:
        """f64[B, 6]: servo targets for the current tip positions (world.servo_ctrl in numpy)."""
        return servo_ctrl(self.world, self.tip_pos, np.asarray(actions, np.float64), xp=np)

    def executed_action(self, actions: np.ndarray) -> np.ndarray:
        """f64[B, 3]: the deltas the robot executes for `actions` at the current tips (world.executed_action)."""
        return executed_action(self.world, self.tip_pos, np.asarray(actions, np.float64), xp=np)

    def step(self, actions: np.ndarray) -> np.ndarray:
        """One env step for the batch; actions f[B, 3] (target deltas, m). Returns obs f64[B, 13]."""
        actions = np.asarray(actions, np.float64)
        if actions.shape != (self.batch, 3):
            raise ValueError(f"actions must have shape ({self.batch}, 3), got {actions.shape}")
        self._ctrl[:] = self.servo_ctrl(actions)[:, None, :]
        self._runner.rollout(self.models, self.datas, self.state, self._ctrl, nstep=self.substeps,
                             state=self._state_out, sensordata=self._sens_out, skip_checks=True)
        self.state[:] = self._state_out[:, -1]
        self.t += 1
        self.done = self.t >= self.world.episode_steps
        ft = self._sens_out[:, :, SENSOR_FT].mean(axis=1) if self.world.robot.ft_reading == "mean" else None
        return self._observe(self._sens_out[:, -1].copy(), ft)

    def rollout(self, actions: np.ndarray) -> np.ndarray:
        """Step through actions f[B, T, 3]; returns obs f64[B, T, 13]."""
        actions = np.asarray(actions)
        return np.stack([self.step(actions[:, k]) for k in range(actions.shape[1])], axis=1)

    def policy(self) -> np.ndarray:
        """f64[B, 3]: the task's hand-engineered actions for the current states."""
        return np.asarray(self._policy(jnp.int32(self.t), jnp.asarray(self.tip_pos, jnp.float32),
                                       jnp.asarray(self.obs, jnp.float32)), np.float64)

    @property
    def _policy(self):
        if not hasattr(self, "_policy_fn"):
            self._policy_fn = jax.jit(jax.vmap(self.task.policy, in_axes=(None, 0, 0)))
        return self._policy_fn

    # -- diagnostics -----------------------------------------------------------------------------
    def time_s(self) -> np.ndarray:
        """f64[B] simulated time of each env (MuJoCo resets an env's time to 0 if it diverges)."""
        return self.state[:, 0].copy()

    def max_penetration_m(self) -> np.ndarray:
        """f64[B]: deepest contact penetration (m, >= 0) in each env's current state."""
        out = np.zeros(self.batch)
        d = self._scratch
        for i, mi in enumerate(self.models):
            mujoco.mj_setState(mi, d, self.state[i], _STATE_SPEC)
            mujoco.mj_forward(mi, d)
            if d.ncon:
                out[i] = max(0.0, -float(d.contact.dist[: d.ncon].min()))
        return out

