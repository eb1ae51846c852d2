"""Task `friction`: a steady push's force over the weight tracks the friction coefficient, in
both backends (MJX: about 80 s of tracing and compilation on a 2-core CPU); random episodes
stay physical; bad configs are one-line errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx.registry as registry
from envs_mjx.tasks.base import TABLE_GEOM
from envs_mjx.tasks.friction import CUBE_GEOM, pair_id
from tests.test_task_mass import _random_episodes_check

G = 9.81
PUSH_FROM = 20  # env steps: the approach and the impact are over; the cube slides steadily


def _assert_force_tracks_friction(push_n, mu, mass_kg):
    assert np.ptp(mu) > 0.4, mu
    ratio = push_n / (mass_kg * G)  # the measured sliding coefficient
    assert np.corrcoef(ratio, mu)[0, 1] > 0.95, (ratio, mu)
    np.testing.assert_allclose(ratio, mu, atol=0.08)


def test_overrides_set_only_the_cube_table_pair():
    env = registry.make("friction", backend="c", batch=1)
    m = env.world.model
    ov = env.task.model_overrides(m, jnp.float32(0.37))
    assert set(ov) == {"pair_friction"}
    row = pair_id(m, TABLE_GEOM, CUBE_GEOM)
    expected = np.asarray(m.pair_friction, np.float32).copy()
    expected[row, :2] = np.float32(0.37)
    np.testing.assert_array_equal(np.asarray(ov["pair_friction"]), expected)


def test_c_steady_push_force_over_weight_tracks_the_coefficient():
    env = registry.make("friction", backend="c", batch=20)
    env.reset(jax.random.key(3))
    fx = np.asarray([env.step(env.policy())[:, 7] for _ in range(env.world.episode_steps)])
    _assert_force_tracks_friction(fx[PUSH_FROM:].mean(axis=0), env.prop, 1.0)


# ~110 s, mostly MJX compilation, so in `make test-slow`: the C backend test above checks the
# same physics in `make test`; this one the MJX backend's per-env overrides of the task
@pytest.mark.slow
def test_mjx_steady_push_force_over_weight_tracks_the_coefficient():
    env = registry.make("friction", backend="mjx")

    def run(key):
        s = env.reset(key)
        s, obs = env.policy_rollout(s, env.episode_steps)
        return s.prop, obs[PUSH_FROM:, 7].mean()

    mu, push = jax.device_get(jax.jit(jax.vmap(run))(jax.random.split(jax.random.key(3), 20)))
    assert np.isfinite(push).all()
    _assert_force_tracks_friction(push, mu, 1.0)


def test_200_random_episodes_stay_physical():
    _random_episodes_check("friction")


@pytest.mark.parametrize("override, field", [
    (dict(property_range=(0.8, 0.2)), "property_range"),
    (dict(push_delta_m=0.0), "push_delta_m"),
])
def test_bad_config_raises_naming_the_field(override, field):
    with pytest.raises(ValueError, match=field):
        registry.make("friction", backend="c", **override)
