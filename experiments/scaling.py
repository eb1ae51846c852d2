"""Weak and strong scaling over devices of the sharded planner and environments (activetouch.sharding).

For every device count d in --devices (those above jax.device_count() are skipped, with a record
saying so), on a mesh of the first d devices:

  plan        one env, K candidates split over devices (`sharding.plan_sharded`):
              weak = K = d * --k-per-device,  strong = K = --k-total
  plan_batch  B envs split over devices, each env's --batch-k candidates local
              (`sharding.plan_batch_sharded`): weak = B = d * --envs-per-device, strong = B = --envs-total
  env         B MJX envs split over devices, a --env-steps step rollout (`sharding.sharded_env`):
              weak/strong as for plan_batch; throughput in env steps/s

One JSON line per (what, scaling, d): ms_median / ms_min over --repeats compiled calls (fresh key
each call, compile excluded and given as compile_s), throughput (candidates/s or env steps/s) and
efficiency against d = 1 of the same series (weak: t_1 / t_d; strong: t_1 / (d t_d); 1 is
perfect). Timings include nothing but the device work (block_until_ready). compile_s is the first
call's time; it is near 0 where an earlier record already compiled the same shapes (e.g. strong
scaling at d devices after weak scaling with the same total size).

    python experiments/scaling.py                                 # GPU sizes (paper model)
    XLA_FLAGS=--xla_force_host_platform_device_count=4 JAX_PLATFORMS=cpu \\
      python experiments/scaling.py --devices 1 2 4 --latent-dim 16 --hidden-dim 16 \\
      --k-per-device 64 --k-total 256 --envs-per-device 2 --envs-total 8 --batch-k 16 --env-steps 5 --repeats 3

On the CPU the forced "devices" share the same cores, so CPU numbers show overheads, not speed-up.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

WHATS = ("plan", "plan_batch", "env")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--what", nargs="+", choices=WHATS, default=list(WHATS))
    parser.add_argument("--scaling", nargs="+", choices=("weak", "strong"), default=["weak", "strong"])
    parser.add_argument("--latent-dim", type=int, default=128)
    parser.add_argument("--hidden-dim", type=int, default=128)
    parser.add_argument("--horizon", type=int, default=10)
    parser.add_argument("--k-per-device", type=int, default=2048, help="plan, weak: candidates per device")
    parser.add_argument("--k-total", type=int, default=16384, help="plan, strong: candidates in all")
    parser.add_argument("--batch-k", type=int, default=256, help="plan_batch: candidates per env")
    parser.add_argument("--envs-per-device", type=int, default=64, help="plan_batch/env, weak")
    parser.add_argument("--envs-total", type=int, default=512, help="plan_batch/env, strong")
    parser.add_argument("--env-steps", type=int, default=50, help="env: steps per timed rollout")
    parser.add_argument("--task", default="height")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)


def _device_info() -> dict:
    dev = jax.devices()[0]
    return {"platform": dev.platform, "device_kind": getattr(dev, "device_kind", ""),
            "available_devices": jax.device_count(), "jax": jax.__version__, "python": platform.python_version()}


def _time(fn, make_inputs, repeats: int) -> dict:
    """compile_s of the first call, then ms over `repeats` calls with fresh inputs."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*make_inputs(0)))
    compile_s = time.perf_counter() - t0
    ms = []
    for i in range(1, repeats + 1):
        inputs = make_inputs(i)
        jax.block_until_ready(inputs)
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*inputs))
        ms.append(1e3 * (time.perf_counter() - t0))
    return {"ms_median": statistics.median(ms), "ms_min": min(ms), "compile_s": compile_s}


def _model(args):
    from activetouch import filter as ekf
    from activetouch import models
    from activetouch.config import ModelConfig

    config = ModelConfig(latent_dim=args.latent_dim, hidden_dim=args.hidden_dim)
    params = models.init_params(jax.random.key(args.seed), config)
    return params, ekf.initial_belief(params)


