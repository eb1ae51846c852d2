"""Fully connected actor and twin critics as plain pytrees of weights (lists of {w, b}).

Plain pytrees (rather than NNX modules) because the whole TD3 state is vmapped over seeds and
carried through `lax.scan`; a list of arrays needs no split/merge.  ReLU hidden layers.

Shapes: features f32[..., F]; actor output f32[..., A] in [-1, 1] (tanh); critic output f32[...].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Params = list  # [{"w": f32[in, out], "b": f32[out]}, ...]


def mlp_init(key: jax.Array, sizes: tuple[int, ...], last_scale: float = 1.0) -> Params:
    """Weights of an MLP with layer widths `sizes` (input first).  LeCun-normal kernels, zero
    biases; the last kernel is multiplied by `last_scale` (small outputs at initialisation)."""
    keys = jax.random.split(key, len(sizes) - 1)
    init = jax.nn.initializers.lecun_normal()
    layers = []
    for i, (k, n_in, n_out) in enumerate(zip(keys, sizes[:-1], sizes[1:])):
        w = init(k, (n_in, n_out), jnp.float32)
        if i == len(sizes) - 2:
            w = w * last_scale
        layers.append({"w": w, "b": jnp.zeros((n_out,), jnp.float32)})
    return layers


def mlp_apply(params: Params, x: jax.Array) -> jax.Array:
    """x f32[..., in] -> f32[..., out]; ReLU between layers, linear output."""
    lead = (1,) * (x.ndim - 1)  # explicit broadcast of the bias (rank promotion may be 'raise')
    for layer in params[:-1]:
        x = jax.nn.relu(x @ layer["w"] + layer["b"].reshape(lead + (-1,)))
    return x @ params[-1]["w"] + params[-1]["b"].reshape(lead + (-1,))


def actor_init(key: jax.Array, feature_dim: int, action_dim: int, hidden: tuple[int, ...]) -> Params:
    return mlp_init(key, (feature_dim, *hidden, action_dim), last_scale=0.1)


def actor_apply(params: Params, features: jax.Array) -> jax.Array:
    """Deterministic policy: features f32[..., F] -> action f32[..., A] in [-1, 1]."""
    return jnp.tanh(mlp_apply(params, features))


def twin_critic_init(key: jax.Array, feature_dim: int, action_dim: int, hidden: tuple[int, ...]) -> Params:
    """Two independent critics stacked on a leading axis of size 2 (leaves [2, ...])."""
    return jax.vmap(lambda k: mlp_init(k, (feature_dim + action_dim, *hidden, 1)))(jax.random.split(key, 2))


def twin_critic_apply(params: Params, features: jax.Array, action: jax.Array) -> jax.Array:
    """(features f32[..., F], action f32[..., A]) -> Q-values f32[2, ...] of both critics."""
    x = jnp.concatenate([features, action], axis=-1)
    return jax.vmap(lambda p: mlp_apply(p, x)[..., 0])(params)
