"""Orbax checkpoints of a training run (activetouch.loop.Run): one step per loop iteration.

Each step holds two items:
  "state": a pytree {"train": TrainState (model weights + optax state + counters),
                     "buffer": the replay Dataset, "key": the run's root key data u32[2]}
  "meta":  JSON {"config": LoopConfig as a dict, "counters": ..., "rest_obs": ...}
Restoring needs no pickles: the config is read first, a template of the right shapes is built
from it (`init_params` + `init_train_state` + `empty_buffer`), and the arrays are restored into
it with an explicit sharding (default: the first CPU device), so a checkpoint written on any
device restores on a CPU-only machine.
"""

from __future__ import annotations

import os

import jax
import orbax.checkpoint as ocp


def cpu_sharding() -> jax.sharding.Sharding:
    """A replicated sharding on the first CPU device (a one-device mesh)."""
    mesh = jax.sharding.Mesh(jax.devices("cpu")[:1], ("cpu",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())


class RunCheckpointer:
    """A thin wrapper of `ocp.CheckpointManager` (async saves; `wait()` before reading)."""

    def __init__(self, directory: str, max_to_keep: int = 2):
        self.directory = os.path.abspath(directory)
        self.manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True),
            item_names=("state", "meta"),
        )

    def save(self, step: int, config, train_state, buffer, meta: dict) -> None:
        from activetouch.loop import config_to_dict

        root_key = jax.random.key_data(jax.random.key(config.seed))
        state = {"train": train_state, "buffer": buffer, "key": root_key}
        meta = dict(meta, config=config_to_dict(config), step=int(step))
        self.manager.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                                        meta=ocp.args.JsonSave(meta)))

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def all_steps(self) -> list[int]:
        return list(self.manager.all_steps())

    def restore_meta(self, step: int | None = None) -> dict:
        step = self._step(step)
        return self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]

    def restore_state(self, step: int, template, sharding=None):
        sharding = cpu_sharding() if sharding is None else sharding
        abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), template)
        out = self.manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))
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


def restore_run(directory: str, step: int | None = None, sharding=None):
    """(LoopConfig, TrainState, buffer Dataset, meta dict) of a checkpoint (newest by default),
    arrays placed with `sharding` (default: CPU)."""
    from activetouch.loop import LoopConfig, config_from_dict, empty_buffer
    from activetouch.models import init_params
    from activetouch.train import init_train_state

    ckpt = RunCheckpointer(directory)
    try:
        step = ckpt._step(step)
        meta = ckpt.restore_meta(step)
        config = config_from_dict(LoopConfig, meta["config"])
        with jax.default_device(jax.devices("cpu")[0]):
            params = init_params(jax.random.key(0), config.model)
            template = {"train": init_train_state(params, config.train), "buffer": empty_buffer(config),
                        "key": jax.random.key_data(jax.random.key(0))}
        state = ckpt.restore_state(step, template, sharding)
    finally:
        ckpt.close()
    return config, state["train"], state["buffer"], meta
