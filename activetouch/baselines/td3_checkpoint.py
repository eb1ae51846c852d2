"""Orbax checkpoints of a TD3 training state (networks, optimisers, replay buffer, envs, keys).

Typed PRNG keys are stored as their raw uint32 data and re-wrapped on restore; restoring needs a
template state of the same config (`TD3(env, config).init(any_key)`), whose shapes and dtypes
are used.  One checkpoint step per evaluation (step = env steps).
"""

from __future__ import annotations

import os

import jax
import orbax.checkpoint as ocp


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _to_savable(state):
    return jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, state)


def save_td3_state(directory: str, env_steps: int, state, max_to_keep: int = 1) -> None:
    """Write `state` as checkpoint step `env_steps` in `directory` (blocking)."""
    with ocp.CheckpointManager(os.path.abspath(directory),
                               options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)) as mgr:
        mgr.save(env_steps, args=ocp.args.StandardSave(_to_savable(state)))
        mgr.wait_until_finished()


def restore_td3_state(directory: str, template, step: int | None = None):
    """(env_steps, state) of the newest (or given) checkpoint, shaped like `template`."""
    with ocp.CheckpointManager(os.path.abspath(directory)) as mgr:
        step = mgr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no td3 checkpoint in {directory}")
        abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), _to_savable(template))
        raw = mgr.restore(step, args=ocp.args.StandardRestore(abstract))
    leaves, treedef = jax.tree.flatten(template)
    restored = treedef.flatten_up_to(raw)
    out = [jax.random.wrap_key_data(r, impl=jax.random.key_impl(t)) if _is_key(t) else r
           for r, t in zip(restored, leaves)]
    return step, jax.tree.unflatten(treedef, out)
