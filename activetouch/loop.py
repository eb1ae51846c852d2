"""The paper's full loop (section 3.3): collect -> train -> refresh beliefs -> evaluate -> checkpoint.

    config = LoopConfig(task="height", method="mpc", steps=100_000)
    run = Run.create(config, out_dir)          # or Run.resume(out_dir)
    run.train()                                 # writes out_dir/metrics.jsonl and checkpoints

One iteration:
1. collect one epoch: `batch` episodes of T steps with the current controller, a new random
   property per episode (`collect_mjx`: ONE compiled lax.scan of env + planner + filter over T;
   `collect_c`: jitted planner and filter between C-MuJoCo physics steps);
2. append the finite episodes (obs, actions, the beliefs estimated while acting, truth) to the
   replay buffer, count and drop the others (NaN rule);
3. `train_steps` truncated-BPTT Adam steps from stored beliefs (one compiled lax.scan);
4. every `refresh_every` iterations replay the filter over the buffer (activetouch.data);
5. every `eval_every` env steps: `eval_episodes` fresh episodes, MAE of the final estimate,
   the MAE curve over the episode and the NLL of the truth (one metrics.jsonl row);
6. an Orbax checkpoint of everything needed to continue bit for bit (activetouch.checkpoint).

Controllers (`method`): "mpc" (activetouch.mpc.plan on the current model; with an untrained model
its random-walk candidates are ranked by noise, so training starts from random motions),
"random" (one random-walk step of the planner's candidate distribution: the random-policy +
estimator baseline) and "hand" (the task's hand-engineered policy + estimator).

Observations enter the filter through a fixed feature map, `asinh((obs - rest) / scale)`
(rest: the robot's reset observation; scale: 0.1 rad, 5 N, 0.5 N m), so that contact forces of
hundreds of newtons stay O(1) for the learned observation model. Keys: every random draw of
iteration i comes from fold_in(key(seed), i), evaluation keys from the env-step count, so a
resumed run draws exactly what an uninterrupted one does.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
from dataclasses import dataclass, field
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from activetouch import filter as F
from activetouch.data import Dataset
from activetouch.models import init_params
from activetouch.loop_config import (  # noqa: F401  (re-exported)
    BACKENDS,
    METHODS,
    LoopConfig,
    apply_overrides,
    buffer_shapes,
    config_from_dict,
    config_to_dict,
)
from activetouch.mpc import executable_actions, plan, sample_walks
from activetouch.render import EPISODE_PARAM_PREFIX
from envs_mjx.world import executed_action
from activetouch.train import TrainState, init_train_state, mean_over_applied_steps, train_epoch
# Feature-map scales per observation block: 7 joint angles (rad), 3 forces (N), 3 torques (N m).
OBS_SCALE = (0.1,) * 7 + (5.0,) * 3 + (0.5,) * 3


# ------------------------------------------------------------------------------------------------
# Controllers and features (pure, per environment; the caller vmaps)


def obs_features(obs, rest):
    """f32[..., 13] -> f32[..., 13]: asinh((obs - rest) / OBS_SCALE) (see module doc)."""
    obs = jnp.asarray(obs, jnp.float32)
    scale = jnp.broadcast_to(jnp.asarray(OBS_SCALE, jnp.float32), obs.shape)
    return jnp.arcsinh((obs - jnp.broadcast_to(rest, obs.shape)) / scale)


def make_controller(config: LoopConfig, task) -> Callable:
    """act(params, belief, key, tip_pos f32[3], t i32[], obs f32[13], memory f32[H, 3])
    -> (action f32[3] (metres), memory f32[H, 3]). `memory` is the controller's state: for "mpc"
    the previous plan's raw best walk (`PlanInfo.best_walk`: its first row starts the next
    candidates' walk, and with config.warm_start the whole walk, shifted, is one candidate); for
    "random" row 0 is the walk's current raw value; unused by "hand"."""
    cfg = config.plan
    if config.method == "mpc":
        def act(params, belief, key, tip, t, obs, previous):
            warm = previous if config.warm_start else None
            action, info = plan(params, belief, key, cfg, tip_position=tip, warm_start=warm, walk_start=previous[0])
            return action, info.best_walk
        return act
    if config.method == "random":
        one_step = cfg.replace(horizon=1, num_candidates=1, cem_iterations=0)

        def act_random(params, belief, key, tip, t, obs, previous):
            walk = sample_walks(key, one_step, 3, 1, previous[0])
            return executable_actions(walk, one_step, tip)[0, 0], previous.at[0].set(walk[0, 0])
        return act_random
    if config.method == "hand":
        return lambda params, belief, key, tip, t, obs, previous: (task.policy(t, tip, obs), previous)
    raise ValueError(f"LoopConfig.method {config.method!r} has no belief-space controller here (td3 trains through "
                     "activetouch.baselines.td3.run_td3: `activetouch train --method td3`)")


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


