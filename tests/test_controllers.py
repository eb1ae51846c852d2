"""The controller interface (activetouch.controllers): a new controller is one factory in
CONTROLLERS, and the loop collects, trains and evaluates with it unchanged."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from activetouch import controllers
from activetouch.baselines.td3_controller import td3_controller
from activetouch.collect import Collector, rest_observation
from activetouch.controllers import Controller, ObsInput
from activetouch.loop import Run
from activetouch.models import init_params
from tests.test_loop import TINY
from tests.test_td3 import _toy_agent


def still_controller(config, task) -> Controller:
    """Commands no motion; counts its steps in its carry f32[1]."""
    return Controller(lambda batch: jnp.zeros((batch, 1), jnp.float32),
                      lambda params, belief, obs_input, carry, key: (jnp.zeros(3, jnp.float32), carry + 1))


def test_a_new_controller_runs_through_the_loop(tmp_path):
    controllers.CONTROLLERS["still"] = still_controller
    try:
        run = Run.create(dataclasses.replace(TINY, method="still", steps=30, eval_every=30), str(tmp_path))
        episodes = run.collector(run.state.params, run.iteration_key(0))
        rows = run.train(progress=False)
        run.close()
    finally:
        controllers.CONTROLLERS.pop("still")
    assert abs(episodes.tip - episodes.tip[:, :1]).max() < 0.01  # the finger stayed where it started
    assert abs(episodes.actions).max() < 1e-6  # what the robot executed: clip(tip + 0) - tip
    with open(tmp_path / "metrics.jsonl") as f:
        assert [json.loads(line)["method"] for line in f] == ["still", "still"]
    assert rows[-1]["contact_rate"] == 0.0


@pytest.mark.fast
def test_random_waypoint_motion_reaches_for_a_target_it_keeps_until_a_switch():
    """plan.candidates='waypoint': the random controller draws its target in the box at t = 0,
    keeps it while no switch comes (probability 0 here) and steps toward it within the limit."""
    config = dataclasses.replace(TINY, method="random",
                                 plan=TINY.plan.replace(candidates="waypoint", waypoint_switch_prob=0.0)).resolved()
    c = controllers.make_controller(config, task=None)
    low, high = np.array(config.plan.workspace_low_m), np.array(config.plan.workspace_high_m)
    tip, obs = jnp.asarray((low + high) / 2, jnp.float32), jnp.zeros(13, jnp.float32)
    target = c.init(1)[0]
    for t in range(4):
        action, new = c.act(None, None, ObsInput(tip, jnp.int32(t), obs), target, jax.random.key(t))
        if t == 0:
            assert np.all(np.asarray(new[:3]) >= low) and np.all(np.asarray(new[:3]) <= high)
            np.testing.assert_allclose(new[3], config.plan.action_limit_m)  # full speed by default
        else:
            np.testing.assert_array_equal(new, target)
        lim = config.plan.action_limit_m
        np.testing.assert_allclose(action, np.clip(np.asarray(new[:3]) - np.asarray(tip), -lim, lim), atol=1e-6)
        target, tip = new, tip + config.plan.tip_gain * action
    always = dataclasses.replace(config, plan=config.plan.replace(waypoint_switch_prob=1.0))
    c1 = controllers.make_controller(always, task=None)
    _, a = c1.act(None, None, ObsInput(tip, jnp.int32(3), obs), target, jax.random.key(0))
    _, b = c1.act(None, None, ObsInput(tip, jnp.int32(3), obs), target, jax.random.key(1))
    assert not np.array_equal(np.asarray(a), np.asarray(b))  # a new target every step


@pytest.mark.fast
def test_random_waypoint_speeds_are_drawn_per_target_within_the_limits():
    """plan.waypoint_min_speed_m: each new target comes with its own per-axis step limit, uniform
    in [min, action_limit], and the action toward the target respects it."""
    plan = TINY.plan.replace(candidates="waypoint", waypoint_switch_prob=1.0, waypoint_min_speed_m=0.01)
    config = dataclasses.replace(TINY, method="random", plan=plan).resolved()
    c = controllers.make_controller(config, task=None)
    low, high = np.array(config.plan.workspace_low_m), np.array(config.plan.workspace_high_m)
    tip, obs = jnp.asarray((low + high) / 2, jnp.float32), jnp.zeros(13, jnp.float32)
    act = jax.jit(lambda key: c.act(None, None, ObsInput(tip, jnp.int32(1), obs), c.init(1)[0], key))
    actions, carries = jax.vmap(act)(jax.random.split(jax.random.key(0), 400))
    speeds = np.asarray(carries[:, 3])
    assert speeds.min() >= 0.01 and speeds.max() <= config.plan.action_limit_m
    assert speeds.std() > 0.005  # spread over the interval, not one value
    expected = np.clip(np.asarray(carries[:, :3]) - np.asarray(tip), -speeds[:, None], speeds[:, None])
    np.testing.assert_allclose(actions, expected, atol=1e-6)


def test_a_collector_acts_with_a_given_controller():
    """Collector(..., controller=c) records c's actions (after the robot's safety box) and filters
    with the given params; TD3's controller runs through it on the C backend."""
    config = TINY.resolved()
    params, rest = init_params(jax.random.key(0), config.model), rest_observation(config)
    push = Controller(lambda batch: jnp.zeros((batch, 0), jnp.float32),
                      lambda p, belief, obs_input, carry, key: (jnp.asarray([0.004, 0.0, 0.0], jnp.float32), carry))
    collector = Collector(config, 2, rest, controller=push)
    episodes = collector(params, jax.random.key(2))
    collector.close()
    # x, y as commanded; z is the safety box's: the tip starts at its top (0.2 m) and drifts above it
    np.testing.assert_allclose(episodes.actions[..., :2], np.broadcast_to([0.004, 0.0], (2, config.horizon, 2)),
                               atol=1e-6)
    agent, state = _toy_agent(episode_steps=config.horizon)
    collector = Collector(config, 2, rest, controller=td3_controller(agent, state))
    episodes = collector(params, jax.random.key(2))
    collector.close()
    assert episodes.finite.all() and episodes.actions.shape == (2, config.horizon, 3)
    assert np.abs(episodes.actions).max() > 1e-4
