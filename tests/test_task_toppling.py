"""Task `toppling`: the analytic threshold h* = d / mu against the simulated robot finger, the
per-episode model fields against MuJoCo's own compiler, the property's randomisation and the
hand-engineered policy.  Default suite: C backend; the MJX checks (slide/topple, hand policy)
are slow-marked."""

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs_mjx.registry import make
from envs_mjx.robot import RobotConfig, build_model
from envs_mjx.tasks import toppling_physics as tp
from envs_mjx.tasks.base import FINGER_RADIUS_M
from envs_mjx.tasks.toppling import (FOOT_GEOM, TopplingConfig, TopplingTask, free_joint_qpos_slice,
                                     object_tilt_rad)

G = 9.81
SLIDE_MAX_TILT_DEG = 5.0  # "slides": the object never tilts more than this ...
SLIDE_MIN_TRAVEL_M = 0.03  # ... and moves forward at least this far
TOPPLED_TILT_DEG = 60.0  # "topples": it ends lying over (balance angles are 20-35 deg)


# -- analytic threshold --------------------------------------------------------------------------
def test_threshold_worked_example_and_mass_scaling():
    # W = 2 cm upright, foot 4 cm out, 0.6 kg upright + 0.4 kg foot plate (6 cm long):
    # COM x = (0.6 * 1 cm + 0.4 * 3 cm) / 1 kg = 1.8 cm, pivot at 6 cm -> d = 4.2 cm; mu = 0.5 -> 8.4 cm.
    h = tp.toppling_height_m(0.04, 0.6, 0.4, 0.02, 0.5)
    assert h == pytest.approx(0.084, abs=1e-12)
    # total mass cancels; the distribution does not
    assert tp.toppling_height_m(0.04, 1.8, 1.2, 0.02, 0.5) == pytest.approx(h, abs=1e-12)
    assert tp.toppling_height_m(0.04, 0.4, 0.6, 0.02, 0.5) < h - 0.005
    # the one-parameter family inverts the formula over the whole default range
    cfg = TopplingConfig()
    grid = np.linspace(*cfg.property_range, 11)
    s = TopplingTask(cfg).shape(grid)
    back = tp.toppling_height_m(s.foot_length_m, s.upright_mass_kg, s.foot_mass_kg, cfg.upright_size_m[0],
                                cfg.table_friction)
    np.testing.assert_allclose(back, grid, atol=1e-12)
    np.testing.assert_allclose(s.upright_mass_kg + s.foot_mass_kg, cfg.total_mass_kg)
    assert np.all(np.diff(s.foot_length_m) > 0)


# -- model fields --------------------------------------------------------------------------------
class _TaskCompiledAt(TopplingTask):
    """The task whose MJCF holds the object of threshold `h` (MuJoCo compiles its constants)."""

    def __init__(self, h, config=None):
        super().__init__(config)
        self._h = h

    def nominal_height_m(self):
        return self._h

    # tasks compare/hash by (class, config) for build_model's cache: include h
    def __eq__(self, other):
        return type(self) is type(other) and self.config == other.config and self._h == other._h

    def __hash__(self):
        return hash((type(self), self.config, self._h))


IGNORED_FIELDS = {"light_poscom0"}  # a light's rest position: rendering only


@pytest.mark.parametrize("h", [0.04, 0.0737, 0.14])
def test_model_overrides_equal_mujoco_compiled_model(h):
    base, _ = build_model(TopplingTask(), RobotConfig())
    ref, _ = build_model(_TaskCompiledAt(h), RobotConfig())
    ov = jax.jit(lambda p: TopplingTask().model_overrides(base, p))(jnp.float32(h))
    for field, value in ov.items():
        value = np.asarray(value)
        assert value.shape == getattr(base, field).shape, field
        np.testing.assert_allclose(value, getattr(ref, field), rtol=2e-6, atol=1e-7, err_msg=field)
    # every numeric model field MuJoCo's compiler changes with the object is overridden
    changed = set()
    for name in dir(base):
        a, b = getattr(base, name, None), getattr(ref, name, None)
        if isinstance(a, np.ndarray) and a.dtype.kind in "fiu" and a.shape == b.shape and not np.array_equal(a, b):
            changed.add(name)
    assert changed - IGNORED_FIELDS <= set(ov), f"not overridden: {sorted(changed - IGNORED_FIELDS - set(ov))}"
    assert "body_invweight0" in changed and "geom_size" in changed  # the comparison is not vacuous


