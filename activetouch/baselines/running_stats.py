"""Running mean / variance of observations (parallel Welford update), for input normalisation.

The raw observations mix radians, newtons and newton-metres; the networks see
clip((obs - mean) / std, +-clip).  Statistics are updated from every collected batch and
applied at network input, so the replay buffer keeps raw observations.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class RunningStats:
    """mean, m2: f32[D] (sum of squared deviations); count: f32[] samples seen."""

    mean: jax.Array
    m2: jax.Array
    count: jax.Array


def stats_init(dim: int) -> RunningStats:
    return RunningStats(mean=jnp.zeros((dim,), jnp.float32), m2=jnp.zeros((dim,), jnp.float32),
                        count=jnp.zeros((), jnp.float32))


def stats_update(stats: RunningStats, x: jax.Array) -> RunningStats:
    """Merge a batch x f32[N, D] into the statistics (Chan et al.'s parallel formula)."""
    n = jnp.asarray(x.shape[0], jnp.float32)
    batch_mean = x.mean(axis=0)
    batch_m2 = ((x - batch_mean[None]) ** 2).sum(axis=0)
    total = stats.count + n
    delta = batch_mean - stats.mean
    mean = stats.mean + delta * (n / total)
    m2 = stats.m2 + batch_m2 + delta ** 2 * (stats.count * n / total)
    return RunningStats(mean=mean, m2=m2, count=total)


def stats_normalise(stats: RunningStats, x: jax.Array, std_floor: float, clip: float) -> jax.Array:
    """x f32[..., D] -> clip((x - mean) / max(std, std_floor), +-clip)."""
    std = jnp.maximum(jnp.sqrt(stats.m2 / jnp.maximum(stats.count, 1.0)), std_floor)
    lead = (1,) * (x.ndim - 1)
    return jnp.clip((x - stats.mean.reshape(lead + (-1,))) / std.reshape(lead + (-1,)), -clip, clip)