def _compiled(config: LoopConfig, batch: int):
    """Cached on the fields the compiled code depends on (not steps, seed, eval period, ...)."""
    relevant = dataclasses.replace(config, steps=0, seed=0, eval_every=1, eval_episodes=1, eval_at_start=True,
                                   train_steps=1, refresh_every=1, buffer_episodes=1, checkpoint_keep=1, nthread=1)
    return _compiled_cached(relevant, batch)


@functools.lru_cache(maxsize=16)
def _compiled_cached(config: LoopConfig, batch: int):
    """The jitted pieces of a collector, shared by every Run with the same config (compile once):
    (act f(params, beliefs, keys, tips, t, obs_raw) -> actions, filter f(params, beliefs, actions,
    obs_raw, rest) -> beliefs, collect_mjx f(params, k_reset, k_act, rest) -> dict or None, env
    for MJX or None)."""
    import envs_mjx

    if config.backend == "mjx":
        env = envs_mjx.make(config.task, backend="mjx", **config.env_overrides())
        task = env.task
    else:
        env = None
        from envs_mjx.tasks.base import get_task_class

        task_cls = get_task_class(config.task)
        task = task_cls(dataclasses.replace(task_cls.default_config(), **config.env_overrides()))
    act = jax.vmap(make_controller(config, task), in_axes=(None, 0, 0, 0, None, 0, 0))
    filt = jax.vmap(F.filter_step, in_axes=(None, 0, 0, 0))
    def filter_raw(p, b, a, o, rest):
        """(belief, obs features) after raw obs o: the features are what the filter saw."""
        feats = obs_features(o, rest)
        return filt(p, b, a, feats), feats

    mjx_fn = None
    if env is not None:
        mjx_fn = jax.jit(functools.partial(_collect_mjx, env, act, filt, batch, config.horizon, config.plan.horizon))
    return jax.jit(act), jax.jit(filter_raw), mjx_fn, env


