"""The paper's losses (activetouch/losses.py): values against closed forms, alpha's side, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from activetouch import filter as F
from activetouch import losses, models
from activetouch.config import LossConfig, ModelConfig
from activetouch.data import Batch

SMALL = dict(latent_dim=6, obs_dim=3, action_dim=2, hidden_dim=16, n_layers=3, property_low=0.5, property_high=2.0)


def _params(dtype="float32", **kw):
    return models.init_params(jax.random.key(0), ModelConfig(dtype=dtype, **(SMALL | kw)))


def _batch(params, batch=4, length=5, seed=0):
    c = params.config
    dtype = jnp.dtype(c.dtype)
    k1, k2, k3 = jax.random.split(jax.random.key(seed), 3)
    b0 = F.initial_belief(params)
    return Batch(
        obs=jax.random.normal(k1, (batch, length, c.obs_dim), dtype),
        actions=jax.random.normal(k2, (batch, length, c.action_dim), dtype),
        property=jax.random.uniform(k3, (batch,), dtype, c.property_low, c.property_high),
        belief0=jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), b0),
    )


_loss_and_metrics = jax.jit(losses.loss_and_metrics, static_argnums=3)


def _normal_logpdf(x, mean, std):
    return -0.5 * ((x - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)


@pytest.mark.fast
def test_property_term_equals_closed_form_gaussian_nll():
    with jax.enable_x64(True):
        params = _params("float64")
        batch = _batch(params)
        i = 1
        _, filtered = jax.jit(F.filter_sequence_with_predictions)(params, jax.tree.map(lambda x: x[i], batch.belief0), batch.actions[i], batch.obs[i])
        got = losses.property_log_likelihood(params, filtered, batch.property[i])
        m_norm = (float(batch.property[i]) - 0.5) / 1.5
        want = np.sum(_normal_logpdf(m_norm, np.asarray(filtered.mean[:, -1]), np.sqrt(np.asarray(filtered.cov[:, -1, -1]))))
        np.testing.assert_allclose(got, want, rtol=1e-12)


@pytest.mark.fast
def test_observation_term_equals_closed_form_for_a_point_mass_belief():
    """With a (near) zero predicted covariance every sample is the mean, so L_o must equal
    sum_t log N(o_t | h(mu_t), diag(Gamma(mu_t))^2)."""
    with jax.enable_x64(True):
        params = _params("float64", cov_jitter=0.0)
        n, length = params.config.latent_dim, 4
        means = jax.random.normal(jax.random.key(3), (length, n + 1), jnp.float64)
        covs = jnp.broadcast_to(1e-16 * jnp.eye(n + 1), (length, n + 1, n + 1))
        obs = jax.random.normal(jax.random.key(4), (length, params.config.obs_dim), jnp.float64)
        got = jax.jit(losses.observation_log_likelihood, static_argnums=4)(
            params, F.Belief(means, covs), obs, jax.random.key(5), 3
        )
        want = 0.0
        for t in range(length):
            h = np.asarray(models.observe(params, means[t, :n]))
            g = np.asarray(models.obs_std(params, means[t, :n]))
            want += np.sum(_normal_logpdf(np.asarray(obs[t]), h, g))
        np.testing.assert_allclose(got, want, rtol=1e-6)


def test_alpha_multiplies_the_negated_observation_term():
    params = _params()
    batch = _batch(params)
    key = jax.random.key(7)
    value0, m0 = _loss_and_metrics(params, batch, key, LossConfig(alpha=0.0))
    value2, m2 = _loss_and_metrics(params, batch, key, LossConfig(alpha=2.0))
    np.testing.assert_allclose(value0, m0["L_m"], rtol=1e-6)
    np.testing.assert_allclose(value2, -2.0 * m2["L_o"] + m2["L_m"], rtol=1e-5)
    np.testing.assert_allclose(jax.jit(losses.loss, static_argnums=3)(params, batch, key, LossConfig(alpha=2.0)), value2, rtol=1e-6)


def test_gradients_of_both_losses_are_finite_and_informative():
    params = _params()
    batch = _batch(params)
    key = jax.random.key(8)

    def l_o(p):
        return -losses.loss_and_metrics(p, batch, key, LossConfig(alpha=1.0))[1]["L_o"]

    def l_m(p):
        return losses.loss(p, batch, key, LossConfig(alpha=0.0))

    for fn in (l_o, l_m):
        grads = jax.jit(jax.grad(fn))(params)
        leaves = jax.tree.leaves(grads)
        assert all(np.all(np.isfinite(np.asarray(g))) for g in leaves)
        dyn = grads.state["dynamics"]["hidden_gates"]["kernel"][...]
        assert np.max(np.abs(np.asarray(dyn))) > 0  # the loss reaches the GRU through the filter
        if fn is l_o:
            obs_head = grads.state["observation"]["out"]["kernel"][...]
            assert np.max(np.abs(np.asarray(obs_head))) > 0


def test_the_loss_trains_through_the_unscented_filter_where_the_config_says_so():
    """ModelConfig.filter="ukf": the loss is the UKF's (not the EKF's), with finite gradients that
    reach the GRU."""
    ekf_params, ukf_params = _params(), _params(filter="ukf")
    batch, key = _batch(ekf_params), jax.random.key(8)
    value, grads = jax.jit(jax.value_and_grad(losses.loss))(ukf_params, batch, key)
    assert np.isfinite(float(value)) and float(value) != float(jax.jit(losses.loss)(ekf_params, batch, key))
    assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree.leaves(grads))
    assert np.max(np.abs(np.asarray(grads.state["dynamics"]["hidden_gates"]["kernel"][...]))) > 0


def test_loss_is_deterministic_for_a_key_and_varies_with_it():
    params = _params()
    batch = _batch(params)
    loss = jax.jit(losses.loss)
    a = loss(params, batch, jax.random.key(1))
    b = loss(params, batch, jax.random.key(1))
    c = loss(params, batch, jax.random.key(2))
    assert float(a) == float(b) and float(a) != float(c)


def test_open_loop_term_equals_a_deterministic_rollout_for_a_point_mass_belief():
    """With a (near) zero belief covariance every sample starts at the latent mean: L_ol must equal
    sum_t log N(o_t | h(s_{t+1}), diag(Gamma(s_{t+1}))^2), s_{t+1} = f(s_t, m_true, a_t), with no
    filter update, and its weight must add beta * (-L_ol) to the paper's loss."""
    with jax.enable_x64(True):
        params = _params("float64", cov_jitter=0.0)
        n, length = params.config.latent_dim, 4
        mean = jax.random.normal(jax.random.key(3), (n + 1,), jnp.float64)
        belief0 = F.Belief(mean, 1e-16 * jnp.eye(n + 1))
        actions = jax.random.normal(jax.random.key(4), (length, params.config.action_dim), jnp.float64)
        obs = jax.random.normal(jax.random.key(5), (length, params.config.obs_dim), jnp.float64)
        prop = 1.25
        got = losses.open_loop_log_likelihood(params, belief0, actions, obs, prop, jax.random.key(6), 3, steps=3)
        m = (prop - 0.5) / 1.5
        s, want = mean[:n], 0.0
        for t in range(3):
            s = models.dynamics(params, s, m, actions[t])
            want += np.sum(_normal_logpdf(np.asarray(obs[t]), np.asarray(models.observe(params, s)),
                                          np.asarray(models.obs_std(params, s))))
        np.testing.assert_allclose(got, want, rtol=1e-6)
    params = _params()
    batch = _batch(params)
    key = jax.random.key(7)
    base, m0 = _loss_and_metrics(params, batch, key, LossConfig())
    weighted, m1 = _loss_and_metrics(params, batch, key, LossConfig(open_loop_weight=0.5))
    assert "L_ol" not in m0 and np.isfinite(m1["L_ol"])
    np.testing.assert_allclose(weighted, base - 0.5 * m1["L_ol"], rtol=1e-5)


