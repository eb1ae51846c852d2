"""Extended Kalman filter on the state augmented with the property (paper section 3.1).

The augmented state is x = [s; m]: the latent s f32[n] and, LAST, the property m in normalised
units ([0, 1] over ModelConfig.property_low..property_high). The property's dynamics are the
identity plus N(0, property_eps^2) noise.

`params` is anything providing `.config` (a ModelConfig) and the two linearisations

    params.linearise_dynamics(s, m, a) -> (s_next f32[n], F_s f32[n,n], F_m f32[n], q_std f32[n])
    params.linearise_observation(s)    -> (o f32[D], H f32[D,n], r_std f32[D])

i.e. the learned `activetouch.models.Params`, or an exact system from `activetouch.synthetic`.
All functions are pure and jit/vmap-able; batching is the caller's `jax.vmap`, and they follow
the dtype of their inputs (float32 by default, float64 under jax x64 for checks). Shapes are
checked at trace time (a ValueError naming the argument, before compilation). An unscented
variant with the same interface is in activetouch/ukf.py; `predict` and `update` (and so every
function here built on them) hand over to it where `ModelConfig.filter` is "ukf".

Numerics: covariances are symmetrised after every step; the update uses a Cholesky factor of the
innovation covariance S (+ cov_jitter * I), never an explicit inverse; the covariance update is
P - W^T W with W = L^-1 (P H^T)^T (a downdate), or the Joseph form when config.joseph_update.
"""

from __future__ import annotations

from typing import NamedTuple

import distrax
import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_solve, solve_triangular

from activetouch.config import ModelConfig


class Belief(NamedTuple):
    """Gaussian belief over x = [s; m]: mean f32[..., n+1], cov f32[..., n+1, n+1] (m last,
    normalised units). Leading axes (time, batch) are allowed where documented."""

    mean: jax.Array
    cov: jax.Array


def _config(params_or_config) -> ModelConfig:
    if isinstance(params_or_config, ModelConfig):
        return params_or_config
    config = getattr(params_or_config, "config", None)
    if not isinstance(config, ModelConfig):
        raise TypeError(
            f"expected a ModelConfig or params with a .config, got {type(params_or_config).__name__}"
        )
    return config


def _check_shape(name: str, x, shape: tuple) -> None:
    """Trace-time shape check (shapes are static), so errors come before compilation."""
    if tuple(jnp.shape(x)) != shape:
        raise ValueError(f"{name} has shape {tuple(jnp.shape(x))}, expected {shape}")


def _check_belief(c: ModelConfig, belief: Belief) -> None:
    _check_shape("belief.mean", belief.mean, (c.state_dim,))
    _check_shape("belief.cov", belief.cov, (c.state_dim, c.state_dim))


def _symmetrise(cov: jax.Array) -> jax.Array:
    return 0.5 * (cov + jnp.swapaxes(cov, -1, -2))


def normalise_property(params_or_config, m_physical):
    """Physical units -> normalised units ([0, 1] over the configured range)."""
    c = _config(params_or_config)
    return (m_physical - c.property_low) / c.property_range


def denormalise_property(params_or_config, m_normalised):
    """Normalised units -> physical units."""
    c = _config(params_or_config)
    return c.property_low + c.property_range * m_normalised


def initial_belief(params_or_config) -> Belief:
    """The prior belief: latent N(0, init_state_std^2 I), property N(init_property_mean,
    init_property_std^2) (mean in physical units in the config; middle of the range if None)."""
    c = _config(params_or_config)
    dtype = jnp.dtype(c.dtype)
    m0 = 0.5 if c.init_property_mean is None else normalise_property(c, c.init_property_mean)
    mean = jnp.concatenate([jnp.zeros((c.latent_dim,), dtype), jnp.full((1,), m0, dtype)])
    var = jnp.concatenate(
        [
            jnp.full((c.latent_dim,), c.init_state_std**2, dtype),
            jnp.full((1,), c.init_property_std**2, dtype),
        ]
    )
    return Belief(mean=mean, cov=jnp.diag(var))


def predict_from_linearisation(
    belief: Belief, s_next, f_s, f_m, q_std, property_eps: float
) -> Belief:
    """EKF time update given the dynamics linearised at the mean.

    x' = [f(s, m, a); m], F = [[F_s, F_m], [0, 1]], Q = diag(q_std^2, property_eps^2).
    Uses the block structure: the property row/column costs O(n^2), the latent block 2 n^2 (n+1).
    """
    n = f_s.shape[0]
    cov = belief.cov
    jac = jnp.concatenate([f_s, f_m[:, None]], axis=1)  # [n, n+1]
    top = jac @ cov  # [n, n+1] = F_top P
    p_ss = top @ jac.T + jnp.diag(q_std * q_std)
    p_sm = top[:, n]  # cov(s', m') = F_top P e_m
    p_mm = cov[n, n] + property_eps**2
    new_cov = jnp.block([[p_ss, p_sm[:, None]], [p_sm[None, :], jnp.reshape(p_mm, (1, 1))]])
    new_mean = jnp.concatenate([s_next, belief.mean[n:]])
    return Belief(mean=new_mean, cov=_symmetrise(new_cov))


