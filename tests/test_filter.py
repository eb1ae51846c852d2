"""The EKF (activetouch/filter.py): exactness on a linear-Gaussian system, numerics, batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from activetouch import filter as F
from activetouch import models
from activetouch.config import ModelConfig
from activetouch.synthetic import random_linear_model, simulate_linear

T = 25


def numpy_kalman(model, belief0, actions, obs):
    """Exact Kalman filter on the augmented linear system, float64 NumPy, textbook form."""
    a, b, g = (np.asarray(x, np.float64) for x in (model.a_mat, model.b_mat, model.g))
    c, q, r = (np.asarray(x, np.float64) for x in (model.c_mat, model.q_std, model.r_std))
    n, k = b.shape
    d = c.shape[0]
    a_aug = np.block([[a, g[:, None]], [np.zeros((1, n)), np.ones((1, 1))]])
    b_aug = np.vstack([b, np.zeros((1, k))])
    c_aug = np.hstack([c, np.zeros((d, 1))])
    q_aug = np.diag(np.concatenate([q**2, [model.config.property_eps**2]]))
    r_mat = np.diag(r**2)
    mean, cov = np.asarray(belief0.mean, np.float64), np.asarray(belief0.cov, np.float64)
    means, covs = [], []
    for act, o in zip(np.asarray(actions, np.float64), np.asarray(obs, np.float64)):
        mean = a_aug @ mean + b_aug @ act
        cov = a_aug @ cov @ a_aug.T + q_aug
        s = c_aug @ cov @ c_aug.T + r_mat
        gain = np.linalg.solve(s, c_aug @ cov).T
        mean = mean + gain @ (o - c_aug @ mean)
        cov = cov - gain @ s @ gain.T
        means.append(mean)
        covs.append(cov)
    return np.stack(means), np.stack(covs)


def _episode(model, seed):
    key = jax.random.key(seed)
    k1, k2 = jax.random.split(key)
    dtype = model.a_mat.dtype
    actions = jax.random.normal(k1, (T, model.b_mat.shape[1]), dtype)
    obs = simulate_linear(model, k2, jnp.asarray(0.7, dtype), actions)
    return actions, obs


def _assert_close(got, want, rtol):
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    np.testing.assert_allclose(got, want, rtol=rtol, atol=rtol * np.max(np.abs(want)))


@pytest.mark.fast
@pytest.mark.parametrize("seed", [0, 1])
def test_ekf_equals_exact_kalman_float64(seed):
    with jax.enable_x64(True):
        model = random_linear_model(seed, cov_jitter=0.0)
        actions, obs = _episode(model, seed)
        belief0 = F.initial_belief(model)
        beliefs = jax.jit(F.filter_sequence)(model, belief0, actions, obs)
        assert beliefs.mean.dtype == jnp.float64
        want_mean, want_cov = numpy_kalman(model, belief0, actions, obs)
        _assert_close(beliefs.mean, want_mean, 1e-5)
        _assert_close(beliefs.cov, want_cov, 1e-5)
        # The property is actually learned: its variance shrank well below the prior.
        assert beliefs.cov[-1, -1, -1] < 0.1 * belief0.cov[-1, -1]


@pytest.mark.fast
def test_ekf_equals_exact_kalman_float32_with_default_jitter():
    model = random_linear_model(0, dtype=np.float32)  # cov_jitter = 1e-6 (default)
    actions, obs = _episode(model, 0)
    belief0 = F.initial_belief(model)
    beliefs = jax.jit(F.filter_sequence)(model, belief0, actions, obs)
    assert beliefs.mean.dtype == jnp.float32
    want_mean, want_cov = numpy_kalman(model, belief0, actions, obs)
    _assert_close(beliefs.mean, want_mean, 1e-3)
    _assert_close(beliefs.cov, want_cov, 1e-3)


@pytest.mark.fast
def test_joseph_form_equals_standard_update_float64():
    with jax.enable_x64(True):
        plain = random_linear_model(3, cov_jitter=0.0)
        joseph = plain.replace(config=plain.config.replace(joseph_update=True))
        actions, obs = _episode(plain, 3)
        b0 = F.initial_belief(plain)
        want = F.filter_sequence(plain, b0, actions, obs)
        got = F.filter_sequence(joseph, b0, actions, obs)
        _assert_close(got.mean, want.mean, 1e-9)
        _assert_close(got.cov, want.cov, 1e-9)


def _learned(seed=0, **kw):
    config = ModelConfig(latent_dim=12, obs_dim=4, action_dim=3, hidden_dim=16, n_layers=3, **kw)
    return models.init_params(jax.random.key(seed), config)


def _random_inputs(params, seed, length=T, batch=()):
    c = params.config
    k1, k2 = jax.random.split(jax.random.key(seed))
    return (
        jax.random.normal(k1, batch + (length, c.action_dim)),
        jax.random.normal(k2, batch + (length, c.obs_dim)),
    )


@pytest.mark.parametrize("joseph", [False, True])
def test_learned_filter_covariances_symmetric_positive_definite(joseph):
    params = _learned(joseph_update=joseph)
    actions, obs = _random_inputs(params, 1)
    beliefs = jax.jit(F.filter_sequence)(params, F.initial_belief(params), actions, obs)
    cov = np.asarray(beliefs.cov)
    assert np.all(np.isfinite(cov)) and np.all(np.isfinite(np.asarray(beliefs.mean)))
    np.testing.assert_array_equal(cov, np.swapaxes(cov, -1, -2))
    assert np.min(np.linalg.eigvalsh(cov.astype(np.float64))) > 0


@pytest.mark.fast
def test_predict_keeps_property_mean_and_adds_epsilon_variance():
    params = _learned()
    b0 = F.initial_belief(params)
    action = jnp.ones((params.config.action_dim,))
    b1 = F.predict(params, b0, action)
    assert b1.mean[-1] == b0.mean[-1]
    np.testing.assert_allclose(b1.cov[-1, -1], b0.cov[-1, -1] + params.config.property_eps**2, rtol=1e-6)


@pytest.mark.fast
def test_update_shrinks_uncertainty_and_filter_step_composes():
    params = _learned()
    b0 = F.initial_belief(params)
    action, obs = jnp.ones((3,)), jnp.zeros((4,))
    predicted = F.predict(params, b0, action)
    updated = F.update(params, predicted, obs)
    assert np.trace(np.asarray(updated.cov)) < np.trace(np.asarray(predicted.cov))
    stepped = F.filter_step(params, b0, action, obs)
    np.testing.assert_array_equal(np.asarray(stepped.mean), np.asarray(updated.mean))


def test_filter_sequence_vmaps_and_matches_unbatched():
    params = _learned()
    actions, obs = _random_inputs(params, 2, length=6, batch=(3,))
    b0 = F.initial_belief(params)
    batched = jax.jit(jax.vmap(F.filter_sequence, in_axes=(None, None, 0, 0)))(params, b0, actions, obs)
    assert batched.mean.shape == (3, 6, 13) and batched.cov.shape == (3, 6, 13, 13)
    for i in range(3):
        single = F.filter_sequence(params, b0, actions[i], obs[i])
        np.testing.assert_allclose(batched.mean[i], single.mean, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(batched.cov[i], single.cov, rtol=1e-5, atol=1e-6)


@pytest.mark.fast
def test_property_mean_std_in_physical_units():
    config = ModelConfig(latent_dim=4, property_low=0.5, property_high=2.0, init_property_std=0.2)
    belief = F.initial_belief(config)
    mean, std = F.property_mean_std(config, belief)
    np.testing.assert_allclose(mean, 1.25, rtol=1e-6)
    np.testing.assert_allclose(std, 0.3, rtol=1e-6)
    config = config.replace(init_property_mean=0.8)
    np.testing.assert_allclose(F.property_mean_std(config, F.initial_belief(config))[0], 0.8, rtol=1e-6)
    marginal = F.property_marginal(belief)
    np.testing.assert_allclose(marginal.stddev(), 0.2, rtol=1e-6)


@pytest.mark.parametrize(
    "field, value",
    [("latent_dim", 0), ("std_floor", 0.0), ("property_high", 0.0), ("dtype", "float16"), ("cov_jitter", -1.0),
     ("filter", "pf")],
)
def test_bad_config_raises_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ModelConfig(**{field: value})


@pytest.mark.fast
def test_ukf_equals_exact_kalman_on_linear_system_float64():
    from activetouch import ukf

    with jax.enable_x64(True):
        model = random_linear_model(4, cov_jitter=0.0)
        actions, obs = _episode(model, 4)
        belief0 = F.initial_belief(model)
        beliefs = jax.jit(ukf.filter_sequence)(model, belief0, actions, obs)
        want_mean, want_cov = numpy_kalman(model, belief0, actions, obs)
        _assert_close(beliefs.mean, want_mean, 1e-5)
        _assert_close(beliefs.cov, want_cov, 1e-5)


def test_ukf_matches_ekf_step_on_learned_model_for_a_narrow_belief():
    """For a narrow belief the unscented transform reduces to the linearisation: one predict and
    one update of the UKF agree with the EKF's (float64, relative 1e-3 of the changes)."""
    from activetouch import ukf

    with jax.enable_x64(True):
        config = ModelConfig(
            latent_dim=8, obs_dim=3, action_dim=2, hidden_dim=16, n_layers=2, dtype="float64",
            std_floor=1e-7, init_process_std=1e-4, property_eps=1e-4, init_obs_std=1e-3,
        )
        params = models.init_params(jax.random.key(1), config)
        b0 = F.Belief(jnp.full((9,), 0.3), 1e-8 * jnp.eye(9))
        action, obs = jnp.array([0.5, -1.0]), jnp.array([0.2, 0.1, -0.3])
        ekf_pred, ukf_pred = F.predict(params, b0, action), ukf.predict(params, b0, action)
        _assert_close(ukf_pred.mean, ekf_pred.mean, 1e-6)
        _assert_close(ukf_pred.cov, ekf_pred.cov, 1e-3)
        ekf_upd, ukf_upd = F.update(params, ekf_pred, obs), ukf.update(params, ekf_pred, obs)
        _assert_close(ukf_upd.mean - ekf_pred.mean, ekf_upd.mean - ekf_pred.mean, 1e-3)
        _assert_close(ukf_upd.cov, ekf_upd.cov, 1e-3)