def test_overrides_give_mujoco_setconst_values():
    """Writing only the primary fields and letting mj_setConst derive the rest agrees too."""
    base, _ = build_model(TopplingTask(), RobotConfig())
    ov = {k: np.asarray(v) for k, v in TopplingTask().model_overrides(base, jnp.float32(0.05)).items()}
    m = copy.deepcopy(base)
    for field in ("geom_size", "body_pos", "body_mass", "body_inertia"):
        getattr(m, field)[...] = ov[field]
    mujoco.mj_setConst(m, mujoco.MjData(m))
    for field in ("body_subtreemass", "body_invweight0", "dof_invweight0", "dof_M0"):
        np.testing.assert_allclose(ov[field], getattr(m, field), rtol=2e-6, atol=1e-7, err_msg=field)


# -- the robot finger pushing at fixed heights ----------------------------------------------------
PUSH_START = 12  # env steps to get behind the face at the push height


def _push_at_heights(env, key, heights_m, speed_m_per_step=0.002, push_m=0.12, approach_steps=PUSH_START,
                     settle_steps=30):
    """C backend: go behind the face at height heights_m f[B], push +x at constant speed, hold.

    Returns (props f[B], max tilt deg f[B], final tilt deg f[B], x travel m f[B], F/T force f[T,B,3])."""
    c = env.task.config
    m = env.world.model
    env.reset(key)
    props = env.prop.copy()
    start = env.state[:, 1:1 + m.nq][:, free_joint_qpos_slice(m)][:, 0].copy()
    x0 = c.object_back_x_m - FINGER_RADIUS_M - 0.01
    steps = approach_steps + int(round(push_m / speed_m_per_step)) + settle_steps
    max_tilt, forces = np.zeros(env.batch), []
    for k in range(steps):
        x = min(x0 + speed_m_per_step * max(0, k - approach_steps), x0 + push_m)
        wp = np.stack([np.full(env.batch, x), np.full(env.batch, c.object_y_m), heights_m(props)], axis=1)
        obs = env.step(wp - env.tip_pos)
        forces.append(obs[:, 7:10].copy())
        qpos = env.state[:, 1:1 + m.nq]
        tilt = np.degrees(np.asarray(object_tilt_rad(m, qpos)))
        max_tilt = np.maximum(max_tilt, tilt)
    travel = qpos[:, free_joint_qpos_slice(m)][:, 0] - start
    return props, max_tilt, tilt, travel, np.asarray(forces)


@pytest.fixture(scope="module")
def c_env12():
    env = make("toppling", backend="c", batch=12)
    yield env
    env.close()


def test_push_below_threshold_slides_above_topples(c_env12):
    env, key = c_env12, jax.random.PRNGKey(7)
    c = env.task.config
    props, tilt_lo, _, travel_lo, f_lo = _push_at_heights(env, key, lambda p: p - 0.01)
    props2, tilt_hi, final_hi, _, f_hi = _push_at_heights(env, key, lambda p: p + 0.01)
    np.testing.assert_array_equal(props, props2)
    assert len(np.unique(np.round(props, 4))) == 12 and np.ptp(props) > 0.04  # 12 different objects
    assert np.all(tilt_lo < SLIDE_MAX_TILT_DEG), f"tilted while pushed 1 cm below h*: {tilt_lo}, h* {props}"
    assert np.all(travel_lo > SLIDE_MIN_TRAVEL_M), f"did not slide: travel {travel_lo}"
    assert np.all(final_hi > TOPPLED_TILT_DEG), f"did not topple 1 cm above h*: {final_hi}, h* {props}"
    # F/T x (force the flange exerts on the finger, world-aligned).  Sliding holds about mu M g (the
    # last-physics-step sample chatters by ~2 N, and MuJoCo's soft friction reads ~15 % low at
    # 4 cm/s); tipping starts at M g d / h < mu M g and decays as the object leans away.
    slide_force = c.table_friction * c.total_mass_kg * G
    window = slice(PUSH_START + 15, PUSH_START + 50)
    mean_lo, mean_hi = f_lo[window, :, 0].mean(axis=0), f_hi[window, :, 0].mean(axis=0)
    assert np.all((mean_lo > 0.6 * slide_force) & (mean_lo < 1.1 * slide_force)), mean_lo
    assert np.all(mean_hi < 0.8 * mean_lo), (mean_hi, mean_lo)
    assert np.all(np.abs(f_hi[-10:, :, 0]).mean(axis=0) < 0.5)  # fallen away from the finger


