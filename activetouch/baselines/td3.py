"""TD3 with the paper's augmented action (section 3.4), fully compiled in JAX.

The agent acts a_bar = (a, mu, sigma) (see augmented_env.py), is rewarded at every step by the
likelihood of the true property, and sees the last 30 observations through an MLP.  TD3
(Fujimoto et al. 2018): twin critics (min of both in the target), target policy smoothing
(clipped Gaussian noise on the target action), delayed actor and target updates.

Everything that touches an env step is one pure function of the training state:

    agent = TD3(env, config)
    state = agent.init(key)                       # vmappable over keys (seeds)
    state, stats = agent.train_chunk(state, n)    # n iterations in one lax.scan, jitted
    episode = agent.evaluate(state, key)          # deterministic policy, config.eval_episodes

One iteration = one step of `num_envs` vmapped environments (auto-reset at episode end), their
transitions written to the on-device ring buffer, then `updates_per_iteration` gradient updates.
The first `warmup_steps` env steps use uniform random actions and no updates.
`run_td3(...)` is the host loop: evaluation every `eval_every` env steps, metrics.jsonl rows;
`run_td3_seeds(...)` runs several seeds as one vmapped program (one metrics.jsonl per seed).

Design choice, reward: the paper's Gaussian DENSITY N(m | mu, sigma) (not its log), computed in
normalised property units (m, mu in [0, 1] over the task's range) and divided by its maximum
1 / (sigma_min sqrt(2 pi)), so every reward lies in (0, 1]: the sigma floor bounds it, and the
constant factor leaves the optimal policy unchanged.  The density is not a proper scoring rule
(it rewards the posterior mode with sigma at its floor, so the learned sigma is not calibrated),
but mu is what the protocol scores.  `reward="log_density"` (a proper score) is available for
comparison; on the toy task it was not clearly better (4 seeds, 28k env steps, final MAE:
log_density 0.015-0.029 m, density 0.002-0.036 m; noisy CPU measurements).

Design choice, time: the episode has a fixed length T and the policy also sees t / T, so the
last transition of an episode is terminal (no bootstrap) and the problem is Markov in time.
Evaluation uses the prediction mu made at the last decision step (t = T - 1, having seen the
observations 0..T-1); it is the last prediction the agent is rewarded for.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from activetouch.baselines.augmented_env import ACTION_DIM, REWARDS, AugmentedEnv, AugState, spec_of
from activetouch.baselines.networks import actor_apply, actor_init, twin_critic_apply, twin_critic_init
from activetouch.ring_buffer import RingBuffer, ring_add_batch, ring_init, ring_sample
from activetouch.baselines.running_stats import RunningStats, stats_init, stats_update
from activetouch.metrics import summarise, validate_row

TOY_TASK = "toy"  # run_td3's name for the synthetic task of toy_task.py


@dataclasses.dataclass(frozen=True)
class TD3Config:
    """TD3 settings.  Actions live in [-1, 1]^5 (see augmented_env.py); noises are in those units.

    Steps are env steps summed over the `num_envs` parallel environments.  The replay ratio is
    updates_per_iteration / num_envs gradient updates per env step (0.5 by default).  Defaults are
    CPU-sized and were not tuned on the real tasks; on a GPU more parallel envs with the same
    ratio (e.g. num_envs=128, updates_per_iteration=64) is the natural scale-up (untested here)."""

    num_envs: int = 16
    history_len: int = 30  # observations stacked as the policy input (paper: 30)
    hidden: tuple[int, ...] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    gamma: float = 0.95
    tau: float = 0.005  # Polyak factor of the target networks
    batch_size: int = 256
    buffer_capacity: int = 200_000  # transitions (each holds history_len x 13 floats)
    warmup_steps: int = 5_000  # env steps of uniform random actions before learning
    updates_per_iteration: int = 8  # gradient steps per vectorised env step (num_envs env steps)
    policy_delay: int = 2  # critic updates per actor (and target) update
    exploration_noise: float = 0.1  # std of the Gaussian noise on the behaviour action
    policy_noise: float = 0.2  # std of the target policy smoothing noise
    noise_clip: float = 0.5  # clip of the target policy smoothing noise
    sigma_min: float = 0.02  # floor of the predicted std, normalised property units
    sigma_max: float = 0.5  # ceiling of the predicted std, normalised property units
    reward: str = "density"  # "density" (the paper) or "log_density"
    obs_std_floor: float = 1e-3  # floor of the running obs std used for normalisation (obs units)
    obs_clip: float = 10.0  # normalised observations are clipped to +-obs_clip
    eval_every: int = 10_000  # env steps between evaluations
    eval_episodes: int = 10

    def validate(self) -> None:
        """Raise a one-line ValueError naming the bad field."""
        ints_pos = ("num_envs", "history_len", "batch_size", "buffer_capacity", "updates_per_iteration",
                    "policy_delay", "eval_every", "eval_episodes")
        for name in ints_pos:
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"TD3Config.{name} must be a positive int, got {v!r}")
        if not (isinstance(self.warmup_steps, int) and self.warmup_steps >= 0):
            raise ValueError(f"TD3Config.warmup_steps must be an int >= 0, got {self.warmup_steps!r}")
        if not (len(self.hidden) >= 1 and all(isinstance(h, int) and h >= 1 for h in self.hidden)):
            raise ValueError(f"TD3Config.hidden must be a non-empty tuple of positive ints, got {self.hidden!r}")
        for name in ("actor_lr", "critic_lr", "obs_std_floor", "obs_clip", "sigma_min"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"TD3Config.{name} must be finite and > 0, got {v!r}")
        for name in ("exploration_noise", "policy_noise", "noise_clip"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"TD3Config.{name} must be finite and >= 0, got {v!r}")
        if not 0 <= self.gamma < 1:
            raise ValueError(f"TD3Config.gamma must be in [0, 1), got {self.gamma!r}")
        if not 0 < self.tau <= 1:
            raise ValueError(f"TD3Config.tau must be in (0, 1], got {self.tau!r}")
        if not (math.isfinite(self.sigma_max) and self.sigma_max > self.sigma_min):
            raise ValueError(f"TD3Config.sigma_max must exceed sigma_min={self.sigma_min}, got {self.sigma_max!r}")
        if self.reward not in REWARDS:
            raise ValueError(f"TD3Config.reward must be one of {REWARDS}, got {self.reward!r}")
        if self.eval_every % self.num_envs:
            raise ValueError(f"TD3Config.eval_every={self.eval_every} must be a multiple of num_envs={self.num_envs}")
        if self.buffer_capacity < max(self.batch_size, self.num_envs):
            raise ValueError(f"TD3Config.buffer_capacity={self.buffer_capacity} must be >= batch_size and num_envs")

    def replace(self, **changes) -> "TD3Config":
        return dataclasses.replace(self, **changes)


@struct.dataclass
class TD3State:
    """Everything a training run carries (a pytree; leaves gain a leading axis under vmap over seeds)."""

    actor: Any
    critic: Any  # twin critics, leaves [2, ...]
    target_actor: Any
    target_critic: Any
    actor_opt: Any
    critic_opt: Any
    obs_stats: RunningStats
    buffer: RingBuffer
    envs: AugState  # batched over num_envs
    key: jax.Array
    iteration: jax.Array  # i32[] vectorised env steps taken
    updates: jax.Array  # i32[] critic updates taken


def _where_batched(mask: jax.Array, a, b):
    """Per-env select of two batched pytrees: mask bool[B]; leaves [B, ...]."""
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y), a, b)


def _polyak(target, online, tau: float):
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


class TD3:
    """TD3 on the augmented-action env.  `env`: envs_mjx.MjxEnv or toy_task.ToyEnv."""

    def __init__(self, env, config: TD3Config = TD3Config()):
        config.validate()
        self.config = config
        self.env = env
        self.aug = AugmentedEnv(env, spec_of(env), history_len=config.history_len, sigma_min=config.sigma_min,
                                sigma_max=config.sigma_max, reward=config.reward)
        self.actor_tx = optax.adam(config.actor_lr)
        self.critic_tx = optax.adam(config.critic_lr)
        self.train_chunk = jax.jit(self._train_chunk, static_argnums=1)
        self.evaluate = jax.jit(self._evaluate)

    # -- features ---------------------------------------------------------------------------------
    def _features(self, stats: RunningStats, history: jax.Array, t: jax.Array) -> jax.Array:
        c = self.config
        return self.aug.features(stats, history, self.aug.time_fraction(t), c.obs_std_floor, c.obs_clip)

    # -- init ---------------------------------------------------------------------------------------
    def init(self, key: jax.Array) -> TD3State:
        """Fresh networks, optimisers, empty buffer and `num_envs` reset envs, all from `key`."""
        c = self.config
        k_actor, k_critic, k_envs, key = jax.random.split(key, 4)
        f = self.aug.feature_dim
        actor = actor_init(k_actor, f, ACTION_DIM, c.hidden)
        critic = twin_critic_init(k_critic, f, ACTION_DIM, c.hidden)
        envs = jax.vmap(self.aug.reset)(jax.random.split(k_envs, c.num_envs))
        d = self.aug.spec.obs_dim
        example = dict(history=jnp.zeros((c.history_len, d), jnp.float32), t=jnp.zeros((), jnp.int32),
                       action=jnp.zeros((ACTION_DIM,), jnp.float32), reward=jnp.zeros((), jnp.float32),
                       next_obs=jnp.zeros((d,), jnp.float32), done=jnp.zeros((), jnp.bool_))
        return TD3State(actor=actor, critic=critic, target_actor=actor, target_critic=critic,
                        actor_opt=self.actor_tx.init(actor), critic_opt=self.critic_tx.init(critic),
                        obs_stats=stats_update(stats_init(d), envs.env.obs),
                        buffer=ring_init(example, c.buffer_capacity), envs=envs, key=key,
                        iteration=jnp.zeros((), jnp.int32), updates=jnp.zeros((), jnp.int32))

    # -- learning -----------------------------------------------------------------------------------
    def _critic_loss(self, critic, s: TD3State, batch: dict, key: jax.Array):
        c = self.config
        feats = self._features(s.obs_stats, batch["history"], batch["t"])
        next_history = self.aug.shift_in(batch["history"], batch["next_obs"])
        next_feats = self._features(s.obs_stats, next_history, batch["t"] + 1)
        noise = jnp.clip(c.policy_noise * jax.random.normal(key, batch["action"].shape), -c.noise_clip, c.noise_clip)
        next_action = jnp.clip(actor_apply(s.target_actor, next_feats) + noise, -1.0, 1.0)
        q_next = twin_critic_apply(s.target_critic, next_feats, next_action).min(axis=0)
        not_done = 1.0 - batch["done"].astype(jnp.float32)
        target = jax.lax.stop_gradient(batch["reward"] + c.gamma * not_done * q_next)
        q = twin_critic_apply(critic, feats, batch["action"])
        return ((q - target[None]) ** 2).mean(), feats

    def _actor_loss(self, actor, critic, feats: jax.Array):
        return -twin_critic_apply(critic, feats, actor_apply(actor, feats))[0].mean()

    def _update(self, s: TD3State, key: jax.Array) -> tuple[TD3State, jax.Array]:
        """One critic update, and every `policy_delay`-th an actor + target update.
        Returns (state, f32[4] = critic loss, actor loss, 1 (a critic update was taken), 1 or 0
        (an actor update was taken; its loss entry is 0 when not))."""
        c = self.config
        k_sample, k_noise = jax.random.split(key)
        batch = ring_sample(s.buffer, k_sample, c.batch_size)
        (critic_loss, feats), grads = jax.value_and_grad(self._critic_loss, has_aux=True)(s.critic, s, batch, k_noise)
        upd, critic_opt = self.critic_tx.update(grads, s.critic_opt, s.critic)
        critic = optax.apply_updates(s.critic, upd)
        s = s.replace(critic=critic, critic_opt=critic_opt, updates=s.updates + 1)

        def actor_step(s: TD3State):
            loss, g = jax.value_and_grad(self._actor_loss)(s.actor, s.critic, feats)
            upd, actor_opt = self.actor_tx.update(g, s.actor_opt, s.actor)
            actor = optax.apply_updates(s.actor, upd)
            return s.replace(actor=actor, actor_opt=actor_opt, target_actor=_polyak(s.target_actor, actor, c.tau),
                             target_critic=_polyak(s.target_critic, s.critic, c.tau)), loss

        def no_actor_step(s: TD3State):
            return s, jnp.zeros((), jnp.float32)

        actor_due = s.updates % c.policy_delay == 0
        s, actor_loss = jax.lax.cond(actor_due, actor_step, no_actor_step, s)
        return s, jnp.stack([critic_loss, actor_loss, jnp.ones((), jnp.float32), actor_due.astype(jnp.float32)])

    def _updates(self, s: TD3State, key: jax.Array) -> tuple[TD3State, jax.Array]:
        return jax.lax.scan(self._update, s, jax.random.split(key, self.config.updates_per_iteration))

    def _no_updates(self, s: TD3State, key: jax.Array) -> tuple[TD3State, jax.Array]:
        return s, jnp.zeros((self.config.updates_per_iteration, 4), jnp.float32)

    # -- acting -------------------------------------------------------------------------------------
    def action(self, s: TD3State, history: jax.Array, t: jax.Array) -> jax.Array:
        """Deterministic action f32[..., 5] of the current actor on raw observation windows
        f32[..., H, D] at env steps t i32[...]."""
        return actor_apply(s.actor, self._features(s.obs_stats, history, t))

    def policy(self, s: TD3State, envs: AugState) -> jax.Array:
        """Deterministic actions f32[B, 5] of the current actor for batched envs."""
        return self.action(s, envs.history, envs.env.t)

    def _iteration(self, s: TD3State, _) -> tuple[TD3State, dict]:
        c = self.config
        key, k_rand, k_noise, k_reset, k_upd = jax.random.split(s.key, 5)
        greedy = self.policy(s, s.envs)
        explore = jnp.clip(greedy + c.exploration_noise * jax.random.normal(k_noise, greedy.shape), -1.0, 1.0)
        random = jax.random.uniform(k_rand, greedy.shape, jnp.float32, -1.0, 1.0)
        warm = s.iteration * c.num_envs < c.warmup_steps
        action = jnp.where(warm, random, explore)
        stepped, reward = jax.vmap(self.aug.step)(s.envs, action)
        # A non-finite observation (e.g. unstable physics) ends that episode: it is stored as a
        # terminal transition with a zeroed next observation, kept out of the running obs
        # statistics (replaced by their mean), counted in nonfinite_obs, and the env is reset.
        finite_obs = jnp.all(jnp.isfinite(stepped.env.obs), axis=-1)
        next_obs = jnp.where(finite_obs[:, None], stepped.env.obs, 0.0)
        ends = stepped.env.done | ~finite_obs
        transition = dict(history=s.envs.history, t=s.envs.env.t, action=action, reward=reward,
                          next_obs=next_obs, done=ends)
        stats_obs = jnp.where(finite_obs[:, None], stepped.env.obs, s.obs_stats.mean[None])
        fresh = jax.vmap(self.aug.reset)(jax.random.split(k_reset, c.num_envs))
        s = s.replace(buffer=ring_add_batch(s.buffer, transition), obs_stats=stats_update(s.obs_stats, stats_obs),
                      envs=_where_batched(ends, fresh, stepped), key=key, iteration=s.iteration + 1)
        learn = jnp.logical_and(jnp.logical_not(warm), s.buffer.size >= c.batch_size)
        s, losses = jax.lax.cond(learn, self._updates, self._no_updates, s, k_upd)
        return s, dict(reward=reward.mean(), losses=losses,
                       nonfinite_obs=jnp.sum(~finite_obs))

    def _train_chunk(self, s: TD3State, iterations: int) -> tuple[TD3State, dict]:
        """`iterations` vectorised env steps (+ updates) in one lax.scan.  Returns the new state and
        per-chunk summaries: mean_reward, critic_loss / actor_loss (means over the finite losses of
        the updates taken; NaN when none), nonfinite_losses (updates whose loss was NaN/inf),
        nonfinite_obs (env steps with a NaN/inf observation), updates (total critic updates so far),
        params_finite (all network weights finite)."""
        s, m = jax.lax.scan(self._iteration, s, None, length=iterations)

        losses = m["losses"]  # [iterations, updates_per_iteration, 4]

        def mean_where(x, taken):
            ok = (taken > 0) & jnp.isfinite(x)
            return jnp.where(ok.any(), jnp.sum(jnp.where(ok, x, 0.0)) / jnp.maximum(ok.sum(), 1), jnp.nan)

        critic, actor, critic_taken, actor_taken = (losses[..., i] for i in range(4))
        nonfinite = (jnp.sum((critic_taken > 0) & ~jnp.isfinite(critic))
                     + jnp.sum((actor_taken > 0) & ~jnp.isfinite(actor)))
        return s, dict(mean_reward=m["reward"].mean(), critic_loss=mean_where(critic, critic_taken),
                       actor_loss=mean_where(actor, actor_taken), nonfinite_losses=nonfinite,
                       nonfinite_obs=m["nonfinite_obs"].sum(), updates=s.updates,
                       params_finite=jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in
                                                        jax.tree.leaves((s.actor, s.critic))])))

    # -- evaluation ---------------------------------------------------------------------------------
    def _evaluate(self, s: TD3State, key: jax.Array) -> dict:
        """`eval_episodes` fresh episodes with the deterministic policy (no noise).

        Returns prop f32[E] (physical), mu f32[T+1, E], sigma f32[T+1, E] (physical units): the
        prediction made after each observation t = 0..T, the last after the episode's final one
        (the loop's filter is judged at the same point)."""
        c = self.config
        envs = jax.vmap(self.aug.reset)(jax.random.split(key, c.eval_episodes))

        def body(envs, _):
            action = self.policy(s, envs)
            mu_n, sigma_n = self.aug.prediction(action)
            envs, _ = jax.vmap(self.aug.step)(envs, action)
            return envs, self.aug.to_physical(mu_n, sigma_n)

        final, (mu, sigma) = jax.lax.scan(body, envs, None, length=self.aug.spec.episode_steps)
        mu_last, sigma_last = self.aug.to_physical(*self.aug.prediction(self.policy(s, final)))
        return dict(prop=final.env.prop, mu=jnp.concatenate([mu, mu_last[None]]),
                    sigma=jnp.concatenate([sigma, sigma_last[None]]))


def evaluation_row(episode: dict) -> dict:
    """Protocol metrics of one evaluation (host numpy): activetouch.metrics.summarise of the
    predictions mu, sigma f[T+1, E] against prop f[E] (the last row: after the final observation),
    plus `episodes` (E). TD3 defines no informative contact here (contact_rate None)."""
    mu, sigma = np.asarray(episode["mu"], np.float64), np.asarray(episode["sigma"], np.float64)
    row, _ = summarise(mu.T, sigma.T, episode["prop"])
    return dict(row, episodes=int(mu.shape[1]))


def _finite_or_none(x) -> float | None:
    """JSON has no NaN: non-finite summaries (e.g. losses before the first update) become None."""
    x = float(x)
    return x if math.isfinite(x) else None


def make_env(task: str, backend: str = "mjx", **overrides):
    """The env run_td3 trains on: `toy` (toy_task.ToyEnv) or an envs_mjx task on the MJX backend."""
    if task == TOY_TASK:
        from activetouch.baselines.toy_task import ToyConfig, ToyEnv

        return ToyEnv(dataclasses.replace(ToyConfig(), **overrides))
    import envs_mjx

    return envs_mjx.make(task, backend=backend, **overrides)


def check_run_args(task: str, steps: int, backend: str) -> None:
    """One-line ValueErrors for bad run arguments, before anything compiles."""
    from envs_mjx.tasks.base import task_names

    if task != TOY_TASK and task not in task_names():
        raise ValueError(f"unknown task {task!r}; valid choices: {', '.join((*task_names(), TOY_TASK))}")
    if not (isinstance(steps, int) and not isinstance(steps, bool) and steps >= 0):
        raise ValueError(f"steps must be an int >= 0, got {steps!r}")
    if backend != "mjx":
        raise ValueError(f"backend {backend!r} is not supported by td3: the training run is one compiled JAX "
                         f"function, which needs the pure-JAX 'mjx' backend")


def run_td3(task: str, steps: int, seed: int, out_dir: str | os.PathLike | None,
            config: TD3Config = TD3Config(), backend: str = "mjx", env_overrides: dict | None = None,
            progress: bool = True, checkpoint: bool = False) -> list[dict]:
    """Train TD3 for `steps` env steps (rounded up to whole num_envs batches) and evaluate at
    env step 0 and every `config.eval_every` env steps (and at the end).  Appends one JSON row per
    evaluation to `out_dir/metrics.jsonl` (the file is started afresh) and returns the rows.

    Each row (activetouch.metrics schema): env_steps, mae, mae_std (physical units, last decision
    estimate, after the final observation, over eval_episodes), nll, mae_curve (f[T+1]), final_sigma, contact_rate (None),
    eval_nan_episodes, episodes, wall_s (since start, including compilation), task,
    method="td3", seed, backend, mean_reward, critic_loss, actor_loss, updates, nonfinite_losses,
    nonfinite_obs (the last six: of the training chunk before this evaluation).

    checkpoint=True also saves the whole training state after every evaluation to
    `out_dir/td3_checkpoints` (Orbax, newest kept; see td3_checkpoint.py); the replay buffer makes
    it large (buffer_capacity x (history_len + 1) x 13 floats)."""
    return _run(task, steps, (seed,), None if out_dir is None else [out_dir], config, backend, env_overrides,
                progress, checkpoint, batched=False)


def run_td3_seeds(task: str, steps: int, seeds: tuple[int, ...], out_dir: str | os.PathLike | None,
                  config: TD3Config = TD3Config(), backend: str = "mjx", env_overrides: dict | None = None,
                  progress: bool = True) -> list[dict]:
    """Like run_td3 for several seeds at once: ONE compiled training run vmapped over seeds (the
    GPU-friendly way to get the band over seeds).  Rows go to `out_dir/seed{S}/metrics.jsonl`;
    returns all rows (evaluation-major).  Numbers differ from separate run_td3 calls in the last
    bits (vmapped programs round differently), which RL amplifies; each is a valid run of its seed."""
    if not (len(seeds) >= 1 and len(set(seeds)) == len(seeds) and all(isinstance(x, int) for x in seeds)):
        raise ValueError(f"seeds must be distinct ints, got {seeds!r}")
    dirs = None if out_dir is None else [os.path.join(out_dir, f"seed{x}") for x in seeds]
    return _run(task, steps, tuple(seeds), dirs, config, backend, env_overrides, progress, False, batched=True)


def _run(task, steps, seeds, out_dirs, config, backend, env_overrides, progress, checkpoint, batched) -> list[dict]:
    """The host loop shared by run_td3 (one seed, unbatched) and run_td3_seeds (vmapped)."""
    check_run_args(task, steps, backend)
    config.validate()
    env = make_env(task, backend, **(env_overrides or {}))
    agent = TD3(env, config)
    start = time.perf_counter()
    paths = None
    if out_dirs is not None:
        paths = []
        for d in out_dirs:
            os.makedirs(d, exist_ok=True)
            paths.append(os.path.join(d, "metrics.jsonl"))
            open(paths[-1], "w").close()
    keys = [jax.random.split(jax.random.key(x)) for x in seeds]  # (train, eval) per seed
    key_train = jnp.stack([k[0] for k in keys])
    key_eval = jnp.stack([k[1] for k in keys])
    chunk_iters = config.eval_every // config.num_envs
    if batched:
        state = jax.jit(jax.vmap(agent.init))(key_train)
        compiled = {}  # iterations -> jitted vmapped chunk (at most two: full and remainder)

        def chunk(s, n):
            if n not in compiled:
                compiled[n] = jax.jit(jax.vmap(lambda x: agent._train_chunk(x, n)))
            return compiled[n](s)

        evaluate = jax.jit(jax.vmap(agent._evaluate))
    else:
        state = jax.jit(agent.init)(key_train[0])
        add_axis = lambda tree: jax.tree.map(lambda x: x[None], tree)  # noqa: E731
        chunk = lambda s, n: (lambda out: (out[0], add_axis(out[1])))(agent.train_chunk(s, n))  # noqa: E731
        evaluate = lambda s, k: add_axis(agent.evaluate(s, k[0]))  # noqa: E731
    total_iters = -(-steps // config.num_envs)
    rows: list[dict] = []
    summaries = [dict(mean_reward=None, critic_loss=None, actor_loss=None, updates=0, nonfinite_losses=0,
                      nonfinite_obs=0) for _ in seeds]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total_iters * config.num_envs, unit="env step", desc=f"td3 {task} seeds {list(seeds)}")
    done_iters = 0
    n_eval = 0
    while True:
        eval_keys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(key_eval, n_eval)
        episodes = jax.device_get(evaluate(state, eval_keys))
        wall = time.perf_counter() - start
        for k, seed in enumerate(seeds):
            row = dict(env_steps=done_iters * config.num_envs,
                       **evaluation_row(jax.tree.map(lambda x: x[k], episodes)), wall_s=wall, task=task,
                       method="td3", seed=seed, backend=getattr(env, "backend", backend), **summaries[k])
            rows.append(validate_row(row))
            if paths is not None:
                with open(paths[k], "a") as fh:
                    fh.write(json.dumps(row) + "\n")
        if checkpoint and out_dirs is not None:
            from activetouch.baselines.td3_checkpoint import save_td3_state

            save_td3_state(os.path.join(out_dirs[0], "td3_checkpoints"), done_iters * config.num_envs, state)
        if bar is not None:
            maes = [r["mae"] for r in rows[-len(seeds):]]
            bar.set_postfix(mae=" ".join("nan" if v is None else f"{v:.4g}" for v in maes))
        n_eval += 1
        if done_iters >= total_iters:
            break
        n = min(chunk_iters, total_iters - done_iters)
        state, m = chunk(state, n)
        m = jax.device_get(m)
        done_iters += n
        if bar is not None:
            bar.update(n * config.num_envs)
        for k, seed in enumerate(seeds):
            if not bool(m["params_finite"][k]):
                raise FloatingPointError(f"td3 {task} seed {seed}: non-finite network parameters after "
                                         f"{done_iters * config.num_envs} env steps")
            summaries[k] = dict(mean_reward=_finite_or_none(m["mean_reward"][k]),
                                critic_loss=_finite_or_none(m["critic_loss"][k]),
                                actor_loss=_finite_or_none(m["actor_loss"][k]), updates=int(m["updates"][k]),
                                nonfinite_losses=int(m["nonfinite_losses"][k]),
                                nonfinite_obs=int(m["nonfinite_obs"][k]))
    if bar is not None:
        bar.close()
    return rows
