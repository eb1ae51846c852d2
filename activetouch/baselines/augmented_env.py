"""The paper's RL formulation (section 3.4): an environment whose action is augmented with a
property prediction, a_bar = (a, mu, sigma), rewarded by the likelihood of the true property.

Wraps any env with pure `reset(key) -> State` / `step(State, f32[3]) -> State` whose State has
`obs f32[D]`, `prop f32[]` (physical units), `t i32[]`, `done bool[]` (envs_mjx.MjxEnv, or the
synthetic task in toy_task.py).  The policy sees the last `history_len` raw observations
(the window is filled with the first observation at reset) plus the episode time t / T.

Action (what TD3 outputs), f32[5] in [-1, 1]:
  [0:3] fingertip target delta, scaled by the env's max_delta_m (m);
  [3]   mu_n    = (u + 1) / 2, the property prediction normalised to [0, 1] over the task's range;
  [4]   sigma_n = sigma_min + (sigma_max - sigma_min) (u + 1) / 2, its std (normalised units).

Reward at every step (normalised units, m_n = (m - low) / (high - low)):
  "density":     N(m_n | mu_n, sigma_n) * sigma_min * sqrt(2 pi) = exp(-z^2 / 2) sigma_min / sigma_n,
                 the paper's Gaussian density divided by its maximum (a positive constant, so the
                 optimal policy is unchanged); in (0, 1] because sigma_n >= sigma_min.
  "log_density": log N(m_n | mu_n, sigma_n) + log(sigma_min sqrt(2 pi)) = -z^2 / 2 - log(sigma_n / sigma_min),
                 <= 0 and bounded below (mu_n in [0, 1], sigma_n >= sigma_min), but its range is
                 ~1 / (2 sigma_min^2) wide; offered for comparison.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from activetouch.baselines.running_stats import RunningStats, stats_normalise

ACTION_DIM = 5  # 3 motion + mu + sigma
REWARDS = ("density", "log_density")


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """What the wrapper needs to know about an env (static)."""

    property_low: float
    property_high: float
    max_delta_m: float
    episode_steps: int
    obs_dim: int


def spec_of(env) -> EnvSpec:
    """EnvSpec of an envs_mjx.MjxEnv or of a toy_task.ToyEnv."""
    if hasattr(env, "spec"):
        return env.spec
    lo, hi = env.task.config.property_range
    return EnvSpec(property_low=float(lo), property_high=float(hi), max_delta_m=float(env.world.robot.max_delta_m),
                   episode_steps=int(env.episode_steps), obs_dim=int(env.world.obs_dim))


@struct.dataclass
class AugState:
    """env: the wrapped env's State;  history: f32[H, D] last H raw observations, newest last."""

    env: object
    history: jax.Array


@dataclasses.dataclass(frozen=True)
class AugmentedEnv:
    env: object
    spec: EnvSpec
    history_len: int = 30
    sigma_min: float = 0.02
    sigma_max: float = 0.5
    reward: str = "density"

    # -- action decoding ------------------------------------------------------------------------
    def motion_m(self, action: jax.Array) -> jax.Array:
        """f32[..., 3] fingertip target delta (m) of an action f32[..., 5]."""
        return self.spec.max_delta_m * action[..., :3]

    def prediction(self, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(mu_n, sigma_n) f32[...] in normalised property units of an action f32[..., 5]."""
        mu_n = 0.5 * (action[..., 3] + 1.0)
        sigma_n = self.sigma_min + (self.sigma_max - self.sigma_min) * 0.5 * (action[..., 4] + 1.0)
        return mu_n, sigma_n

    def to_physical(self, mu_n: jax.Array, sigma_n: jax.Array) -> tuple[jax.Array, jax.Array]:
        width = self.spec.property_high - self.spec.property_low
        return self.spec.property_low + width * mu_n, width * sigma_n

    def normalised_property(self, prop: jax.Array) -> jax.Array:
        return (prop - self.spec.property_low) / (self.spec.property_high - self.spec.property_low)

    def reward_of(self, action: jax.Array, prop: jax.Array) -> jax.Array:
        """f32[] reward of the prediction in `action` f32[5] for the true property `prop` (physical)."""
        mu_n, sigma_n = self.prediction(action)
        z = (self.normalised_property(prop) - mu_n) / sigma_n
        if self.reward == "density":
            return jnp.exp(-0.5 * z ** 2) * (self.sigma_min / sigma_n)
        return -0.5 * z ** 2 - jnp.log(sigma_n / self.sigma_min)

    # -- dynamics -------------------------------------------------------------------------------
    def first_window(self, obs: jax.Array) -> jax.Array:
        """f32[H, D]: the observation window at reset, filled with the first observation f32[D]."""
        return jnp.broadcast_to(obs, (self.history_len, obs.shape[-1]))

    @staticmethod
    def shift_in(history: jax.Array, obs: jax.Array) -> jax.Array:
        """f32[..., H, D]: the window with obs f32[..., D] appended as the newest, the oldest dropped."""
        return jnp.concatenate([history[..., 1:, :], obs[..., None, :]], axis=-2)

    def reset(self, key: jax.Array) -> AugState:
        s = self.env.reset(key)
        return AugState(env=s, history=self.first_window(s.obs))

    def step(self, state: AugState, action: jax.Array) -> tuple[AugState, jax.Array]:
        """One env step with action f32[5]; returns (next AugState, reward f32[])."""
        reward = self.reward_of(action, state.env.prop)
        s = self.env.step(state.env, self.motion_m(action))
        return AugState(env=s, history=self.shift_in(state.history, s.obs)), reward

    def time_fraction(self, t: jax.Array) -> jax.Array:
        return t.astype(jnp.float32) / self.spec.episode_steps

    def features(self, stats: RunningStats, history: jax.Array, time_fraction: jax.Array,
                 std_floor: float, clip: float) -> jax.Array:
        """Network input f32[..., H*D + 1]: normalised history (flattened) and t / T.

        history: f32[..., H, D] raw observations; time_fraction: f32[...]."""
        h = stats_normalise(stats, history, std_floor, clip)
        flat = h.reshape(h.shape[:-2] + (h.shape[-2] * h.shape[-1],))
        return jnp.concatenate([flat, time_fraction[..., None]], axis=-1)

    @property
    def feature_dim(self) -> int:
        return self.history_len * self.spec.obs_dim + 1