def test_property_and_model_vary_across_resets_and_batch(c_env12):
    env = c_env12
    c = env.task.config
    env.reset(jax.random.PRNGKey(1))
    p1 = env.prop.copy()
    foot1 = np.array([mi.geom_size[mujoco.mj_name2id(mi, mujoco.mjtObj.mjOBJ_GEOM, FOOT_GEOM)][0] for mi in env.models])
    env.reset(jax.random.PRNGKey(2))
    p2 = env.prop.copy()
    lo, hi = c.property_range
    assert np.all((p1 >= lo) & (p1 <= hi)) and np.all((p2 >= lo) & (p2 <= hi))
    assert len(np.unique(p1)) == env.batch and not np.any(np.isclose(p1, p2))
    # each env's own model carries its object: foot plate half length (W + L) / 2
    expected = (c.upright_size_m[0] + np.asarray(env.task.shape(p1).foot_length_m)) / 2
    np.testing.assert_allclose(foot1, expected, rtol=1e-5)


def _reset_with_props(env, key, props):
    """C backend reset, then give env i the object of threshold props[i] (m) via model_overrides."""
    env.reset(key)
    props = np.asarray(props, np.float32)
    fields = jax.jit(jax.vmap(lambda p: env.task.model_overrides(env.world.model, p)))(props)
    for i, mi in enumerate(env.models):
        for field, value in fields.items():
            getattr(mi, field)[...] = np.asarray(value[i])
    env.prop = props.astype(np.float64)
    return env.prop


def test_hand_policy_probes_upward_and_topples_every_object(c_env12):
    """Random objects plus both ends of the range: the policy never tips an object early, and it
    topples every one within the episode."""
    env = c_env12
    c = env.task.config
    m = env.world.model
    env.reset(jax.random.PRNGKey(3))
    lo, hi = c.property_range
    props = _reset_with_props(env, jax.random.PRNGKey(3), np.concatenate([[lo, hi, lo + 0.002, hi - 0.002],
                                                                          env.prop[:8]]))
    tilts, tips, forces = [], [], []
    for _ in range(env.world.episode_steps):
        obs = env.step(env.policy())
        tilts.append(np.degrees(np.asarray(object_tilt_rad(m, env.state[:, 1:1 + m.nq]))))
        tips.append(env.tip_pos.copy())
        forces.append(obs[:, 7].copy())
    tilts, tips, forces = np.asarray(tilts), np.asarray(tips), np.asarray(forces)
    assert np.all(tilts[-1] > TOPPLED_TILT_DEG), f"final tilt {tilts[-1]} for h* {props}"
    below = tips[:, :, 2] < props - 0.01  # while the finger is more than 1 cm below h*
    assert np.all(tilts[below] < SLIDE_MAX_TILT_DEG)
    # it tipped (tilt > 5 deg) once the finger had risen to within [h* - 1 cm, h* + 2.5 cm]
    first = np.argmax(tilts > SLIDE_MAX_TILT_DEG, axis=0)
    z_first = tips[first, np.arange(env.batch), 2]
    assert np.all((z_first > props - 0.01) & (z_first < props + 0.025)), (z_first, props)
    # while sliding, pushes read about mu M g on the F/T (the learned filter's cue)
    slide_force = c.table_friction * c.total_mass_kg * G
    pushing = below & (forces > 1.0)
    assert np.median(forces[pushing]) == pytest.approx(slide_force, rel=0.15)


# -- configuration errors ------------------------------------------------------------------------
@pytest.mark.parametrize("override, field", [
    (dict(property_range=(0.04, 0.25)), "property_range"),
    (dict(property_range=(0.01, 0.10)), "property_range"),
    (dict(table_friction=-0.1), "table_friction"),
    (dict(foot_mass_fraction_range=(0.5, 1.2)), "foot_mass_fraction_range"),
    (dict(upright_size_m=(0.12, 0.08, 0.22)), "property_range"),  # thick upright: d > mu h* at the low end
    (dict(start_tip_pos_m=(0.50, 0.0, 0.03)), "start_tip_pos_m"),
])
def test_bad_config_raises_naming_the_field(override, field):
    with pytest.raises(ValueError, match=field):
        make("toppling", backend="c", **override)


