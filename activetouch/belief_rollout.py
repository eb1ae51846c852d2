"""Simulated belief dynamics (paper section 3.2, Figure 2), fused for the planner.

For one candidate action sequence a_0..a_{H-1} and one sampled "true" state x_0 ~ b_0:

    world:   s_{t+1} = f(s_t, m, a_t) + Sigma(s_t, m, a_t) w_t,   m_{t+1} = m_t + eps w'_t
             o_{t+1} = h(s_{t+1}) + Gamma(s_{t+1}) v_t
    belief:  b_{t+1} = EKF update(EKF predict(b_t, a_t), o_{t+1})
    output:  log sigma^m_{t+1} = 0.5 log P_{t+1}[m, m],   t = 0..H-1

`params` is anything the filter accepts (`activetouch.filter`): a `.config` (ModelConfig) and

    params.linearise_dynamics(s, m, a) -> (s_next, F_s f32[n,n], F_m f32[n], q_std f32[n])
    params.linearise_observation(s)    -> (o f32[D], H f32[D,n], r_std f32[D])

The mathematics is exactly the filter's EKF (same jitter, same downdate form); what differs is
the arithmetic, which is what makes the planner fast:

1. The augmented covariance is kept in blocks, P = [[P_ss, p], [p^T, q]] with P_ss f32[n,n]
   (n = 128: aligned GEMMs), using F = [[F_s, F_m], [0, 1]] and H = [H_s, 0]:
       predict  P_ss' = F_s P_ss F_s^T + F_m (F_s p)^T + c F_m^T + diag(q_std^2),
                p' = c = F_s p + F_m q,  q' = q + eps^2
       update   U = P_ss' H_s^T, u = H_s p', S = H_s U + R + jitter I = L L^T,
                W = L^-1 U^T, w = L^-1 u:  P_ss -= W^T W, p -= W^T w, q -= w.w
   The Jacobians F_s (analytic GRU) and H_s (D reverse passes) come from `params`.
2. The last `implicit_steps` steps never form a predicted covariance. A step needs P'_ss only
   through U = P'_ss H_s^T (n x D), and P'_ss is a known linear map of the previous covariance,
   so U is obtained by applying the stored steps (F_s, low-rank and diagonal terms, W) to H_s^T
   down to the last explicit covariance: (4 j + 2) n^2 D flops at depth j instead of 4 n^3
   (j = 1: 3 n x n x D products instead of two n^3 ones). The last step also skips the world
   simulation (its observation would only move the mean, which no later step uses).
3. For the learned GRU, F_s is built transposed (`models.GRUCell.jacobian_transposed`: column scalings of
   the stored kernels, a contiguous pass, instead of row scalings of transposed kernels).
4. The world simulation uses the model's Jacobian-free `transition`/`emission` where it has them
   (under jit, unused Jacobians would be removed as dead code anyway).
5. The D x D innovation solve (Cholesky of S, then L^-1 applied to U^T, u and the innovation) is
   selectable, `small_solve=`: "lapack" (jnp.linalg.cholesky + solve_triangular; batched over
   candidates these become batched cuSOLVER/cuBLAS small-matrix calls on a GPU) or "unrolled"
   (`cholesky_unrolled` / `solve_lower_unrolled`: static loops over the D columns in plain
   elementwise jnp, which XLA fuses across the vmapped candidates). Same arithmetic up to rounding.
6. How the implicit steps apply F_s is selectable, `implicit_jacobian=`: "dense" (each level
   stores F_s^T f32[n,n] per candidate) or "factored" (the GRU's F_s^T = diag(z) + shared kernels
   x per-candidate column scalings, `models.GRUStateJacobian`: 3x the flops of a dense product, but
   under vmap the shared kernels make each application ONE large GEMM over all candidates, and no
   per-candidate n x n array is stored or read). With implicit_steps = H and "factored", the
   rollout forms no per-candidate n x n array at all: the only n x n matrix is the current
   belief's covariance, shared by every candidate. That trades the memory traffic of [K, n, n]
   arrays (what bounds the explicit steps on a GPU) for (2 j) shared-weight GEMMs at depth j.

The result equals `activetouch.filter.predict`/`update` applied step by step (tested to 1e-4;
measured 1e-7 at the paper's sizes). Differences in numerics: the n x n block is not
re-symmetrised each step, and the covariance update is always the downdate form
(ModelConfig.joseph_update is not used here; the two agree in exact arithmetic).

`RolloutConfig` gathers these choices (fused or reference, implicit steps, scan unroll, small
solve, implicit Jacobian) and `candidate_log_sigmas(..., config)` applies them: the engine every
planner shares (`mpc.PlanConfig.rollout`). None of them changes the result beyond rounding.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import solve_triangular

SMALL_SOLVES = ("lapack", "unrolled")
IMPLICIT_JACOBIANS = ("dense", "factored")
IMPLEMENTATIONS = ("fused", "reference")


@dataclass(frozen=True)
class RolloutConfig:
    """How a candidate's simulated belief is computed (speed only; module doc)."""

    implementation: str = "fused"  # "fused" (belief_log_sigmas) or "reference" (filter.predict/update)
    implicit_steps: int = 3  # final steps whose covariance stays implicit (module doc 2)
    scan_unroll: int = 1  # lax.scan unroll of the explicit steps
    # D x D innovation solve, one of SMALL_SOLVES (module doc 5); "unrolled" measured 1.6x faster
    # per plan on a 2-core CPU at K = 256, 3 % on an H100 at K = 4096
    small_solve: str = "unrolled"
    # how implicit steps apply F_s, one of IMPLICIT_JACOBIANS (module doc 6); "factored" with
    # implicit_steps = horizon forms no per-candidate n x n array: for GPUs
    implicit_jacobian: str = "dense"

    def __post_init__(self):
        for name in ("implicit_steps", "scan_unroll"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"RolloutConfig.{name} must be an int >= 1, got {value!r}")
        for name, choices in (("implementation", IMPLEMENTATIONS), ("small_solve", SMALL_SOLVES),
                              ("implicit_jacobian", IMPLICIT_JACOBIANS)):
            if getattr(self, name) not in choices:
                raise ValueError(f"RolloutConfig.{name} must be one of {choices}, got {getattr(self, name)!r}")


