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
from envs_mjx.tasks.base import FINGER_RADIUS_M, joint_qpos_slice
from envs_mjx.tasks.toppling import FOOT_GEOM, FREE_JOINT, TopplingConfig, TopplingTask, object_tilt_rad

G = 9.81
SLIDE_MAX_TILT_DEG = 5.0  # "slides": the object never tilts more than this ...
SLIDE_MIN_TRAVEL_M = 0.03  # ... and moves forward at least this far
TOPPLED_TILT_DEG = 60.0  # "topples": it ends lying over (balance angles are 20-35 deg)


def free_joint_qpos_slice(model):
    """qpos slice (position m, quaternion wxyz) of the object's free joint."""
    return joint_qpos_slice(model, FREE_JOINT)


def _corner_params(cfg, n_mass=2):
    """Episode parameters of the extreme objects: the lowest h* (shortest foot, heaviest foot plate)
    and the highest (longest foot, lightest plate), each at the lightest and heaviest total mass."""
    (l_lo, l_hi), (r_lo, r_hi), (m_lo, m_hi) = cfg.foot_length_range_m, cfg.foot_mass_fraction_range, cfg.total_mass_range_kg
    rows = [(length, r, m) for length, r in ((l_lo, r_hi), (l_hi, r_lo)) for m in np.linspace(m_lo, m_hi, n_mass)]
    return {k: np.asarray(v, np.float32) for k, v in
            zip(("foot_length_m", "foot_mass_fraction", "total_mass_kg"), np.asarray(rows).T)}


# -- analytic threshold --------------------------------------------------------------------------
def test_threshold_worked_example_and_mass_scaling():
    # W = 2 cm upright, foot 4 cm out, 0.6 kg upright + 0.4 kg foot plate (6 cm long):
    # COM x = (0.6 * 1 cm + 0.4 * 3 cm) / 1 kg = 1.8 cm, pivot at 6 cm -> d = 4.2 cm; mu = 0.5 -> 8.4 cm.
    h = tp.toppling_height_m(0.04, 0.6, 0.4, 0.02, 0.5)
    assert h == pytest.approx(0.084, abs=1e-12)
    # total mass cancels; the distribution does not
    assert tp.toppling_height_m(0.04, 1.8, 1.2, 0.02, 0.5) == pytest.approx(h, abs=1e-12)
    assert tp.toppling_height_m(0.04, 0.4, 0.6, 0.02, 0.5) < h - 0.005
    # the canonical object of a threshold (used when only a property is given) inverts the formula
    cfg = TopplingConfig()
    grid = np.linspace(*cfg.property_range, 11)
    s = TopplingTask(cfg).shape(grid)
    back = tp.toppling_height_m(s.foot_length_m, s.upright_mass_kg, s.foot_mass_kg, cfg.upright_size_m[0],
                                cfg.table_friction)
    np.testing.assert_allclose(back, grid, atol=1e-12)
    np.testing.assert_allclose(s.upright_mass_kg + s.foot_mass_kg, np.mean(cfg.total_mass_range_kg))
    assert np.all(np.diff(s.foot_length_m) > 0)


def test_episode_parameters_are_independent_and_give_the_property():
    """Foot length, mass share and total mass are drawn independently in their ranges; h* is derived."""
    task = TopplingTask()
    cfg = task.config
    props, params = jax.jit(jax.vmap(task.sample_episode))(jax.random.split(jax.random.PRNGKey(0), 4000))
    props, params = np.asarray(props), {k: np.asarray(v) for k, v in params.items()}
    for name, (lo, hi) in (("foot_length_m", cfg.foot_length_range_m), ("foot_mass_fraction", cfg.foot_mass_fraction_range),
                           ("total_mass_kg", cfg.total_mass_range_kg)):
        v = params[name]
        assert v.min() >= lo and v.max() <= hi and v.min() < lo + 0.05 * (hi - lo) and v.max() > hi - 0.05 * (hi - lo), name
    corr = np.corrcoef(np.stack([params["foot_length_m"], params["foot_mass_fraction"], params["total_mass_kg"]]))
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 0.06), corr
    expected = tp.toppling_height_m(params["foot_length_m"], (1 - params["foot_mass_fraction"]) * params["total_mass_kg"],
                                    params["foot_mass_fraction"] * params["total_mass_kg"], cfg.upright_size_m[0],
                                    cfg.table_friction)
    np.testing.assert_allclose(props, expected, rtol=1e-5)
    lo, hi = cfg.property_range
    assert props.min() >= lo and props.max() <= hi  # property_range contains every derived h*
    assert props.min() < lo + 0.01 and props.max() > hi - 0.01  # ... and the draws cover it
    np.testing.assert_allclose(cfg.derived_property_range(), cfg.property_range, atol=1e-9)
    # the total mass cancels in h*: it does not predict the property (so neither does mu M g)
    assert abs(np.corrcoef(params["total_mass_kg"], props)[0, 1]) < 0.06


