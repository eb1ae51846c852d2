"""Experience for training the filter: episodes with their stored beliefs, truncated-BPTT batches,
and the belief refresh (paper section 3.3, step 3).

Stored beliefs: with `belief_stride` k, `beliefs.mean[e, j]` is the belief before
`actions[e, j k]` (j = 0 is the prior; with k = 1, j = T is the belief after the last
observation), and sub-sequences start only at multiples of k, initialised from the stored belief
there. Memory: E (T/k + 1) (n+1)^2 floats for the covariances (66 KB per stored step at latent
128 in float32), hence the stride.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from activetouch.config import ModelConfig
from activetouch.filter import Belief, filter_sequence, filter_step, initial_belief
from activetouch.ring_buffer import ring_add_batch, ring_at


@struct.dataclass
class Batch:
    """B sub-sequences of length L: obs f32[B, L, D], actions f32[B, L, A] (obs[:, t] follows
    actions[:, t]), property f32[B] (physical units), belief0: Belief (mean f32[B, n+1],
    cov f32[B, n+1, n+1]), the belief before actions[:, 0]."""

    obs: jax.Array
    actions: jax.Array
    property: jax.Array
    belief0: Belief


@struct.dataclass
class Dataset:
    """E episodes of T steps: obs f32[E, T, D], actions f32[E, T, A], property f32[E] (physical
    units), beliefs: Belief (mean f32[E, S, n+1], cov f32[E, S, n+1, n+1]) with
    S = T // belief_stride + 1 stored steps (static belief_stride, default 1)."""

    obs: jax.Array
    actions: jax.Array
    property: jax.Array
    beliefs: Belief
    belief_stride: int = struct.field(pytree_node=False, default=1)

    @property
    def n_episodes(self) -> int:
        return self.obs.shape[0]

    @property
    def horizon(self) -> int:
        return self.obs.shape[1]


def _check_finite(name: str, x) -> None:
    x = np.asarray(x)
    if not np.all(np.isfinite(x)):
        bad = int(np.size(x) - np.count_nonzero(np.isfinite(x)))
        raise ValueError(f"{name} contains {bad} non-finite value(s) (NaN or inf)")


def _check_shape(name: str, x, shape: tuple) -> None:
    got = tuple(np.shape(x))
    if len(got) != len(shape) or any(s is not None and g != s for g, s in zip(got, shape)):
        want = tuple("?" if s is None else s for s in shape)
        raise ValueError(f"{name} has shape {got}, expected {want}")


def validate_episodes(config: ModelConfig, obs, actions, property_physical) -> None:
    """Host-side check (before any compilation): shapes, finiteness, property inside its range."""
    _check_shape("obs", obs, (None, None, config.obs_dim))
    e, t = np.shape(obs)[:2]
    _check_shape("actions", actions, (e, t, config.action_dim))
    _check_shape("property", property_physical, (e,))
    for name, x in (("obs", obs), ("actions", actions), ("property", property_physical)):
        _check_finite(name, x)
    p = np.asarray(property_physical)
    if np.any(p < config.property_low) or np.any(p > config.property_high):
        raise ValueError(
            f"property values must lie in [{config.property_low}, {config.property_high}] "
            f"(ModelConfig.property_low/high), got min {p.min()} max {p.max()}"
        )


def validate_batch(config: ModelConfig, batch: Batch) -> None:
    """Host-side check of a Batch: shapes and finiteness, naming the bad field."""
    validate_episodes(config, batch.obs, batch.actions, batch.property)
    b = np.shape(batch.obs)[0]
    _check_shape("belief0.mean", batch.belief0.mean, (b, config.state_dim))
    _check_shape("belief0.cov", batch.belief0.cov, (b, config.state_dim, config.state_dim))
    _check_finite("belief0.mean", batch.belief0.mean)
    _check_finite("belief0.cov", batch.belief0.cov)


def episode_beliefs(params, belief0: Belief, actions, obs) -> Belief:
    """Beliefs before every step and after the last: mean f32[T+1, n+1], cov f32[T+1, n+1, n+1]."""
    filtered = filter_sequence(params, belief0, actions, obs)
    return jax.tree.map(lambda b0, bs: jnp.concatenate([b0[None], bs], axis=0), belief0, filtered)


def _replay(params, obs, actions, chunk: int, stride: int) -> Belief:
    belief0 = initial_belief(params)

    def replay_one(x):
        beliefs = episode_beliefs(params, belief0, x[1], x[0])
        return jax.tree.map(lambda b: b[::stride], beliefs)

    return jax.lax.map(replay_one, (obs, actions), batch_size=chunk)


_replay_jit = jax.jit(_replay, static_argnums=(3, 4))


def replay_beliefs(params, obs, actions, chunk: int = 256, belief_stride: int = 1) -> Belief:
    """The filter with `params` replayed over episodes obs f32[E, T, D], actions f32[E, T, A]
    from the prior: Belief(mean f32[E, S, n+1], cov f32[E, S, n+1, n+1]) with S = T // stride + 1.
    Jitted; `chunk` episodes are filtered at once (vmap) to bound memory."""
    return _replay_jit(params, obs, actions, chunk, belief_stride)


def refresh_beliefs(params, dataset: Dataset, chunk: int = 256) -> Dataset:
    """Replay the filter with `params` over every episode (from the prior) and store the beliefs."""
    return dataset.replace(beliefs=replay_beliefs(params, dataset.obs, dataset.actions, chunk, dataset.belief_stride))


