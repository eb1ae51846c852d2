"""Orbax checkpoints of a training run (activetouch.loop.Run): one step per loop iteration.

Each step holds two items:
  "state": a pytree {"train": TrainState (model weights + optax state + counters),
                     "episodes": the replay buffer's obs / actions / property,
                     "beliefs": its stored beliefs, ONLY when they are not derivable,
                     "key": the run's root key data u32[2]}
  "meta":  JSON {"config": LoopConfig as a dict, "counters": ..., "rest_obs": ...,
                 "beliefs_saved": bool}
The stored beliefs are the bulk of a run (E (T+1) (n+1)^2 floats: 3.5 GB at latent 128 with 1024
episodes of 50 steps). After an iteration that refreshed them they are a pure function of the
saved weights and episodes (`data.refresh_beliefs` replays the filter from the prior), so they
are not written and are recomputed on restore (bit-identical on the same kind of device); an
empty buffer's are zeros. Only an iteration that skipped the refresh (refresh_every > 1) saves them.

Restoring needs no pickles: the config is read first, a template of the right shapes is built
from it (`init_params` + `init_train_state` + the buffer's shapes), and the arrays are restored
into it with an explicit sharding (default: the first CPU device), so a checkpoint written on
any device restores on a CPU-only machine.
"""

from __future__ import annotations

import os

import jax
import orbax.checkpoint as ocp


def cpu_sharding() -> jax.sharding.Sharding:
    """The first CPU device. A single-device sharding, like `default_sharding` on a CPU-only
    machine, so that an evaluation's programs have the same HLO as the run's (jit keys its cache
    on the arguments' shardings; the persistent compilation cache, on the HLO)."""
    return jax.sharding.SingleDeviceSharding(jax.devices("cpu")[0])


def default_sharding() -> jax.sharding.Sharding:
    """The default device, where this process puts new arrays (e.g. the GPU it trains on)."""
    return jax.numpy.zeros(()).sharding


def holds_checkpoint(run_dir: str) -> bool:
    """Whether the run directory `run_dir` holds at least one checkpoint (its checkpoints/ folder
    exists and is not empty); reads no file."""
    ckpt_dir = os.path.join(run_dir, "checkpoints")
    return os.path.isdir(ckpt_dir) and bool(os.listdir(ckpt_dir))


class RunCheckpointer:
    """A thin wrapper of `ocp.CheckpointManager` (async saves; `wait()` before reading)."""

    def __init__(self, directory: str, max_to_keep: int = 2):
        self.directory = os.path.abspath(directory)
        self.manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True),
            item_names=("state", "meta"),
        )

    def save(self, step: int, config, train_state, buffer, meta: dict, beliefs_derivable: bool) -> None:
        """beliefs_derivable: the buffer's beliefs equal `refresh_beliefs(train_state.params, buffer)`
        (or are all zero for an empty buffer): they are then left out (module doc)."""
        from activetouch.loop_config import config_to_dict

        root_key = jax.random.key_data(jax.random.key(config.seed))
        state = {"train": train_state, "episodes": _episodes_of(buffer), "key": root_key}
        if not beliefs_derivable:
            state["beliefs"] = buffer.beliefs
        meta = dict(meta, config=config_to_dict(config), step=int(step), beliefs_saved=not beliefs_derivable)
        self.manager.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                                        meta=ocp.args.JsonSave(meta)))

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def all_steps(self) -> list[int]:
        return list(self.manager.all_steps())

    def restore_meta(self, step: int | None = None) -> dict:
        step = self._step(step)
        return self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]

    def restore_state(self, step: int, template, sharding=None, partial: bool = False):
        """The arrays of `template`'s structure; `partial`: the checkpoint may hold more (left unread)."""
        sharding = cpu_sharding() if sharding is None else sharding
        abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), template)
        if partial:
            restore = ocp.args.PyTreeRestore(item=abstract, partial_restore=True,
                                             restore_args=ocp.checkpoint_utils.construct_restore_args(abstract))
        else:
            restore = ocp.args.StandardRestore(abstract)
        out = self.manager.restore(step, args=ocp.args.Composite(state=restore))
        return out["state"]

    def _step(self, step):
        self.manager.wait_until_finished()
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        if step not in self.all_steps():
            raise FileNotFoundError(f"no checkpoint step {step} in {self.directory}; have {self.all_steps()}")
        return step

    def wait(self) -> None:
        self.manager.wait_until_finished()

    def close(self) -> None:
        self.manager.close()


def _episodes_of(buffer) -> dict:
    return {"obs": buffer.obs, "actions": buffer.actions, "property": buffer.property}


def restore_run(directory: str, step: int | None = None, sharding=None, with_buffer: bool = True):
    """(LoopConfig, TrainState, buffer Dataset or None, meta dict) of a checkpoint (newest by
    default), arrays placed with `sharding` (default: CPU). Beliefs that were not saved are
    recomputed (module doc); `with_buffer=False` (evaluation only) restores no buffer at all."""
    from activetouch.data import Dataset, replay_beliefs
    from activetouch.filter import Belief
    from activetouch.data import buffer_shapes
    from activetouch.loop_config import LoopConfig, config_from_dict
    from activetouch.models import init_params
    from activetouch.train import init_train_state

    ckpt = RunCheckpointer(directory)
    try:
        step = ckpt._step(step)
        meta = ckpt.restore_meta(step)
        config = config_from_dict(LoopConfig, meta["config"])
        shapes = buffer_shapes(config)
        with jax.default_device(jax.devices("cpu")[0]):
            params = init_params(jax.random.key(0), config.model)
            template = {"train": init_train_state(params, config.train),
                        "key": jax.random.key_data(jax.random.key(0))}
        spec = lambda shape: jax.ShapeDtypeStruct(shape, jax.numpy.float32)  # noqa: E731
        if with_buffer:
            template["episodes"] = {k: spec(shapes[k]) for k in ("obs", "actions", "property")}
            if meta.get("beliefs_saved", True):
                template["beliefs"] = Belief(mean=spec(shapes["mean"]), cov=spec(shapes["cov"]))
        state = ckpt.restore_state(step, template, sharding, partial=not with_buffer)
    finally:
        ckpt.close()
    if not with_buffer:
        return config, state["train"], None, meta
    ep = state["episodes"]
    if "beliefs" in state:
        beliefs = state["beliefs"]
    elif meta["counters"]["cursor"] == 0:  # nothing collected yet: the empty buffer's zeros
        sharding = cpu_sharding() if sharding is None else sharding
        zeros = lambda k: jax.device_put(jax.numpy.zeros(shapes[k], jax.numpy.float32), sharding)  # noqa: E731
        beliefs = Belief(mean=zeros("mean"), cov=zeros("cov"))
    else:  # the refresh that ended the saved iteration, replayed with the saved weights
        chunk = min(config.train.refresh_chunk, config.buffer_episodes)
        beliefs = replay_beliefs(state["train"].params, ep["obs"], ep["actions"], chunk)
    buffer = Dataset(obs=ep["obs"], actions=ep["actions"], property=ep["property"], beliefs=beliefs)
    return config, state["train"], buffer, meta
