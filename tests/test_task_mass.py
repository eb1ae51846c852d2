"""Task `mass`: overrides match MuJoCo's own constants, static weight, the push reveals the mass."""

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import envs_mjx.registry as registry
from envs_mjx.tasks.base import TABLE_GEOM, body_id


def test_overrides_equal_mj_setconst():
    env = registry.make("mass", backend="c", batch=1)
    base = env.world.model
    b = body_id(base, "cube")
    for mass in (1.0, 1.37, 2.0):
        ov = env.task.model_overrides(base, jnp.float32(mass))
        ref = copy.deepcopy(base)
        ref.body_mass[b] = mass
        ref.body_inertia[b] = base.body_inertia[b] * mass / base.body_mass[b]
        mujoco.mj_setConst(ref, mujoco.MjData(ref))
        for field, value in ov.items():
            np.testing.assert_allclose(np.asarray(value), getattr(ref, field), rtol=2e-6, atol=1e-9, err_msg=field)


def test_cube_weight_on_the_table_matches_m_g():
    """Static check of the per-env model: cube-table normal forces sum to m g within 2 %."""
    env = registry.make("mass", backend="c", batch=5)
    env.reset(jax.random.key(1))
    for _ in range(10):
        env.step(np.zeros((5, 3)))
    for i, m in enumerate(env.models):
        d = mujoco.MjData(m)
        mujoco.mj_setState(m, d, env.state[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_forward(m, d)
        cube, table = (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("cube", TABLE_GEOM))
        fn = 0.0
        for k in range(d.ncon):
            if {d.contact.geom1[k], d.contact.geom2[k]} == {cube, table}:
                f = np.zeros(6)
                mujoco.mj_contactForce(m, d, k, f)
                fn += f[0]
        np.testing.assert_allclose(fn, env.prop[i] * 9.81, rtol=0.02)


def test_steady_push_force_grows_with_mass():
    """20 masses, hand-engineered push: mean observed F/T x-force over the push correlates > 0.9."""
    env = registry.make("mass", backend="c", batch=20)
    env.reset(jax.random.key(3))
    fx = []
    for _ in range(env.world.episode_steps):
        fx.append(env.step(env.policy())[:, 7])
    push = np.asarray(fx)[20:].mean(axis=0)
    assert np.ptp(env.prop) > 0.5
    assert np.corrcoef(push, env.prop)[0, 1] > 0.9
    slope = np.polyfit(env.prop, push, 1)[0]  # N per kg; sliding friction alone is 0.5 g = 4.9
    assert 3.0 < slope < 6.5


def test_200_random_episodes_stay_physical():
    _random_episodes_check("mass")


def _random_episodes_check(task, n=200, max_penetration_m=0.005):
    env = registry.make(task, backend="c", batch=n)
    env.reset(jax.random.key(7))
    rng = np.random.default_rng(0)
    worst = 0.0
    for k in range(env.world.episode_steps):
        obs = env.step(rng.uniform(-0.05, 0.05, size=(n, 3)))
        assert np.isfinite(obs).all() and np.isfinite(env.state).all(), f"non-finite at step {k}"
        # MuJoCo silently resets a diverged simulation's time to 0: detect it
        np.testing.assert_allclose(env.time_s(), (k + 1) / env.world.robot.control_hz, atol=1e-6)
        if k % 5 == 4:
            worst = max(worst, env.max_penetration_m().max())
    assert worst < max_penetration_m, worst
