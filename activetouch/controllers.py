"""Controllers: what chooses the actions of an episode. One interface; the loop's methods are the
keys of `CONTROLLERS` (plus "td3", which trains through activetouch.baselines.td3).

    controller = make_controller(config, task)     # config: a resolved LoopConfig (or collect.CollectorKey)
    carry = controller.init(batch)                 # the controllers' memory, one row per env
    action, carry = controller.act(params, belief, obs_input, carry_row, key)   # ONE env: vmap it

obs_input: `ObsInput(tip f32[3] m world, t i32[] env step, obs f32[13] raw observation)`;
action f32[3]: the fingertip target delta (m) before the robot's own clip (its safety box).
A new controller (a planner, a policy) is one factory `f(config, task) -> Controller` added to
`CONTROLLERS`; every collector, the evaluation and the CLI then take it. Collectors build it from
`activetouch.collect.CollectorKey` (method, plan, warm_start, ...), the cache key of their compiled
code: a controller that reads another LoopConfig field fails there with an AttributeError until
that field is added to the key. A controller with weights of its own (TD3's policy:
activetouch.baselines.td3_controller) is given to `collect.Collector(..., controller=c)` instead.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp


class ObsInput(NamedTuple):
    """What a controller sees of one env at a step (besides the belief)."""

    tip: jax.Array  # f32[3], m, world
    t: jax.Array  # i32[], env step index
    obs: jax.Array  # f32[13], raw observation (rad, N, N m)


class Controller(NamedTuple):
    init: Callable[[int], jax.Array]  # batch -> carry f32[batch, ...]
    act: Callable  # (params, belief, ObsInput, carry row, key) -> (action f32[3], carry row)


def mpc_controller(config, task) -> Controller:
    """The paper's information-gathering MPC (activetouch.mpc.plan). Carry f32[H, 3]: the previous
    plan's raw best walk (its first row starts the next candidates' walk; with config.warm_start
    the whole walk, shifted, is one candidate)."""
    from activetouch.mpc import plan

    cfg = config.plan

    def act(params, belief, obs_input, previous, key):
        warm = previous if config.warm_start else None
        action, info = plan(params, belief, key, cfg, tip_position=obs_input.tip, warm_start=warm,
                            walk_start=previous[0])
        return action, info.best_walk

    return Controller(lambda batch: jnp.zeros((batch, cfg.horizon, 3), jnp.float32), act)


def random_controller(config, task) -> Controller:
    """One step of the planner's candidate distribution (the random-policy + estimator baseline).
    plan.candidates "walk": one random-walk step; carry f32[3], the walk's current raw value.
    "waypoint": random waypoint motion, a reach for a target uniform in the workspace box that is
    redrawn at t = 0 and with probability plan.waypoint_switch_prob each step, with its own speed when
    plan.waypoint_min_speed_m is set; carry f32[4], the target (m) and the reach's per-axis step limit (m)."""
    from activetouch.mpc import executable_actions, reach_actions, sample_walks, uniform_in_box, waypoint_speeds

    one_step = config.plan.replace(horizon=1, num_candidates=1, cem_iterations=0)

    def walk_act(params, belief, obs_input, walk, key):
        step = sample_walks(key, one_step, 3, 1, walk)
        return executable_actions(step, one_step, obs_input.tip)[0, 0], step[0, 0]

    def waypoint_act(params, belief, obs_input, carry, key):
        k_target, k_switch = jax.random.split(key)
        switch = (obs_input.t == 0) | (jax.random.uniform(k_switch) < one_step.waypoint_switch_prob)
        if one_step.waypoint_min_speed_m is None:  # the key as before the option existed
            new = jnp.append(uniform_in_box(k_target, one_step, ()), one_step.action_limit_m)
        else:
            k_target, k_speed = jax.random.split(k_target)
            new = jnp.append(uniform_in_box(k_target, one_step, ()), waypoint_speeds(k_speed, one_step, ()))
        carry = jnp.where(switch, new, carry)
        reach = reach_actions(carry[None, :3], obs_input.tip, one_step, carry[None, 3])
        return executable_actions(reach, one_step, obs_input.tip)[0, 0], carry

    if one_step.candidates == "waypoint":
        return Controller(lambda batch: jnp.zeros((batch, 4), jnp.float32), waypoint_act)
    return Controller(lambda batch: jnp.zeros((batch, 3), jnp.float32), walk_act)


def hand_controller(config, task) -> Controller:
    """The task's hand-engineered policy (Task.policy); no memory."""

    def act(params, belief, obs_input, carry, key):
        return task.policy(obs_input.t, obs_input.tip, obs_input.obs), carry

    return Controller(lambda batch: jnp.zeros((batch, 0), jnp.float32), act)


CONTROLLERS: dict[str, Callable] = {"mpc": mpc_controller, "hand": hand_controller, "random": random_controller}


def make_controller(config, task) -> Controller:
    """The controller of config.method; a one-line ValueError for a method without one."""
    if config.method not in CONTROLLERS:
        raise ValueError(f"LoopConfig.method {config.method!r} has no belief-space controller here (td3 trains "
                         "through activetouch.baselines.td3.run_td3: `activetouch train --method td3`)")
    return CONTROLLERS[config.method](config, task)
