"""A synthetic "contact zone" world for testing information-gathering planners.

State s = [p_x, p_y, p_z, f]: the fingertip position p (metres) and a force reading f. The tip
integrates the action (p' = p + a). Beyond a wall at x = wall_x_m the finger touches an object
and the force reads the hidden property: f' = g(p'_x) * gain * m with a smooth contact indicator
g(x) = sigmoid((x - wall_x_m) / width_m). Away from the wall f' ~ 0 whatever m is, so the
property is observable only through actions that move the tip into the zone. Observation
o = s + noise.

It implements the same interface as the learned model (`config`, `linearise_dynamics`,
`linearise_observation`, the one `activetouch.filter` uses), with exact analytic Jacobians, so
the planner and the filter run on it through exactly the code path they use for the learned
GRU; and since the information-optimal behaviour is known (go to the wall), a planner that does
not find it is wrong.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from activetouch.config import ModelConfig


@struct.dataclass
class ContactZoneModel:
    """Analytic contact-zone system (see module doc). All lengths in metres, m normalised."""

    wall_x_m: float = 0.12
    width_m: float = 0.01
    gain: float = 1.0  # force per unit (normalised) property at full contact
    position_std_m: float = 0.002  # process std of the tip position
    force_std: float = 0.01  # process std of the force state
    obs_position_std_m: float = 0.005
    obs_force_std: float = 0.05
    config: ModelConfig = struct.field(
        pytree_node=False,
        default=ModelConfig(
            latent_dim=4, obs_dim=4, action_dim=3, property_eps=1e-3, init_property_std=0.3,
            init_state_std=0.01, cov_jitter=1e-9,
        ),
    )

    def _contact(self, x):
        g = jax.nn.sigmoid((x - self.wall_x_m) / self.width_m)
        return g, g * (1.0 - g) / self.width_m

    def dynamics(self, s, m, a):
        p = s[:3] + a
        g, _ = self._contact(p[0])
        return jnp.concatenate([p, jnp.reshape(g * self.gain * m, (1,))])

    def linearise_dynamics(self, s, m, a):
        """(s_next f32[4], F_s f32[4,4], F_m f32[4], process_std f32[4])."""
        s_next = self.dynamics(s, m, a)
        g, dg = self._contact(s[0] + a[0])
        f_s = jnp.zeros((4, 4), s.dtype).at[:3, :3].set(jnp.eye(3, dtype=s.dtype))
        f_s = f_s.at[3, 0].set(dg * self.gain * m)
        f_m = jnp.zeros((4,), s.dtype).at[3].set(g * self.gain)
        q_std = jnp.array([self.position_std_m] * 3 + [self.force_std], s.dtype)
        return s_next, f_s, f_m, q_std

    def linearise_observation(self, s):
        """(o f32[4], H f32[4,4], obs_std f32[4])."""
        r_std = jnp.array([self.obs_position_std_m] * 3 + [self.obs_force_std], s.dtype)
        return s, jnp.eye(4, dtype=s.dtype), r_std

    def initial_belief_mean_std(self, tip_position, property_mean: float = 0.5):
        """(mean f32[5], std f32[5]) of a prior that knows the tip (to init_state_std) and not m."""
        c = self.config
        mean = jnp.concatenate([tip_position, jnp.zeros((1,)), jnp.full((1,), property_mean)])
        std = jnp.array([c.init_state_std] * 4 + [c.init_property_std])
        return mean, std


def simulate_step(model: ContactZoneModel, key, s, m, a):
    """The true world: (s' f32[4], o' f32[4]) with the model's own noise, m constant."""
    k_w, k_v = jax.random.split(key)
    s_mean, _, _, q_std = model.linearise_dynamics(s, m, a)
    s_next = s_mean + q_std * jax.random.normal(k_w, s.shape, s.dtype)
    o_mean, _, r_std = model.linearise_observation(s_next)
    return s_next, o_mean + r_std * jax.random.normal(k_v, o_mean.shape, s.dtype)


def run_episode(model: ContactZoneModel, key, m_true, tip0, num_steps: int, policy, policy_state):
    """Closed loop on the true world with the EKF (`activetouch.filter`) in the loop.

    policy(policy_state, belief, key) -> (action f32[3], policy_state). m_true: f32[] normalised;
    tip0: f32[3]. Returns (tips f32[T, 3], property std f32[T] (normalised), property mean f32[T]),
    after each of the T steps. One `lax.scan`; vmap over keys / m_true for batches.
    """
    from activetouch import filter as ekf

    mean, std = model.initial_belief_mean_std(tip0)
    belief = ekf.Belief(mean=mean, cov=jnp.diag(std * std))
    s0 = jnp.concatenate([tip0, jnp.zeros((1,))])

    def step(carry, k):
        s, b, ps = carry
        k_pol, k_world = jax.random.split(k)
        action, ps = policy(ps, b, k_pol)
        s, o = simulate_step(model, k_world, s, m_true, action)
        b = ekf.filter_step(model, b, action, o)
        return (s, b, ps), (s[:3], jnp.sqrt(b.cov[-1, -1]), b.mean[-1])

    _, (tips, sigma, mu) = jax.lax.scan(step, (s0, belief, policy_state), jax.random.split(key, num_steps))
    return tips, sigma, mu
