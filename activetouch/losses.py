"""The paper's training loss (section 3.1), minimised:

    loss = alpha * (-L_o) + L_m          (alpha multiplies the observation term)

    L_o = sum_t (1/N) sum_i log N(o_t | h(s_t^i), Gamma(s_t^i) Gamma(s_t^i)^T),
          s_t^i = mu-bar_t^s + chol(P-bar_t^ss) xi^i,  xi^i ~ N(0, I)   (reparameterised samples
          of the PREDICTED belief's state marginal b-bar_t^s)
    L_m = -sum_t log b_t^m(m_true)   (the FILTERED property marginal, normalised units)

per sequence (sums over the sequence's steps), averaged over the batch. L_m is evaluated in the
filter's normalised property units; in physical units it differs by the constant
T log(property_range), which changes no gradient.

Beyond the paper (LossConfig.open_loop_weight beta, default 0): loss += beta * (-L_ol),

    L_ol = sum_{t<K} (1/N) sum_i log N(o_t | h(s_{t+1}^i), Gamma(s_{t+1}^i)^2),
           s_0^i ~ b_0^s | m = m_true,  s_{t+1}^i = f(s_t^i, m_true, a_t)

the observations of the first K steps under the world model run OPEN LOOP from the stored belief
(conditioned on the true property), with no filter update. The planner simulates each candidate
exactly so (`belief_rollout`); L_o alone trains one-step predictions, after which the model need
not foresee, say, a contact several steps ahead.

Also beyond the paper (LossConfig.latent_overshoot_weight lambda, default 0): loss += lambda * L_lat,

    L_lat = sum_{t<K} || s_{t+1} - sg(mu_{t+1}^s) ||^2,
            s_0 = E[b_0^s | m = m_true],  s_{t+1} = f(s_t, m_true, a_t)

the open-loop latent path (from the stored belief's mean given the true property) pulled onto the
FILTERED latent means mu^s (stop-gradient: a target for the dynamics alone, the filter is not
pulled towards it): latent overshooting (Hafner et al., PlaNet, 2019). L_ol asks the open-loop
observations to be likely, which a model may also meet by predicting no contact with a wide
Gamma; L_lat asks the open-loop latent to reach the states the filter visits, from which the
observation model already predicts contact one step ahead (experiments/diagnose_planner.py onestep).

Also beyond the paper (LossConfig.free_space_weight w, default 0): loss += w * L_free,

    L_free = sum_t [ |F_t - F_rest| < free_space_force_n ] * 1/2 log(P-bar_t^mm / P_t^mm)

the property information (nats) that the updates draw from observations in which the wrist
feels nothing (F_t the force the observation o_t reads, F_rest its reading at reset). No object's
property reaches a finger that touches nothing, so whatever the property's variance loses there
is the model's own invention; and the planner, which ranks candidates by their simulated sigma,
rewards exactly that invention when it is not penalised (experiments/FINDINGS.md, "Does the
estimator's sigma follow the information?"). The threshold is a property of the sensor, the same
for every task: it says that touch needs contact, not where or how to touch.
"""

from __future__ import annotations

import distrax
import jax
import jax.numpy as jnp

from activetouch import models
from activetouch.config import LossConfig
from activetouch.data import Batch
from activetouch.features import is_free_space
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


def _latent_given_property(params: models.Params, belief0: Belief, m):
    """The latent marginal of belief0 conditioned on the property m (normalised): (mean f32[n],
    Cholesky factor of its covariance f32[n, n])."""
    c = params.config
    n = c.latent_dim
    mean, cov = belief0.mean, belief0.cov
    gain = cov[:n, n] / cov[n, n]
    cond_mean = mean[:n] + gain * (m - mean[n])
    cond_cov = cov[:n, :n] - jnp.outer(gain, cov[:n, n]) + c.cov_jitter * jnp.eye(n, dtype=cov.dtype)
    return cond_mean, jnp.linalg.cholesky(0.5 * (cond_cov + cond_cov.T))


