"""Synthetic systems with a hidden constant property, for tests and for developing the planner
before the simulated world exists.

- `LinearGaussianModel`: a known linear-Gaussian system s' = A s + B a + g m + q, o = C s + r.
  It provides the filters' model interface (`linearise_dynamics`, `linearise_observation`,
  `transition`, `emission`, `config`), so `activetouch.filter` runs on it exactly as on learned params; on it the EKF is
  an exact Kalman filter.
- `PushedBlock`: a 1-D block of unknown mass pushed by a known force profile through viscous and
  (smoothed) Coulomb friction, observed through noisy position and force. Nonlinear in the mass;
  used by the end-to-end learning test.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from activetouch.config import ModelConfig


@struct.dataclass
class LinearGaussianModel:
    """s' = A s + B a + g m + diag(q_std) w,  o = C s + diag(r_std) v  (m normalised, constant).

    a_mat f[n,n], b_mat f[n,A], g f[n], c_mat f[D,n], q_std f[n], r_std f[D]."""

    a_mat: jax.Array
    b_mat: jax.Array
    g: jax.Array
    c_mat: jax.Array
    q_std: jax.Array
    r_std: jax.Array
    config: ModelConfig = struct.field(pytree_node=False)

    def linearise_dynamics(self, s, m, a):
        s_next = self.a_mat @ s + self.b_mat @ a + self.g * m
        return s_next, self.a_mat, self.g, self.q_std

    def linearise_observation(self, s):
        return self.c_mat @ s, self.c_mat, self.r_std

    def transition(self, s, m, a):
        return self.a_mat @ s + self.b_mat @ a + self.g * m, self.q_std

    def emission(self, s):
        return self.c_mat @ s, self.r_std


def random_linear_model(
    seed: int, latent_dim: int = 4, obs_dim: int = 3, action_dim: int = 2, dtype=np.float64,
    **config_overrides,
) -> LinearGaussianModel:
    """A random stable system (spectral radius 0.9) whose observations depend on m through g."""
    rng = np.random.default_rng(seed)
    n, d, k = latent_dim, obs_dim, action_dim
    a = rng.normal(size=(n, n))
    a = 0.9 * a / np.max(np.abs(np.linalg.eigvals(a)))
    config = ModelConfig(
        latent_dim=n, obs_dim=d, action_dim=k, dtype=np.dtype(dtype).name, **config_overrides
    )
    arr = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return LinearGaussianModel(
        a_mat=arr(a),
        b_mat=arr(rng.normal(size=(n, k))),
        g=arr(rng.normal(size=(n,))),
        c_mat=arr(rng.normal(size=(d, n))),
        q_std=arr(rng.uniform(0.05, 0.2, size=(n,))),
        r_std=arr(rng.uniform(0.1, 0.3, size=(d,))),
        config=config,
    )


def simulate_linear(model: LinearGaussianModel, key, m, actions):
    """Sample one episode from s_0 = 0. m: normalised property f[]; actions f[T, A] -> obs f[T, D]."""
    n = model.a_mat.shape[0]

    def step(s, inputs):
        a, k = inputs
        kq, kr = jax.random.split(k)
        s = model.a_mat @ s + model.b_mat @ a + model.g * m
        s = s + model.q_std * jax.random.normal(kq, (n,), s.dtype)
        o = model.c_mat @ s + model.r_std * jax.random.normal(kr, model.r_std.shape, s.dtype)
        return s, o

    keys = jax.random.split(key, actions.shape[0])
    _, obs = jax.lax.scan(step, jnp.zeros((n,), model.a_mat.dtype), (actions, keys))
    return obs


@dataclass(frozen=True)
class PushedBlock:
    """1-D block of mass m_kg in [mass_low_kg, mass_high_kg] pushed by a known force.

    v' = v + dt (F - c v - mu m g tanh(v / v_smooth)) / m + noise,  x' = x + dt v'.
    Action: the applied force F_N f[1] (a smooth random profile per episode, >= 0).
    Observation: [x_m + noise, F_N + noise] f[2] (position and the wrist force sensor).
    """

    dt_s: float = 0.05
    horizon: int = 20
    mass_low_kg: float = 0.5
    mass_high_kg: float = 2.0
    viscous_Ns_per_m: float = 0.5
    coulomb_mu: float = 0.1
    v_smooth_m_per_s: float = 0.05
    gravity_m_per_s2: float = 9.81
    force_mean_N: float = 2.0
    force_amp_N: float = 1.5
    velocity_noise_m_per_s: float = 0.005
    position_noise_m: float = 0.01
    force_noise_N: float = 0.05

    obs_dim: int = 2
    action_dim: int = 1

    def model_config(self, latent_dim: int = 8, hidden_dim: int = 32, n_layers: int = 2, **kw) -> ModelConfig:
        """A small ModelConfig sized for this system (property = mass in kg)."""
        return ModelConfig(
            latent_dim=latent_dim,
            obs_dim=self.obs_dim,
            action_dim=self.action_dim,
            hidden_dim=hidden_dim,
            n_layers=n_layers,
            property_low=self.mass_low_kg,
            property_high=self.mass_high_kg,
            **kw,
        )

    def force_profile(self, key) -> jax.Array:
        """A random smooth force profile F_N f[T, 1] (a sum of two sines, clipped at 0)."""
        k1, k2, k3 = jax.random.split(key, 3)
        t = jnp.arange(self.horizon) * self.dt_s
        freq_hz = jax.random.uniform(k1, (2,), minval=0.3, maxval=2.0)
        phase = jax.random.uniform(k2, (2,), minval=0.0, maxval=2 * jnp.pi)
        amp = self.force_amp_N * jax.random.uniform(k3, (2,), minval=0.3, maxval=1.0)
        wave = jnp.sum(amp[None, :] * jnp.sin(2 * jnp.pi * freq_hz[None, :] * t[:, None] + phase[None, :]), axis=1)
        return jnp.maximum(self.force_mean_N + wave, 0.0)[:, None]

    def simulate(self, key, mass_kg, forces_N) -> jax.Array:
        """One episode from rest at x = 0: mass_kg f[], forces_N f[T, 1] -> obs f[T, 2]."""

        def step(xv, inputs):
            force, k = inputs
            kv, ko = jax.random.split(k)
            x, v = xv[0], xv[1]
            friction = self.viscous_Ns_per_m * v + self.coulomb_mu * mass_kg * self.gravity_m_per_s2 * jnp.tanh(
                v / self.v_smooth_m_per_s
            )
            v = v + self.dt_s * (force[0] - friction) / mass_kg
            v = v + self.velocity_noise_m_per_s * jax.random.normal(kv, ())
            x = x + self.dt_s * v
            noise = jax.random.normal(ko, (2,)) * jnp.array([self.position_noise_m, self.force_noise_N])
            obs = jnp.stack([x, force[0]]) + noise
            return jnp.stack([x, v]), obs

        keys = jax.random.split(key, forces_N.shape[0])
        _, obs = jax.lax.scan(step, jnp.zeros((2,)), (forces_N, keys))
        return obs

    def sample_episodes(self, key, n_episodes: int):
        """n_episodes episodes with uniform random masses: (obs f[E,T,2], forces f[E,T,1], mass_kg f[E])."""
        km, kf, ks = jax.random.split(key, 3)
        mass = jax.random.uniform(km, (n_episodes,), minval=self.mass_low_kg, maxval=self.mass_high_kg)
        forces = jax.vmap(self.force_profile)(jax.random.split(kf, n_episodes))
        obs = jax.vmap(self.simulate)(jax.random.split(ks, n_episodes), mass, forces)
        return obs, forces, mass
