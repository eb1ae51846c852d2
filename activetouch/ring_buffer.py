"""The one replay buffer: a fixed-capacity ring (FIFO) held as a pytree of arrays.

Used for TD3's transitions (inside its training state: carried through `lax.scan`, vmapped over
seeds, checkpointed like any other array) and for the loop's episodes (`data.write_episodes`,
rows of a `Dataset`). Why not flashbax: it is not installed (house rule: no new packages), and
both need only writes at the head and uniform sampling of the filled rows, ~30 lines of JAX.

`data` is any pytree whose leaves have a leading capacity axis: leaf f32[C, ...].
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class RingBuffer:
    """data: pytree of [C, ...] leaves; insert: i32[] next write row; size: i32[] filled rows (<= C)."""

    data: Any
    insert: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]


def ring_init(example: dict, capacity: int) -> RingBuffer:
    """Empty buffer of `capacity` rows shaped like `example` (one transition, unbatched leaves)."""
    data = jax.tree.map(lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype), example)
    return RingBuffer(data=data, insert=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def ring_at(data, written: int) -> RingBuffer:
    """The ring view of `data` (leaves [C, ...]) after `written` rows were added to it in all."""
    cap = jax.tree.leaves(data)[0].shape[0]
    return RingBuffer(data=data, insert=jnp.int32(written % cap), size=jnp.int32(min(written, cap)))


def ring_add_batch(buffer: RingBuffer, batch) -> RingBuffer:
    """Write B transitions (leaves [B, ...]) at the ring head, overwriting the oldest when full."""
    n = jax.tree.leaves(batch)[0].shape[0]
    cap = buffer.capacity
    if n > cap:
        raise ValueError(f"cannot add {n} transitions to a buffer of capacity {cap}")
    rows = (buffer.insert + jnp.arange(n, dtype=jnp.int32)) % cap
    data = jax.tree.map(lambda d, x: d.at[rows].set(x.astype(d.dtype)), buffer.data, batch)
    return RingBuffer(data=data, insert=(buffer.insert + n) % cap, size=jnp.minimum(buffer.size + n, cap))


def ring_sample(buffer: RingBuffer, key: jax.Array, batch_size: int) -> dict:
    """`batch_size` rows drawn uniformly (with replacement) from the filled part; leaves [batch_size, ...].

    Sampling an empty buffer returns row 0 (zeros); callers only sample once `size >= batch_size`."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: d[idx], buffer.data)
