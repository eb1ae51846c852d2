"""`activetouch bench plan`: milliseconds per MPC plan (K candidates x H steps of simulated
belief, the paper's sizes: latent 128 + property, obs 13, action 3, 5 x 128 MLPs).

Records (one per K): ms_per_plan (median over --repeats calls of the compiled plan, a fresh
key each call), ms_min, compile_s, flops_per_plan (analytic count of the belief rollouts,
`belief_rollout.rollout_flops`), xla_flops_per_plan (XLA's own cost analysis of one full step
and the last step, combined), achieved GFLOP/s, device and versions.

Extras: --realtime-ms X searches the largest K whose median plan time is <= X ms;
--compare-optimizers runs random shooting vs warm start vs CEM at equal K (equal compute).
"""

from __future__ import annotations

import os
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from activetouch import machine


def add_arguments(parser) -> None:
    from activetouch.belief_rollout import IMPLEMENTATIONS, IMPLICIT_JACOBIANS, SMALL_SOLVES

    parser.add_argument("--candidates", type=int, nargs="+", default=[256], help="K values")
    parser.add_argument("--horizon", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--rollout", choices=IMPLEMENTATIONS, default="fused")
    parser.add_argument("--unroll", type=int, default=1, help="lax.scan unroll of the explicit steps")
    parser.add_argument("--implicit-steps", type=int, default=None,
                        help="final steps with the implicit covariance (default: RolloutConfig's)")
    parser.add_argument("--small-solve", choices=SMALL_SOLVES, default=None,
                        help="13 x 13 innovation Cholesky/solve (default: RolloutConfig's)")
    parser.add_argument("--implicit-jacobian", choices=IMPLICIT_JACOBIANS, default=None,
                        help="how implicit steps apply F_s (default: RolloutConfig's); "
                             "'factored' with --implicit-steps = --horizon forms no per-candidate n x n array")
    parser.add_argument("--precision", choices=("default", "high", "highest"), default="default",
                        help="jax.default_matmul_precision (GPU: default = TF32 tensor cores)")
    parser.add_argument("--realtime-ms", type=float, default=0.0, help="find the largest K within this")
    parser.add_argument("--realtime-start", type=int, default=4,
                        help="first K of the --realtime-ms search (doubled while it fits; e.g. 4096 on a GPU)")
    parser.add_argument("--realtime-step", type=int, default=4,
                        help="resolution of the --realtime-ms search: K is a multiple of this")
    parser.add_argument("--compare-optimizers", action="store_true")
    parser.add_argument("--seed", type=int, default=0)


def _versions() -> dict:
    dev = jax.devices()[0]
    return {**machine.describe(), "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
            "num_devices": jax.device_count(), "cpu_count": os.cpu_count()}


def _setup(seed: int):
    from activetouch import filter as ekf
    from activetouch import models
    from activetouch.config import ModelConfig

    params = models.init_params(jax.random.key(seed), ModelConfig())
    return params, ekf.initial_belief(params)


def _xla_flops(fn, *args) -> float | None:
    try:
        cost = jax.jit(fn).lower(*args).compile().cost_analysis()
        if isinstance(cost, (list, tuple)):
            cost = cost[0]
        return float(cost["flops"])
    except Exception:  # cost analysis is best effort (backend dependent)
        return None


def _xla_flops_per_plan(params, belief, k: int, horizon: int, implicit_steps: int,
                        small_solve: str = "lapack", implicit_jacobian: str = "dense") -> float | None:
    """XLA's count: (H - r) x one vmapped explicit step + the vmapped implicit tail of r steps
    (a scan body would be counted once, hence the split)."""
    from activetouch import belief_rollout as br

    c = params.config
    n = c.latent_dim
    r = br.implicit_step_count(horizon, implicit_steps)
    carry = br._Carry(
        mu_s=belief.mean[:n], mu_m=belief.mean[n], p_ss=belief.cov[:n, :n], p_sm=belief.cov[:n, n],
        p_mm=belief.cov[n, n], x_s=belief.mean[:n], x_m=belief.mean[n],
    )
    carries = jax.tree.map(lambda x: jnp.broadcast_to(x, (k,) + x.shape), carry)
    a = jnp.zeros((k, c.action_dim))
    w = jnp.zeros((k, c.state_dim))
    v = jnp.zeros((k, c.obs_dim))
    eps, jit_ = c.property_eps, c.cov_jitter
    full = _xla_flops(jax.vmap(lambda cr, a, w, v: br._full_step(params, eps, jit_, cr, (a, w, v), small_solve)),
                      carries, a, w, v)
    tail_noise = br.RolloutNoise(process=jnp.zeros((k, r, c.state_dim)), obs=jnp.zeros((k, r, c.obs_dim)))
    tail = _xla_flops(
        jax.vmap(lambda cr, acts, nz: br._implicit_tail(params, eps, jit_, cr, acts, nz, small_solve,
                                                        implicit_jacobian)),
        carries, jnp.zeros((k, r, c.action_dim)), tail_noise,
    )
    if full is None or tail is None:
        return None
    return (horizon - r) * full + tail


def time_plan(params, belief, config, repeats: int, seed: int = 0) -> dict:
    """Compile and time `plan_jit`; returns timings in ms and compile seconds."""
    from activetouch.mpc import plan_jit

    keys = jax.random.split(jax.random.key(seed + 1), repeats + 1)
    t0 = time.perf_counter()
    jax.block_until_ready(plan_jit(params, belief, keys[0], config))
    compile_s = time.perf_counter() - t0
    times, cpu_times = [], []
    load_before = os.getloadavg()[0]
    for key in keys[1:]:
        t, c = time.perf_counter(), time.process_time()
        action, info = plan_jit(params, belief, key, config)
        jax.block_until_ready(action)
        times.append(1e3 * (time.perf_counter() - t))
        cpu_times.append(1e3 * (time.process_time() - c))
        if int(info.num_nan_costs):
            raise FloatingPointError(f"{int(info.num_nan_costs)} NaN plan costs at K={config.num_candidates}")
    return {
        "ms_per_plan": statistics.median(times),
        "ms_min": min(times),
        "ms_all": [round(t, 2) for t in times],
        # CPU time of this process (all threads) per plan: on a machine shared with other jobs,
        # cpu_ms / cores is a rough estimate of the wall time on dedicated cores.
        "cpu_ms_per_plan": statistics.median(cpu_times),
        "load_avg_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "compile_s": compile_s,
    }


def _config(args, k: int):
    from activetouch.belief_rollout import RolloutConfig
    from activetouch.mpc import PlanConfig

    return PlanConfig(num_candidates=k, horizon=args.horizon, rollout=RolloutConfig(
        implementation=args.rollout, implicit_steps=args.implicit_steps, scan_unroll=args.unroll,
        small_solve=args.small_solve, implicit_jacobian=args.implicit_jacobian))


def _plan_records(args, params, belief) -> list[dict]:
    from activetouch.belief_rollout import rollout_flops

    flops = rollout_flops(params.config, args.horizon, args.implicit_steps, args.implicit_jacobian)
    records = []
    for k in args.candidates:
        config = _config(args, k)
        engine = config.rollout
        rec = {"benchmark": "plan", "candidates": k, "horizon": args.horizon, "rollout": args.rollout,
               "implicit_steps": engine.implicit_steps, "small_solve": engine.small_solve,
               "implicit_jacobian": engine.implicit_jacobian, "matmul_precision": args.precision}
        rec.update(time_plan(params, belief, config, args.repeats, args.seed))
        fpp = k * flops["per_candidate"]
        rec["flops_per_plan"] = fpp
        xla = None
        if args.rollout == "fused":
            xla = _xla_flops_per_plan(params, belief, k, args.horizon, engine.implicit_steps, engine.small_solve,
                                      engine.implicit_jacobian)
        rec["xla_flops_per_plan"] = xla
        rec["gflops_per_s_median"] = fpp / rec["ms_per_plan"] / 1e6
        rec["gflops_per_s_best"] = fpp / rec["ms_min"] / 1e6
        rec.update(_versions())
        records.append(rec)
    return records


def _realtime_record(args, params, belief) -> dict:
    """Largest K (a multiple of args.realtime_step) whose median plan time is <= args.realtime_ms
    (and, as a best-case figure for a shared machine, the largest whose fastest call is). The
    search doubles K from args.realtime_start while it fits, then bisects."""
    step = args.realtime_step

    timings = {}

    def measure(k):
        if k not in timings:
            timings[k] = time_plan(params, belief, _config(args, k), args.repeats, args.seed)
        return timings[k]

    def largest(stat):
        lo, hi = 0, args.realtime_start
        while measure(hi)[stat] <= args.realtime_ms:  # bracket by doubling
            lo, hi = hi, 2 * hi
        while hi - lo > step:  # bisect on multiples of step
            mid = (lo + hi) // (2 * step) * step
            lo, hi = (mid, hi) if measure(mid)[stat] <= args.realtime_ms else (lo, mid)
        return lo

    rec = {"benchmark": "plan_realtime", "budget_ms": args.realtime_ms, "horizon": args.horizon,
           "implicit_steps": args.implicit_steps, "small_solve": args.small_solve, "implicit_jacobian": args.implicit_jacobian,
           "largest_k": largest("ms_per_plan"),
           "largest_k_by_fastest_call": largest("ms_min"),
           "ms_by_k": {str(k): round(v["ms_per_plan"], 2) for k, v in sorted(timings.items())},
           "ms_min_by_k": {str(k): round(v["ms_min"], 2) for k, v in sorted(timings.items())}}
    rec.update(_versions())
    return rec


def _compare_optimizers(args) -> list[dict]:
    """Random shooting vs warm start vs CEM at equal K: closed-loop on the contact-zone world and
    best plan cost on the learned model (random weights) from its initial belief."""
    from activetouch.contact_zone import ContactZoneModel, run_episode
    from activetouch.mpc import PlanConfig, plan, plan_jit

    variants = {
        "random": dict(cem_iterations=0),
        "warm_start": dict(cem_iterations=0),
        "cem3": dict(cem_iterations=3),
        "warm_start+cem3": dict(cem_iterations=3),
    }
    records = []
    model = ContactZoneModel()
    num_envs, steps = 32, 10
    keys = jax.random.split(jax.random.key(args.seed), num_envs)
    m_true = jax.random.uniform(jax.random.key(args.seed + 1), (num_envs,))
    tip0 = jnp.zeros(3)
    runs = [(k_cz, name, kw) for k_cz in (8, 32) for name, kw in variants.items()]
    for k_cz, name, kw in runs:
        cfg = PlanConfig(num_candidates=k_cz, horizon=6, **kw)
        warm = name.startswith("warm")

        def policy(prev, belief, key, cfg=cfg, warm=warm):
            action, info = plan(model, belief, key, cfg, warm_start=prev if warm else None)
            return action, info.best_sequence

        run = jax.jit(jax.vmap(lambda k, m, cfg=cfg, policy=policy: run_episode(
            model, k, m, tip0, steps, policy, jnp.zeros((cfg.horizon, 3)))))
        tips, sigma, mu = run(keys, m_true)
        log_sigma = np.log(np.asarray(sigma))
        touching = np.asarray(tips[:, :, 0]) > model.wall_x_m
        first_contact = np.where(touching.any(axis=1), np.argmax(touching, axis=1) + 1, steps)
        records.append({
            "benchmark": "plan_optimizers", "system": "contact_zone", "variant": name, "candidates": k_cz,
            "cem_iterations": cfg.cem_iterations,
            "horizon": 6, "envs": num_envs, "steps": steps,
            "mean_log_sigma_episode": float(log_sigma.mean()),
            "final_log_sigma_mean": float(log_sigma[:, -1].mean()),
            "final_abs_error_mean": float(np.abs(np.asarray(mu[:, -1]) - np.asarray(m_true)).mean()),
            "first_contact_step_mean": float(np.mean(first_contact)),  # steps; `steps` if never
        })
    params, belief = _setup(args.seed)
    k = args.candidates[0]
    for name in ("random", "cem3"):
        cfg = PlanConfig(num_candidates=k, horizon=args.horizon, **variants[name])
        costs = [float(plan_jit(params, belief, jax.random.key(100 + i), cfg)[1].best_cost) for i in range(8)]
        records.append({"benchmark": "plan_optimizers", "system": "learned_random_init", "variant": name,
                        "candidates": k, "horizon": args.horizon, "best_cost_mean": float(np.mean(costs)),
                        "best_cost_std": float(np.std(costs))})
    return records


def run(args) -> list[dict]:
    from activetouch.belief_rollout import RolloutConfig

    default = RolloutConfig()
    if args.implicit_steps is None:
        args.implicit_steps = default.implicit_steps
    if args.small_solve is None:
        args.small_solve = default.small_solve
    if args.implicit_jacobian is None:
        args.implicit_jacobian = default.implicit_jacobian
    if args.realtime_step < 1 or args.realtime_start < args.realtime_step or args.realtime_start % args.realtime_step:
        raise ValueError(f"--realtime-start {args.realtime_start} must be a positive multiple of "
                         f"--realtime-step {args.realtime_step}")
    with jax.default_matmul_precision(args.precision):
        return _run(args)


def _run(args) -> list[dict]:
    params, belief = _setup(args.seed)
    if args.compare_optimizers:
        return _compare_optimizers(args)
    records = _plan_records(args, params, belief)
    if args.realtime_ms > 0:
        records.append(_realtime_record(args, params, belief))
    return records
