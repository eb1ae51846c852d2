"""The learned GRU's linearisation with the Jacobian TRANSPOSED, for the planner's hot loop.

`activetouch.models.dynamics_jacobian` returns F_s = df/ds, whose rows are row-scaled copies of
the transposed hidden kernels; materialising it means a transposed (strided) read of the weights
for every candidate. F_s^T instead is diag(z) plus COLUMN scalings of the kernels as stored
([in, out] layout), a contiguous pass that XLA vectorises (measured ~7x faster at K = 256 on the
2-core CPU). Same mathematics, tested equal to `models.dynamics_jacobian` and `models.process_std`.

This reads the GRU's weights through the module that `Params` merges; the gate formulas must
stay in step with `activetouch.models.GRUCell` (the equality test guards that).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from activetouch import models


def is_learned_gru(params) -> bool:
    """True for the learned world model's `models.Params` (the only model with this fast path)."""
    return isinstance(params, models.Params)


def linearise_dynamics_transposed(params: "models.Params", s: jax.Array, m: jax.Array, a: jax.Array):
    """(s_next f32[n], F_s^T f32[n, n], F_m f32[n], process_std f32[n]) at (s, m, a)."""
    module = params.module()
    gru = module.dynamics
    n = gru.hidden_dim
    x = jnp.concatenate([jnp.reshape(m, (1,)), a])
    z, r, u, c = gru.gates(s, x)
    s_next = (1.0 - z) * c + z * s
    dz = z * (1.0 - z)
    dr = r * (1.0 - r)
    dc = (1.0 - c * c) * (1.0 - z)
    row_z = (s - c) * dz
    row_c = dc * r
    row_r = dc * u * dr
    kh = gru.hidden_gates.kernel[...]  # [n, 3n]: d(gate_i)/d(h_j) = kh[j, i]
    f_s_t = (
        jnp.diag(z)
        + kh[:, :n] * row_z[None, :]
        + kh[:, n : 2 * n] * row_r[None, :]
        + kh[:, 2 * n :] * row_c[None, :]
    )
    kx = gru.input_gates.kernel[...]  # [1 + A, 3n]; row 0 is the property's
    f_m = kx[0, :n] * row_z + kx[0, n : 2 * n] * row_r + kx[0, 2 * n :] * dc
    return s_next, f_s_t, f_m, models.process_std(params, s, m, a)