class RolloutNoise(NamedTuple):
    """Standard-normal draws for one simulated world: process f32[H, n+1] (latent, then the
    property's random walk) and observation f32[H, D]."""

    process: jax.Array
    obs: jax.Array


def sample_rollout_noise(key: jax.Array, horizon: int, state_dim: int, obs_dim: int, dtype) -> RolloutNoise:
    """Draws w (f32[H, n+1]) and v (f32[H, D]) for one simulated world."""
    k_w, k_v = jax.random.split(key)
    return RolloutNoise(
        process=jax.random.normal(k_w, (horizon, state_dim), dtype),
        obs=jax.random.normal(k_v, (horizon, obs_dim), dtype),
    )


def sample_states(belief, xi: jax.Array) -> jax.Array:
    """x = mean + chol(cov) xi: states f32[N, n+1] from the belief (factored once),
    xi: f32[N, n+1] standard normal."""
    chol = jnp.linalg.cholesky(belief.cov)
    return belief.mean[None, :] + xi @ chol.T


def _sym(a: jax.Array) -> jax.Array:
    return 0.5 * (a + a.T)


def cholesky_unrolled(s: jax.Array) -> jax.Array:
    """Lower Cholesky factor L f32[D, D] of an SPD s f32[D, D] (reads its lower triangle), by a
    static loop over the D columns (left-looking): only elementwise ops, slices and one stack, so
    that under `jax.vmap` XLA fuses it; no lax.linalg call. NaN where s is not positive definite."""
    d = s.shape[-1]
    cols = []
    for j in range(d):
        v = s[:, j]
        for col in cols:  # v -= L[:, k] L[j, k], k < j
            v = v - col * col[j]
        below = np.arange(d) >= j  # static: rows above the diagonal are exactly zero
        cols.append(jnp.where(below, v / jnp.sqrt(v[j]), 0.0))
    return jnp.stack(cols, axis=1)