def test_latent_overshoot_term_is_the_open_loop_latent_distance_to_the_filtered_means():
    """L_lat = sum_{t<K} ||s_{t+1} - mu_{t+1}^s||^2 with s_0 the belief0 latent given m_true and
    s_{t+1} = f(s_t, m_true, a_t); its weight adds lambda * L_lat, and no gradient flows through
    the filtered targets (only the open-loop path moves)."""
    params = _params()
    n, length = params.config.latent_dim, 4
    belief0 = F.initial_belief(params)
    actions = jax.random.normal(jax.random.key(4), (length, params.config.action_dim))
    target = jax.random.normal(jax.random.key(5), (length, n + 1))
    prop = 1.25
    got = losses.latent_overshoot_loss(params, belief0, actions, target, prop, steps=3)
    m = (prop - 0.5) / 1.5
    cov = belief0.cov
    s = belief0.mean[:n] + cov[:n, n] / cov[n, n] * (m - belief0.mean[n])
    want = 0.0
    for t in range(3):
        s = models.dynamics(params, s, m, actions[t])
        want += float(jnp.sum((s - target[t, :n]) ** 2))
    np.testing.assert_allclose(got, want, rtol=1e-5)
    d_target = jax.grad(lambda y: losses.latent_overshoot_loss(params, belief0, actions, y, prop))(target)
    assert not np.any(np.asarray(d_target))
    batch = _batch(params)
    key = jax.random.key(7)
    base, m0 = _loss_and_metrics(params, batch, key, LossConfig())
    weighted, m1 = _loss_and_metrics(params, batch, key, LossConfig(latent_overshoot_weight=0.5))
    assert "L_lat" not in m0 and m1["L_lat"] > 0
    np.testing.assert_allclose(weighted, base + 0.5 * m1["L_lat"], rtol=1e-5)
    with pytest.raises(ValueError, match="latent_overshoot_weight"):
        LossConfig(latent_overshoot_weight=-1.0)


