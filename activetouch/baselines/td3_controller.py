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

from activetouch.controllers import Controller


def td3_controller(agent, state) -> Controller:
    """The deterministic policy of `state` (a TD3State, unbatched) of `agent` (a TD3) as a Controller."""
    aug = agent.aug

    def act(params, belief, obs_input, window, key):
        window = jnp.where(obs_input.t == 0, aug.first_window(obs_input.obs), aug.shift_in(window, obs_input.obs))
        return aug.motion_m(agent.action(state, window, obs_input.t)), window

    return Controller(lambda batch: jnp.zeros((batch, aug.history_len, aug.spec.obs_dim), jnp.float32), act)