def solve_lower_unrolled(chol: jax.Array, b: jax.Array) -> jax.Array:
    """L^-1 b by forward substitution unrolled over the D rows: chol f32[D, D] lower triangular
    (only that triangle is read), b f32[D] or f32[D, k]; returns b's shape. Elementwise ops only."""
    rows = []
    for i in range(chol.shape[-1]):
        r = b[i]
        for j, x in enumerate(rows):  # r -= L[i, j] x_j, j < i
            r = r - chol[i, j] * x
        rows.append(r / chol[i, i])
    return jnp.stack(rows)


def _small_solvers(small_solve: str):
    """(cholesky, solve_lower) for `small_solve` in SMALL_SOLVES: f32[D, D] -> L, and
    (L, b f32[D] or f32[D, k]) -> L^-1 b."""
    if small_solve == "lapack":
        return jnp.linalg.cholesky, lambda chol, b: solve_triangular(chol, b, lower=True)
    if small_solve == "unrolled":
        return cholesky_unrolled, solve_lower_unrolled
    raise ValueError(f"small_solve must be one of {SMALL_SOLVES}, got {small_solve!r}")


class _Carry(NamedTuple):
    mu_s: jax.Array  # f32[n] belief mean, latent
    mu_m: jax.Array  # f32[]  belief mean, property
    p_ss: jax.Array  # f32[n, n]
    p_sm: jax.Array  # f32[n]
    p_mm: jax.Array  # f32[]
    x_s: jax.Array  # f32[n] simulated world state
    x_m: jax.Array  # f32[] simulated world property


def _world_step(params, eps, x_s, x_m, a, w, v):
    """One step of the generative model: (s', m', o'). Jacobian-free where the model has
    `transition`/`emission` (else its linearisations, whose Jacobians jit removes as dead code)."""
    n = x_s.shape[0]
    if hasattr(params, "transition"):
        s_mean, q_std = params.transition(x_s, x_m, a)
    else:
        s_mean, _, _, q_std = params.linearise_dynamics(x_s, x_m, a)
    s_next = s_mean + q_std * w[:n]
    m_next = x_m + eps * w[n]
    if hasattr(params, "emission"):
        o_mean, r_std = params.emission(s_next)
    else:
        o_mean, _, r_std = params.linearise_observation(s_next)
    return s_next, m_next, o_mean + r_std * v


def _linearise_dynamics_t(params, s, m, a):
    """Like params.linearise_dynamics but returning F_s TRANSPOSED, f32[n, n]: the model's own
    `linearise_dynamics_transposed` where it has one (the learned GRU builds it from column
    scalings of its stored kernels, ~7x faster than forming F_s); else the transpose of its F_s."""
    if hasattr(params, "linearise_dynamics_transposed"):
        return params.linearise_dynamics_transposed(s, m, a)
    s_next, f_s, f_m, q_std = params.linearise_dynamics(s, m, a)
    return s_next, f_s.T, f_m, q_std


class _DenseJacobian(NamedTuple):
    """F_s held as its transpose ft = F_s^T f32[n, n] (one per candidate), with the interface of
    `models.GRUStateJacobian`."""

    ft: jax.Array

    def transpose_apply(self, v: jax.Array) -> jax.Array:
        return self.ft @ v

    def apply(self, y: jax.Array) -> jax.Array:
        return self.ft.T @ y


def _linearise_dynamics_op(params, s, m, a, implicit_jacobian: str):
    """(s_next, F_s as an operator with .apply / .transpose_apply, F_m, q_std). "factored" uses the
    model's `linearise_dynamics_factored` where it has one (the learned GRU: shared kernels and
    per-candidate diagonals, no per-candidate n x n array), else the dense F_s^T."""
    if implicit_jacobian == "factored" and hasattr(params, "linearise_dynamics_factored"):
        return params.linearise_dynamics_factored(s, m, a)
    s_next, ft, f_m, q_std = _linearise_dynamics_t(params, s, m, a)
    return s_next, _DenseJacobian(ft), f_m, q_std


def _innovation_cholesky(small_solve: str, jitter, h_s, u_mat, r_std):
    """(L, solve_lower) for the update: L L^T = S = H_s U + diag(r_std^2 + jitter) f32[D, D],
    with U = P'_ss H_s^T f32[n, D]; solve_lower(L, b) = L^-1 b (SMALL_SOLVES' pair)."""
    cholesky, solve_lower = _small_solvers(small_solve)
    return cholesky(_sym(h_s @ u_mat + jnp.diag(r_std * r_std + jitter))), solve_lower


