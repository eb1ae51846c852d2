"""Data parallelism over devices with `jax.sharding`: one 1-D `Mesh`, `NamedSharding`s and
`jax.shard_map`. The same code runs on 1 device, on N local devices, and on a global mesh over
several processes (`activetouch.distributed`); on one device every function here computes what
its unsharded counterpart computes.

What is split, what is replicated:

- environment batch (`sharded_env`): states and actions f32[B, ...] split over devices along B;
  each device steps its B/D envs with the plain `jax.vmap(env.step)` (shard_map: no communication).
- MPC over many envs (`plan_batch_sharded`): beliefs/keys split along B, each env keeps its K
  candidates on its device (no communication); `params` replicated.
- MPC of one env with many candidates (`plan_sharded`): the K candidates of one plan split over
  devices; the belief rollouts (the whole cost) run on K/D candidates per device, the costs
  f32[K] come back sharded and the argmin over all K is a cross-device reduction that XLA
  inserts. Candidates and simulated worlds are drawn from the same keys as `mpc.plan`, so the
  result equals `mpc.plan(params, belief, key, config)` (to float rounding of the rollouts).
- estimator training (`sharded_train_step`): the batch split along B, parameters and optimiser
  state replicated. The loss is a mean over the GLOBAL batch, so under jit XLA computes per-device
  partial gradients and all-reduces them: the update equals the single-device update on the whole
  batch (gradient averaging, without writing a pmean).

Sizes that are split (B, K, every CEM round) must be divisible by the number of devices; a
ValueError says so before anything compiles.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from activetouch import mpc, train

AXIS = "devices"


# ----------------------------------------------------------------------------------------- mesh


def make_mesh(num_devices: int | None = None, axis_name: str = AXIS, devices=None) -> Mesh:
    """1-D mesh over `devices` (default `jax.devices()`: all devices of all processes), or over
    the first `num_devices` of them (for scaling runs)."""
    devices = list(jax.devices() if devices is None else devices)
    if num_devices is not None:
        if not (isinstance(num_devices, int) and 1 <= num_devices <= len(devices)):
            raise ValueError(f"num_devices must be an int in [1, {len(devices)}], got {num_devices!r}")
        devices = devices[:num_devices]
    return Mesh(np.array(devices), (axis_name,))


def _axis(mesh: Mesh) -> str:
    if len(mesh.axis_names) != 1:
        raise ValueError(f"a 1-D mesh is expected, got axes {mesh.axis_names}")
    return mesh.axis_names[0]


def replicated(mesh: Mesh) -> NamedSharding:
    """Every device holds the whole array (parameters, optimiser state, one belief, keys)."""
    return NamedSharding(mesh, P())


def batch_sharded(mesh: Mesh) -> NamedSharding:
    """Leading axis split over the mesh's devices (env batch, training batch)."""
    return NamedSharding(mesh, P(_axis(mesh)))


def check_divisible(name: str, size: int, mesh: Mesh) -> None:
    """ValueError unless `size` splits evenly over the mesh's devices."""
    d = mesh.devices.size
    if size % d:
        raise ValueError(f"{name}={size} must be divisible by the number of devices ({d})")


# ---------------------------------------------------------------------------- placing pytrees


def _put_leaf(x, sharding: NamedSharding):
    if jax.process_count() == 1 or (isinstance(x, jax.Array) and not x.is_fully_addressable):
        return jax.device_put(x, sharding)  # one process, or already a global array: reshard on device
    if _is_key(x):
        data = _put_leaf(jax.random.key_data(x), sharding)
        return jax.random.wrap_key_data(data, impl=jax.random.key_impl(x))
    host = np.asarray(x)
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def put(tree, sharding: NamedSharding):
    """Places every leaf of `tree` with `sharding` (PRNG key arrays included). One process:
    `jax.device_put`. Several processes: every process passes the same global (host or local)
    values and keeps only its devices' shards (`jax.make_array_from_callback`)."""
    return jax.tree.map(lambda x: _put_leaf(x, sharding), tree)


