"""experiments/offline_estimator.py: the per-epoch error summary of the final estimates."""

import os
import sys

import numpy as np
import pytest

_EXPERIMENTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments")
sys.path.insert(0, _EXPERIMENTS)
import offline_estimator  # noqa: E402

sys.path.remove(_EXPERIMENTS)


@pytest.mark.fast
def test_error_summary_separates_a_shared_bias_from_a_reading_of_the_property():
    truth = np.linspace(1.0, 2.0, 101)  # kg, range 1
    shifted = offline_estimator.error_summary(truth + 0.2, truth, 1.0)  # reads it, 0.2 too high
    assert shifted["mae"] == pytest.approx(0.2) and shifted["bias"] == pytest.approx(0.2)
    assert shifted["corr"] == pytest.approx(1.0) and shifted["se"] == pytest.approx(0.0, abs=1e-12)
    flipped = offline_estimator.error_summary(3.0 - truth, truth, 1.0)  # unbiased, reads it backwards
    assert flipped["bias"] == pytest.approx(0.0, abs=1e-12) and flipped["corr"] == pytest.approx(-1.0)
    assert flipped["mae"] == pytest.approx(np.abs(3.0 - 2 * truth).mean())
    halved = offline_estimator.error_summary(truth + 0.2, truth, 2.0)  # the range scales all but corr
    assert halved["mae"] == pytest.approx(0.1) and halved["corr"] == pytest.approx(1.0)


@pytest.mark.fast
def test_error_summary_refuses_a_non_finite_estimate():
    truth = np.linspace(1.0, 2.0, 5)
    with pytest.raises(FloatingPointError, match="2 of 5 estimates"):
        offline_estimator.error_summary(np.array([1.0, np.nan, 1.5, np.inf, 2.0]), truth, 1.0)


@pytest.mark.fast
def test_final_sigma_is_a_fraction_of_the_range_on_a_task_whose_range_is_not_one():
    import jax.numpy as jnp

    from activetouch.config import ModelConfig
    from activetouch.filter import initial_belief

    config = ModelConfig(latent_dim=2, property_low=0.035, property_high=0.137, init_property_std=0.3)
    belief = initial_belief(config)
    beliefs = type(belief)(jnp.tile(belief.mean, (3, 4, 1)), jnp.tile(belief.cov, (3, 4, 1, 1)))  # [B=3, S=4]
    params = type("Params", (), {"config": config})()
    mean, sigma = offline_estimator.final_estimates(params, beliefs)
    assert np.allclose(mean, 0.086) and np.allclose(sigma, 0.3)  # the prior's normalised std, not 0.3 x 0.102 m


@pytest.mark.fast
def test_tip_features_are_the_tip_after_each_step_relative_to_the_start():
    from activetouch.collect import Episodes

    B, T = 2, 4
    tip = np.zeros((B, T + 1, 3), np.float32)
    tip[:, :, 2] = 0.2 + 0.01 * np.arange(T + 1)  # rises 1 cm per step from the start, 0.2 m
    z = lambda *shape: np.zeros(shape, np.float32)  # noqa: E731
    episodes = Episodes(obs=np.ones((B, T, 13), np.float32), actions=z(B, T, 3), mean=z(B, T + 1, 2),
                        cov=z(B, T + 1, 2, 2), prop=z(B), tip=tip, qpos=z(B, T + 1, 9))
    out = offline_estimator.with_tip_features(episodes, (0.0, 0.0, 0.2))
    assert out.obs.shape == (B, T, 16) and out.obs.dtype == np.float32
    np.testing.assert_array_equal(out.obs[..., :13], episodes.obs)  # the features it had, unchanged
    scale = offline_estimator.TIP_FEATURE_SCALE_M
    np.testing.assert_allclose(out.obs[0, :, 15], 0.01 * np.arange(1, T + 1) / scale, rtol=1e-5)  # obs[t] follows step t
    assert out.finite.all() and episodes.obs.shape == (B, T, 13)


@pytest.mark.fast
def test_refuse_non_finite_names_the_set_and_the_count():
    from activetouch.collect import Episodes

    B, T = 3, 2
    z = lambda *shape: np.zeros(shape, np.float32)  # noqa: E731
    obs = z(B, T, 13)
    obs[1, 0, 0] = np.nan
    bad = Episodes(obs=obs, actions=z(B, T, 3), mean=z(B, T + 1, 2), cov=z(B, T + 1, 2, 2), prop=z(B),
                   tip=z(B, T + 1, 3), qpos=z(B, T + 1, 9))
    good = Episodes(obs=z(B, T, 13), actions=z(B, T, 3), mean=z(B, T + 1, 2), cov=z(B, T + 1, 2, 2), prop=z(B),
                    tip=z(B, T + 1, 3), qpos=z(B, T + 1, 9))
    offline_estimator.refuse_non_finite({"training": good})  # nothing to refuse
    with pytest.raises(SystemExit, match="^1 held-out episodes hold NaN/inf"):
        offline_estimator.refuse_non_finite({"training": good, "held-out": bad})