def _full_step(params, eps, jitter, carry: _Carry, inputs, small_solve: str = "unrolled"):
    a, w, v = inputs
    x_s, x_m, obs = _world_step(params, eps, carry.x_s, carry.x_m, a, w, v)

    # EKF predict (block form). ft = F_s^T; P_ss symmetric so P_ss F_s^T = (F_s P_ss)^T.
    s_bar, ft, f_m, q_std = _linearise_dynamics_t(params, carry.mu_s, carry.mu_m, a)
    fp = carry.p_sm @ ft  # F_s p
    c = fp + f_m * carry.p_mm
    p_ss = ft.T @ (carry.p_ss @ ft) + jnp.outer(f_m, fp) + jnp.outer(c, f_m) + jnp.diag(q_std * q_std)
    p_mm = carry.p_mm + eps * eps

    # EKF update with H = [H_s, 0]
    o_bar, h_s, r_std = params.linearise_observation(s_bar)
    u_mat = p_ss @ h_s.T  # [n, D]
    chol, solve_lower = _innovation_cholesky(small_solve, jitter, h_s, u_mat, r_std)
    w_mat = solve_lower(chol, u_mat.T)  # [D, n]
    w_vec = solve_lower(chol, h_s @ c)  # [D]
    e = solve_lower(chol, obs - o_bar)  # [D]
    new = _Carry(
        mu_s=s_bar + e @ w_mat,
        mu_m=carry.mu_m + w_vec @ e,
        p_ss=p_ss - w_mat.T @ w_mat,
        p_sm=c - w_vec @ w_mat,
        p_mm=p_mm - w_vec @ w_vec,
        x_s=x_s,
        x_m=x_m,
    )
    return new, 0.5 * jnp.log(new.p_mm)


class _Level(NamedTuple):
    """One implicit covariance step: P_k = F_s P_{k-1} F_s^T + F_m fp^T + c F_m^T + diag(q_var)
    - W^T W, with f_s the operator F_s (`_DenseJacobian` or `models.GRUStateJacobian`), f_m,
    fp = F_s p_{k-1}, c, q_var f32[n], w_mat f32[D,n] (None while the step's update is pending)."""

    f_s: object
    f_m: jax.Array
    fp: jax.Array
    c: jax.Array
    q_var: jax.Array
    w_mat: jax.Array | None


def _apply_cov(p_explicit: jax.Array, levels: tuple, v: jax.Array) -> jax.Array:
    """P_ss v for the implicit covariance `levels` on top of the explicit p_explicit f32[n,n];
    v: f32[n, k]. Costs (4 len(levels) + 2) n^2 k flops with dense F_s (3x the 4 with factored
    ones): no n^3 term."""
    if not levels:
        return p_explicit @ v
    lv = levels[-1]
    out = lv.f_s.apply(_apply_cov(p_explicit, levels[:-1], lv.f_s.transpose_apply(v)))
    out = out + jnp.outer(lv.f_m, lv.fp @ v) + jnp.outer(lv.c, lv.f_m @ v) + lv.q_var[:, None] * v
    if lv.w_mat is not None:
        out = out - lv.w_mat.T @ (lv.w_mat @ v)
    return out