def replicate(tree, mesh: Mesh):
    """`put(tree, replicated(mesh))`: parameters, optimiser state."""
    return put(tree, replicated(mesh))


def shard_batch(tree, mesh: Mesh, name: str = "batch"):
    """`put(tree, batch_sharded(mesh))` after checking that every leaf's leading axis (the same B
    for all) divides over the devices."""
    sizes = {np.shape(jax.random.key_data(x) if _is_key(x) else x)[0] for x in jax.tree.leaves(tree)}
    if len(sizes) != 1:
        raise ValueError(f"{name}: every leaf needs the same leading (batch) size, got {sorted(sizes)}")
    check_divisible(f"{name} size", sizes.pop(), mesh)
    return put(tree, batch_sharded(mesh))


def _is_key(x) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def to_host(tree):
    """numpy copies of (possibly multi-process) global arrays, the same on every process."""
    from jax.experimental import multihost_utils

    def one(x):
        if _is_key(x):
            x = jax.random.key_data(x)
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(x)

    return jax.tree.map(one, tree)


def _shard_map(fn, mesh: Mesh, in_specs, out_specs):
    """`jax.shard_map` of a per-device function that never communicates. check_vma=False: the
    models' own VJPs (observation Jacobian) mix device-varying and replicated values, which the
    varying-axes checker rejects although every output here is per-device (specs split)."""
    return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)


# ----------------------------------------------------------------------------- environments


def sharded_env(env, mesh: Mesh):
    """Jitted (reset, step, rollout) of an `MjxEnv` over a device-sharded env batch:

        reset(keys[B]) -> State[B]
        step(states State[B], actions f32[B, 3]) -> State[B]
        rollout(states State[B], actions f32[B, T, 3]) -> (State[B], obs f32[B, T, 13])

    B must divide over the devices; inputs are placed by jit (use `shard_batch` to place them
    yourself). Each device runs `jax.vmap` of the env's own function on its B/D envs."""
    spec = P(_axis(mesh))

    def local(fn, n_args):
        mapped = _shard_map(jax.vmap(fn), mesh, (spec,) * n_args, spec)
        jitted = jax.jit(mapped)

        def call(*args):
            b = np.shape(jax.random.key_data(args[0]) if _is_key(args[0]) else jax.tree.leaves(args[0])[0])[0]
            check_divisible("env batch size", b, mesh)
            return jitted(*args)

        return call

    return local(env.reset, 1), local(env.step, 2), local(env.rollout, 2)


# ------------------------------------------------------------------ MPC, env batch sharded


@functools.partial(jax.jit, static_argnames=("config", "mesh"))
def _plan_batch_sharded(params, beliefs, keys, tip_positions, warm_starts, config, mesh):
    spec = P(_axis(mesh))

    def local(params, beliefs, keys, tips, warms):
        return mpc.plan_batch(params, beliefs, keys, config, tip_positions=tips, warm_starts=warms)

    return _shard_map(local, mesh, (P(), spec, spec, spec, spec), spec)(
        params, beliefs, keys, tip_positions, warm_starts
    )


def plan_batch_sharded(params, beliefs, keys, config: mpc.PlanConfig, mesh: Mesh, *, tip_positions=None,
                       warm_starts=None):
    """`mpc.plan_batch` with the B envs split over devices, each env's K candidates on its
    device, `params` replicated. Same arguments and results (leading axis B, sharded)."""
    check_divisible("env batch size (beliefs.mean.shape[0])", np.shape(beliefs.mean)[0], mesh)
    return _plan_batch_sharded(params, beliefs, keys, tip_positions, warm_starts, config, mesh)


# ----------------------------------------------------------- MPC, one env's candidates sharded


