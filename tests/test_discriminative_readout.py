"""experiments/discriminative_readout.py: the GRU read-out's loss, inputs, and that it reads a
property plainly present in its inputs (so that its failing to read one means something)."""

import os
import sys

import numpy as np
import pytest

_EXPERIMENTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments")
sys.path.insert(0, _EXPERIMENTS)
import discriminative_readout as readout  # noqa: E402

sys.path.remove(_EXPERIMENTS)


@pytest.mark.fast
def test_gaussian_nll_is_the_summed_negative_log_likelihood():
    import jax.numpy as jnp

    mean = jnp.array([[0.0, 0.1], [0.2, -0.2]])
    log_sigma = jnp.log(jnp.array([[0.5, 0.25], [1.0, 0.1]]))
    y = jnp.array([0.1, -0.3])
    z = (y[:, None] - mean) / jnp.exp(log_sigma)
    expected = np.mean(np.sum(0.5 * np.asarray(z) ** 2 + np.asarray(log_sigma), axis=1))
    assert float(readout.gaussian_nll(mean, log_sigma, y)) == pytest.approx(expected, rel=1e-6)
    assert float(readout.gaussian_nll(y[:, None] + 0 * mean, log_sigma, y)) < float(readout.gaussian_nll(mean, log_sigma, y))


@pytest.mark.fast
def test_inputs_are_the_features_then_the_scaled_actions():
    from activetouch.collect import Episodes

    B, T = 2, 3
    z = lambda *shape: np.zeros(shape, np.float32)  # noqa: E731
    actions = np.full((B, T, 3), 0.025, np.float32)
    episodes = Episodes(obs=np.ones((B, T, 13), np.float32), actions=actions, mean=z(B, T + 1, 2),
                        cov=z(B, T + 1, 2, 2), prop=z(B), tip=z(B, T + 1, 3), qpos=z(B, T + 1, 9))
    x = readout.inputs_of(episodes)
    assert x.shape == (B, T, 16) and x.dtype == np.float32
    np.testing.assert_array_equal(x[..., :13], 1.0)
    np.testing.assert_allclose(x[..., 13:], 0.025 / readout.ACTION_SCALE_M)


@pytest.mark.fast
def test_the_read_out_learns_a_property_that_one_step_shows():
    from flax import nnx

    rng = np.random.default_rng(0)
    B, T = 128, 12
    y = rng.uniform(-0.5, 0.5, B).astype(np.float32)
    x = rng.normal(0, 0.1, (B, T, 4)).astype(np.float32)
    x[:, 5, 0] = 2 * y  # the property is in one channel at one step, noise elsewhere
    model = readout.ReadOut(4, 16, rngs=nnx.Rngs(0))
    before = np.abs(readout.final_estimates(model, x)[0] - y).mean()
    losses = [loss for _, loss in readout.fit(model, x, y, 600, 32, 1e-2, 0, 100)]
    mean, sigma = readout.final_estimates(model, x)
    after = np.abs(mean - y).mean()
    assert len(losses) == 6 and losses[-1] < losses[0]
    assert after < 0.05 < before, (before, after)  # always answering the middle errs 0.25
    assert sigma.shape == (B,) and np.all(sigma > 0)


@pytest.mark.fast
@pytest.mark.parametrize("argv, message", [
    (["--train", "8", "--batch", "16"], "--batch"),
    (["--steps", "100", "--every", "30"], "multiple of --every"),
    (["--lr", "0"], "must be positive"),
    (["--config", "plan.no_such_field=1"], "--config: unknown config field"),
])
def test_bad_arguments_are_refused_in_one_line_before_collecting(argv, message):
    with pytest.raises(SystemExit, match=message):
        readout.main(argv)
