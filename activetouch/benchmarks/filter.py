"""Benchmark: the learned EKF, `python -m activetouch bench filter --json`.

Records (one dict each):
- kind "filter": filter steps/s (predict + update of one belief = one step) for each batch in
  --batches: one jitted vmap over the batch of a lax.scan of --steps filter steps on random
  actions/observations, the final belief returned (no per-step outputs kept).
- kind "train": train steps/s of the jitted train step (loss, gradients, Adam) on a batch of
  --train-batch sub-sequences of length --train-seq.
Rates from the median (and, `*_best`, the fastest) of --repeats timed calls of the ahead-of-time
compiled function (compile_s: lowering and compilation). Timings on a shared machine are noisy; rerun on an idle one before quoting.
Paper sizes by default (latent 128 + property, obs 13, action 3, 5 x 128 MLPs).
"""

from __future__ import annotations

import os
import statistics
import time

import jax
import jax.numpy as jnp

from activetouch import machine


def add_arguments(parser) -> None:
    parser.add_argument("--batches", default="1,256,4096", help="comma-separated filter batch sizes")
    parser.add_argument("--steps", type=int, default=5, help="filter steps per timed call")
    parser.add_argument("--latent", type=int, default=128)
    parser.add_argument("--obs", type=int, default=13)
    parser.add_argument("--action", type=int, default=3)
    parser.add_argument("--train-batch", type=int, default=64, help="0 skips the train benchmark")
    parser.add_argument("--train-seq", type=int, default=16)
    parser.add_argument("--samples", type=int, default=8, help="L_o samples per step (LossConfig.n_samples)")
    parser.add_argument("--repeats", type=int, default=3)


def _versions() -> dict:
    import distrax

    return {**machine.describe(), "distrax": distrax.__version__}


def _device() -> dict:
    dev = jax.devices()[0]
    return {"platform": dev.platform, "device": dev.device_kind, "cpu_count": os.cpu_count()}


def _time(jitted, args, repeats: int):
    """(compile seconds, median and best seconds of `repeats` calls of the compiled function)."""
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return compile_s, statistics.median(times), min(times)


def _parse_batches(text: str) -> list[int]:
    try:
        batches = [int(b) for b in text.split(",") if b.strip()]
    except ValueError:
        raise ValueError(f"--batches must be comma-separated ints, got {text!r}") from None
    if not batches or min(batches) < 1:
        raise ValueError(f"--batches must be positive ints, got {text!r}")
    return batches


def run(args) -> list[dict]:
    from activetouch import filter as F
    from activetouch import models, train
    from activetouch.config import LossConfig, ModelConfig, TrainConfig
    from activetouch.data import Batch

    batches = _parse_batches(args.batches)
    for name in ("steps", "repeats", "train_seq", "samples"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    config = ModelConfig(latent_dim=args.latent, obs_dim=args.obs, action_dim=args.action)
    params = models.init_params(jax.random.key(0), config)
    b0 = F.initial_belief(params)
    common = {
        "benchmark": "filter",
        "latent_dim": config.latent_dim,
        "obs_dim": config.obs_dim,
        "action_dim": config.action_dim,
        "dtype": config.dtype,
        **_device(),
        **_versions(),
    }

    def rollout(params, belief0, actions, obs):
        def step(belief, inputs):
            return F.filter_step(params, belief, *inputs), None

        return jax.lax.scan(step, belief0, (actions, obs))[0]

    batched = jax.jit(jax.vmap(rollout, in_axes=(None, None, 0, 0)))
    records = []
    for batch in batches:
        k1, k2 = jax.random.split(jax.random.key(batch))
        actions = jax.random.normal(k1, (batch, args.steps, config.action_dim))
        obs = jax.random.normal(k2, (batch, args.steps, config.obs_dim))
        compile_s, sec, best = _time(batched, (params, b0, actions, obs), args.repeats)
        records.append(
            {
                **common,
                "kind": "filter",
                "batch": batch,
                "steps": args.steps,
                "filter_steps_per_s": batch * args.steps / sec,
                "filter_steps_per_s_best": batch * args.steps / best,
                "ms_per_batched_step": 1e3 * sec / args.steps,
                "compile_s": compile_s,
            }
        )

    if args.train_batch > 0:
        tc = TrainConfig(batch_size=args.train_batch, seq_len=args.train_seq, loss=LossConfig(n_samples=args.samples))
        state = train.init_train_state(params, tc)
        bsz, length = args.train_batch, args.train_seq
        k1, k2 = jax.random.split(jax.random.key(1))
        batch = Batch(
            obs=jax.random.normal(k1, (bsz, length, config.obs_dim)),
            actions=jax.random.normal(k2, (bsz, length, config.action_dim)),
            property=jnp.full((bsz,), 0.5),
            belief0=jax.tree.map(lambda x: jnp.broadcast_to(x, (bsz,) + x.shape), b0),
        )
        step = jax.jit(train.train_step)
        key = jax.random.key(2)
        compile_s, sec, best = _time(step, (state, batch, key), args.repeats)
        records.append(
            {
                **common,
                "kind": "train",
                "batch": bsz,
                "seq_len": length,
                "n_samples": args.samples,
                "train_steps_per_s": 1.0 / sec,
                "train_steps_per_s_best": 1.0 / best,
                "ms_per_train_step": 1e3 * sec,
                "compile_s": compile_s,
            }
        )
    return records
