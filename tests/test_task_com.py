"""Task `com`: the overrides match MuJoCo's own constants; the push force at which the box tips
tracks M g (a - d) / h and every box of the range tips, in both backends (MJX: about 80 s of
tracing and compilation on a 2-core CPU); random episodes stay physical; bad configs are
one-line errors."""

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs_mjx.registry as registry
from envs_mjx.tasks.base import body_id, free_joint_tilt_rad, joint_qpos_slice
from envs_mjx.tasks.com import FREE_JOINT, PLATE_BODY, TIPPED_DEG
from tests.test_task_mass import _random_episodes_check


def _assert_peak_force_tracks_tipping(peak_n, predicted_n, final_tilt_deg):
    assert np.ptp(predicted_n) > 2.0, predicted_n
    assert np.corrcoef(peak_n, predicted_n)[0, 1] > 0.95, (peak_n, predicted_n)
    np.testing.assert_allclose(peak_n, predicted_n, rtol=0.1)
    assert np.all(final_tilt_deg > 45.0), final_tilt_deg


def test_overrides_equal_mj_setconst():
    env = registry.make("com", backend="c", batch=1)
    base = env.world.model
    plate = body_id(base, PLATE_BODY)
    for offset in (-0.03, 0.0, 0.021):
        ov = env.task.model_overrides(base, jnp.float32(offset))
        np.testing.assert_allclose(np.asarray(ov["body_pos"])[plate, 0], offset * 1.0 / 0.8, rtol=1e-6)
        ref = copy.deepcopy(base)
        ref.body_pos[plate] = np.asarray(ov["body_pos"])[plate]
        mujoco.mj_setConst(ref, mujoco.MjData(ref))
        for field, value in ov.items():
            np.testing.assert_allclose(np.asarray(value), getattr(ref, field), rtol=1e-6, atol=1e-9, err_msg=field)


def test_the_centre_of_mass_is_where_the_property_says():
    env = registry.make("com", backend="c", batch=3)
    env.reset(jax.random.key(5))
    for m, d in zip(env.models, env.prop):
        data = mujoco.MjData(m)
        mujoco.mj_forward(m, data)
        box = body_id(m, "com_box")
        com_x = data.subtree_com[box][0] - data.xpos[box][0]
        np.testing.assert_allclose(com_x, d, atol=1e-6)


def test_c_hand_push_peaks_at_the_tipping_force():
    env = registry.make("com", backend="c", batch=12)
    env.reset(jax.random.key(3))
    m = env.world.model
    fx, tilt = [], []
    for _ in range(env.world.episode_steps):
        fx.append(env.step(env.policy())[:, 7])
        tilt.append(np.degrees(np.asarray(free_joint_tilt_rad(m, env.state[:, 1:1 + m.nq], FREE_JOINT))))
    _assert_peak_force_tracks_tipping(np.max(fx, axis=0), env.task.config.tip_force_n(env.prop), tilt[-1])


# ~90 s, mostly MJX compilation, so in `make test-slow`: the C backend test above checks the
# same physics in `make test`; this one the MJX backend's per-env overrides of the task
@pytest.mark.slow
def test_mjx_hand_push_peaks_at_the_tipping_force():
    env = registry.make("com", backend="mjx")
    m = env.world.model

    def run(key):
        s = env.reset(key)
        s, obs = env.policy_rollout(s, env.episode_steps)
        return s.prop, obs[:, 7].max(), free_joint_tilt_rad(m, s.data.qpos, FREE_JOINT)

    d, peak, tilt = jax.device_get(jax.jit(jax.vmap(run))(jax.random.split(jax.random.key(3), 12)))
    assert np.isfinite(peak).all()
    _assert_peak_force_tracks_tipping(peak, env.task.config.tip_force_n(d), np.degrees(tilt))


def test_informative_contact_is_the_tip():
    env = registry.make("com", backend="c", batch=4)
    env.reset(jax.random.key(0))
    m = env.world.model
    qpos = [env.state[:, 1:1 + m.nq]]
    for _ in range(env.world.episode_steps):
        env.step(np.zeros((4, 3)))  # hold still: nothing tips
        qpos.append(env.state[:, 1:1 + m.nq])
    q = np.stack(qpos, axis=1)
    assert not env.task.informative_contact(m, None, q, env.prop, {}).any()
    tilted = q.copy()
    quat = joint_qpos_slice(m, FREE_JOINT).start + np.arange(3, 7)
    tilted[:, -1, quat] = [np.cos(np.radians(TIPPED_DEG)), 0.0, np.sin(np.radians(TIPPED_DEG)), 0.0]  # 2x the limit
    assert env.task.informative_contact(m, None, tilted, env.prop, {}).all()


def test_200_random_episodes_stay_physical():
    # as in the toppling task, MuJoCo's soft contacts sink a 1 kg object up to ~1 cm under the
    # servo's hardest presses (TopplingConfig.table_solref); a blow-up would be far deeper
    _random_episodes_check("com", max_penetration_m=0.015)


@pytest.mark.parametrize("override, field", [
    (dict(property_range=(-0.06, 0.06)), "property_range"),
    (dict(table_friction=0.5), "table_friction"),
    (dict(push_height_m=0.2), "push_height_m"),
    (dict(plate_mass_kg=0.0), "plate_mass_kg"),
])
def test_bad_config_raises_naming_the_field(override, field):
    with pytest.raises(ValueError, match=field):
        registry.make("com", backend="c", **override)