def _plan_case(args, mesh, size: int):
    from activetouch import mpc, sharding

    params, belief = _model(args)
    config = mpc.PlanConfig(num_candidates=size, horizon=args.horizon)
    params, belief = sharding.replicate(params, mesh), sharding.replicate(belief, mesh)

    def make_inputs(i):
        return (params, belief, sharding.replicate(jax.random.key(1000 + i), mesh))

    fn = lambda p, b, k: sharding.plan_sharded_jit(p, b, k, config, mesh)  # noqa: E731
    return fn, make_inputs, {"k_total": size, "k_per_device": size // mesh.devices.size}, size


def _plan_batch_case(args, mesh, size: int):
    from activetouch import mpc, sharding

    params, belief = _model(args)
    config = mpc.PlanConfig(num_candidates=args.batch_k, horizon=args.horizon)
    params = sharding.replicate(params, mesh)
    beliefs = sharding.shard_batch(jax.tree.map(lambda x: jnp.broadcast_to(x, (size,) + x.shape), belief), mesh)

    def make_inputs(i):
        return (params, beliefs, sharding.shard_batch(jax.random.split(jax.random.key(1000 + i), size), mesh))

    fn = lambda p, b, k: sharding.plan_batch_sharded(p, b, k, config, mesh)  # noqa: E731
    extra = {"envs_total": size, "envs_per_device": size // mesh.devices.size, "k_per_env": args.batch_k}
    return fn, make_inputs, extra, size * args.batch_k


def _env_case(args, mesh, size: int):
    import envs_mjx

    from activetouch import sharding

    env = envs_mjx.make(args.task, backend="mjx")
    reset, _, rollout = sharding.sharded_env(env, mesh)
    states = reset(sharding.shard_batch(jax.random.split(jax.random.key(args.seed), size), mesh))

    def make_inputs(i):
        actions = 0.01 * jax.random.normal(jax.random.key(1000 + i), (size, args.env_steps, 3))
        return (states, sharding.shard_batch(actions, mesh))

    extra = {"envs_total": size, "envs_per_device": size // mesh.devices.size, "env_steps": args.env_steps,
             "task": args.task}
    return rollout, make_inputs, extra, size * args.env_steps


CASES = {"plan": _plan_case, "plan_batch": _plan_batch_case, "env": _env_case}


def _size(args, what: str, scaling: str, d: int) -> int:
    if what == "plan":
        return d * args.k_per_device if scaling == "weak" else args.k_total
    return d * args.envs_per_device if scaling == "weak" else args.envs_total


def run(args) -> list[dict]:
    from activetouch import sharding

    info = _device_info()
    records = []
    for what in args.what:
        for scaling in args.scaling:
            base_ms = None
            for d in args.devices:
                rec = {"bench": "scaling", "what": what, "scaling": scaling, "devices": d, **info}
                if d > jax.device_count():
                    rec["skipped"] = f"only {jax.device_count()} devices"
                    records.append(rec)
                    _emit(rec)
                    continue
                size = _size(args, what, scaling, d)
                if size % d:
                    rec["skipped"] = f"size {size} not divisible by {d} devices"
                    records.append(rec)
                    _emit(rec)
                    continue
                mesh = sharding.make_mesh(d)
                fn, make_inputs, extra, work = CASES[what](args, mesh, size)
                rec.update(extra)
                rec.update(_time(fn, make_inputs, args.repeats))
                unit = "env_steps_per_s" if what == "env" else "candidates_per_s"
                rec[unit] = work / (rec["ms_median"] / 1e3)
                if base_ms is None and d == 1:
                    base_ms = rec["ms_median"]
                if base_ms is not None:
                    ratio = base_ms / rec["ms_median"]
                    rec["efficiency"] = ratio if scaling == "weak" else ratio / d
                records.append(rec)
                _emit(rec)
    return records


def _emit(rec: dict) -> None:
    print(json.dumps(rec), flush=True)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    args = parser.parse_args(argv)
    for name in ("k_per_device", "k_total", "batch_k", "envs_per_device", "envs_total", "env_steps", "repeats",
                 "horizon", "latent_dim", "hidden_dim"):
        if getattr(args, name) < 1:
            sys.exit(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if any(d < 1 for d in args.devices):
        sys.exit(f"--devices must all be >= 1, got {args.devices}")
    run(args)


if __name__ == "__main__":
    main()