def update_from_linearisation(
    belief: Belief, obs, o_pred, h_s, r_std, jitter: float, joseph: bool
) -> Belief:
    """EKF measurement update given the observation model linearised at the mean.

    o ~ N(h(s), diag(r_std^2)), H = [h_s, 0] (h does not depend on m). obs, o_pred: f32[D],
    h_s: f32[D, n]. S = H P H^T + R + jitter I is factored once (Cholesky).
    """
    n = h_s.shape[1]
    cov = belief.cov
    pht = cov[:, :n] @ h_s.T  # [n+1, D] = P H^T
    r_var = r_std * r_std
    s_mat = h_s @ pht[:n] + jnp.diag(r_var + jitter)
    chol = jnp.linalg.cholesky(_symmetrise(s_mat))
    innovation = obs - o_pred
    new_mean = belief.mean + pht @ cho_solve((chol, True), innovation)
    if joseph:
        gain = cho_solve((chol, True), pht.T).T  # [n+1, D]
        h_aug = jnp.concatenate([h_s, jnp.zeros((h_s.shape[0], 1), h_s.dtype)], axis=1)
        i_kh = jnp.eye(n + 1, dtype=cov.dtype) - gain @ h_aug
        new_cov = i_kh @ cov @ i_kh.T + (gain * r_var[None, :]) @ gain.T
    else:
        w = solve_triangular(chol, pht.T, lower=True)  # [D, n+1]
        new_cov = cov - w.T @ w
    return Belief(mean=new_mean, cov=_symmetrise(new_cov))


def predict(params, belief: Belief, action: jax.Array) -> Belief:
    """b_{t-1} -> b-bar_t under action a_{t-1}: f32[A]."""
    c = _config(params)
    if c.filter == "ukf":
        from activetouch import ukf

        return ukf.predict(params, belief, action)
    _check_belief(c, belief)
    _check_shape("action", action, (c.action_dim,))
    n = c.latent_dim
    s, m = belief.mean[:n], belief.mean[n]
    s_next, f_s, f_m, q_std = params.linearise_dynamics(s, m, action)
    return predict_from_linearisation(belief, s_next, f_s, f_m, q_std, c.property_eps)


def update(params, belief: Belief, obs: jax.Array) -> Belief:
    """b-bar_t -> b_t given the observation o_t: f32[D]."""
    c = _config(params)
    if c.filter == "ukf":
        from activetouch import ukf

        return ukf.update(params, belief, obs)
    _check_belief(c, belief)
    _check_shape("obs", obs, (c.obs_dim,))
    o_pred, h_s, r_std = params.linearise_observation(belief.mean[: c.latent_dim])
    return update_from_linearisation(belief, obs, o_pred, h_s, r_std, c.cov_jitter, c.joseph_update)


def filter_step(params, belief: Belief, action: jax.Array, obs: jax.Array) -> Belief:
    """update(predict(belief, action), obs)."""
    return update(params, predict(params, belief, action), obs)


def filter_sequence_with_predictions(params, belief0: Belief, actions, obs):
    """Like `filter_sequence`, returning (predicted b-bar_t, filtered b_t), each with leading T."""

    c = _config(params)
    t = jnp.shape(actions)[0] if jnp.ndim(actions) else 0
    _check_shape("actions", actions, (t, c.action_dim))
    _check_shape("obs", obs, (t, c.obs_dim))

    def step(belief, inputs):
        action, o = inputs
        predicted = predict(params, belief, action)
        filtered = update(params, predicted, o)
        return filtered, (predicted, filtered)

    _, (predicted, filtered) = jax.lax.scan(step, belief0, (actions, obs))
    return predicted, filtered


def filter_sequence(params, belief0: Belief, actions: jax.Array, obs: jax.Array) -> Belief:
    """Filtered beliefs b_1..b_T: Belief(mean f32[T, n+1], cov f32[T, n+1, n+1]).

    belief0: the belief before the first action; actions: f32[T, A]; obs: f32[T, D], where
    obs[t] is the observation that follows actions[t].
    """
    return filter_sequence_with_predictions(params, belief0, actions, obs)[1]


def property_marginal(belief: Belief) -> distrax.Normal:
    """b^m as a distrax.Normal in NORMALISED units (batched over leading axes)."""
    return distrax.Normal(loc=belief.mean[..., -1], scale=jnp.sqrt(belief.cov[..., -1, -1]))


def property_mean_std(params_or_config, belief: Belief):
    """(mean, std) of the property marginal in PHYSICAL units; leading axes kept."""
    c = _config(params_or_config)
    mean = denormalise_property(c, belief.mean[..., -1])
    std = c.property_range * jnp.sqrt(belief.cov[..., -1, -1])
    return mean, std
