"""Training (activetouch/data.py, train.py): batches, belief refresh, compile-once, the NaN rule,
and learning end to end on the synthetic pushed block."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from activetouch import data, models, train
from activetouch import filter as F
from activetouch.config import LossConfig, TrainConfig
from activetouch.synthetic import PushedBlock

BLOCK = PushedBlock()


# One small setting shared by the tests below, so that each jitted function compiles once.
SMALL_TRAIN = TrainConfig(batch_size=4, seq_len=8, steps_per_epoch=3, learning_rate=3e-3)
STEP = jax.jit(train.train_step)
SAMPLE = jax.jit(data.sample_batch, static_argnums=(2, 3))


def _setup(n_episodes=12):
    config = BLOCK.model_config(latent_dim=6, hidden_dim=16, n_layers=2)
    params = models.init_params(jax.random.key(0), config)
    obs, actions, mass = BLOCK.sample_episodes(jax.random.key(1), n_episodes)
    dataset = data.make_dataset(params, obs, actions, mass)
    return params, dataset, train.init_train_state(params, SMALL_TRAIN)


def _window_origin(dataset, batch, b: int) -> tuple[int, int]:
    """(episode, start) of the batch's window b in the dataset: the episode by its property, the
    start by matching obs (asserted unique)."""
    obs, length = np.asarray(dataset.obs), batch.obs.shape[1]
    e = int(np.flatnonzero(np.asarray(dataset.property) == float(batch.property[b]))[0])
    starts = [t for t in range(dataset.horizon - length + 1) if np.array_equal(obs[e, t : t + length], batch.obs[b])]
    assert len(starts) == 1
    return e, starts[0]


def test_sample_batch_windows_match_the_dataset_and_stored_beliefs():
    params, dataset, _ = _setup()
    batch = SAMPLE(dataset, jax.random.key(3), 5, 8)
    assert batch.obs.shape == (5, 8, 2) and batch.actions.shape == (5, 8, 1)
    assert batch.belief0.mean.shape == (5, 7) and batch.belief0.cov.shape == (5, 7, 7)
    beliefs = np.asarray(dataset.beliefs.mean)
    for b in range(5):
        e, t = _window_origin(dataset, batch, b)
        np.testing.assert_array_equal(batch.belief0.mean[b], beliefs[e, t])


def test_refiltered_windows_start_from_the_given_params_replay_not_the_stored_belief():
    params, dataset, _ = _setup()
    other = models.init_params(jax.random.key(42), params.config)
    fresh = data.refresh_beliefs(other, dataset).beliefs.mean
    batch = SAMPLE(dataset, jax.random.key(3), 5, 8, None, other)
    stored = SAMPLE(dataset, jax.random.key(3), 5, 8)
    np.testing.assert_array_equal(batch.obs, stored.obs)  # the same windows
    starts = []
    for b in range(5):
        e, t = _window_origin(dataset, batch, b)
        np.testing.assert_allclose(batch.belief0.mean[b], fresh[e, t], rtol=1e-5, atol=1e-6)
        if t > 0:
            assert not np.allclose(batch.belief0.mean[b], stored.belief0.mean[b])
        starts.append(t)
    assert max(starts) > 0  # at least one window starts past the prior


def test_stored_beliefs_are_the_filter_replay_and_refresh_uses_new_params():
    params, dataset, _ = _setup()
    e = 4
    want = F.filter_sequence(params, F.initial_belief(params), dataset.actions[e], dataset.obs[e])
    np.testing.assert_allclose(dataset.beliefs.mean[e, 1:], want.mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(dataset.beliefs.cov[e, 0], F.initial_belief(params).cov)
    other = models.init_params(jax.random.key(42), params.config)
    refreshed = data.refresh_beliefs(other, dataset, chunk=5)  # 12 episodes, chunks of 5
    want = F.filter_sequence(other, F.initial_belief(other), dataset.actions[e], dataset.obs[e])
    np.testing.assert_allclose(refreshed.beliefs.mean[e, 1:], want.mean, rtol=1e-5, atol=1e-6)
    assert not np.allclose(refreshed.beliefs.mean, dataset.beliefs.mean)


def test_train_step_compiles_once_and_lowers_the_loss():
    _, dataset, state = _setup()
    # a wrapper of its own: jit caches are shared by every jax.jit of the same function object,
    # and other tests compile train.train_step for other shapes
    step = jax.jit(lambda s, b, k: train.train_step(s, b, k))
    fixed = SAMPLE(dataset, jax.random.key(0), 4, 8)
    first = None
    for i in range(6):
        batch = fixed if i % 2 == 0 else SAMPLE(dataset, jax.random.key(i), 4, 8)
        state, metrics = step(state, batch, jax.random.key(100))
        if i == 0:
            first = float(metrics["loss"])
    assert step._cache_size() == 1
    _, metrics = step(state, fixed, jax.random.key(100))
    assert float(metrics["loss"]) < first  # three steps on this very batch lowered its loss
    assert int(state.step) == 6 and int(state.skipped) == 0


def test_nan_batch_is_skipped_and_counted_without_touching_params():
    _, dataset, state = _setup()
    step = STEP
    batch = SAMPLE(dataset, jax.random.key(0), 4, 8)
    bad = batch.replace(obs=batch.obs.at[1, 3, 0].set(jnp.nan))
    new_state, metrics = step(state, bad, jax.random.key(1))
    assert int(metrics["skipped"]) == 1 and int(new_state.skipped) == 1 and int(new_state.step) == 0
    for old, new in zip(jax.tree.leaves((state.params, state.opt_state)), jax.tree.leaves((new_state.params, new_state.opt_state))):
        np.testing.assert_array_equal(np.asarray(old), np.asarray(new))
    # A finite batch afterwards trains normally from the untouched parameters.
    after, metrics = step(new_state, batch, jax.random.key(1))
    assert int(metrics["skipped"]) == 0 and int(after.step) == 1
    leaves = jax.tree.leaves(after.params)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves)
    assert not all(np.array_equal(a, b) for a, b in zip(leaves, jax.tree.leaves(state.params)))
    # On the host, the same batch is rejected before any compilation, naming the field.
    with pytest.raises(ValueError, match="obs contains 1 non-finite"):
        data.validate_batch(state.params.config, bad)


def test_weight_average_follows_the_trained_params_and_skips_with_them():
    params, dataset, plain = _setup()
    assert plain.average is None and plain.inference_params is plain.params  # ema_decay = 0: off
    state = train.init_train_state(params, dataclasses.replace(SMALL_TRAIN, ema_decay=0.9))
    batch = SAMPLE(dataset, jax.random.key(0), 4, 8)
    after, _ = STEP(state, batch, jax.random.key(1))
    # Step 1: the decay ramp gives min(0.9, 2 / 11), so the average moves 9/11 of the way.
    rate = 1 - 2 / 11
    for start, trained, average in zip(*(jax.tree.leaves(x) for x in (params, after.params, after.average))):
        np.testing.assert_allclose(np.asarray(average), rate * np.asarray(trained) + (1 - rate) * np.asarray(start),
                                   rtol=1e-5, atol=1e-7)
    assert after.inference_params is after.average
    assert not all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(after.params), jax.tree.leaves(after.average)))
    # A skipped (non-finite) step leaves the average as it was, bit for bit.
    bad = batch.replace(obs=batch.obs.at[0, 0, 0].set(jnp.nan))
    skipped, _ = STEP(after, bad, jax.random.key(2))
    jax.tree.map(np.testing.assert_array_equal, after.average, skipped.average)
    for bad in (1.0, None, "0.9"):  # out of range, or not a number (e.g. --config train.ema_decay=none)
        with pytest.raises(ValueError, match="ema_decay"):
            TrainConfig(ema_decay=bad)


def test_weight_decay_shrinks_kernels_alone_by_the_learning_rate_times_the_rate():
    params, dataset, plain = _setup()
    decayed = train.init_train_state(params, dataclasses.replace(SMALL_TRAIN, weight_decay=0.5))
    batch = SAMPLE(dataset, jax.random.key(0), 4, 8)
    (after_plain, _), (after_decayed, _) = STEP(plain, batch, jax.random.key(1)), STEP(decayed, batch, jax.random.key(1))
    shrink = SMALL_TRAIN.learning_rate * 0.5
    kernels = 0
    for start, a, b in zip(*(jax.tree.leaves(x) for x in (params, after_plain.params, after_decayed.params))):
        start, a, b = (np.asarray(x) for x in (start, a, b))
        if start.ndim >= 2:  # AdamW: the same Adam step, then minus lr * rate * the weight before it
            kernels += 1
            np.testing.assert_allclose(b, a - shrink * start, rtol=1e-5, atol=1e-7)
        else:  # biases are not decayed
            np.testing.assert_array_equal(b, a)
    assert kernels > 0
    for bad in (-0.1, True, "0.1"):
        with pytest.raises(ValueError, match="weight_decay"):
            TrainConfig(weight_decay=bad)


@pytest.mark.fast
def test_bad_data_raises_clear_errors():
    params, dataset, state = _setup()
    config = params.config
    obs, actions, mass = np.asarray(dataset.obs), np.asarray(dataset.actions), np.asarray(dataset.property)
    with pytest.raises(ValueError, match="actions has shape"):
        data.make_dataset(params, obs, actions[..., :0], mass)
    with pytest.raises(ValueError, match=r"property values must lie in \[0.5, 2.0\]"):
        data.make_dataset(params, obs, actions, mass * 10)
    with pytest.raises(ValueError, match="seq_len=8 must be < the episode length T=8"):
        train.fit(state, dataset.replace(obs=dataset.obs[:, :8], actions=dataset.actions[:, :8]), jax.random.key(0), 1)
    with pytest.raises(ValueError, match="TrainConfig.batch_size"):
        TrainConfig(batch_size=0)
    with pytest.raises(ValueError, match="TrainConfig.refilter_start must be True or False"):
        TrainConfig(refilter_start="yes")
    assert config.property_low == 0.5


def test_fit_runs_epochs_and_refreshes_beliefs():
    _, dataset, state = _setup()
    state, refreshed, history = train.fit(state, dataset, jax.random.key(0), epochs=2)
    assert len(history) == 2 and int(state.step) == 6
    assert all(np.isfinite(h["loss"]) for h in history)
    e = 2
    want = F.filter_sequence(state.params, F.initial_belief(state.params), dataset.actions[e], dataset.obs[e])
    np.testing.assert_allclose(refreshed.beliefs.mean[e, 1:], want.mean, rtol=1e-4, atol=1e-5)


def test_fit_with_refiltered_window_starts_trains():
    params, dataset, _ = _setup()
    state = train.init_train_state(params, dataclasses.replace(SMALL_TRAIN, refilter_start=True))
    state, _, history = train.fit(state, dataset, jax.random.key(0), epochs=1)
    assert int(state.step) == 3 and np.isfinite(history[0]["loss"])
    moved = [not np.allclose(a, b) for a, b in zip(jax.tree.leaves(state.params), jax.tree.leaves(params))]
    assert any(moved)


def _learn_pushed_block(seed: int):
    """Train on 600 episodes (T = 20), evaluate on 400 fresh ones filtered from the prior."""
    config = BLOCK.model_config(latent_dim=8, hidden_dim=32, n_layers=2)
    params = models.init_params(jax.random.key(seed), config)
    obs, actions, mass = BLOCK.sample_episodes(jax.random.key(100 + seed), 600)
    dataset = data.make_dataset(params, obs, actions, mass)
    epochs, steps = 20, 200
    tc = TrainConfig(
        learning_rate=3e-3,
        decay_steps=epochs * steps,
        batch_size=32,
        seq_len=15,
        steps_per_epoch=steps,
        loss=LossConfig(alpha=0.1),
    )
    state, _, history = train.fit(train.init_train_state(params, tc), dataset, jax.random.key(200 + seed), epochs)
    test_obs, test_actions, test_mass = BLOCK.sample_episodes(jax.random.key(999), 400)
    filt = jax.jit(jax.vmap(F.filter_sequence, in_axes=(None, None, 0, 0)))
    beliefs = filt(state.params, F.initial_belief(state.params), test_actions, test_obs)
    mean, std = F.property_mean_std(state.params, jax.tree.map(lambda x: x[:, -1], beliefs))
    mae = float(jnp.mean(jnp.abs(mean - test_mass)))
    guess_mae = float(jnp.mean(jnp.abs(test_mass - jnp.mean(mass))))  # always guess the prior mean
    within = float(jnp.mean(jnp.abs(mean - test_mass) <= std))
    return mae / guess_mae, within, history


# Thresholds: MAE < 20 % of the prior-mean guess's MAE (measured 0.10 for seed 0); calibration:
# the fraction of true masses within one predicted sigma in [0.55, 0.81], i.e. 68 % +- 13 points
# (measured 0.69; the binomial sd over 400 episodes alone is 2.3 points).
CALIBRATION_RANGE = (0.55, 0.81)


def test_learns_the_mass_of_the_pushed_block_end_to_end():
    ratio, within, history = _learn_pushed_block(seed=0)
    print(f"MAE / prior-mean MAE = {ratio:.3f}, within one sigma = {within:.3f}")
    assert history[-1]["skipped_total"] == 0
    assert ratio < 0.2
    assert CALIBRATION_RANGE[0] <= within <= CALIBRATION_RANGE[1]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_learns_the_mass_of_the_pushed_block_other_seeds(seed):
    ratio, within, _ = _learn_pushed_block(seed)
    print(f"seed {seed}: MAE / prior-mean MAE = {ratio:.3f}, within one sigma = {within:.3f}")
    assert ratio < 0.2
    assert CALIBRATION_RANGE[0] <= within <= CALIBRATION_RANGE[1]


def test_belief_stride_stores_every_kth_belief_and_samples_starts_on_the_grid():
    params, full, _ = _setup()
    strided = data.make_dataset(params, full.obs, full.actions, full.property, belief_stride=4)
    assert strided.beliefs.mean.shape == (12, 6, 7)  # T = 20: steps 0, 4, ..., 20
    np.testing.assert_array_equal(strided.beliefs.cov, full.beliefs.cov[:, ::4])
    batch = SAMPLE(strided, jax.random.key(5), 6, 8)
    obs = np.asarray(full.obs)
    for b in range(6):
        e = int(np.flatnonzero(np.asarray(full.property) == float(batch.property[b]))[0])
        (start,) = [t for t in range(full.horizon - 8 + 1) if np.array_equal(obs[e, t : t + 8], batch.obs[b])]
        assert start % 4 == 0
        np.testing.assert_array_equal(batch.belief0.cov[b], full.beliefs.cov[e, start])


@pytest.mark.fast
def test_metric_means_leave_out_skipped_steps():
    """A skipped step's non-finite loss is never averaged into the reported train metrics."""
    metrics = {"loss": np.array([1.0, np.nan, 3.0]), "skipped": np.array([0, 1, 0])}
    assert train.mean_over_applied_steps(metrics) == {"loss": 2.0, "skipped": 1 / 3}
    all_skipped = {"loss": np.array([np.nan, np.inf]), "skipped": np.array([1, 1])}
    assert train.mean_over_applied_steps(all_skipped)["loss"] is None
