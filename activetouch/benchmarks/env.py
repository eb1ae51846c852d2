"""Benchmark: env throughput, `python -m activetouch bench env --task T --backend B --batch N --json`.

Counts physics steps per second with the in-model controller, the per-env-step servo-target
computation and the observation read-out included (random actions, drawn before timing).
C backend: `steps` env steps through CBatchEnv.step (persistent mujoco.rollout, `nthread`
threads).  MJX backend: one jitted vmap(rollout) of `steps` env steps (lax.scan), timed after
compilation (compile_s), median of `repeats` calls.  physics_steps_per_cpu_s divides by the
process's CPU time instead of wall time (useful on a shared machine: x cores ~ idle throughput).
"""

from __future__ import annotations

import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from activetouch import machine


def add_arguments(parser) -> None:
    parser.add_argument("--task", default="height")
    parser.add_argument("--backend", default="c", choices=("c", "mjx"))
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--steps", type=int, default=None,
                        help="env steps per timed run (default: 200 for c, 10 for mjx)")
    parser.add_argument("--nthread", type=int, default=2, help="C backend threads")
    parser.add_argument("--repeats", type=int, default=3)


def run(args) -> list[dict]:
    import envs_mjx.registry as registry

    steps = args.steps or (200 if args.backend == "c" else 10)
    if args.batch < 1 or steps < 1 or args.repeats < 1:
        raise ValueError("batch, steps and repeats must be >= 1")
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.05, 0.05, size=(args.batch, steps, 3))
    t0 = time.perf_counter()
    if args.backend == "c":
        env = registry.make(args.task, backend="c", batch=args.batch, nthread=args.nthread)
        env.reset(jax.random.key(0))
        compile_s = time.perf_counter() - t0
        substeps = env.world.substeps
        times, cpu_times = [], []
        for r in range(args.repeats):
            env.reset(jax.random.key(r + 1))
            t, c = time.perf_counter(), time.process_time()
            for k in range(steps):
                env.step(actions[:, k])
            times.append(time.perf_counter() - t)
            cpu_times.append(time.process_time() - c)
        obs_ok = bool(np.isfinite(env.obs).all())
        # same process, same load: the bare engine on the same per-env models (one rollout call of
        # steps*substeps physics steps, constant servo targets), to show the env's own overhead
        ctrl = np.repeat(env.servo_ctrl(np.zeros((args.batch, 3)))[:, None], steps * substeps, axis=1)
        bare = []
        for r in range(args.repeats):
            t = time.perf_counter()
            env._runner.rollout(env.models, env.datas, env.state, ctrl)
            bare.append(time.perf_counter() - t)
        bare_rate = args.batch * steps * substeps / statistics.median(bare)
        env.close()
        device = f"cpu x{args.nthread} threads ({platform.processor() or platform.machine()})"
    else:
        env = registry.make(args.task, backend="mjx")
        substeps = env.world.substeps

        @jax.jit
        def episode(key, acts):
            states = jax.vmap(env.reset)(jax.random.split(key, args.batch))
            final, obs = jax.vmap(env.rollout)(states, acts)
            return obs[:, -1]

        acts = jnp.asarray(actions, jnp.float32)
        jax.block_until_ready(episode(jax.random.key(0), acts))
        compile_s = time.perf_counter() - t0
        times, cpu_times = [], []
        for r in range(args.repeats):
            t, c = time.perf_counter(), time.process_time()
            out = jax.block_until_ready(episode(jax.random.key(r + 1), acts))
            times.append(time.perf_counter() - t)
            cpu_times.append(time.process_time() - c)
        obs_ok = bool(np.isfinite(np.asarray(out)).all())
        device = str(jax.devices()[0].device_kind)
        bare_rate = None
    dt = statistics.median(times)
    return [{
        "bench": "env", "task": args.task, "backend": args.backend, "batch": args.batch, "steps": steps,
        "substeps": substeps, "physics_steps_per_s": args.batch * steps * substeps / dt,
        "env_steps_per_s": args.batch * steps / dt,
        # CPU seconds of this process (all threads): robust to other jobs sharing the cores;
        # times the core count bounds what an idle machine would give
        "physics_steps_per_cpu_s": args.batch * steps * substeps / statistics.median(cpu_times), "seconds_per_run": dt, "compile_s": compile_s,
        "bare_engine_physics_steps_per_s": bare_rate, "obs_finite": obs_ok, "device": device, "versions": machine.describe(),
        "note": "mjx time includes the batched reset (one forward) besides the steps" if args.backend == "mjx" else "",
    }]