def make_dataset(params, obs, actions, property_physical, chunk: int = 256, belief_stride: int = 1) -> Dataset:
    """Validate the episodes and store beliefs filtered with `params` (shapes as in Dataset)."""
    validate_episodes(params.config, obs, actions, property_physical)
    if not (isinstance(belief_stride, int) and belief_stride >= 1):
        raise ValueError(f"belief_stride must be a positive int, got {belief_stride!r}")
    dtype = jnp.dtype(params.config.dtype)
    obs, actions = jnp.asarray(obs, dtype), jnp.asarray(actions, dtype)
    beliefs = _replay_jit(params, obs, actions, chunk, belief_stride)
    return Dataset(
        obs=obs,
        actions=actions,
        property=jnp.asarray(property_physical, dtype),
        beliefs=beliefs,
        belief_stride=belief_stride,
    )


def belief_before(params, actions, obs, start, max_start: int) -> Belief:
    """The filter with `params` replayed from the prior over the first `start` steps of one
    episode (actions f32[T, A], obs f32[T, D]; start: int, may be traced, <= max_start): the
    belief before actions[start]. A masked scan over the first `max_start` steps (static)."""

    def step(belief, inputs):
        t, action, o = inputs
        moved = filter_step(params, belief, action, o)
        return jax.tree.map(lambda new, old: jnp.where(t < start, new, old), moved, belief), None

    steps = (jnp.arange(max_start), actions[:max_start], obs[:max_start])
    return jax.lax.scan(step, initial_belief(params), steps)[0]


def sample_batch(dataset: Dataset, key, batch_size: int, seq_len: int, num_episodes=None,
                 refilter_params=None) -> Batch:
    """Uniformly random episodes and start steps t in [0, T - L] (multiples of belief_stride);
    belief0 = the stored belief at t, or with `refilter_params` the filter with those parameters
    replayed from the prior up to t (`belief_before`: fresh, at the cost of T - L filter steps
    per window). Jittable with batch_size and seq_len static.
    num_episodes: sample only the first rows (an int, may be traced: a partly filled replay
    buffer); None = all E."""
    if seq_len > dataset.horizon:
        raise ValueError(f"seq_len={seq_len} exceeds the episode length T={dataset.horizon}")
    k = dataset.belief_stride
    ke, kt = jax.random.split(key)
    rows = dataset.n_episodes if num_episodes is None else num_episodes
    episode = jax.random.randint(ke, (batch_size,), 0, rows)
    slot = jax.random.randint(kt, (batch_size,), 0, (dataset.horizon - seq_len) // k + 1)
    start = k * slot

    def window(x, e, t):  # x: [E, T(+1), ...] -> [L, ...]
        row = x[e]
        return jax.lax.dynamic_slice_in_dim(row, t, seq_len, axis=0)

    take = jax.vmap(window, in_axes=(None, 0, 0))
    if refilter_params is None:
        belief0 = Belief(mean=dataset.beliefs.mean[episode, slot], cov=dataset.beliefs.cov[episode, slot])
    else:
        replay = jax.vmap(belief_before, in_axes=(None, 0, 0, 0, None))
        max_start = dataset.horizon - seq_len
        belief0 = replay(refilter_params, dataset.actions[episode], dataset.obs[episode], start, max_start)
    return Batch(
        obs=take(dataset.obs, episode, start),
        actions=take(dataset.actions, episode, start),
        property=dataset.property[episode],
        belief0=belief0,
    )


# ------------------------------------------------------------------------------------------------
# The loop's replay buffer: a Dataset filled FIFO with collected episodes


def buffer_shapes(config) -> dict[str, tuple[int, ...]]:
    """Shapes of the replay buffer's arrays: obs, actions, property, belief mean and cov."""
    c, E, T = config.model, config.buffer_episodes, config.horizon
    n1 = c.state_dim
    return {"obs": (E, T, c.obs_dim), "actions": (E, T, c.action_dim), "property": (E,),
            "mean": (E, T + 1, n1), "cov": (E, T + 1, n1, n1)}


def empty_buffer(config) -> Dataset:
    """A Dataset of `buffer_episodes` zero rows (filled FIFO; `filled` rows are valid)."""
    z = {k: jnp.zeros(shape, jnp.float32) for k, shape in buffer_shapes(config).items()}
    return Dataset(obs=z["obs"], actions=z["actions"], property=z["property"],
                   beliefs=Belief(mean=z["mean"], cov=z["cov"]))


def write_episodes(buffer: Dataset, episodes, cursor: int) -> tuple[Dataset, int, int]:
    """Writes the FINITE episodes at the ring's head (activetouch.ring_buffer): rows cursor,
    cursor+1, ... (mod capacity), where `cursor` episodes were written before.
    Returns (buffer, new cursor, number written)."""
    keep = np.flatnonzero(episodes.finite)
    if keep.size == 0:
        return buffer, cursor, 0
    rows = Dataset(obs=episodes.obs[keep], actions=episodes.actions[keep], property=episodes.prop[keep],
                   beliefs=Belief(mean=episodes.mean[keep], cov=episodes.cov[keep]))
    return ring_add_batch(ring_at(buffer, cursor), rows).data, cursor + int(keep.size), int(keep.size)
