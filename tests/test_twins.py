"""Twin episodes (LoopConfig.twins): the second half of a collected batch repeats the first half's
commands with the objects placed as there and the property drawn afresh; evaluations are never
twinned, and the planner's episodes only with twin_planner_episodes; a batch that cannot be paired is
refused before anything compiles."""

import dataclasses

import jax
import numpy as np
import pytest

import envs_mjx
from activetouch.collect import Collector, rest_observation
from activetouch.loop import Run
from activetouch.models import init_params
from envs_mjx.world import draw_episode, twin_keys

from test_loop import TINY


def test_a_twin_takes_its_partners_placement_and_its_own_property(monkeypatch):
    world = envs_mjx.make("mass", backend="c", batch=1).world
    # No task of ours places its objects at random; one that did would shift them by its key.
    placed = world.task.place_objects
    monkeypatch.setattr(world.task, "place_objects", lambda m, key, prop, qpos, *rest: placed(
        m, key, prop, qpos + jax.random.uniform(key, qpos.shape), *rest))
    k1, k2 = jax.random.split(jax.random.key(0))
    first, second, twin = draw_episode(world, k1), draw_episode(world, k2), draw_episode(world, k2, place_key=k1)
    np.testing.assert_array_equal(twin.qpos, first.qpos)
    assert twin.prop == second.prop != first.prop
    assert not np.array_equal(second.qpos, first.qpos)


def test_twin_keys_pair_each_env_with_one_of_the_first_half():
    keys = jax.random.split(jax.random.key(0), 4)
    paired = jax.random.key_data(twin_keys(keys, True))
    np.testing.assert_array_equal(paired[2:], paired[:2])
    np.testing.assert_array_equal(jax.random.key_data(twin_keys(keys, False)), jax.random.key_data(keys))
    with pytest.raises(ValueError, match="even batch"):
        twin_keys(keys[:3], True)


def test_twins_refuse_an_odd_batch_or_exploration_count():
    with pytest.raises(ValueError, match="twins pairs episodes"):
        dataclasses.replace(TINY, twins=True)  # batch 3
    with pytest.raises(ValueError, match="twins pairs episodes"):
        dataclasses.replace(TINY, batch=4, explore_episodes=1, twins=True)
    with pytest.raises(ValueError, match="twins must be true or false"):
        dataclasses.replace(TINY, batch=4, twins=1)


def test_twin_collection_repeats_the_commands_in_fresh_properties():
    config = dataclasses.replace(TINY, task="mass", method="random", batch=4, twins=True).resolved()
    assert not config.evaluation_config().twins
    params = init_params(jax.random.key(0), config.model)
    collector = Collector(config, 4, rest_observation(config))
    try:
        ep = collector(params, jax.random.key(1))
    finally:
        collector.close()
    assert ep.finite.all()
    assert np.all(ep.prop[2:] != ep.prop[:2])
    # The same commands: executed actions agree wherever the tips do (always here, where the
    # random motion of 10 steps does not reach the cube).
    same_tip = np.all(np.isclose(ep.tip[2:, :-1], ep.tip[:2, :-1], atol=1e-6), axis=-1)
    assert same_tip[:, 0].all()
    np.testing.assert_allclose(ep.actions[2:][same_tip], ep.actions[:2][same_tip], atol=1e-6)
    assert not np.allclose(ep.actions[0], ep.actions[1])  # the two motions differ


@pytest.mark.slow
def test_mjx_twin_collection_draws_what_the_c_backend_draws():
    config = dataclasses.replace(TINY, task="mass", method="random", batch=4, twins=True).resolved()
    params = init_params(jax.random.key(0), config.model)
    rest = rest_observation(config)
    ep = Collector(dataclasses.replace(config, backend="mjx"), 4, rest)(params, jax.random.key(1))
    ep_c = Collector(config, 4, rest)(params, jax.random.key(1))
    assert ep.finite.all()
    np.testing.assert_allclose(ep.prop, ep_c.prop, rtol=1e-6)  # the same twins' properties
    np.testing.assert_allclose(ep.actions[2:, 0], ep.actions[:2, 0], atol=1e-6)  # the same first commands
    assert np.all(ep.prop[2:] != ep.prop[:2])


@pytest.mark.parametrize("planner_twinned", [True, False])
def test_the_planners_episodes_are_twinned_only_with_twin_planner_episodes(tmp_path, planner_twinned):
    config = dataclasses.replace(TINY, batch=4, explore_episodes=2, twins=True, twin_planner_episodes=planner_twinned)
    run = Run.create(config, str(tmp_path / "run"))
    try:
        planner, explorer = run.mixed_collectors
        assert planner.config.twins is planner_twinned and run.collector.config.twins is planner_twinned
        assert explorer.config.twins and run.explore_collector.config.twins
        assert not run.eval_collector.config.twins
    finally:
        run.close()
