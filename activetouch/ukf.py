"""Unscented Kalman filter on the augmented state x = [s; m], behind the EKF's interface
(`predict`, `update`, `filter_step`, `filter_sequence` of activetouch/filter.py, same Belief).

Not in the paper (it uses the EKF). Sigma points of the scaled unscented transform, 2N + 1 for
N = n + 1; no Jacobians: `params` must provide

    params.transition(s, m, a) -> (s_next f32[n], q_std f32[n])
    params.emission(s)         -> (o f32[D], r_std f32[D])

(the learned `models.Params` and `synthetic.LinearGaussianModel` do). The state-dependent noise
covariances enter as their sigma-point means, E[diag(q_std(x)^2)] and E[diag(r_std(x)^2)].
Exact (equal to the Kalman filter) on linear-Gaussian systems. Cost: 2N + 1 evaluations of all
four networks and an N x N outer-product sum per step; at the paper's sizes an estimated
~160 MFLOP per step against ~14 MFLOP for the EKF (whose GRU Jacobian is analytic), so about
10x the EKF's arithmetic. The training loss (activetouch/losses.py) uses the EKF.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_solve, solve_triangular

from activetouch.filter import Belief, _check_belief, _check_shape, _config, _symmetrise, initial_belief  # noqa: F401


@dataclass(frozen=True)
class UnscentedConfig:
    """Scaled unscented transform: lambda = alpha^2 (N + kappa) - N; beta = 2 is optimal for
    Gaussians. The defaults (alpha 1, kappa 0) put the points at +- sqrt(N) sigma, all outer
    weights 1 / (2N) and no weight on the centre point's mean."""

    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0

    def __post_init__(self):
        if not self.alpha > 0:
            raise ValueError(f"UnscentedConfig.alpha must be > 0, got {self.alpha!r}")


def _weights(dim: int, ut: UnscentedConfig, dtype):
    lam = ut.alpha**2 * (dim + ut.kappa) - dim
    if not dim + lam > 0:
        raise ValueError(f"UnscentedConfig gives N + lambda = {dim + lam} <= 0 for N = {dim}")
    outer = jnp.full((2 * dim,), 0.5 / (dim + lam), dtype)
    wm = jnp.concatenate([jnp.full((1,), lam / (dim + lam), dtype), outer])
    wc = jnp.concatenate([jnp.full((1,), lam / (dim + lam) + 1.0 - ut.alpha**2 + ut.beta, dtype), outer])
    return dim + lam, wm, wc


def sigma_points(belief: Belief, ut: UnscentedConfig = UnscentedConfig()):
    """(points f32[2N+1, N], mean weights f32[2N+1], covariance weights f32[2N+1])."""
    dim = belief.mean.shape[0]
    scale, wm, wc = _weights(dim, ut, belief.mean.dtype)
    chol = jnp.linalg.cholesky(scale * belief.cov)
    offsets = chol.T  # rows: the columns of the scaled square root
    points = jnp.concatenate([belief.mean[None, :], belief.mean[None, :] + offsets, belief.mean[None, :] - offsets])
    return points, wm, wc


def predict(params, belief: Belief, action: jax.Array, ut: UnscentedConfig = UnscentedConfig()) -> Belief:
    """b_{t-1} -> b-bar_t under action f32[A] (unscented transform of the dynamics)."""
    c = _config(params)
    _check_belief(c, belief)
    _check_shape("action", action, (c.action_dim,))
    n = c.latent_dim
    points, wm, wc = sigma_points(belief, ut)
    s_next, q_std = jax.vmap(params.transition, in_axes=(0, 0, None))(points[:, :n], points[:, n], action)
    moved = jnp.concatenate([s_next, points[:, n:]], axis=1)
    mean = wm @ moved
    dev = moved - mean[None, :]
    noise = jnp.concatenate([wm @ (q_std * q_std), jnp.full((1,), c.property_eps**2, mean.dtype)])
    cov = (wc[:, None] * dev).T @ dev + jnp.diag(noise)
    return Belief(mean=mean, cov=_symmetrise(cov))


def update(params, belief: Belief, obs: jax.Array, ut: UnscentedConfig = UnscentedConfig()) -> Belief:
    """b-bar_t -> b_t given obs f32[D]."""
    c = _config(params)
    _check_belief(c, belief)
    _check_shape("obs", obs, (c.obs_dim,))
    n = c.latent_dim
    points, wm, wc = sigma_points(belief, ut)
    o_pts, r_std = jax.vmap(params.emission)(points[:, :n])
    o_mean = wm @ o_pts
    do = o_pts - o_mean[None, :]
    dx = points - belief.mean[None, :]
    s_mat = (wc[:, None] * do).T @ do + jnp.diag(wm @ (r_std * r_std) + c.cov_jitter)
    cross = (wc[:, None] * dx).T @ do  # [N, D]
    chol = jnp.linalg.cholesky(_symmetrise(s_mat))
    mean = belief.mean + cross @ cho_solve((chol, True), obs - o_mean)
    w = solve_triangular(chol, cross.T, lower=True)  # [D, N]
    return Belief(mean=mean, cov=_symmetrise(belief.cov - w.T @ w))


def filter_step(params, belief: Belief, action, obs, ut: UnscentedConfig = UnscentedConfig()) -> Belief:
    return update(params, predict(params, belief, action, ut), obs, ut)


def filter_sequence_with_predictions(params, belief0: Belief, actions, obs, ut: UnscentedConfig = UnscentedConfig()):
    """(predicted b-bar_t, filtered b_t), each with leading T; shapes as in filter.filter_sequence."""

    def step(belief, inputs):
        action, o = inputs
        predicted = predict(params, belief, action, ut)
        filtered = update(params, predicted, o, ut)
        return filtered, (predicted, filtered)

    _, (predicted, filtered) = jax.lax.scan(step, belief0, (actions, obs))
    return predicted, filtered


def filter_sequence(params, belief0: Belief, actions, obs, ut: UnscentedConfig = UnscentedConfig()) -> Belief:
    """Filtered beliefs b_1..b_T (mean f32[T, n+1], cov f32[T, n+1, n+1]); actions f32[T, A],
    obs f32[T, D], obs[t] follows actions[t]."""
    return filter_sequence_with_predictions(params, belief0, actions, obs, ut)[1]