def _collect_mjx(env, act, filt, B: int, T: int, plan_horizon: int, params, k_reset, k_act, rest):
    """The whole epoch as one lax.scan over T of vmapped (controller, env step, filter)."""
    states = jax.vmap(env.reset)(jax.random.split(k_reset, B))
    belief = _batch_prior(params, B)
    memory = jnp.zeros((B, plan_horizon, 3), jnp.float32)

    def body(carry, k):
        states, belief, memory = carry
        actions, memory = act(params, belief, jax.random.split(k, B), states.tip_pos, states.t[0], states.obs, memory)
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
    """Runs `batch` episodes with the config's controller (C env: owns a CBatchEnv; the jitted
    pieces come from `_compiled` and are shared)."""

    def __init__(self, config: LoopConfig, batch: int, rest_obs):
        import envs_mjx

        self.config, self.batch, self.T = config, batch, config.horizon
        self.rest = jnp.asarray(rest_obs, jnp.float32)
        self._act_jit, self._filter_jit, self._mjx_jit, mjx_env = _compiled(config, batch)
        if config.backend == "c":
            self.env = envs_mjx.make(config.task, backend="c", batch=batch, nthread=min(config.nthread, batch),
                                     **config.env_overrides())
        else:
            self.env = mjx_env
        self.world = self.env.world

    def close(self):
        if self.config.backend == "c":
            self.env.close()

    def __call__(self, params, key) -> Episodes:
        k_reset, k_act = jax.random.split(key)
        if self.config.backend == "mjx":
            out = jax.device_get(self._mjx_jit(params, k_reset, k_act, self.rest))
        else:
            out = self._collect_c(params, k_reset, k_act)
        params_drawn = {k: np.asarray(v, np.float32) for k, v in out.pop("episode_params").items()}
        out = {k: np.asarray(v) for k, v in out.items()}
        informative = self.world.task.informative_contact(self.world.model, out["tip"], out["qpos"], out["prop"],
                                                          params_drawn)
        return Episodes(**out, episode_params=params_drawn, informative=informative)

    def _collect_c(self, params, k_reset, k_act):
        """Host loop over T: jitted controller, C-MuJoCo physics step, jitted filter."""
        env, B, T = self.env, self.batch, self.T
        obs_raw = env.reset(k_reset)
        nq = env.world.model.nq
        belief = _batch_prior(params, B)
        obs, actions, means, covs = [], [], [belief.mean], [belief.cov]
        tips, qpos = [env.tip_pos.copy()], [env.state[:, 1:1 + nq].copy()]
        keys = jax.random.split(k_act, T)
        memory = jnp.zeros((B, self.config.plan.horizon, 3), jnp.float32)
        for t in range(T):
            a, memory = self._act_jit(params, belief, jax.random.split(keys[t], B),
                                      jnp.asarray(env.tip_pos, jnp.float32), jnp.int32(t),
                                      jnp.asarray(obs_raw, jnp.float32), memory)
            # What the robot executes (its safety box); NaN actions would crash nothing in MuJoCo but
            # poison the episode: keep them recorded.
            a = env.executed_action(np.asarray(a)).astype(np.float32)
            obs_raw = env.step(np.nan_to_num(a))
            belief, feats = self._filter_jit(params, belief, jnp.asarray(a), jnp.asarray(obs_raw, jnp.float32),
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


# ------------------------------------------------------------------------------------------------
# Replay buffer and training


def empty_buffer(config: LoopConfig) -> Dataset:
    """A Dataset of `buffer_episodes` zero rows (filled FIFO; `filled` rows are valid)."""
    z = {k: jnp.zeros(shape, jnp.float32) for k, shape in buffer_shapes(config).items()}
    return Dataset(obs=z["obs"], actions=z["actions"], property=z["property"],
                   beliefs=F.Belief(mean=z["mean"], cov=z["cov"]))


def write_episodes(buffer: Dataset, episodes: Episodes, cursor: int) -> tuple[Dataset, int, int]:
    """Writes the FINITE episodes at rows cursor, cursor+1, ... (mod capacity).
    Returns (buffer, new cursor, number written)."""
    keep = np.flatnonzero(episodes.finite)
    if keep.size == 0:
        return buffer, cursor, 0
    rows = (cursor + np.arange(keep.size)) % buffer.n_episodes
    put = lambda dst, src: dst.at[rows].set(jnp.asarray(src[keep], dst.dtype))  # noqa: E731
    buffer = Dataset(obs=put(buffer.obs, episodes.obs), actions=put(buffer.actions, episodes.actions),
                     property=put(buffer.property, episodes.prop),
                     beliefs=F.Belief(mean=put(buffer.beliefs.mean, episodes.mean),
                                      cov=put(buffer.beliefs.cov, episodes.cov)))
    return buffer, cursor + int(keep.size), int(keep.size)


def _refresh(params, buffer: Dataset, chunk: int) -> Dataset:
    from activetouch.data import refresh_beliefs

    return refresh_beliefs(params, buffer, chunk)


# ------------------------------------------------------------------------------------------------
# Evaluation


def contact_rate(episodes: Episodes, rows=None) -> float | None:
    """Fraction of episodes (of `rows`, default all) with the informative contact; None if the
    task defines none or no row is given."""
    if episodes.informative is None:
        return None
    hits = episodes.informative if rows is None else episodes.informative[rows]
    return float(np.mean(hits)) if hits.size else None


def evaluate_episodes(params, episodes: Episodes) -> dict:
    """Metrics of evaluation episodes (NaN episodes counted, never averaged).

    mae: mean |final estimate - truth| (physical units); mae_std: its std over episodes;
    mae_curve: f[T+1] MAE at every step; nll: mean -log N(truth | final mean, final sigma)
    (physical units); final_sigma: mean final sigma (physical units); contact_rate: fraction of
    the episodes with the task's informative contact (None where the task defines none);
    per-episode final estimate, sigma and truth."""
    mean, std = F.property_mean_std(params, F.Belief(jnp.asarray(episodes.mean), jnp.asarray(episodes.cov)))
    mean, std = np.asarray(mean, np.float64), np.asarray(std, np.float64)
    ok = episodes.finite & np.isfinite(mean).all(1) & np.isfinite(std).all(1) & (std > 0).all(1)
    truth = episodes.prop.astype(np.float64)
    err = np.abs(mean - truth[:, None])
    nll = 0.5 * ((mean[:, -1] - truth) / std[:, -1]) ** 2 + np.log(std[:, -1]) + 0.5 * math.log(2 * math.pi)
    g = ok.nonzero()[0]
    row = {
        "mae": float(err[g, -1].mean()) if g.size else None,
        "mae_std": float(err[g, -1].std()) if g.size else None,
        "mae_curve": err[g].mean(0).round(6).tolist() if g.size else None,
        "nll": float(nll[g].mean()) if g.size else None,
        "final_sigma": float(std[g, -1].mean()) if g.size else None,
        "contact_rate": contact_rate(episodes, g),
        "eval_nan_episodes": int((~ok).sum()),
    }
    per_episode = {"estimate": mean[:, -1], "sigma": std[:, -1], "truth": truth, "finite": ok}
    return row, per_episode, (mean, std)


# ------------------------------------------------------------------------------------------------
# The run


@dataclass
class Counters:
    iteration: int = 0
    env_steps: int = 0
    cursor: int = 0  # episodes written to the buffer so far (FIFO position)
    collect_nan_episodes: int = 0
    evaluations: int = 0
    wall_s: float = 0.0


class Run:
    """A training run in `out_dir` (metrics.jsonl, checkpoints/, episodes/). `buffer` may be None
    for a run that only evaluates (`activetouch.evaluate`)."""

    def __init__(self, config: LoopConfig, out_dir: str, state: TrainState, buffer: Dataset, counters: Counters,
                 rest_obs: np.ndarray):
        if config.method == "td3":
            make_controller(config, None)  # raises the clear error
        self.config, self.out_dir = config, out_dir
        self.state, self.buffer, self.counters = state, buffer, counters
        self.rest_obs = np.asarray(rest_obs, np.float32)
        os.makedirs(out_dir, exist_ok=True)
        from activetouch.checkpoint import RunCheckpointer

        self.ckpt = RunCheckpointer(os.path.join(out_dir, "checkpoints"), max_to_keep=config.checkpoint_keep)
        self._collector = None
        self._eval_collector = None
        self._explore_collector = None
        self._mixed = None

    # -- construction -------------------------------------------------------------------------
    @staticmethod
    def create(config: LoopConfig, out_dir: str) -> "Run":
        config = config.resolved()
        params = init_params(jax.random.fold_in(jax.random.key(config.seed), -1 % 2**31), config.model)
        state = init_train_state(params, config.train)
        return Run(config, out_dir, state, empty_buffer(config), Counters(), rest_observation(config))

    @staticmethod
    def resume(out_dir: str, sharding=None) -> "Run":
        """Continues the run in out_dir; arrays go to `sharding` (default: the default device, e.g.
        the GPU that trains on; restoring to the CPU would silently train on the CPU)."""
        from activetouch.checkpoint import restore_run

        if sharding is None:
            sharding = jnp.zeros(()).sharding  # where this process puts new arrays
        config, state, buffer, meta = restore_run(os.path.join(out_dir, "checkpoints"), sharding=sharding)
        run = Run(config, out_dir, state, buffer, Counters(**meta["counters"]), np.asarray(meta["rest_obs"]))
        run._truncate_metrics()
        return run

    @property
    def metrics_path(self) -> str:
        return os.path.join(self.out_dir, "metrics.jsonl")

    def _truncate_metrics(self):
        """Drops metrics rows written after the checkpoint we resume from (a kill in between)."""
        if not os.path.exists(self.metrics_path):
            return
        with open(self.metrics_path) as f:
            rows = [json.loads(line) for line in f if line.strip()]
        keep = [r for r in rows if r["evaluation"] < self.counters.evaluations]
        with open(self.metrics_path, "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in keep)

    # -- pieces -------------------------------------------------------------------------------
    @property
    def collector(self) -> Collector:
        if self._collector is None:
            self._collector = Collector(self.config, self.config.batch, self.rest_obs)
        return self._collector

    @property
    def explore_collector(self) -> Collector:
        """The random controller's collector for the first `explore_steps` of a planning run."""
        if self._explore_collector is None:
            self._explore_collector = Collector(dataclasses.replace(self.config, method="random"), self.config.batch,
                                                self.rest_obs)
        return self._explore_collector

    @property
    def mixed_collectors(self) -> tuple[Collector, Collector]:
        """(planner, random) collectors of a planning run's later iterations: batch - explore_episodes
        and explore_episodes episodes."""
        if self._mixed is None:
            cfg, k = self.config, self.config.explore_episodes
            self._mixed = (Collector(cfg, cfg.batch - k, self.rest_obs),
                           Collector(dataclasses.replace(cfg, method="random"), k, self.rest_obs))
        return self._mixed

    def _collect(self, key) -> tuple[Episodes, str]:
        """This iteration's training episodes and which controller(s) collected them."""
        c, cfg = self.counters, self.config
        params = self.state.params
        if cfg.method != "mpc" or (cfg.explore_episodes == 0 and c.env_steps >= cfg.explore_steps):
            return self.collector(params, key), cfg.method
        if c.env_steps < cfg.explore_steps:
            return self.explore_collector(params, key), "random"
        planner, random = self.mixed_collectors
        return Episodes.concatenate([planner(params, key), random(params, jax.random.fold_in(key, 1))]), "mpc+random"

    @property
    def eval_collector(self) -> Collector:
        if self._eval_collector is None:
            if self.config.eval_episodes == self.config.batch:
                self._eval_collector = self.collector
            else:
                self._eval_collector = Collector(self.config, self.config.eval_episodes, self.rest_obs)
        return self._eval_collector

    def iteration_key(self, i: int):
        return jax.random.fold_in(jax.random.key(self.config.seed), i)

    def eval_key(self, env_steps: int):
        """Same evaluation properties for every method and seed-matched run at a given env step."""
        return jax.random.fold_in(jax.random.key(self.config.seed + 1_000_003), env_steps)

    def evaluate(self, save_episodes: bool = True) -> dict:
        """The evaluation protocol at the current counters; returns the metrics row."""
        with jax.default_matmul_precision(self.config.matmul_precision):
            return self._evaluate(save_episodes)

    def _evaluate(self, save_episodes: bool):
        c = self.counters
        episodes = self.eval_collector(self.state.params, self.eval_key(c.env_steps))
        row, per_episode, (mean, std) = evaluate_episodes(self.state.params, episodes)
        if save_episodes:
            d = os.path.join(self.out_dir, "episodes")
            os.makedirs(d, exist_ok=True)
            np.savez_compressed(os.path.join(d, f"eval_{c.env_steps:09d}.npz"), property_mean=mean, property_std=std,
                                truth=episodes.prop, tip=episodes.tip, qpos=episodes.qpos, actions=episodes.actions,
                                finite=per_episode["finite"], task=self.config.task, env_steps=c.env_steps,
                                **{EPISODE_PARAM_PREFIX + k: v for k, v in episodes.episode_params.items()})
        return row, per_episode

    def _due_for_eval(self, before: int, after: int) -> bool:
        e = self.config.eval_every
        return after // e > before // e or after >= self.config.steps

    def step(self) -> dict:
        """One iteration: collect, train, refresh; returns a dict of what happened (incl. the
        wall seconds of each phase)."""
        with jax.default_matmul_precision(self.config.matmul_precision):
            return self._step()

    def _step(self) -> dict:
        c, cfg = self.counters, self.config
        k_collect, k_train = jax.random.split(self.iteration_key(c.iteration))
        t0 = time.perf_counter()
        episodes, collected_by = self._collect(k_collect)
        t1 = time.perf_counter()
        nan_eps = int((~episodes.finite).sum())
        self.buffer, c.cursor, written = write_episodes(self.buffer, episodes, c.cursor)
        c.collect_nan_episodes += nan_eps
        filled = min(c.cursor, cfg.buffer_episodes)
        info = {"collect_nan_episodes": nan_eps, "collect_contact_rate": contact_rate(episodes),
                "collect_method": collected_by,
                "train_loss": None, "train_skipped": int(self.state.skipped)}
        if filled > 0:
            self.state, m = train_epoch(self.state, self.buffer, k_train, cfg.train_steps, jnp.int32(filled))
            info["train_loss"] = mean_over_applied_steps(m)["loss"]
            info["train_skipped"] = int(self.state.skipped)
        t2 = time.perf_counter()
        if info["train_skipped"] > cfg.train.max_skipped:
            raise FloatingPointError(
                f"{info['train_skipped']} train steps had a non-finite loss or gradient "
                f"(TrainConfig.max_skipped={cfg.train.max_skipped}); see {self.metrics_path}")
        if (c.iteration + 1) % cfg.refresh_every == 0 and filled > 0:
            self.buffer = jax.block_until_ready(
                _refresh(self.state.params, self.buffer, min(cfg.train.refresh_chunk, cfg.buffer_episodes)))
        info.update(collect_s=round(t1 - t0, 3), train_s=round(t2 - t1, 3),
                    refresh_s=round(time.perf_counter() - t2, 3))
        c.iteration += 1
        c.env_steps += cfg.steps_per_iteration
        return info

    def _write_row(self, row: dict, info: dict):
        c, cfg = self.counters, self.config
        full = {"env_steps": c.env_steps, "iteration": c.iteration, "evaluation": c.evaluations, **row,
                "task": cfg.task, "method": cfg.method, "seed": cfg.seed, "backend": cfg.backend,
                "collect_nan_episodes_total": c.collect_nan_episodes,
                "buffer_episodes": min(c.cursor, cfg.buffer_episodes), **info, "wall_s": round(c.wall_s, 3)}
        from activetouch.metrics import validate_row

        validate_row(full)
        with open(self.metrics_path, "a") as f:
            f.write(json.dumps(full) + "\n")
        c.evaluations += 1
        return full

    def save(self):
        c = self.counters
        # step() refreshes every `refresh_every` iterations; before any data the beliefs are zeros.
        derivable = c.cursor == 0 or c.iteration % self.config.refresh_every == 0
        self.ckpt.save(c.iteration, self.config, self.state, self.buffer,
                       {"counters": dataclasses.asdict(c), "rest_obs": self.rest_obs.tolist()},
                       beliefs_derivable=derivable)

    def train(self, progress: bool = True, on_row: Callable[[dict], None] | None = None,
              stop_after: int | None = None) -> list[dict]:
        """Runs (or continues) to config.steps. `stop_after`: return after that many iterations
        in this call (tests use it to stop between iterations). Returns the rows written."""
        from tqdm import tqdm

        c, cfg = self.counters, self.config
        rows = []
        bar = tqdm(total=cfg.iterations * cfg.steps_per_iteration, initial=c.env_steps, unit="step",
                   disable=not progress, dynamic_ncols=True)
        t0 = time.perf_counter()
        wall0 = c.wall_s
        if c.iteration == 0 and c.evaluations == 0 and cfg.eval_at_start:
            t_eval = time.perf_counter()
            row, _ = self.evaluate()
            c.wall_s = wall0 + time.perf_counter() - t0
            rows.append(self._write_row(row, {"collect_nan_episodes": 0, "collect_contact_rate": None,
                                              "train_loss": None, "train_skipped": 0,
                                              "eval_s": round(time.perf_counter() - t_eval, 3)}))
            if on_row:
                on_row(rows[-1])
            self.save()
        done_here = 0
        while c.iteration < cfg.iterations and (stop_after is None or done_here < stop_after):
            before = c.env_steps
            info = self.step()
            if self._due_for_eval(before, c.env_steps):
                t_eval = time.perf_counter()
                row, _ = self.evaluate()
                c.wall_s = wall0 + time.perf_counter() - t0
                rows.append(self._write_row(row, dict(info, eval_s=round(time.perf_counter() - t_eval, 3))))
                bar.set_postfix(mae=f"{row['mae']:.4g}" if row["mae"] is not None else "nan")
                if on_row:
                    on_row(rows[-1])
            c.wall_s = wall0 + time.perf_counter() - t0
            self.save()
            bar.update(c.env_steps - before)
            done_here += 1
        bar.close()
        self.ckpt.wait()
        return rows

    def close(self):
        collectors = (self._collector, self._eval_collector, self._explore_collector) + (self._mixed or ())
        for col in {id(x): x for x in collectors if x is not None}.values():
            col.close()
        self.ckpt.close()
