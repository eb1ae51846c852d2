"""Measure the device's FLOP and bandwidth ceilings with JAX (FP32 highest, TF32 default, BF16)."""
import json
import time

import jax
import jax.numpy as jnp


def _median_s(fn, *args, reps=20):
    fn(*args).block_until_ready()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn(*args).block_until_ready()
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2]


def main():
    n = 8192
    key = jax.random.PRNGKey(0)
    a = jax.random.normal(key, (n, n), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (n, n), jnp.float32)
    out = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__}
    for name, prec, dt in [("fp32_highest", jax.lax.Precision.HIGHEST, jnp.float32),
                           ("fp32_default_tf32", jax.lax.Precision.DEFAULT, jnp.float32),
                           ("bf16", jax.lax.Precision.DEFAULT, jnp.bfloat16)]:
        f = jax.jit(lambda x, y, p=prec: jnp.matmul(x, y, precision=p))
        s = _median_s(f, a.astype(dt), b.astype(dt))
        out[f"matmul_{name}_tflops"] = round(2 * n**3 / s / 1e12, 1)
    x = jax.random.normal(key, (1 << 28,), jnp.float32)
    s = _median_s(jax.jit(lambda v: v * 2.0), x)
    out["copy_scale_gb_per_s"] = round(2 * x.nbytes / s / 1e9, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