@pytest.mark.fast
def test_config_filter_ukf_hands_the_filter_over_to_the_unscented_one():
    """With ModelConfig.filter="ukf" the filter's functions are the UKF's (equal to activetouch/ukf.py's
    own), and for a wide belief on a nonlinear model they differ from the EKF's."""
    from activetouch import ukf

    ekf_params = _learned(seed=2)
    ukf_params = _learned(seed=2, filter="ukf")
    actions, obs = _random_inputs(ekf_params, 3)
    b0 = F.initial_belief(ekf_params)
    got = jax.jit(F.filter_sequence)(ukf_params, b0, actions, obs)
    want = jax.jit(ukf.filter_sequence)(ekf_params, b0, actions, obs)
    ekf = jax.jit(F.filter_sequence)(ekf_params, b0, actions, obs)
    _assert_close(got.mean, want.mean, 1e-5)
    _assert_close(got.cov, want.cov, 1e-5)
    assert np.max(np.abs(np.asarray(got.mean) - np.asarray(ekf.mean))) > 1e-3


@pytest.mark.fast
def test_wrong_shapes_raise_naming_the_argument():
    params = _learned()
    b0 = F.initial_belief(params)
    actions, obs = _random_inputs(params, 0, length=4)
    with pytest.raises(ValueError, match=r"actions has shape \(4, 2\), expected \(4, 3\)"):
        F.filter_sequence(params, b0, actions[:, :2], obs)
    with pytest.raises(ValueError, match=r"obs has shape \(3, 4\), expected \(4, 4\)"):
        F.filter_sequence(params, b0, actions, obs[:3])
    with pytest.raises(ValueError, match="belief.mean has shape"):
        F.predict(params, F.Belief(b0.mean[:-1], b0.cov), actions[0])
