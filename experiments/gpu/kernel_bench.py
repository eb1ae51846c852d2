"""Issue 4 on a GPU: the Pallas covariance kernel (activetouch/covariance_kernel.py) against the
XLA explicit step, then whole plans (K candidates, H = 10, paper sizes) with either, in one
process. Prints JSON lines (and appends them to $OUT/kernel_bench.jsonl):
  1. "kernel_step": one explicit covariance step for K = 4096 candidates, XLA vs the kernel at
     each Triton launch setting (median of 30 calls) and the kernel's error against XLA;
  2. "plan": ms per plan (bench plan's timing) for the XLA default and the kernel (best launch
     setting) with 1, 2 and 3 implicit steps, and the kernel at K = 16384; "plan_agreement": the
     kernel's plan costs against XLA's for the same key and implicit steps.
    python experiments/gpu/kernel_bench.py [--quick]"""

import json
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from activetouch import covariance_kernel as ck
from activetouch import models
from activetouch.benchmarks.plan import _setup, _versions, time_plan
from activetouch.belief_rollout import rollout_flops
from activetouch.mpc import PlanConfig, plan_jit

OUT = os.path.join(os.environ.get("OUT", "/tmp"), "kernel_bench.jsonl")


def emit(rec):
    rec.update(_versions())
    line = json.dumps(rec)
    print(line, flush=True)
    with open(OUT, "a") as f:
        f.write(line + "\n")


def median_ms(fn, *args, reps=30):
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(1e3 * (time.perf_counter() - t))
    return statistics.median(times)


def step_inputs(k, n=128, d=13, seed=0):
    rng = np.random.default_rng(seed)
    r = lambda *s: jnp.asarray(rng.standard_normal(s), jnp.float32)  # noqa: E731
    a = r(k, n, n)
    f_m, fp, p_mm = r(k, n), 0.1 * r(k, n), r(k, 1) ** 2
    return dict(kernel=r(n, 3 * n) / np.sqrt(n), p_prev=jnp.einsum("kij,klj->kil", a, a) / n + jnp.eye(n)[None],
                w=0.1 * r(k, d, n), z=jax.nn.sigmoid(r(k, n)), scale=0.3 * r(k, 3 * n), f_m=0.1 * f_m, fp=fp,
                c=fp + 0.1 * f_m * p_mm, q_var=0.01 * r(k, n) ** 2, h=r(k, d, n) / np.sqrt(n))


def xla_step(kernel, p_prev, w, z, scale, f_m, fp, c, q_var, h):
    ft = models.GRUStateJacobian(kernel, z, scale).dense_transposed()
    p = p_prev - w.T @ w
    out = ft.T @ (p @ ft) + jnp.outer(f_m, fp) + jnp.outer(c, f_m) + jnp.diag(q_var)
    return out, out @ h.T


def kernel_step(kernel, p_prev, w, z, scale, f_m, fp, c, q_var, h):
    d = h.shape[0]
    dp = ck.padded_size(d)
    out, u = ck.covariance_step(p_prev, ck.pad_rows(w, dp), kernel, z, scale, f_m, fp, c, q_var,
                                ck.pad_rows(h, dp).T)
    return out, u[:, :d]


def bench_step(k, settings):
    x = step_inputs(k)
    args = [x[name] for name in ("p_prev", "w", "z", "scale", "f_m", "fp", "c", "q_var", "h")]
    xla = jax.jit(jax.vmap(lambda *a: xla_step(x["kernel"], *a)))
    ref_p, ref_u = xla(*args)
    rec = {"benchmark": "kernel_step", "candidates": k, "xla_ms": median_ms(xla, *args), "kernel": {}}
    best = None
    for nw, ns in settings:
        ck.TRITON_PARAMS.update(num_warps=nw, num_stages=ns)
        jax.clear_caches()
        name = f"w{nw}s{ns}"
        try:
            fn = jax.jit(jax.vmap(lambda *a: kernel_step(x["kernel"], *a)))
            got_p, got_u = fn(*args)
            ms = median_ms(fn, *args)
            err_p = float(jnp.abs(got_p - ref_p).max() / jnp.abs(ref_p).max())
            err_u = float(jnp.abs(got_u - ref_u).max() / jnp.abs(ref_u).max())
            rec["kernel"][name] = {"ms": ms, "rel_err_p": err_p, "rel_err_u": err_u}
            if err_p < 1e-2 and (best is None or ms < best[0]):
                best = (ms, nw, ns)
        except Exception as e:  # a launch setting Triton cannot compile (e.g. out of shared memory)
            rec["kernel"][name] = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
    # bytes one step must move at least: P read + P' written (+ small vectors)
    rec["min_bytes_per_candidate"] = 2 * 128 * 128 * 4
    if best is not None:
        rec["best"] = {"ms": best[0], "num_warps": best[1], "num_stages": best[2],
                       "gb_per_s": k * rec["min_bytes_per_candidate"] / best[0] / 1e6}
        ck.TRITON_PARAMS.update(num_warps=best[1], num_stages=best[2])
    emit(rec)
    return best


def bench_plans(ks, variants, repeats=7):
    params, belief = _setup(0)
    for k in ks:
        costs = {}
        for explicit, r in variants:
            config = PlanConfig(num_candidates=k, horizon=10, implicit_steps=r, explicit_covariance=explicit)
            rec = {"benchmark": "plan", "candidates": k, "horizon": 10, "implicit_steps": r,
                   "implicit_jacobian": config.implicit_jacobian, "small_solve": config.small_solve,
                   "explicit_covariance": explicit, "triton_params": dict(ck.TRITON_PARAMS)}
            try:
                rec.update(time_plan(params, belief, config, repeats))
            except Exception as e:
                rec["error"] = f"{type(e).__name__}: {str(e)[:500]}"
                emit(rec)
                continue
            flops = k * rollout_flops(params.config, 10, r, config.implicit_jacobian)["per_candidate"]
            rec["flops_per_plan"] = flops
            rec["gflops_per_s_median"] = flops / rec["ms_per_plan"] / 1e6
            info = plan_jit(params, belief, jax.random.key(123), config)[1]
            costs[(explicit, r)] = np.asarray(info.costs)
            rec["best_cost_key123"] = float(info.best_cost)
            rec["best_index_key123"] = int(info.best_index)
            emit(rec)
        # the same implicit_steps with either explicit path must give the same costs (TF32 rounding aside)
        for (explicit, r), c in costs.items():
            if explicit != "xla" and ("xla", r) in costs:
                ref = costs[("xla", r)]
                emit({"benchmark": "plan_agreement", "candidates": k, "implicit_steps": r,
                      "max_abs_cost_diff": float(np.abs(c - ref).max()), "cost_spread": float(np.ptp(ref)),
                      "same_argmin": bool(np.argmin(c) == np.argmin(ref))})


def main():
    quick = "--quick" in sys.argv
    # 8 warps first: the only setting without register spills offline (experiments/kernel_registers.py)
    settings = [(8, 1), (4, 1)] if quick else [(8, 1), (4, 1), (16, 1), (8, 2)]
    best = bench_step(4096, settings)
    if best is None:
        print("no kernel launch setting compiled and agreed with XLA; skipping the plans", flush=True)
        return
    if quick:
        bench_plans([4096], [("xla", 3), ("pallas", 2), ("pallas", 1)])
        bench_plans([16384], [("pallas", 1)], repeats=5)
    else:
        bench_plans([4096], [("xla", 3), ("pallas", 3), ("pallas", 2), ("pallas", 1)])
        bench_plans([16384], [("pallas", 2)], repeats=5)


if __name__ == "__main__":
    main()