# -- MJX -----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_mjx_push_below_threshold_slides_above_topples():
    env = make("toppling", backend="mjx")
    c = env.task.config
    m = env.world.model
    x0 = c.object_back_x_m - FINGER_RADIUS_M - 0.01
    approach, speed, push, settle = PUSH_START, 0.002, 0.12, 30
    steps = approach + int(round(push / speed)) + settle
    sl = free_joint_qpos_slice(m)

    def run(key, dh):
        s = env.reset(key)
        x_start = s.data.qpos[sl][0]

        def body(s, k):
            x = jnp.minimum(x0 + speed * jnp.maximum(k - approach, 0), x0 + push)
            wp = jnp.stack([x, jnp.float32(c.object_y_m), s.prop + dh]).astype(jnp.float32)
            s = env.step(s, wp - s.tip_pos)
            return s, object_tilt_rad(m, s.data.qpos)

        s, tilt = jax.lax.scan(body, s, jnp.arange(steps))
        return s.prop, jnp.degrees(tilt.max()), jnp.degrees(tilt[-1]), s.data.qpos[sl][0] - x_start

    keys = jax.random.split(jax.random.PRNGKey(11), 4)
    keys2 = jnp.concatenate([keys, keys])
    dh = jnp.asarray([-0.01] * 4 + [0.01] * 4, jnp.float32)
    props, max_tilt, final_tilt, travel = jax.device_get(jax.jit(jax.vmap(run))(keys2, dh))
    assert np.all(np.isfinite(max_tilt)), "NaN in the MJX rollout"
    assert len(np.unique(props[:4])) == 4 and np.array_equal(props[:4], props[4:]) and np.ptp(props[:4]) > 0.03
    assert np.all(max_tilt[:4] < SLIDE_MAX_TILT_DEG) and np.all(travel[:4] > SLIDE_MIN_TRAVEL_M), (props, max_tilt, travel)
    assert np.all(final_tilt[4:] > TOPPLED_TILT_DEG), (props, final_tilt)


@pytest.mark.slow
def test_mjx_hand_policy_topples():
    env = make("toppling", backend="mjx")
    m = env.world.model
    lo, hi = env.task.config.property_range

    def run(key, prop):
        s = env.reset(key)
        s = s.replace(prop=prop, overrides=env.task.model_overrides(m, prop))  # this object
        s, _ = env.policy_rollout(s, env.episode_steps)
        return object_tilt_rad(m, s.data.qpos)

    props = jnp.asarray([lo, hi, (lo + hi) / 2], jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    final = np.degrees(np.asarray(jax.jit(jax.vmap(run))(keys, props)))
    assert np.all(final > TOPPLED_TILT_DEG), final


def test_200_random_action_episodes_stay_finite_without_blow_up():
    """Random target deltas (up to the +-5 cm clip) hitting the object and the table."""
    steps, batch = 50, 50
    env = make("toppling", backend="c", batch=batch, episode_steps=steps)
    m = env.world.model
    sl = free_joint_qpos_slice(m)
    rng = np.random.default_rng(0)
    worst_pen = 0.0
    for episode in range(200 // batch):
        env.reset(jax.random.PRNGKey(100 + episode))
        for _ in range(steps):
            obs = env.step(rng.uniform(-0.06, 0.06, (batch, 3)))
            assert np.all(np.isfinite(obs)), "NaN/inf observation"
            worst_pen = max(worst_pen, float(env.max_penetration_m().max()))
        np.testing.assert_allclose(env.time_s(), steps / env.world.robot.control_hz)  # no divergence reset
        obj_pos = env.state[:, 1:1 + m.nq][:, sl][:, :3]
        assert np.all(np.abs(obj_pos[:, :2]) < 2.0) and np.all(obj_pos[:, 2] > -0.01), obj_pos
    env.close()
    # MuJoCo's soft contacts sink a 1 kg object ~1 cm under the servo's hardest presses (see
    # TopplingConfig.table_solref); a blow-up would be far deeper
    assert worst_pen < 0.015, f"penetration {worst_pen} m"
