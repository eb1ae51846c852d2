"""Task.informative_contact (the behaviour metric of evaluation rows): true on the hand-engineered
policy's episodes (the touch that reveals the property), false when the finger stays still."""

import jax
import numpy as np
import pytest

import envs_mjx


def _episodes(task: str, controller: str, batch: int = 4):
    env = envs_mjx.make(task, backend="c", batch=batch, nthread=1)
    nq = env.world.model.nq
    env.reset(jax.random.key(5))
    tips, qpos = [env.tip_pos.copy()], [env.state[:, 1:1 + nq].copy()]
    for _ in range(env.world.episode_steps):
        env.step(env.policy() if controller == "hand" else np.zeros((batch, 3)))
        tips.append(env.tip_pos.copy())
        qpos.append(env.state[:, 1:1 + nq].copy())
    hits = env.task.informative_contact(env.world.model, np.stack(tips, 1), np.stack(qpos, 1), env.prop,
                                        env.episode_params)
    env.close()
    return hits


@pytest.mark.parametrize("task", ["height", "mass", "toppling"])
def test_hand_policy_makes_the_informative_contact_and_stillness_does_not(task):
    hand, still = _episodes(task, "hand"), _episodes(task, "still")
    assert hand.dtype == bool and hand.shape == (4,)
    assert hand.all(), hand
    assert not still.any(), still
