"""The fixed feature map through which observations enter the filter, and its inverse for the force.

    features = asinh((obs - rest) / OBS_SCALE)        obs f32[..., 13], rest the reset observation

OBS_SCALE per block: 7 joint angles (0.1 rad), 3 forces (5 N), 3 torques (0.5 N m), so that contact
forces of hundreds of newtons stay O(1) for the learned observation model.
"""

from __future__ import annotations

import jax.numpy as jnp

OBS_SCALE = (0.1,) * 7 + (5.0,) * 3 + (0.5,) * 3
FORCE = slice(7, 10)  # feature indices of the wrist force (N before the map)


def obs_features(obs, rest):
    """f32[..., 13] -> f32[..., 13]: asinh((obs - rest) / OBS_SCALE)."""
    obs = jnp.asarray(obs, jnp.float32)
    scale = jnp.broadcast_to(jnp.asarray(OBS_SCALE, jnp.float32), obs.shape)
    return jnp.arcsinh((obs - jnp.broadcast_to(rest, obs.shape)) / scale)


def force_change_n(features):
    """f32[..., D >= 10] features -> f32[...]: |F - F_rest| (N), the wrist force's change from its
    reading at reset, the feature map undone (columns after the first 13 are ignored)."""
    force = jnp.sinh(jnp.asarray(features, jnp.float32)[..., FORCE])
    return jnp.linalg.norm(force * jnp.broadcast_to(jnp.asarray(OBS_SCALE[FORCE], jnp.float32), force.shape), axis=-1)


def is_free_space(features, force_n: float):
    """f32[..., D >= 10] features -> bool[...]: the wrist feels no force, |F - F_rest| < force_n
    (N; LossConfig.free_space_force_n)."""
    return force_change_n(features) < force_n
