"""One explicit EKF covariance step of the planner as a single Pallas (Triton) GPU kernel.

Per candidate, with the GRU Jacobian factored as F^T = diag(z) + sum_g K_g diag(s_g) (shared
kernel blocks K_g f32[n, n], g = z, r, c; per-candidate z f32[n], s f32[3n], see
`models.GRUStateJacobian`), the kernel computes

    P    = P_pred_prev - W^T W                    (the previous step's downdate, applied lazily)
    P'   = F P F^T + f_m fp^T + c f_m^T + diag(q_var)
    U    = P' H^T

and returns (P', U). The n x n covariance is read once and written once per step; F is built
on chip from the shared kernel blocks (no per-candidate F in memory), and the previous step's
rank-D downdate is folded into the load. In XLA the same step reads or writes [K, n, n] arrays
about 13 times (F^T built, two GEMMs, the outer products, U, the downdate), which is what bounds
the explicit steps on a GPU.

Shapes (one candidate; vmap adds the grid axis over candidates): p_pred_prev f32[n, n],
w_prev f32[Dp, n] (the downdate factor, zero rows as padding), kernel f32[n, 3n] and scale
f32[3n] as `models.GRUStateJacobian` holds them (kernel [in, out]), z f32[n], f_m, fp, c, q_var f32[n],
h_t f32[n, Dp] (H^T, zero columns as padding). n and Dp must be powers of two >= 16 (Triton
block shapes) and n <= 128 (shared memory), float32 only (`check_sizes`); `pad_rows` pads D up
to Dp. The products follow `jax.default_matmul_precision` at trace time like XLA's: by default
TF32 tensor cores, IEEE float32 under "highest" (the training loop's setting).

The Pallas Triton backend is deprecated in jax 0.12 (it warns; Mosaic GPU is its successor);
jax 0.11.2 (the GPU host's) and 0.12.1 lower this kernel to identical Triton modules.

`interpret=True` runs the same kernel in the Pallas interpreter (any backend, slow): the tests
compare it with the XLA step on the CPU.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl


# Triton launch settings (one program per candidate); experiments/gpu/kernel_bench.py tunes them.
TRITON_PARAMS = {"num_warps": 8, "num_stages": 1}


def padded_size(d: int) -> int:
    """The power of two >= max(d, 16) that a Triton block of d rows needs."""
    return max(16, 1 << (int(d) - 1).bit_length())


def pad_rows(x: jax.Array, rows: int) -> jax.Array:
    """x f32[d, ...] padded with zero rows to f32[rows, ...]."""
    return jnp.pad(x, [(0, rows - x.shape[0])] + [(0, 0)] * (x.ndim - 1))


MAX_LATENT = 128  # three f32 n x n tiles on chip: n = 128 uses 128 KB of shared memory (H100: 227 KB)


def check_sizes(n: int, d: int, dtype) -> None:
    """ValueError unless the kernel supports latent n, observation d (before or after padding) and
    dtype; called before tracing."""
    if n < 16 or n > MAX_LATENT or n & (n - 1):
        raise ValueError(f"the Pallas covariance kernel needs latent_dim a power of two in [16, {MAX_LATENT}], got {n}")
    if padded_size(d) > n:
        raise ValueError(f"the Pallas covariance kernel needs obs_dim <= latent_dim, got {d} > {n}")
    if jnp.dtype(dtype) != jnp.float32:
        raise ValueError(f"the Pallas covariance kernel needs float32, got {jnp.dtype(dtype).name}")


def _contract_rows(a, b):
    """a^T b for a f32[k, m], b f32[k, n] (Triton transposes the loaded tile)."""
    return jax.lax.dot_general(a, b, (((0,), (0,)), ((), ())), preferred_element_type=a.dtype)


def _kernel(p_ref, w_ref, k_ref, z_ref, s_ref, fm_ref, fp_ref, c_ref, q_ref, ht_ref, p_out, u_out):
    n = p_ref.shape[0]
    diag = jax.lax.broadcasted_iota(jnp.int32, (n, n), 0) == jax.lax.broadcasted_iota(jnp.int32, (n, n), 1)
    w = w_ref[...]
    p = p_ref[...] - _contract_rows(w, w)
    # F^T: diag(z) plus the three kernel blocks scaled by their columns' factors. The diagonal is
    # folded in (not added as z * P after the product) so that P dies into the first product: 3 live
    # n x n tiles instead of 4. This kernel's Triton module compiled by Triton 3.9 for sm_90 at 8
    # warps: 255 registers, no spills, 128 KB shared memory (experiments/kernel_registers.py); the
    # same kernel written in Triton with the diagonal added after the product spilled 1.1 KB/thread.
    ft = jnp.where(diag, z_ref[...][None, :], 0.0)
    for g in range(3):  # gate blocks z, r, c: static column slices of the stored [n, 3n] kernel
        ft = ft + k_ref[:, g * n : (g + 1) * n] * s_ref[g * n : (g + 1) * n][None, :]
    t = jnp.dot(p, ft, preferred_element_type=p.dtype)  # P F^T
    out = _contract_rows(ft, t)  # F (P F^T)
    f_m = fm_ref[...]
    out = out + f_m[:, None] * fp_ref[...][None, :] + c_ref[...][:, None] * f_m[None, :]
    out = out + jnp.where(diag, q_ref[...][None, :], 0.0)
    p_out[...] = out
    u_out[...] = jnp.dot(out, ht_ref[...], preferred_element_type=out.dtype)


def covariance_step(p_pred_prev, w_prev, kernel, z, scale, f_m, fp, c, q_var, h_t, *, interpret: bool = False):
    """(P' f32[n, n], U = P' H^T f32[n, Dp]) for one candidate (module doc); vmap over candidates.
    Launch settings from TRITON_PARAMS (read at trace time)."""
    n = p_pred_prev.shape[0]
    dp = h_t.shape[1]
    check_sizes(n, dp, p_pred_prev.dtype)
    expected = {"w_prev": (dp, n), "kernel": (n, 3 * n), "z": (n,), "scale": (3 * n,), "f_m": (n,), "fp": (n,),
                "c": (n,), "q_var": (n,), "h_t": (n, dp)}
    for (name, shape), x in zip(expected.items(), (w_prev, kernel, z, scale, f_m, fp, c, q_var, h_t)):
        if x.shape != shape or x.dtype != p_pred_prev.dtype:
            raise ValueError(f"covariance_step: {name} must be {p_pred_prev.dtype}{list(shape)}, got {x.dtype}{list(x.shape)}")
    if dp != padded_size(dp):
        raise ValueError(f"covariance_step: the padded observation size must be a power of two >= 16, got {dp}")
    params = None
    if not interpret:
        from jax.experimental.pallas import triton as plgpu

        params = plgpu.CompilerParams(**TRITON_PARAMS)
    return pl.pallas_call(
        _kernel,
        out_shape=(jax.ShapeDtypeStruct((n, n), p_pred_prev.dtype), jax.ShapeDtypeStruct((n, dp), p_pred_prev.dtype)),
        interpret=interpret,
        compiler_params=params,
        name="ekf_covariance_step",
    )(p_pred_prev, w_prev, kernel, z, scale, f_m, fp, c, q_var, h_t)