# -- model fields --------------------------------------------------------------------------------
class _TaskCompiledAt(TopplingTask):
    """The task whose MJCF holds the object of episode parameters `params` (MuJoCo compiles its constants)."""

    def __init__(self, params, config=None):
        super().__init__(config)
        self._params = tuple(sorted((k, float(v)) for k, v in params.items()))

    def nominal_episode_params(self):
        return dict(self._params)

    # tasks compare/hash by (class, config) for build_model's cache: include the parameters
    def __eq__(self, other):
        return type(self) is type(other) and self.config == other.config and self._params == other._params

    def __hash__(self):
        return hash((type(self), self.config, self._params))


IGNORED_FIELDS = {"light_poscom0"}  # a light's rest position: rendering only


_CORNERS = _corner_params(TopplingConfig())


@pytest.mark.parametrize("params", [{k: v[i] for k, v in _CORNERS.items()} for i in (0, 3)]
                         + [dict(foot_length_m=0.03, foot_mass_fraction=0.3, total_mass_kg=1.1)])
def test_model_overrides_equal_mujoco_compiled_model(params):
    task = TopplingTask()
    base, _ = build_model(task, RobotConfig())
    ref, _ = build_model(_TaskCompiledAt(params), RobotConfig())
    jparams = {k: jnp.float32(v) for k, v in params.items()}
    ov = jax.jit(lambda p: task.model_overrides(base, task.threshold_of(p), p))(jparams)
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
    params = dict(foot_length_m=jnp.float32(0.02), foot_mass_fraction=jnp.float32(0.45), total_mass_kg=jnp.float32(1.5))
    ov = {k: np.asarray(v) for k, v in TopplingTask().model_overrides(base, jnp.float32(0.05), params).items()}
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
    # F/T x (force the flange exerts on the finger, world-aligned; by default the mean over each
    # env step, RobotConfig.ft_reading).  Sliding holds about mu M g (the last-physics-step sample
    # chatters with std ~1.3 N, the env-step mean ~0.24 N); tipping starts at M g d / h < mu M g
    # and decays as the object leans away.
    slide_force = c.table_friction * env.episode_params["total_mass_kg"] * G
    window = slice(PUSH_START + 15, PUSH_START + 50)
    mean_lo, mean_hi = f_lo[window, :, 0].mean(axis=0), f_hi[window, :, 0].mean(axis=0)
    assert np.all((mean_lo > 0.6 * slide_force) & (mean_lo < 1.1 * slide_force)), mean_lo
    assert np.all(mean_hi < 0.8 * mean_lo), (mean_hi, mean_lo)
    assert f_lo[window, :, 0].std(axis=0).mean() < 0.5  # the env-step mean does not chatter (~0.24 N)
    assert np.all(np.abs(f_hi[-10:, :, 0]).mean(axis=0) < 0.5)  # fallen away from the finger


