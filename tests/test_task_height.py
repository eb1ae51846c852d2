"""Task `height`: the fingertip meets the block top at the block's height; presets; robustness."""

import jax
import mujoco
import numpy as np

import envs_mjx.registry as registry
from envs_mjx.world import servo_ctrl
from envs_mjx.tasks.base import FINGER_GEOM, FINGER_RADIUS_M
from tests.test_task_mass import _random_episodes_check


def _first_contact_heights(name, n, key):
    """Run the hand-engineered policy physics step by physics step (C); tip z - radius at the
    first finger-block contact, per env."""
    env = registry.make(name, backend="c", batch=n)
    env.reset(key)
    out = np.full(n, np.nan)
    for i, m in enumerate(env.models):
        d = mujoco.MjData(m)
        mujoco.mj_setState(m, d, env.state[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        block = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "block")
        finger = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, FINGER_GEOM)
        tip = d.sensordata[13:16].copy()
        for t in range(env.world.episode_steps):
            a = np.asarray(env.task.policy(np.int32(t), tip.astype(np.float32), np.zeros(13, np.float32)))
            d.ctrl[:] = servo_ctrl(env.world, tip, a, xp=np)
            for _ in range(env.world.substeps):
                mujoco.mj_step(m, d)
                if any({d.contact.geom1[k], d.contact.geom2[k]} == {block, finger} for k in range(d.ncon)):
                    out[i] = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")][2] - FINGER_RADIUS_M
                    break
            if np.isfinite(out[i]):
                break
            tip = d.sensordata[13:16].copy()
    return out, env.prop


def test_first_contact_height_equals_block_height():
    h, prop = _first_contact_heights("height", 10, jax.random.key(0))
    assert np.isfinite(h).all(), h
    np.testing.assert_allclose(h, prop, atol=0.003)
    assert np.ptp(prop) > 0.05


def test_real_robot_preset_platform():
    h, prop = _first_contact_heights("height_real", 3, jax.random.key(1))
    assert ((prop >= 0.27) & (prop <= 0.34)).all()
    np.testing.assert_allclose(h, prop, atol=0.003)


def test_properties_differ_across_resets_and_batch():
    env = registry.make("height", backend="c", batch=8)
    env.reset(jax.random.key(0))
    p1 = env.prop.copy()
    env.reset(jax.random.key(1))
    assert len(np.unique(p1)) == 8 and not np.allclose(p1, env.prop)
    assert ((p1 >= 0.01) & (p1 <= 0.15)).all()


def test_200_random_episodes_stay_physical():
    _random_episodes_check("height")
