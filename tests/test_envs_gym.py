"""Gymnasium: registered ids pass the env checker; the vector form steps and auto-resets."""

import importlib.util

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from envs_mjx.gym import GYM_IDS, register

register()


@pytest.mark.parametrize("gym_id", ["activetouch/Mass-v0", "activetouch/Height-v0", "activetouch/Friction-v0",
                                    "activetouch/Com-v0"])
def test_env_checker(gym_id):
    env = gymnasium.make(gym_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs.shape == (13,) and obs.dtype == np.float32
    assert "property" in info  # ground truth in info, not in obs
    env.close()


def test_toppling_is_registered():
    assert "activetouch/Toppling-v0" in gymnasium.registry and GYM_IDS["activetouch/Toppling-v0"] == "toppling"
    if importlib.util.find_spec("envs_mjx.tasks.toppling") is not None:
        env = gymnasium.make("activetouch/Toppling-v0")
        check_env(env.unwrapped, skip_render_check=True)


def test_vector_env_truncates_and_autoresets():
    venv = gymnasium.make_vec("activetouch/Height-v0", num_envs=3, vectorization_mode="vector_entry_point",
                              episode_steps=4)
    obs, info = venv.reset(seed=1)
    assert obs.shape == (3, 13)
    p0 = info["property"].copy()
    for k in range(4):
        obs, rew, term, trunc, info = venv.step(venv.action_space.sample())
        assert trunc.all() == (k == 3) and not term.any()
    obs, rew, term, trunc, info = venv.step(venv.action_space.sample())  # the autoreset step
    assert not trunc.any() and not np.allclose(info["property"], p0)
    venv.close()


def test_same_seed_same_episode():
    a, b = gymnasium.make("activetouch/Mass-v0"), gymnasium.make("activetouch/Mass-v0")
    oa, ia = a.reset(seed=5)
    ob, ib = b.reset(seed=5)
    assert ia["property"] == ib["property"]
    act = np.array([0.01, 0.0, -0.02], np.float32)
    np.testing.assert_array_equal(a.step(act)[0], b.step(act)[0])
