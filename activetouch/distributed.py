"""Several processes (one per host), one global mesh: `jax.distributed.initialize` plus a self-check.

    from activetouch import distributed, sharding
    distributed.initialize("10.0.0.1:1234", num_processes=2, process_id=rank)  # before any JAX work
    mesh = sharding.make_mesh()          # all devices of all processes
    params = sharding.replicate(params, mesh)   # every process passes the same values
    action, info = sharding.plan_sharded_jit(params, belief, key, config, mesh)

Every process runs the same program on the same (global) inputs; each keeps only its devices'
shards (`sharding.put` builds global arrays with `jax.make_array_from_callback`). Outputs that are
sharded over other processes' devices are read with `sharding.to_host` (an all-gather).

Check a cluster (or two processes on one machine) with

    python -m activetouch.distributed --coordinator HOST:PORT --num-processes N --process-id I

on every process: it prints one JSON line with the process's view and the results of a tiny
sharded plan and train step; every process must print the same results, equal (to float
rounding) to `selfcheck(make_mesh())` in a single process (what tests/test_distributed.py does).
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np


def initialize(coordinator_address: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, *, local_device_ids=None, cpu_collectives: str | None = "gloo",
               initialization_timeout_s: int = 300) -> None:
    """`jax.distributed.initialize`, first selecting the CPU collectives (`cpu_collectives`:
    "gloo", "mpi" or None to leave JAX's default; GPUs use NCCL whatever this says). Call it once
    per process before any other JAX call. With no address/counts, JAX detects the cluster
    (SLURM, Open MPI, ...)."""
    if cpu_collectives is not None:
        jax.config.update("jax_cpu_collectives_implementation", cpu_collectives)
    jax.distributed.initialize(coordinator_address, num_processes, process_id,
                               local_device_ids=local_device_ids,
                               initialization_timeout=initialization_timeout_s)


def _tiny_problem():
    """A small deterministic model, belief, batch and configs (the same in every process)."""
    from activetouch import data, filter as ekf, models, mpc
    from activetouch.config import ModelConfig, TrainConfig

    config = ModelConfig(latent_dim=8, obs_dim=5, action_dim=3, hidden_dim=16, n_layers=2)
    params = models.init_params(jax.random.key(0), config)
    belief = ekf.initial_belief(params)
    b, length = 4, 3
    k_o, k_a, k_m = jax.random.split(jax.random.key(1), 3)
    batch = data.Batch(
        obs=jax.random.normal(k_o, (b, length, config.obs_dim)),
        actions=0.02 * jax.random.normal(k_a, (b, length, config.action_dim)),
        property=jax.random.uniform(k_m, (b,)),
        belief0=jax.tree.map(lambda x: jnp.broadcast_to(x, (b,) + x.shape), belief),
    )
    plan_config = mpc.PlanConfig(num_candidates=32, horizon=3)
    train_config = TrainConfig(batch_size=b, seq_len=length, learning_rate=1e-2)
    return params, belief, batch, plan_config, train_config


def selfcheck(mesh) -> dict:
    """Tiny sharded plan (32 candidates split over the mesh), env-batch plan (4 envs) and train
    step (batch 4) on `mesh`; results as plain lists (identical on every process)."""
    from activetouch import sharding, train

    params, belief, batch, plan_config, train_config = _tiny_problem()
    key = jax.random.key(2)
    p = sharding.replicate(params, mesh)
    action, info = sharding.plan_sharded_jit(p, sharding.replicate(belief, mesh), sharding.replicate(key, mesh),
                                             plan_config, mesh)
    beliefs = jax.tree.map(lambda x: x[:4], batch.belief0)
    keys = jax.random.split(jax.random.key(3), 4)
    batch_actions, batch_info = sharding.plan_batch_sharded(
        p, sharding.shard_batch(beliefs, mesh), sharding.shard_batch(keys, mesh), plan_config.replace(num_candidates=16),
        mesh)
    state = sharding.replicate(train.init_train_state(params, train_config), mesh)
    new_state, metrics = sharding.sharded_train_step(mesh)(state, sharding.shard_batch(batch, mesh),
                                                          sharding.replicate(jax.random.key(4), mesh))
    host = sharding.to_host((action, info.best_index, info.costs, batch_actions, batch_info.best_cost,
                             jax.tree.leaves(new_state.params), metrics["loss"]))
    action, best_index, costs, batch_actions, batch_best, leaves, loss = host
    return {
        "plan_action": action.tolist(),
        "plan_best_index": int(best_index),
        "plan_costs": costs.tolist(),
        "batch_actions": batch_actions.tolist(),
        "batch_best_costs": batch_best.tolist(),
        "train_params": np.concatenate([np.ravel(x) for x in leaves]).tolist(),
        "train_loss": float(loss),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m activetouch.distributed", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--coordinator", default=None, help="HOST:PORT of process 0 (omit: JAX detects)")
    parser.add_argument("--num-processes", type=int, default=None)
    parser.add_argument("--process-id", type=int, default=None)
    parser.add_argument("--cpu-collectives", default="gloo", help="gloo | mpi | none (JAX default)")
    parser.add_argument("--timeout-s", type=int, default=120, help="initialisation timeout")
    args = parser.parse_args(argv)
    initialize(args.coordinator, args.num_processes, args.process_id,
               cpu_collectives=None if args.cpu_collectives == "none" else args.cpu_collectives,
               initialization_timeout_s=args.timeout_s)
    from activetouch import sharding

    mesh = sharding.make_mesh()
    record = {
        "process_index": jax.process_index(),
        "process_count": jax.process_count(),
        "local_devices": jax.local_device_count(),
        "global_devices": jax.device_count(),
        **selfcheck(mesh),
    }
    print(json.dumps(record), flush=True)
    jax.distributed.shutdown()


if __name__ == "__main__":
    main()
