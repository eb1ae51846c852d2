"""Robot model, in-MJCF controller, wrist F/T, registry errors (C MuJoCo: fast)."""

import dataclasses

import jax
import mujoco
import numpy as np
import pytest

import envs_mjx.registry as registry
from envs_mjx.robot import RobotConfig, reflected_inertia, servo_gains
from envs_mjx.tasks.base import FINGER_GEOM, TABLE_GEOM, task_names

G = 9.81


def test_ft_reads_only_the_finger_weight_in_free_motion():
    env = registry.make("height", backend="c", batch=1)
    env.reset(jax.random.key(0))
    for _ in range(20):
        obs = env.step(np.zeros((1, 3)))
    r = env.world.robot
    w = (r.ft_mass_kg + r.finger_mass_kg) * G
    np.testing.assert_allclose(obs[0, 7:10], [0.0, 0.0, w], atol=0.01 * w)  # force, N
    np.testing.assert_allclose(obs[0, 10:13], 0.0, atol=1e-3)  # torque, N m (site at the finger's axis)


def test_ft_reads_the_finger_weight_while_moving_freely():
    """Moving at a few cm/s without contact: the F/T still reads (nearly) only the finger's weight
    (the inertial part m a of 0.15 kg at < 1 m/s^2 is below 0.3 N)."""
    env = registry.make("height", backend="c", batch=1)
    env.reset(jax.random.key(0))
    r = env.world.robot
    w = (r.ft_mass_kg + r.finger_mass_kg) * G
    tip0 = env.tip_pos.copy()
    for _ in range(10):
        obs = env.step(np.array([[0.02, 0.01, 0.0]]))  # into the task's safety box
        np.testing.assert_allclose(obs[0, 7:10], [0.0, 0.0, w], atol=0.3)
    assert np.linalg.norm(env.tip_pos - tip0) > 0.03  # it did move (~8 cm/s)


def test_ft_reads_the_pressing_force_on_the_table():
    """Servo target 2 cm below the table: F/T z = finger weight - contact normal force (2 %),
    and the normal force is what the z servo pushes with (K_z * depth of the target, 10 %)."""
    env = registry.make("height", backend="c", batch=1)
    env.reset(jax.random.key(0))
    m = env.models[0]
    d = mujoco.MjData(m)
    mujoco.mj_setState(m, d, env.state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    d.ctrl[:] = [0.40, 0.0, -0.02, 0.0, 0.0, 0.0]  # x < block, 2 cm under the table top
    for _ in range(1500):
        mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    table, finger = (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in (TABLE_GEOM, FINGER_GEOM))
    normal = 0.0
    for i in range(d.ncon):
        if {d.contact.geom1[i], d.contact.geom2[i]} == {table, finger}:
            f = np.zeros(6)
            mujoco.mj_contactForce(m, d, i, f)
            normal += f[0]
    assert normal > 5.0
    r = env.world.robot
    w = (r.ft_mass_kg + r.finger_mass_kg) * G
    fz = d.sensordata[9]
    np.testing.assert_allclose(fz, w - normal, rtol=0.02)
    kz = servo_gains(m)[0][2]
    tip_z = d.sensordata[15]
    np.testing.assert_allclose(normal, kz * (tip_z - (-0.02)), rtol=0.10)


def test_servo_gains_follow_robosuite_osc_mapping():
    env = registry.make("height", backend="c", batch=1)
    kp, kv = servo_gains(env.world.model)
    lam = reflected_inertia(env.world.model, env.world.start_qpos_arm)
    r = env.world.robot
    np.testing.assert_allclose(kp[:3], r.osc_kp_per_s2 * lam[:3], rtol=1e-6)
    np.testing.assert_allclose(kv, 2 * r.damp_ratio * np.sqrt(kp * lam), rtol=1e-6)


def test_only_finger_table_and_objects_collide():
    m = registry.make("mass", backend="c", batch=1).world.model
    assert not m.geom_contype.any() and not m.geom_conaffinity.any()
    names = {frozenset(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in (a, b))
             for a, b in zip(m.pair_geom1, m.pair_geom2)}
    assert names == {frozenset({"finger_tip", "table"}), frozenset({"finger_tip", "cube"}), frozenset({"cube", "table"})}


@pytest.mark.fast
def test_registry_errors_are_clear_and_early():
    with pytest.raises(ValueError, match="valid choices: mass, height"):
        registry.make("masss")
    with pytest.raises(ValueError, match="valid choices: mjx, c"):
        registry.make("mass", backend="gpu")
    with pytest.raises(ValueError, match="unknown override.*'frction'"):
        registry.make("mass", frction=0.3)
    with pytest.raises(ValueError, match="property_range"):
        registry.make("mass", property_range=(2.0, 1.0))
    with pytest.raises(ValueError, match="physics_dt_s"):
        registry.make("height", physics_dt_s=0.003)
    assert set(task_names()) >= {"mass", "height", "height_real", "toppling", "friction", "com"}


@pytest.mark.fast
def test_configs_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        RobotConfig().physics_dt_s = 0.004  # type: ignore[misc]


def test_observation_noise_is_configurable():
    clean = registry.make("height", backend="c", batch=64)
    noisy = registry.make("height", backend="c", batch=64, joint_noise_std_rad=0.01, force_noise_std_n=0.5,
                          torque_noise_std_nm=0.05)
    key = jax.random.key(0)
    d = noisy.reset(key) - clean.reset(key)
    np.testing.assert_allclose(d.std(axis=0), [0.01] * 7 + [0.5] * 3 + [0.05] * 3, rtol=0.3)
    np.testing.assert_allclose(noisy.prop, clean.prop)  # same episode, only the sensors differ


@pytest.mark.parametrize("reading", ["mean", "last"])
def test_ft_observation_is_the_env_step_mean_or_last_sample(reading):
    """RobotConfig.ft_reading: the observed F/T is the mean over the env step's physics steps
    (default) or the last step's sample; checked against a plain mj_step loop from the same state."""
    env = registry.make("height", backend="c", batch=1, ft_reading=reading)
    env.reset(jax.random.key(0))
    m = env.models[0]
    d = mujoco.MjData(m)
    action = np.array([[0.05, 0.0, -0.05]])  # accelerating from rest: the F/T changes within the step
    mujoco.mj_setState(m, d, env.state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    d.ctrl[:] = env.servo_ctrl(action)[0]
    samples = []
    for _ in range(env.world.substeps):
        mujoco.mj_step(m, d)
        samples.append(d.sensordata[7:13].copy())
    samples = np.asarray(samples)
    obs = env.step(action)
    expected = samples.mean(0) if reading == "mean" else samples[-1]
    np.testing.assert_allclose(obs[0, 7:13], expected, rtol=1e-9, atol=1e-9)
    assert np.abs(samples.mean(0) - samples[-1]).max() > 0.05  # the two readings do differ here
    np.testing.assert_allclose(env.sensordata[0, 7:13], samples[-1], rtol=1e-9, atol=1e-9)  # raw: last step