@pytest.mark.fast
def test_free_space_term_sums_the_property_information_of_the_steps_without_force():
    """L_free = sum over the steps whose wrist force is within free_space_force_n of rest of
    1/2 log(P-bar^mm / P^mm); steps in contact add nothing, and its weight adds w * L_free."""
    params = _params(obs_dim=13)
    batch = _batch(params, batch=2, length=6)
    force = jnp.asarray([0.1, 3.0, 0.2, 40.0, 0.0, 0.4])  # N along x, per step
    obs = batch.obs.at[:, :, 7:10].set(0.0).at[:, :, 7].set(jnp.arcsinh(force / 5.0))
    batch = batch.replace(obs=obs)
    n = params.config.latent_dim
    belief0 = jax.tree.map(lambda x: x[0], batch.belief0)
    predicted, filtered = F.filter_sequence_with_predictions(params, belief0, batch.actions[0], obs[0])
    gained = 0.5 * np.log(np.asarray(predicted.cov[:, n, n]) / np.asarray(filtered.cov[:, n, n]))
    assert np.all(gained > 0)
    want = gained[[0, 2, 4, 5]].sum()
    got = losses.free_space_information(params, predicted, filtered, obs[0], 0.5)
    np.testing.assert_allclose(got, want, rtol=1e-5)
    np.testing.assert_allclose(losses.free_space_information(params, predicted, filtered, obs[0], 0.05),
                               gained[4], rtol=1e-5)
    config = LossConfig(free_space_weight=2.0)
    weighted, m1 = _loss_and_metrics(params, batch, jax.random.key(7), config)
    assert m1["L_free"] > 0  # the batch means add up to the loss: alpha * (-L_o) + L_m + w * L_free
    np.testing.assert_allclose(weighted, config.alpha * -m1["L_o"] + m1["L_m"] + 2.0 * m1["L_free"], rtol=1e-5)
    def l_free(p):
        pred, filt = F.filter_sequence_with_predictions(p, belief0, batch.actions[0], obs[0])
        return losses.free_space_information(p, pred, filt, obs[0], 0.5)

    grad = jax.grad(l_free)(params)  # the model can lower it
    assert max(float(jnp.max(jnp.abs(g))) for g in jax.tree.leaves(grad)) > 0
    for bad in (dict(free_space_weight=-1.0), dict(free_space_force_n=0.0)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            LossConfig(**bad)


@pytest.mark.fast
def test_force_change_undoes_the_feature_map():
    from activetouch.features import force_change_n, is_free_space, obs_features

    rest = jnp.linspace(-1.0, 1.0, 13)
    obs = rest.at[7:10].add(jnp.asarray([3.0, -4.0, 0.0])).at[10:].add(7.0)
    np.testing.assert_allclose(force_change_n(obs_features(obs, rest)), 5.0, rtol=1e-5)
    np.testing.assert_allclose(force_change_n(obs_features(rest, rest)), 0.0, atol=1e-6)
    both = obs_features(jnp.stack([obs, rest]), rest)  # a 5 N push, then rest
    np.testing.assert_array_equal(is_free_space(both, 5.5), [True, True])
    np.testing.assert_array_equal(is_free_space(both, 0.5), [False, True])
