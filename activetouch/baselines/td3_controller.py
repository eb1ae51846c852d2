"""A trained TD3 agent's motions as an activetouch.controllers.Controller, so that any collector can
act with them: e.g. to ask whether the loop's learned filter can read TD3's touches.

    controller = td3_controller(agent, state)          # agent: TD3 of the task's env; state: TD3State
    episodes = Collector(config, batch, rest, controller)(filter_params, key)

The policy acts deterministically (no exploration noise) on the same input as in training and in
its own evaluation: the last `history_len` raw observations (the window filled with the first at
t = 0) and t / T. Only the motion part of its augmented action is used; its own property
prediction (mu, sigma) is dropped, the collector's belief being the filter's.
Carry f32[history_len, 13]: the observation window up to the previous step.
"""

from __future__ import annotations

import jax.numpy as jnp

from activetouch.baselines.networks import actor_apply
from activetouch.controllers import Controller


def td3_controller(agent, state) -> Controller:
    """The deterministic policy of `state` (a TD3State, unbatched) of `agent` (a TD3) as a Controller."""
    aug, c = agent.aug, agent.config
    shape = (aug.history_len, aug.spec.obs_dim)

    def act(params, belief, obs_input, window, key):
        window = jnp.where(obs_input.t == 0, jnp.broadcast_to(obs_input.obs, shape),
                           jnp.concatenate([window[1:], obs_input.obs[None]], axis=0))
        features = aug.features(state.obs_stats, window, aug.time_fraction(obs_input.t), c.obs_std_floor,
                                c.obs_clip)
        return aug.motion_m(actor_apply(state.actor, features)), window

    return Controller(lambda batch: jnp.zeros((batch,) + shape, jnp.float32), act)