def latent_overshoot_loss(params: models.Params, belief0: Belief, actions, filtered_mean, property_physical,
                          steps: int | None = None):
    """L_lat of one sequence (module doc): belief0 the belief before actions[0], actions f32[L, A],
    filtered_mean f32[L, n+1] (the filtered belief means after each action's observation; no
    gradient flows into them), property (physical units), the first `steps` (None = L) -> f32[]."""
    n = params.config.latent_dim
    steps = actions.shape[0] if steps is None else min(steps, actions.shape[0])
    m = normalise_property(params, property_physical)
    s0, _ = _latent_given_property(params, belief0, m)

    def step(s, a):
        s = models.dynamics(params, s, m, a)
        return s, s

    _, path = jax.lax.scan(step, s0, actions[:steps])
    return jnp.sum((path - jax.lax.stop_gradient(filtered_mean[:steps, :n])) ** 2)


def open_loop_log_likelihood(params: models.Params, belief0: Belief, actions, obs, property_physical, key,
                             n_samples: int, steps: int | None = None):
    """L_ol of one sequence (module doc): belief0 the belief before actions[0], actions f32[L, A],
    obs f32[L, D] (obs[t] follows actions[t]), property (physical units), the first `steps`
    (None = L) observations -> f32[]."""
    n = params.config.latent_dim
    steps = obs.shape[0] if steps is None else min(steps, obs.shape[0])
    m = normalise_property(params, property_physical)
    cond_mean, chol = _latent_given_property(params, belief0, m)
    s0 = cond_mean[None] + jax.random.normal(key, (n_samples, n), cond_mean.dtype) @ chol.T  # [N, n]

    def step(s, inputs):
        a, o = inputs
        s = jax.vmap(lambda x: models.dynamics(params, x, m, a))(s)
        log_lik = jax.vmap(lambda x: distrax.MultivariateNormalDiag(
            loc=models.observe(params, x), scale_diag=models.obs_std(params, x)).log_prob(o))(s)
        return s, jnp.mean(log_lik)

    _, per_step = jax.lax.scan(step, s0, (actions[:steps], obs[:steps]))
    return jnp.sum(per_step)


def free_space_information(params, predicted: Belief, filtered: Belief, obs, force_n: float) -> jax.Array:
    """L_free of one sequence (module doc): predicted, filtered Beliefs with leading T, obs f32[T, D]
    features (obs[t] the observation of the update from predicted[t] to filtered[t]) -> f32[] nats."""
    n = params.config.latent_dim
    free = is_free_space(obs, force_n)
    gained = 0.5 * (jnp.log(predicted.cov[:, n, n]) - jnp.log(filtered.cov[:, n, n]))
    return jnp.sum(jnp.where(free, gained, 0.0))


def property_log_likelihood(params, filtered: Belief, property_physical) -> jax.Array:
    """sum_t log b_t^m(m_true) (normalised units). filtered: Belief with leading T -> f32[]."""
    m_true = normalise_property(params, property_physical)
    return jnp.sum(property_marginal(filtered).log_prob(m_true))


def sequence_loss(params, belief0: Belief, actions, obs, property_physical, key, config: LossConfig):
    """(loss f32[], metrics) of one sequence: alpha * (-L_o) + L_m [+ open_loop_weight * (-L_ol)]
    [+ latent_overshoot_weight * L_lat] [+ free_space_weight * L_free]."""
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
    total = config.alpha * (-l_o) + l_m
    if config.open_loop_weight > 0:
        l_ol = open_loop_log_likelihood(params, belief0, actions, obs, property_physical,
                                        jax.random.fold_in(key, 1), config.n_samples,
                                        config.open_loop_steps)
        metrics["L_ol"] = l_ol
        total = total + config.open_loop_weight * (-l_ol)
    if config.latent_overshoot_weight > 0:
        l_lat = latent_overshoot_loss(params, belief0, actions, filtered.mean, property_physical,
                                      config.open_loop_steps)
        metrics["L_lat"] = l_lat
        total = total + config.latent_overshoot_weight * l_lat
    if config.free_space_weight > 0:
        l_free = free_space_information(params, predicted, filtered, obs, config.free_space_force_n)
        metrics["L_free"] = l_free
        total = total + config.free_space_weight * l_free
    return total, metrics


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