def test_property_and_model_vary_across_resets_and_batch(c_env12):
    env = c_env12
    c = env.task.config
    env.reset(jax.random.PRNGKey(1))
    p1 = env.prop.copy()
    foot1 = np.array([mi.geom_size[mujoco.mj_name2id(mi, mujoco.mjtObj.mjOBJ_GEOM, FOOT_GEOM)][0] for mi in env.models])
    ub, fb = (mujoco.mj_name2id(env.models[0], mujoco.mjtObj.mjOBJ_BODY, n) for n in ("lobject", "lobject_foot_body"))
    masses = np.array([[mi.body_mass[ub], mi.body_mass[fb]] for mi in env.models])
    params1 = dict(env.episode_params)
    env.reset(jax.random.PRNGKey(2))
    p2 = env.prop.copy()
    lo, hi = c.property_range
    assert np.all((p1 >= lo) & (p1 <= hi)) and np.all((p2 >= lo) & (p2 <= hi))
    assert len(np.unique(p1)) == env.batch and not np.any(np.isclose(p1, p2))
    # each env's own model carries its object: foot plate half length (W + L) / 2
    expected = (c.upright_size_m[0] + params1["foot_length_m"]) / 2
    np.testing.assert_allclose(foot1, expected, rtol=1e-5)
    # ... and its masses: upright + foot plate = the drawn total, split by the drawn share
    np.testing.assert_allclose(masses.sum(1), params1["total_mass_kg"], rtol=1e-5)
    np.testing.assert_allclose(masses[:, 1] / masses.sum(1), params1["foot_mass_fraction"], rtol=1e-4)
    np.testing.assert_allclose(p1, env.task.threshold_of(params1), rtol=1e-5)
    assert not np.any(np.isclose(params1["total_mass_kg"], env.episode_params["total_mass_kg"]))


def _reset_with_params(env, key, params):
    """C backend reset, then give env i the object of episode parameters params[name][i] via model_overrides."""
    env.reset(key)
    params = {k: np.asarray(v, np.float32) for k, v in params.items()}
    props = np.asarray(env.task.threshold_of(params), np.float32)
    fields = jax.jit(jax.vmap(lambda p, e: env.task.model_overrides(env.world.model, p, e)))(props, params)
    for i, mi in enumerate(env.models):
        for field, value in fields.items():
            getattr(mi, field)[...] = np.asarray(value[i])
    env.prop = props.astype(np.float64)
    env.episode_params = {k: v.astype(np.float64) for k, v in params.items()}
    return env.prop


def test_hand_policy_probes_upward_and_topples_every_object(c_env12):
    """Random objects plus the four extreme ones (lowest and highest h*, each lightest and heaviest):
    the policy never tips an object early, and it topples every one within the episode."""
    env = c_env12
    c = env.task.config
    m = env.world.model
    env.reset(jax.random.PRNGKey(3))
    params = {k: np.concatenate([v, env.episode_params[k][:8]]) for k, v in _corner_params(c).items()}
    props = _reset_with_params(env, jax.random.PRNGKey(3), params)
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
    slide_force = c.table_friction * env.episode_params["total_mass_kg"] * G  # per object
    pushing = below & (forces > 1.0)
    assert np.median((forces / slide_force)[pushing]) == pytest.approx(1.0, rel=0.15)


# -- configuration errors ------------------------------------------------------------------------
@pytest.mark.parametrize("override, field", [
    (dict(property_range=(0.04, 0.25)), "property_range"),
    (dict(property_range=(0.01, 0.10)), "property_range"),
    (dict(table_friction=-0.1), "table_friction"),
    (dict(foot_mass_fraction_range=(0.5, 1.2)), "foot_mass_fraction_range"),
    (dict(foot_length_range_m=(0.001, 0.05)), "foot_length_range_m"),
    (dict(total_mass_range_kg=(0.0, 1.0)), "total_mass_range_kg"),
    (dict(foot_length_range_m=(0.01, 0.09)), "property_range"),  # h* up to 18 cm: outside property_range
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
        return s.prop, jnp.degrees(tilt.max()), jnp.degrees(tilt[-1]), s.data.qpos[sl][0] - x_start, s.episode_params

    keys = jax.random.split(jax.random.PRNGKey(11), 4)
    keys2 = jnp.concatenate([keys, keys])
    dh = jnp.asarray([-0.01] * 4 + [0.01] * 4, jnp.float32)
    props, max_tilt, final_tilt, travel, params = jax.device_get(jax.jit(jax.vmap(run))(keys2, dh))
    # the same keys give the same objects on the C backend (State.episode_params == CBatchEnv.episode_params)
    cenv = make("toppling", backend="c", batch=4)
    cenv.reset(jax.random.PRNGKey(11))
    np.testing.assert_allclose(props[:4], cenv.prop, rtol=1e-6)
    for k, v in cenv.episode_params.items():
        np.testing.assert_allclose(params[k][:4], v, rtol=1e-6, err_msg=k)
    cenv.close()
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