def _implicit_tail(params, eps, jitter, carry: _Carry, actions, noise: RolloutNoise,
                   small_solve: str = "unrolled", implicit_jacobian: str = "dense") -> jax.Array:
    """The last r = len(actions) steps without ever forming a predicted covariance: each step
    needs only P'_ss H^T (n x D), obtained by applying the stored steps to H^T (`_apply_cov`).
    Step j of the tail costs (4 j + 2) n^2 D covariance flops instead of 4 n^3."""
    r = actions.shape[0]
    levels: tuple = ()
    mu_s, mu_m, p_sm, p_mm = carry.mu_s, carry.mu_m, carry.p_sm, carry.p_mm
    x_s, x_m = carry.x_s, carry.x_m
    log_sigma = []
    for k in range(r):
        last = k == r - 1
        a = actions[k]
        if not last:  # the last observation would only move the mean, which nothing uses
            x_s, x_m, obs = _world_step(params, eps, x_s, x_m, a, noise.process[k], noise.obs[k])
        s_bar, f_s, f_m, q_std = _linearise_dynamics_op(params, mu_s, mu_m, a, implicit_jacobian)
        fp = f_s.apply(p_sm)
        c = fp + f_m * p_mm
        pending = _Level(f_s=f_s, f_m=f_m, fp=fp, c=c, q_var=q_std * q_std, w_mat=None)
        o_bar, h_s, r_std = params.linearise_observation(s_bar)
        u_mat = _apply_cov(carry.p_ss, levels + (pending,), h_s.T)  # P'_ss H^T, [n, D]
        chol, solve_lower = _innovation_cholesky(small_solve, jitter, h_s, u_mat, r_std)
        w_vec = solve_lower(chol, h_s @ c)
        p_mm = p_mm + eps * eps - w_vec @ w_vec
        log_sigma.append(0.5 * jnp.log(p_mm))
        if not last:
            w_mat = solve_lower(chol, u_mat.T)  # [D, n]
            e = solve_lower(chol, obs - o_bar)
            mu_s = s_bar + e @ w_mat
            mu_m = mu_m + w_vec @ e
            p_sm = c - w_vec @ w_mat
            levels = levels + (pending._replace(w_mat=w_mat),)
    return jnp.stack(log_sigma)


def implicit_step_count(horizon: int, implicit_steps: int) -> int:
    """How many of the `horizon` steps `belief_log_sigmas` runs implicitly: implicit_steps clipped
    to [1, horizon] (the last step is always implicit); the other horizon - r steps are explicit."""
    return max(1, min(int(implicit_steps), horizon))


def belief_log_sigmas(
    params,
    belief,
    x0: jax.Array,
    actions: jax.Array,
    noise: RolloutNoise,
    unroll: int | bool = 1,
    implicit_steps: int = 1,
    small_solve: str = "unrolled",
    implicit_jacobian: str = "dense",
) -> jax.Array:
    """log sigma^m_t (normalised units) for t = 1..H of the simulated belief: f32[H].

    belief: the current Belief (mean f32[n+1], cov f32[n+1, n+1]); x0: f32[n+1] the sampled true
    state [s; m]; actions: f32[H, A]; noise: RolloutNoise with leading axis H; unroll: passed
    to `lax.scan` over the explicit steps; implicit_steps: how many final steps (1..H) use the
    implicit covariance (`_implicit_tail`; fewer flops, narrower matrix products); small_solve:
    how the D x D innovation covariance is factored and solved, one of SMALL_SOLVES (module doc 5);
    implicit_jacobian: how the implicit steps apply F_s, one of IMPLICIT_JACOBIANS (module doc 6).
    """
    _small_solvers(small_solve)  # validates before tracing anything
    if implicit_jacobian not in IMPLICIT_JACOBIANS:
        raise ValueError(f"implicit_jacobian must be one of {IMPLICIT_JACOBIANS}, got {implicit_jacobian!r}")
    c = params.config
    n = c.latent_dim
    eps = c.property_eps
    jitter = c.cov_jitter
    cov = belief.cov
    carry = _Carry(
        mu_s=belief.mean[:n],
        mu_m=belief.mean[n],
        p_ss=cov[:n, :n],
        p_sm=cov[:n, n],
        p_mm=cov[n, n],
        x_s=x0[:n],
        x_m=x0[n],
    )
    horizon = actions.shape[0]
    r = implicit_step_count(horizon, implicit_steps)
    head = horizon - r
    outputs = []
    if head > 0:
        step = lambda cr, inp: _full_step(params, eps, jitter, cr, inp, small_solve)  # noqa: E731
        carry, log_sigma_head = jax.lax.scan(
            step, carry, (actions[:head], noise.process[:head], noise.obs[:head]), unroll=unroll
        )
        outputs.append(log_sigma_head)
    tail_noise = RolloutNoise(process=noise.process[head:], obs=noise.obs[head:])
    outputs.append(_implicit_tail(params, eps, jitter, carry, actions[head:], tail_noise, small_solve,
                                  implicit_jacobian))
    return jnp.concatenate(outputs)


