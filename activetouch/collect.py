"""Collecting episodes: `batch` episodes of T steps with any controller (activetouch.controllers),
the belief estimated while acting, and the observation features the filter sees.

    collector = Collector(config, batch, rest_observation(config))
    episodes = collector(params, key)             # Episodes (numpy)

Backends: "mjx", the whole epoch as ONE compiled lax.scan of (controller, env step, filter);
"c", a host loop of jitted controller and filter between C-MuJoCo physics steps. Observations
enter the filter through the fixed feature map of `activetouch.features` (rest: the robot's
reset observation). With LoopConfig.twins the controller acts in the first half of the batch and
the second half repeats its commands in twin episodes (the same placement, a fresh property).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from activetouch import filter as F
from activetouch.controllers import ObsInput, make_controller
from activetouch.features import obs_features
from activetouch.loop_config import LoopConfig
from envs_mjx.world import executed_action, twin_keys


def _batch_prior(params, batch: int) -> F.Belief:
    b0 = F.initial_belief(params)
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), b0)


@dataclass
class Episodes:
    """B collected episodes (numpy): obs f32[B, T, D] (features), actions f32[B, T, 3] (m),
    beliefs mean f32[B, T+1, n+1] / cov f32[B, T+1, n+1, n+1] (the belief before each action, the
    last after the final observation), prop f32[B] (physical units), tip f32[B, T+1, 3] (m),
    qpos f32[B, T+1, nq] (for rendering), episode_params {name: f32[B, ...]} (the task's other
    drawn parameters, e.g. the toppling object's shape; {} for most tasks), informative bool[B] or
    None (the task's informative-contact event happened: `Task.informative_contact`; None where
    the task defines none), finite bool[B] (no NaN/inf anywhere in the episode)."""

    obs: np.ndarray
    actions: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    prop: np.ndarray
    tip: np.ndarray
    qpos: np.ndarray
    episode_params: dict = field(default_factory=dict)
    informative: np.ndarray | None = None
    finite: np.ndarray = field(init=False)

    def __post_init__(self):
        arrays = (self.obs, self.actions, self.mean, self.cov, self.tip)
        self.finite = np.all([np.isfinite(a).reshape(a.shape[0], -1).all(1) for a in arrays], axis=0)

    @staticmethod
    def concatenate(parts: list["Episodes"]) -> "Episodes":
        """The episodes of `parts`, in order, as one batch."""
        cat = lambda xs: np.concatenate(xs, axis=0)  # noqa: E731
        fields = ("obs", "actions", "mean", "cov", "prop", "tip", "qpos")
        informative = None if any(p.informative is None for p in parts) else cat([p.informative for p in parts])
        return Episodes(**{f: cat([getattr(p, f) for p in parts]) for f in fields},
                        episode_params={k: cat([p.episode_params[k] for p in parts]) for k in parts[0].episode_params},
                        informative=informative)


# ------------------------------------------------------------------------------------------------
# Collection


class CollectorKey(NamedTuple):
    """Every LoopConfig value that a collector's compiled code reads, and nothing else: the cache
    key of `_compiled`. `_compiled_cached` is given only this, so a field left out of it cannot
    change the compiled code (runs differing in steps, seed, evaluation period, ... share it)."""

    task: str
    backend: str
    env: tuple  # LoopConfig.env_overrides() as sorted (field, value) pairs
    method: str
    plan: object  # PlanConfig
    warm_start: bool
    horizon: int  # T, env steps per episode
    twins: bool  # LoopConfig.twins

    @staticmethod
    def of(config: LoopConfig) -> "CollectorKey":
        return CollectorKey(config.task, config.backend, tuple(sorted(config.env_overrides().items())),
                            config.method, config.plan, config.warm_start, config.horizon, config.twins)


def _compiled(config: LoopConfig, batch: int):
    """The jitted pieces of a collector for `config` (compiled once per CollectorKey and batch)."""
    return _compiled_cached(CollectorKey.of(config), batch)


class Compiled(NamedTuple):
    """A collector's jitted pieces: act (params, beliefs, ObsInput, carry, keys) -> (actions, carry),
    init (batch -> carry), filter (params, beliefs, actions, obs_raw, rest) -> (beliefs, features),
    collect_mjx (params, k_reset, k_act, rest) -> dict (None for the C backend), the MJX env or None."""

    act: Callable
    init: Callable
    filter: Callable
    collect_mjx: Callable | None
    env: object


@functools.lru_cache(maxsize=16)
def _compiled_cached(key: CollectorKey, batch: int):
    """The jitted pieces of a collector, shared by every Run with the same key (compile once). The
    controller reads key.method, key.plan and key.warm_start (activetouch.controllers)."""
    env, task = _env_and_task(key)
    return _compile(env, make_controller(key, task), batch, key.horizon, key.twins)


def _env_and_task(key: CollectorKey):
    """(MjxEnv or None for the C backend, the Task) of a collector key."""
    import envs_mjx

    if key.backend == "mjx":
        env = envs_mjx.make(key.task, backend="mjx", **dict(key.env))
        return env, env.task
    return None, envs_mjx.make_task(key.task, **dict(key.env))


def _compile(env, controller, batch: int, T: int, twins: bool = False) -> Compiled:
    """The jitted pieces of a collector of `batch` envs (env: an MjxEnv, or None for the C backend)
    acting with `controller` for T steps; with `twins` the controller acts for the first half and
    the second half repeats its commands (LoopConfig.twins)."""
    if twins and batch % 2:
        raise ValueError(f"twin episodes need an even batch, got {batch}")
    act = jax.vmap(controller.act, in_axes=(None, 0, ObsInput(0, None, 0), 0, 0))
    filt = jax.vmap(F.filter_step, in_axes=(None, 0, 0, 0))
    def filter_raw(p, b, a, o, rest):
        """(belief, obs features) after raw obs o: the features are what the filter saw."""
        feats = obs_features(o, rest)
        return filt(p, b, a, feats), feats

    mjx_fn = None
    if env is not None:
        mjx_fn = jax.jit(functools.partial(_collect_mjx, env, act, controller.init, filt, batch, T, twins))
    return Compiled(jax.jit(act), controller.init, jax.jit(filter_raw), mjx_fn, env)


def acting(belief: F.Belief, seen: ObsInput, twins: bool) -> tuple[F.Belief, ObsInput]:
    """The batch's beliefs and ObsInput ([B, ...] leaves, t shared) of the envs whose controller
    acts: all, or with twins the first half."""
    if not twins:
        return belief, seen
    half = lambda x: x[: x.shape[0] // 2]  # noqa: E731
    return jax.tree.map(half, belief), ObsInput(half(seen.tip), seen.t, half(seen.obs))


def repeated(actions, twins: bool):
    """f32[B, 3] commands of the batch from the acting envs' f32[B or B/2, 3] (twins repeat them)."""
    return jnp.concatenate([actions, actions]) if twins else actions


def _collect_mjx(env, act, init, filt, B: int, T: int, twins: bool, params, k_reset, k_act, rest):
    """The whole epoch as one lax.scan over T of vmapped (controller, env step, filter)."""
    keys = jax.random.split(k_reset, B)
    states = jax.vmap(env.reset)(keys, twin_keys(keys, True)) if twins else jax.vmap(env.reset)(keys)
    belief = _batch_prior(params, B)
    n_act = B // 2 if twins else B
    memory = init(n_act)

    def body(carry, k):
        states, belief, memory = carry
        seen = ObsInput(states.tip_pos, states.t[0], states.obs)
        actions, memory = act(params, *acting(belief, seen, twins), memory, jax.random.split(k, n_act))
        actions = repeated(actions, twins)
        actions = executed_action(env.world, states.tip_pos, actions)  # what the robot does (its safety box)
        states = jax.vmap(env.step)(states, actions)
        feats = obs_features(states.obs, rest)
        belief = filt(params, belief, actions, feats)
        return (states, belief, memory), (feats, actions, belief, states.tip_pos, states.data.qpos)

    _, (obs, actions, beliefs, tips, qpos) = jax.lax.scan(body, (states, belief, memory), jax.random.split(k_act, T))
    b0 = _batch_prior(params, B)
    swap = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731  [T, B, ...] -> [B, T, ...]
    return dict(
        obs=swap(obs), actions=swap(actions),
        mean=jnp.concatenate([b0.mean[:, None], swap(beliefs.mean)], 1),
        cov=jnp.concatenate([b0.cov[:, None], swap(beliefs.cov)], 1),
        prop=states.prop,
        tip=jnp.concatenate([states.tip_pos[:, None], swap(tips)], 1),
        qpos=jnp.concatenate([states.data.qpos[:, None], swap(qpos)], 1),
        episode_params=states.episode_params,
    )


class Collector:
    """Runs `batch` episodes with the config's controller, or with `controller` when one is given
    (any activetouch.controllers.Controller, e.g. a trained TD3 policy: baselines/td3_controller.py).
    C env: owns a CBatchEnv. The config's own controller's jitted pieces come from `_compiled` and
    are shared; a given controller's are compiled for this collector."""

    def __init__(self, config: LoopConfig, batch: int, rest_obs, controller=None):
        import envs_mjx

        self.config, self.batch, self.T = config, batch, config.horizon
        self.rest = jnp.asarray(rest_obs, jnp.float32)
        if controller is None:
            self._compiled = _compiled(config, batch)
        else:
            self._compiled = _compile(_env_and_task(CollectorKey.of(config))[0], controller, batch, config.horizon,
                                      config.twins)
        if config.backend == "c":
            self.env = envs_mjx.make(config.task, backend="c", batch=batch, nthread=min(config.nthread, batch),
                                     **config.env_overrides())
        else:
            self.env = self._compiled.env
        self.world = self.env.world

    def close(self):
        if self.config.backend == "c":
            self.env.close()

    def __call__(self, params, key) -> Episodes:
        k_reset, k_act = jax.random.split(key)
        if self.config.backend == "mjx":
            out = jax.device_get(self._compiled.collect_mjx(params, k_reset, k_act, self.rest))
        else:
            out = self._collect_c(params, k_reset, k_act)
        params_drawn = {k: np.asarray(v, np.float32) for k, v in out.pop("episode_params").items()}
        out = {k: np.asarray(v) for k, v in out.items()}
        informative = self.world.task.informative_contact(self.world.model, out["tip"], out["qpos"], out["prop"],
                                                          params_drawn)
        return Episodes(**out, episode_params=params_drawn, informative=informative)

    def _collect_c(self, params, k_reset, k_act):
        """Host loop over T: jitted controller, C-MuJoCo physics step, jitted filter."""
        env, B, T, twins = self.env, self.batch, self.T, self.config.twins
        n_act = B // 2 if twins else B
        obs_raw = env.reset(k_reset, twins=twins)
        nq = env.world.model.nq
        # The prior and the act's carry on the weights' device from the first step, as the filter's
        # and the act's outputs are from the second: one compiled act and filter, not two.
        on_weights = functools.partial(jax.device_put, device=jax.tree.leaves(params)[0].sharding)
        belief = on_weights(_batch_prior(params, B))
        obs, actions, means, covs = [], [], [belief.mean], [belief.cov]
        tips, qpos = [env.tip_pos.copy()], [env.state[:, 1:1 + nq].copy()]
        keys = jax.random.split(k_act, T)
        memory = on_weights(self._compiled.init(n_act))
        for t in range(T):
            seen = ObsInput(jnp.asarray(env.tip_pos, jnp.float32), jnp.int32(t), jnp.asarray(obs_raw, jnp.float32))
            a, memory = self._compiled.act(params, *acting(belief, seen, twins), memory,
                                           jax.random.split(keys[t], n_act))
            a = repeated(a, twins)
            # What the robot executes (its safety box); NaN actions would crash nothing in MuJoCo but
            # poison the episode: keep them recorded.
            a = env.executed_action(np.asarray(a)).astype(np.float32)
            obs_raw = env.step(np.nan_to_num(a))
            belief, feats = self._compiled.filter(params, belief, jnp.asarray(a), jnp.asarray(obs_raw, jnp.float32),
                                                  self.rest)
            obs.append(np.asarray(feats))
            actions.append(a)
            means.append(belief.mean)
            covs.append(belief.cov)
            tips.append(env.tip_pos.copy())
            qpos.append(env.state[:, 1:1 + nq].copy())
        stack = lambda xs: np.stack([np.asarray(x) for x in xs], axis=1)  # noqa: E731
        return dict(obs=stack(obs), actions=stack(actions), mean=stack(means), cov=stack(covs),
                    prop=np.asarray(env.prop, np.float32), tip=stack(tips).astype(np.float32),
                    qpos=stack(qpos).astype(np.float32), episode_params=env.episode_params)


def rest_observation(config: LoopConfig) -> np.ndarray:
    """f32[13]: the noiseless observation of the robot at reset (the feature map's origin)."""
    import envs_mjx
    from envs_mjx.robot import SENSOR_FORCE, SENSOR_JOINTS, SENSOR_TORQUE

    env = envs_mjx.make(config.task, backend="c", batch=1, nthread=1, **config.env_overrides())
    env.reset(jax.random.key(0))
    s = env.sensordata[0]
    env.close()
    return np.concatenate([s[SENSOR_JOINTS], s[SENSOR_FORCE], s[SENSOR_TORQUE]]).astype(np.float32)