def sharded_candidates(mesh: Mesh):
    """A `map_candidates` for `mpc.plan`: the candidates (and, without common random numbers,
    their worlds) split over the mesh's devices, each device vmapping its N/D (shard_map)."""
    spec = P(_axis(mesh))

    def map_candidates(rollout_one, params, belief, candidates, x0, noise, per_candidate_world):
        world = spec if per_candidate_world else P()

        def local(p, b, cands, x, nz):
            return mpc.vmap_candidates(rollout_one, p, b, cands, x, nz, per_candidate_world)

        return _shard_map(local, mesh, (P(), P(), spec, world, world), spec)(params, belief, candidates, x0, noise)

    return map_candidates


def check_plan_sharded(config: mpc.PlanConfig, mesh: Mesh) -> None:
    """ValueError unless every round of K candidates divides over the devices."""
    for r, size in enumerate(config.round_sizes):
        what = "PlanConfig.num_candidates" if len(config.round_sizes) == 1 else f"CEM round {r} size"
        check_divisible(what, size, mesh)


def plan_sharded(params, belief, key, config: mpc.PlanConfig, mesh: Mesh, *, tip_position=None, warm_start=None):
    """`mpc.plan` of ONE env with its K candidates split over the mesh's devices.

    Same arguments (plus `mesh`) and results as `mpc.plan`: (action f32[A], PlanInfo), with
    `info.costs` f32[K] and `info.candidates` f32[K, H, A] sharded along K and the rest
    replicated. Candidates and worlds use `mpc.plan`'s keys, so the action, best index and costs
    equal `mpc.plan`'s (costs to float rounding). Random shooting, warm start, CEM rounds, CRN on
    or off are all supported. Jit with `config` and `mesh` static (`plan_sharded_jit`)."""
    check_plan_sharded(config, mesh)
    return mpc.plan(params, belief, key, config, tip_position=tip_position, warm_start=warm_start,
                    map_candidates=sharded_candidates(mesh))


plan_sharded_jit = jax.jit(plan_sharded, static_argnames=("config", "mesh"))
"""`plan_sharded` compiled with `config` and `mesh` static."""


# --------------------------------------------------------------------------------- training


def sharded_train_step(mesh: Mesh):
    """`train.train_step` jitted with the batch split over devices and the state and key
    replicated: step(state, batch, key) -> (state, metrics), both replicated. The loss is the mean
    over the global batch, so the gradient XLA computes is the all-reduced average of the
    per-device gradients (the compiled program contains the all-reduce; tests check it)."""
    rep, data = replicated(mesh), batch_sharded(mesh)
    jitted = jax.jit(train.train_step, in_shardings=(rep, data, rep), out_shardings=(rep, rep))

    def step(state, batch, key):
        check_divisible("batch size (batch.obs.shape[0])", np.shape(batch.obs)[0], mesh)
        return jitted(state, batch, key)

    step.jitted = jitted  # for .lower(...) (inspecting the compiled program)
    return step


def sharded_train_epoch(mesh: Mesh):
    """`train.train_epoch` with each step's batch split over devices: epoch(state, dataset, key,
    num_steps) -> (state, metrics stacked over steps). The dataset (episodes and stored beliefs)
    and the state are replicated; every step samples its batch exactly as `train.train_epoch`
    does (same keys), then constrains it to the batch sharding, so the steps equal the
    single-device ones."""
    rep, data = replicated(mesh), batch_sharded(mesh)

    def epoch(state, dataset, key, num_steps: int):
        return train._train_epoch(state, dataset, key, num_steps,
                                  place_batch=lambda b: jax.lax.with_sharding_constraint(b, data))

    jitted = jax.jit(epoch, static_argnums=3, in_shardings=(rep, rep, rep), out_shardings=(rep, rep))

    def call(state, dataset, key, num_steps: int):
        check_divisible("TrainConfig.batch_size", state.config.batch_size, mesh)
        return jitted(state, dataset, key, num_steps)

    return call