def belief_log_sigmas_reference(params, belief, x0, actions, noise: RolloutNoise) -> jax.Array:
    """The same quantity computed with `activetouch.filter.predict`/`update` (full (n+1)^2
    covariance every step, world simulated every step; the unscented filter's where
    ModelConfig.filter is "ukf"). The fused version is tested against it."""
    from activetouch import filter as belief_filter

    c = params.config
    n = c.latent_dim

    def step(carry, inputs):
        b, x_s, x_m = carry
        a, w, v = inputs
        x_s, x_m, obs = _world_step(params, c.property_eps, x_s, x_m, a, w, v)
        b = belief_filter.update(params, belief_filter.predict(params, b, a), obs)
        return (b, x_s, x_m), 0.5 * jnp.log(b.cov[n, n])

    _, log_sigma = jax.lax.scan(step, (belief, x0[:n], x0[n]), (actions, noise.process, noise.obs))
    return log_sigma


def candidate_log_sigmas(params, belief, x0, actions, noise: RolloutNoise, config: RolloutConfig) -> jax.Array:
    """log sigma^m_t f32[H] of one candidate (actions f32[H, A]) in one simulated world (x0
    f32[n+1], noise with leading axis H), computed as `config` says."""
    if config.implementation == "reference":
        return belief_log_sigmas_reference(params, belief, x0, actions, noise)
    return belief_log_sigmas(params, belief, x0, actions, noise, unroll=config.scan_unroll,
                             implicit_steps=config.implicit_steps, small_solve=config.small_solve,
                             implicit_jacobian=config.implicit_jacobian)


def rollout_flops(config, horizon: int, implicit_steps: int = 1, implicit_jacobian: str = "dense") -> dict:
    """Analytic floating-point operation count of `belief_log_sigmas` for one candidate with the
    learned model's architecture (GRU n, MLPs of n_layers x hidden_dim), multiply-add = 2 flops,
    elementwise activations not counted (checked against XLA's cost analysis by the benchmark).
    Returns {"full_step", "tail", "per_candidate", "covariance_predict"} in flops; the n^3 term
    is the explicit predicted covariance F_s P F_s^T of each of the H - implicit_steps head steps.
    With implicit_jacobian="factored" an F_s product costs 6 n^2 per column (3 kernel blocks)
    instead of 2 n^2, and the tail builds no dense F_s^T."""
    n, d, a = config.latent_dim, config.obs_dim, config.action_dim
    h, layers = config.hidden_dim, config.n_layers
    r = implicit_step_count(horizon, implicit_steps)

    def mlp(inp, out):
        return 2 * inp * h + (layers - 1) * 2 * h * h + 2 * h * out

    gru_fwd = 2 * n * 3 * n + 2 * (1 + a) * 3 * n
    proc = mlp(n + 1 + a, n)
    obs_fwd = mlp(n, d)
    obs_jac = obs_fwd + d * obs_fwd  # forward, then D reverse passes (input cotangents only)
    world = gru_fwd + proc + 2 * obs_fwd
    dense_ft = 8 * n * n  # building F_s^T from the scaled kernel blocks
    linearise = gru_fwd + dense_ft + proc + obs_jac + obs_fwd  # + obs_std
    cov_predict = 4 * n**3 + 8 * n * n
    chol = d**3 // 3
    update = 2 * n * n * d + 2 * n * d * d + chol + n * d * d + 2 * n * n * d + 6 * n * d
    full = world + linearise + cov_predict + update
    factored = implicit_jacobian == "factored"
    f_cost = 6 * n * n if factored else 2 * n * n  # one F_s (or F_s^T) product, per column
    tail_linearise = linearise - dense_ft if factored else linearise
    tail = 0
    for k in range(r):
        depth = k + 1
        # depth levels of (F_s^T v, F_s y, low-rank and diagonal terms) on H^T f32[n, D], then P_ss
        apply = 2 * depth * f_cost * d + 2 * n * n * d + depth * (7 * n * d + 4 * n * d * d)
        step = tail_linearise + f_cost + 2 * n * n + apply + 2 * n * d * d + chol + d * d
        if k < r - 1:
            step += world + n * d * d + d * d + 4 * n * d
        tail += step
    return {
        "full_step": full,
        "tail": tail,
        "per_candidate": (horizon - r) * full + tail,
        "covariance_predict": cov_predict,
    }
