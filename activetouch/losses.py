"""The paper's training loss (section 3.1), minimised:

    loss = alpha * (-L_o) + L_m          (alpha multiplies the observation term)

    L_o = sum_t (1/N) sum_i log N(o_t | h(s_t^i), Gamma(s_t^i) Gamma(s_t^i)^T),
          s_t^i = mu-bar_t^s + chol(P-bar_t^ss) xi^i,  xi^i ~ N(0, I)   (reparameterised samples
          of the PREDICTED belief's state marginal b-bar_t^s)
    L_m = -sum_t log b_t^m(m_true)   (the FILTERED property marginal, normalised units)

per sequence (sums over the sequence's steps), averaged over the batch. L_m is evaluated in the
filter's normalised property units; in physical units it differs by the constant
T log(property_range), which changes no gradient.
"""

from __future__ import annotations

import distrax
import jax
import jax.numpy as jnp

from activetouch import models
from activetouch.config import LossConfig
from activetouch.data import Batch
from activetouch.filter import (
    Belief,
    filter_sequence_with_predictions,
    normalise_property,
    property_marginal,
    property_mean_std,
)


def observation_log_likelihood(params: models.Params, predicted: Belief, obs, key, n_samples: int):
    """L_o of one sequence. predicted: Belief with leading T; obs f32[T, D] -> f32[]."""
    c = params.config
    n = c.latent_dim

    def one_step(mean, cov, o, k):
        cov_ss = cov[:n, :n] + c.cov_jitter * jnp.eye(n, dtype=cov.dtype)
        belief_s = distrax.MultivariateNormalTri(loc=mean[:n], scale_tri=jnp.linalg.cholesky(cov_ss))
        samples = belief_s.sample(seed=k, sample_shape=(n_samples,))  # [N, n], reparameterised
        def log_lik(s):  # log N(o | h(s), diag(Gamma(s))^2)
            return distrax.MultivariateNormalDiag(
                loc=models.observe(params, s), scale_diag=models.obs_std(params, s)
            ).log_prob(o)

        return jnp.mean(jax.vmap(log_lik)(samples))

    keys = jax.random.split(key, obs.shape[0])
    return jnp.sum(jax.vmap(one_step)(predicted.mean, predicted.cov, obs, keys))


def property_log_likelihood(params, filtered: Belief, property_physical) -> jax.Array:
    """sum_t log b_t^m(m_true) (normalised units). filtered: Belief with leading T -> f32[]."""
    m_true = normalise_property(params, property_physical)
    return jnp.sum(property_marginal(filtered).log_prob(m_true))


def sequence_loss(params, belief0: Belief, actions, obs, property_physical, key, config: LossConfig):
    """(loss f32[], metrics) of one sequence: alpha * (-L_o) + L_m."""
    predicted, filtered = filter_sequence_with_predictions(params, belief0, actions, obs)
    l_o = observation_log_likelihood(params, predicted, obs, key, config.n_samples)
    l_m = -property_log_likelihood(params, filtered, property_physical)
    m_mean, m_std = property_mean_std(params, Belief(filtered.mean[-1], filtered.cov[-1]))
    metrics = {
        "L_o": l_o,
        "L_m": l_m,
        "final_property_abs_error": jnp.abs(m_mean - property_physical),
        "final_property_std": m_std,
    }
    return config.alpha * (-l_o) + l_m, metrics


def loss_and_metrics(params, batch: Batch, key, config: LossConfig = LossConfig()):
    """(mean over the batch of the per-sequence loss f32[], dict of batch-mean metrics)."""
    keys = jax.random.split(key, batch.obs.shape[0])
    per_seq, metrics = jax.vmap(sequence_loss, in_axes=(None, 0, 0, 0, 0, 0, None))(
        params, batch.belief0, batch.actions, batch.obs, batch.property, keys, config
    )
    metrics = jax.tree.map(jnp.mean, metrics)
    return jnp.mean(per_seq), metrics


def loss(params, batch: Batch, key, config: LossConfig = LossConfig()) -> jax.Array:
    """The scalar training loss (see module docstring). key: PRNG key for the L_o samples."""
    return loss_and_metrics(params, batch, key, config)[0]
