"""MJX backend: pure/jittable, compiles once, per-env properties, agrees with the C backend.

One compiled program per task (vmapped reset + lax.scan of steps) keeps CI compile time down."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx.registry as registry

B, T = 3, 20
# stated tolerance of the backend agreement (float32 MJX vs float64 C, same actions)
# measured on this CPU: 3.4e-6 rad, 0.032 N, 0.0021 N m over 20 steps incl. pressing at ~38 N
TOL_JOINT_RAD, TOL_FORCE_N, TOL_TORQUE_NM = 1e-4, 0.25, 0.02


def _run(reset, step, key, actions):
    """Batched reset, then T jitted steps (a Python loop here, to exercise the compiled step)."""
    states = reset(jax.random.split(key, B))
    s, obs = states, []
    for k in range(T):
        s = step(s, jnp.asarray(actions[:, k], jnp.float32))
        obs.append(s.obs)
    return jax.device_get((states.obs, states.prop, jnp.stack(obs, 1), s.t, s.done))


def _c_actions(name, key, **kw):
    """Hand-engineered actions recorded on the C backend (used open-loop in both backends)."""
    cenv = registry.make(name, backend="c", batch=B, **kw)
    cobs0 = cenv.reset(key)
    acts, obs = [], []
    for _ in range(T):
        a = cenv.policy()
        acts.append(a)
        obs.append(cenv.step(a))
    return cenv, cobs0, np.stack(acts, 1), np.stack(obs, 1)


@pytest.fixture(scope="module")
def height_runs():
    kw = dict(property_range=(0.12, 0.15))  # tall blocks: contact and pressing within T steps
    env = registry.make("height", backend="mjx", **kw)
    counter = {"reset": 0, "step": 0}

    def counted(name, fn):
        def wrapped(*a):
            counter[name] += 1
            return fn(*a)
        return wrapped

    reset = jax.jit(jax.vmap(counted("reset", env.reset)))
    step = jax.jit(jax.vmap(counted("step", env.step)))
    key = jax.random.key(0)
    cenv, cobs0, actions, cobs = _c_actions("height", key, **kw)
    run1 = _run(reset, step, key, actions)
    run2 = _run(reset, step, jax.random.key(1), actions)
    return dict(counter=counter, cenv=cenv, cobs0=cobs0, cobs=cobs, run1=run1, run2=run2, env=env,
                reset=reset, step=step)


def test_reset_and_step_compile_once(height_runs):
    # 2 resets and 2 * T steps with different keys / states / actions: one trace each
    assert height_runs["counter"] == {"reset": 1, "step": 1}
    assert height_runs["reset"]._cache_size() == 1 and height_runs["step"]._cache_size() == 1
    _, _, _, t, done = height_runs["run1"]
    assert (t == T).all() and not done.any()  # default episode is 50 steps


def test_properties_differ_across_resets_and_batch(height_runs):
    p1, p2 = height_runs["run1"][1], height_runs["run2"][1]
    assert len(np.unique(p1)) == B and not np.allclose(p1, p2)


def test_same_properties_as_c_backend(height_runs):
    np.testing.assert_allclose(height_runs["run1"][1], height_runs["cenv"].prop, rtol=1e-6)


def test_backends_agree_on_observations(height_runs):
    obs0, _, obs, _, _ = height_runs["run1"]
    cobs0, cobs = height_runs["cobs0"], height_runs["cobs"]
    np.testing.assert_allclose(obs0, cobs0, atol=1e-4)
    err = np.abs(obs - cobs).max(axis=(0, 1))
    assert err[:7].max() < TOL_JOINT_RAD, err
    assert err[7:10].max() < TOL_FORCE_N, err
    assert err[10:].max() < TOL_TORQUE_NM, err
    assert cobs[:, -1, 9].max() < -5.0  # the finger is pressing the block by the end


def test_observation_excludes_property(height_runs):
    assert height_runs["run1"][2].shape == (B, T, 13)


@pytest.mark.slow
def test_mass_on_mjx_push_reveals_mass_like_c():
    """MJX with per-env mass overrides (batched model fields): the hand-engineered push's mean
    F/T x-force correlates with mass (> 0.9) and matches the C backend's on average (5 %).
    Single readings diverge between backends once contacts chatter, so means are compared."""
    n = 8
    env = registry.make("mass", backend="mjx")
    key = jax.random.key(2)
    cenv = registry.make("mass", backend="c", batch=n)
    cenv.reset(key)
    acts, cobs = [], []
    for _ in range(50):
        a = cenv.policy()
        acts.append(a)
        cobs.append(cenv.step(a))
    acts, cobs = np.stack(acts, 1), np.stack(cobs, 1)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(key, n))
    _, obs = jax.jit(jax.vmap(env.rollout))(states, jnp.asarray(acts, jnp.float32))
    push_mjx, push_c = np.asarray(obs)[:, 20:, 7].mean(1), cobs[:, 20:, 7].mean(1)
    np.testing.assert_allclose(np.asarray(states.overrides["body_mass"])[:, -1], cenv.prop, rtol=1e-6)
    assert np.corrcoef(push_mjx, cenv.prop)[0, 1] > 0.9
    np.testing.assert_allclose(push_mjx.mean(), push_c.mean(), rtol=0.05)
