"""Tests of the information-gathering MPC (activetouch/mpc.py, belief_rollout.py,
contact_zone.py). Small sizes: the whole file runs in about a minute on 2 cores."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.linalg import solve_triangular

from activetouch import filter as ekf
from activetouch import models
from activetouch.belief_rollout import (
    RolloutConfig,
    belief_log_sigmas,
    belief_log_sigmas_reference,
    candidate_log_sigmas,
    cholesky_unrolled,
    sample_rollout_noise,
    solve_lower_unrolled,
)
from activetouch.config import ModelConfig
from activetouch.contact_zone import ContactZoneModel, run_episode
from activetouch.mpc import (
    PlanConfig,
    clip_to_workspace,
    plan,
    plan_batch,
    sample_candidates,
    sample_walks,
    sample_waypoints,
)

SMALL = ModelConfig(latent_dim=16, obs_dim=5, action_dim=3, hidden_dim=16, n_layers=3)


def _random_belief(key, n1, scale=0.1):
    k1, k2 = jax.random.split(key)
    a = scale * jax.random.normal(k1, (n1, n1))
    cov = a @ a.T / n1 + 1e-3 * jnp.eye(n1)
    return ekf.Belief(mean=0.3 * jax.random.normal(k2, (n1,)), cov=cov)


def _contact_belief(model, tip=(0.0, 0.0, 0.0)):
    mean, std = model.initial_belief_mean_std(jnp.asarray(tip))
    return ekf.Belief(mean=mean, cov=jnp.diag(std * std))


@pytest.fixture(scope="module")
def small_params():
    return models.init_params(jax.random.key(0), SMALL)


def test_transposed_gru_jacobian_equals_models(small_params):
    s = 0.5 * jax.random.normal(jax.random.key(1), (SMALL.latent_dim,))
    m, a = jnp.float32(0.7), jnp.array([0.01, -0.03, 0.05])
    s_next, f_s_t, f_m, q_std = small_params.linearise_dynamics_transposed(s, m, a)
    ref_next, ref_f_s, ref_f_m = models.dynamics_jacobian(small_params, s, m, a)
    np.testing.assert_allclose(s_next, ref_next, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(f_s_t.T, ref_f_s, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(f_m, ref_f_m, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(q_std, models.process_std(small_params, s, m, a), rtol=1e-6)
    # and against autodiff, independently of models.dynamics_jacobian
    jac = jax.jacfwd(models.dynamics, argnums=(1, 2))(small_params, s, m, a)
    np.testing.assert_allclose(f_s_t.T, jac[0], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(f_m, jac[1], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("horizon,implicit_steps,implicit_jacobian",
                         [(1, 1, "dense"), (4, 1, "dense"), (4, 3, "dense"), (4, 4, "dense"),
                          (4, 2, "factored"), (5, 5, "factored")])
def test_fused_rollout_equals_filter_predict_update(small_params, horizon, implicit_steps, implicit_jacobian):
    """The fused rollout (explicit head + implicit tail, dense or factored F_s) equals
    activetouch.filter's predict/update step by step."""
    n1 = SMALL.state_dim
    belief = _random_belief(jax.random.key(2), n1)
    x0 = belief.mean + 0.1 * jax.random.normal(jax.random.key(3), (n1,))
    actions = 0.05 * jax.random.normal(jax.random.key(4), (horizon, 3))
    noise = sample_rollout_noise(jax.random.key(5), horizon, n1, SMALL.obs_dim, jnp.float32)
    fused = jax.jit(belief_log_sigmas, static_argnames=("implicit_steps", "implicit_jacobian"))(
        small_params, belief, x0, actions, noise, implicit_steps=implicit_steps,
        implicit_jacobian=implicit_jacobian)
    ref = jax.jit(belief_log_sigmas_reference)(small_params, belief, x0, actions, noise)
    assert fused.shape == (horizon,) and np.all(np.isfinite(fused))
    np.testing.assert_allclose(fused, ref, rtol=1e-4, atol=1e-5)
    # the information actually changes over the horizon (the test is not comparing constants)
    assert horizon == 1 or np.ptp(np.asarray(ref)) > 1e-3


@pytest.mark.fast
def test_fused_rollout_equals_reference_on_contact_zone():
    """Same on the analytic contact system (generic path: Jacobian transposed from the model)."""
    model = ContactZoneModel()
    belief = _contact_belief(model, tip=(0.08, 0.0, 0.0))
    x0 = belief.mean.at[-1].set(0.8)
    actions = jnp.tile(jnp.array([[0.02, 0.0, 0.0]]), (5, 1))
    noise = sample_rollout_noise(jax.random.key(6), 5, 5, 4, jnp.float32)
    fused = belief_log_sigmas(model, belief, x0, actions, noise)
    ref = belief_log_sigmas_reference(model, belief, x0, actions, noise)
    np.testing.assert_allclose(fused, ref, rtol=1e-4, atol=1e-5)
    assert float(ref[-1]) < float(ref[0]) - 0.5  # the property is being observed


@pytest.mark.fast
def test_chosen_sequence_is_the_argmin_and_replanning_is_deterministic():
    model = ContactZoneModel()
    belief = _contact_belief(model, tip=(0.05, 0.0, 0.0))
    config = PlanConfig(num_candidates=48, horizon=5)
    planned = jax.jit(plan, static_argnames="config")
    action, info = planned(model, belief, jax.random.key(7), config)
    costs = np.asarray(info.costs)
    assert costs.shape == (48,) and np.all(np.isfinite(costs)) and int(info.num_nan_costs) == 0
    assert float(info.best_cost) <= costs.min() and costs[int(info.best_index)] == float(info.best_cost)
    assert np.ptp(costs) > 0.1  # candidates genuinely differ
    np.testing.assert_array_equal(info.best_sequence, info.candidates[int(info.best_index)])
    np.testing.assert_array_equal(action, info.best_sequence[0])
    np.testing.assert_allclose(info.best_cost, np.sum(info.best_log_sigma), rtol=1e-6)
    again, info2 = planned(model, belief, jax.random.key(7), config)
    np.testing.assert_array_equal(action, again)
    np.testing.assert_array_equal(info.costs, info2.costs)
    other, info3 = planned(model, belief, jax.random.key(8), config)
    assert not np.array_equal(np.asarray(info.candidates), np.asarray(info3.candidates))


def test_cem_and_warm_start_keep_the_argmin_property():
    model = ContactZoneModel()
    belief = _contact_belief(model)
    config = PlanConfig(num_candidates=40, horizon=4, cem_iterations=3)
    assert sum(config.round_sizes) == 40
    warm = jnp.tile(jnp.array([[0.05, 0.0, 0.0]]), (4, 1)).at[0].set(jnp.array([0.0, 0.05, 0.0]))
    action, info = plan(model, belief, jax.random.key(9), config, warm_start=warm)
    assert info.costs.shape == (40,) and info.candidates.shape == (40, 4, 3)
    assert float(info.best_cost) <= float(jnp.min(info.costs))
    # candidate 0 is the shifted previous plan (drop the executed action, repeat the last)
    np.testing.assert_allclose(info.candidates[0], jnp.tile(jnp.array([[0.05, 0.0, 0.0]]), (4, 1)))


@pytest.mark.fast
def test_candidates_respect_action_limit_and_workspace():
    config = PlanConfig(num_candidates=64, horizon=8, workspace_low_m=(-0.1, -0.1, 0.0),
                        workspace_high_m=(0.1, 0.1, 0.2))
    tip = jnp.array([0.08, -0.09, 0.01])
    cands = sample_candidates(jax.random.key(10), config, 3, tip_position=tip)
    assert cands.shape == (64, 8, 3)
    assert float(jnp.max(jnp.abs(cands))) <= config.action_limit_m + 1e-7
    # the servo target (predicted tip + executed delta) stays in the box along the predicted path
    low, high = jnp.array(config.workspace_low_m), jnp.array(config.workspace_high_m)
    p = jnp.broadcast_to(tip, (64, 3))
    for t in range(8):
        target = p + cands[:, t]
        assert float(jnp.min(target - low[None])) >= -1e-6 and float(jnp.max(target - high[None])) <= 1e-6
        p = p + config.tip_gain * cands[:, t]
    # tip_gain = 1: the summed deltas (the commanded target path) stay in the box
    unit = clip_to_workspace(cands, tip, low, high, tip_gain=1.0)
    path = tip[None, None, :] + jnp.cumsum(unit, axis=1)
    assert float(jnp.min(path - low[None, None])) >= -1e-6 and float(jnp.max(path - high[None, None])) <= 1e-6
    # the walk has the configured spread before clipping saturates it
    raw = sample_candidates(jax.random.key(10), config.replace(action_limit_m=10.0), 3)
    assert 0.09 < float(jnp.std(raw)) < 0.11
    # clip_to_workspace leaves in-box paths unchanged
    small = 0.001 * jnp.ones((1, 3, 3))
    np.testing.assert_allclose(clip_to_workspace(small, jnp.zeros(3), (-1, -1, -1), (1, 1, 1)), small, atol=1e-7)


@pytest.mark.fast
def test_correlated_walk_has_the_configured_spread_persistence_and_start():
    rho = 0.9
    config = PlanConfig(num_candidates=4096, horizon=12, action_correlation=rho)
    walks = sample_walks(jax.random.key(3), config, 3)
    assert walks.shape == (4096, 12, 3)
    # stationary std 10 cm at every step when started at 0... after the first step: sqrt(1 - rho^2) * 0.1
    np.testing.assert_allclose(float(jnp.std(walks[:, 0])), (1 - rho ** 2) ** 0.5 * 0.1, rtol=0.05)
    lag1 = np.corrcoef(np.asarray(walks[:, 5:, 0]).ravel(), np.asarray(walks[:, 4:-1, 0]).ravel())[0, 1]
    assert abs(lag1 - rho) < 0.03, lag1
    # a walk_start carries over: the first step's mean is rho * start
    start = jnp.array([0.05, -0.05, 0.0])
    started = sample_walks(jax.random.key(3), config, 3, walk_start=start)
    np.testing.assert_allclose(np.asarray(jnp.mean(started[:, 0], axis=0)), rho * np.asarray(start), atol=3e-3)
    # rho = 0 is the paper's i.i.d. walk and ignores walk_start
    iid = config.replace(action_correlation=0.0)
    np.testing.assert_array_equal(sample_walks(jax.random.key(3), iid, 3, walk_start=start),
                                  sample_walks(jax.random.key(3), iid, 3))


BOX = dict(workspace_low_m=(-0.1, -0.1, 0.0), workspace_high_m=(0.1, 0.1, 0.2))


@pytest.mark.fast
def test_waypoint_candidates_reach_targets_spread_over_the_box():
    config = PlanConfig(num_candidates=2048, horizon=30, candidates="waypoint", **BOX)
    tip = jnp.array([0.0, 0.0, 0.1])
    cands = sample_waypoints(jax.random.key(4), config, tip)
    assert cands.shape == (2048, 30, 3)
    assert float(jnp.max(jnp.abs(cands))) <= config.action_limit_m + 1e-7
    # each candidate keeps its direction (a reach, not a walk) and arrives: the predicted path's end
    # lies in the box, and over all candidates the ends fill it (uniform targets, corner to corner)
    ends = np.asarray(tip)[None] + config.tip_gain * np.asarray(jnp.sum(cands, axis=1))
    low, high = np.array(BOX["workspace_low_m"]), np.array(BOX["workspace_high_m"])
    assert np.all(ends >= low - 1e-3) and np.all(ends <= high + 1e-3)
    np.testing.assert_allclose(ends.min(0), low, atol=0.01)
    np.testing.assert_allclose(ends.max(0), high, atol=0.01)
    np.testing.assert_allclose(ends.mean(0), (low + high) / 2, atol=0.01)
    first, last = np.asarray(cands[:, 0]), np.asarray(cands[:, 5])
    assert np.all(np.sign(first) * np.sign(last) >= 0)  # no axis reverses before arriving


@pytest.mark.fast
def test_waypoint_speeds_give_each_candidate_its_own_step_limit():
    config = PlanConfig(num_candidates=512, horizon=8, candidates="waypoint", waypoint_min_speed_m=0.005, **BOX)
    tip = jnp.array([0.0, 0.0, 0.1])
    peak = np.asarray(jnp.max(jnp.abs(sample_waypoints(jax.random.key(4), config, tip)), axis=(1, 2)))
    # the first step toward a target several cm away runs at the candidate's own limit on some axis
    assert peak.max() <= config.action_limit_m + 1e-7 and peak.min() < 0.01
    assert np.mean(peak < 0.5 * config.action_limit_m) > 0.3  # slow reaches are common, not rare
    full = sample_waypoints(jax.random.key(4), config.replace(waypoint_min_speed_m=None), tip)
    assert np.mean(np.asarray(jnp.max(jnp.abs(full), axis=(1, 2))) < 0.5 * config.action_limit_m) < 0.05


@pytest.mark.fast
def test_waypoint_plan_keeps_the_argmin_and_warm_start(small_params):
    config = PlanConfig(num_candidates=16, horizon=4, candidates="waypoint", **BOX)
    belief = _random_belief(jax.random.key(5), SMALL.state_dim)
    tip = jnp.array([0.05, 0.0, 0.1])
    warm = jnp.tile(jnp.array([[0.02, 0.0, -0.01]]), (4, 1))
    action, info = plan(small_params, belief, jax.random.key(6), config, tip_position=tip, warm_start=warm)
    costs = np.asarray(info.costs)
    assert costs.shape == (16,) and costs[int(info.best_index)] == float(info.best_cost) == costs.min()
    np.testing.assert_array_equal(action, info.candidates[int(info.best_index), 0])
    np.testing.assert_allclose(info.candidates[0], warm, atol=1e-7)  # the shifted previous plan
    with pytest.raises(ValueError, match="candidates='waypoint' needs tip_position"):
        plan(small_params, belief, jax.random.key(6), config)


@pytest.mark.parametrize(
    "field,value",
    [("candidates", "grid"), ("waypoint_switch_prob", 1.5), ("waypoint_min_speed_m", 0.0), ("waypoint_min_speed_m", 0.06), ("num_candidates", 0), ("horizon", 0), ("action_std_m", -0.1), ("action_limit_m", -1.0),
     ("cem_elite_fraction", 0.0), ("rollout", "fused")],
)
def test_bad_config_raises_before_compiling(field, value):
    with pytest.raises(ValueError, match=field):
        PlanConfig(**{field: value})


@pytest.mark.parametrize("field,value", [("implementation", "jacfwd"), ("small_solve", "cusolver"),
                                         ("implicit_jacobian", "sparse"), ("implicit_steps", 0), ("scan_unroll", 0)])
def test_bad_rollout_config_raises_before_compiling(field, value):
    with pytest.raises(ValueError, match=field):
        RolloutConfig(**{field: value})


def test_bad_belief_shape_raises():
    model = ContactZoneModel()
    with pytest.raises(ValueError, match="belief"):
        plan(model, ekf.Belief(jnp.zeros(4), jnp.eye(4)), jax.random.key(0), PlanConfig(num_candidates=4, horizon=2))


def test_compiles_once_per_candidates_and_horizon():
    model = ContactZoneModel()
    traces = []

    def counted(params, belief, key, config):
        traces.append(config)
        return plan(params, belief, key, config)

    planned = jax.jit(counted, static_argnames="config")
    config = PlanConfig(num_candidates=16, horizon=3)
    for i in range(3):
        belief = _contact_belief(model, tip=(0.01 * i, 0.0, 0.0))
        jax.block_until_ready(planned(model, belief, jax.random.key(i), config))
    assert len(traces) == 1
    jax.block_until_ready(planned(model, belief, jax.random.key(0), config.replace(horizon=4)))
    jax.block_until_ready(planned(model, belief, jax.random.key(0), config.replace(num_candidates=8)))
    assert len(traces) == 3


def test_plan_batch_equals_individual_plans():
    model = ContactZoneModel()
    config = PlanConfig(num_candidates=16, horizon=3)
    beliefs = [_contact_belief(model, tip=(0.03 * i, 0.0, 0.0)) for i in range(3)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *beliefs)
    keys = jax.random.split(jax.random.key(11), 3)
    actions, infos = plan_batch(model, stacked, keys, config)
    assert actions.shape == (3, 3) and infos.costs.shape == (3, 16)
    for i in range(3):
        a, info = plan(model, beliefs[i], keys[i], config)
        np.testing.assert_allclose(actions[i], a, atol=1e-7)
        np.testing.assert_allclose(infos.costs[i], info.costs, rtol=1e-5)


@pytest.mark.fast
def test_nan_costs_are_reported_not_chosen():
    model = ContactZoneModel()
    belief = _contact_belief(model)
    bad = ekf.Belief(mean=belief.mean.at[0].set(jnp.nan), cov=belief.cov)
    action, info = plan(model, bad, jax.random.key(0), PlanConfig(num_candidates=8, horizon=2))
    assert int(info.num_nan_costs) == 8 and bool(jnp.all(jnp.isnan(action)))


@pytest.mark.fast
def test_mpc_drives_into_contact_zone_and_shrinks_sigma_faster_than_random():
    """Closed loop, EKF in the loop: 16 envs, 8 steps, wall 12 cm away (>= 3 full steps).
    The planner must reach the zone and end with a much smaller property sigma than random
    actions drawn from the same random-walk distribution."""
    model = ContactZoneModel()
    config = PlanConfig(num_candidates=64, horizon=6)
    num_envs, steps = 16, 8
    keys = jax.random.split(jax.random.key(12), num_envs)
    m_true = jax.random.uniform(jax.random.key(13), (num_envs,))
    tip0 = jnp.zeros(3)

    def mpc(state, belief, key):
        return plan(model, belief, key, config)[0], state

    def random_actions(state, belief, key):
        return sample_candidates(key, config, 3, num=1)[0, 0], state

    results = {}
    for name, policy in (("mpc", mpc), ("random", random_actions)):
        run = jax.jit(jax.vmap(lambda k, m, policy=policy: run_episode(
            model, k, m, tip0, steps, policy, jnp.zeros(()))))
        tips, sigma, mu = run(keys, m_true)
        results[name] = (np.asarray(tips), np.asarray(sigma), np.asarray(mu))
    in_zone = {k: np.mean(v[0][:, -1, 0] > model.wall_x_m) for k, v in results.items()}
    final_log_sigma = {k: np.mean(np.log(v[1][:, -1])) for k, v in results.items()}
    episode_log_sigma = {k: np.mean(np.log(v[1])) for k, v in results.items()}
    assert in_zone["mpc"] >= 0.9 and in_zone["mpc"] >= in_zone["random"] + 0.3, in_zone
    # sigma falls faster: at least 2x smaller at the end (geometric mean), and over the episode
    assert final_log_sigma["mpc"] < final_log_sigma["random"] - np.log(2.0), final_log_sigma
    assert episode_log_sigma["mpc"] < episode_log_sigma["random"] - 0.3, episode_log_sigma
    # and the estimate it converges to is right
    assert np.mean(np.abs(results["mpc"][2][:, -1] - np.asarray(m_true))) < 0.1


# ------------------------------------------------------------------------------------------------
# The unrolled (LAPACK-free) innovation solve


def _spd(seed, d, cond):
    """SPD f32[d, d] with eigenvalues log-spaced from 1 down to 1/cond, random eigenvectors."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    return ((q * np.logspace(0, -np.log10(cond), d)) @ q.T).astype(np.float32)


def _primitives(fn, *args, among=("cholesky", "triangular_solve", "dot_general")) -> set:
    """Which of the primitive names `among` occur in fn's printed jaxpr (nested jaxprs of scan
    and jit included)."""
    text = str(jax.make_jaxpr(fn)(*args))
    return {name for name in among if f" {name}[" in text or f" {name} " in text}


@pytest.mark.fast
@pytest.mark.parametrize("cond", [10.0, 1e6])
def test_unrolled_cholesky_and_solve_equal_lapack(cond):
    d = 13
    s = _spd(0, d, cond)
    s64 = s.astype(np.float64)
    l64 = np.linalg.cholesky(s64)
    chol = np.asarray(cholesky_unrolled(jnp.asarray(s)))
    lapack = np.asarray(jnp.linalg.cholesky(jnp.asarray(s)))
    assert np.array_equal(np.triu(chol, 1), np.zeros((d, d)))
    np.testing.assert_allclose(chol, lapack, rtol=1e-4, atol=5e-5 if cond > 1e3 else 1e-6)
    np.testing.assert_allclose(chol @ chol.T, s64, rtol=0, atol=1e-6)  # backward error ~ eps
    # about as accurate as LAPACK against float64 (median over 16 matrices; measured ratio of
    # medians 1.8 at cond 10 and 0.6 at cond 1e6)
    many = np.stack([_spd(seed, d, cond) for seed in range(16)])
    exact = np.linalg.cholesky(many.astype(np.float64))
    err = {name: np.median(np.abs(np.asarray(jax.vmap(fn)(jnp.asarray(many))) - exact).max(axis=(1, 2)))
           for name, fn in (("unrolled", cholesky_unrolled), ("lapack", jnp.linalg.cholesky))}
    assert err["unrolled"] <= 3 * err["lapack"], err
    # only the lower triangle is read
    garbage = s + np.triu(np.full((d, d), 7.0, np.float32), 1)
    np.testing.assert_array_equal(cholesky_unrolled(jnp.asarray(garbage)), chol)

    rng = np.random.default_rng(1)
    b = rng.standard_normal((d, 32)).astype(np.float32)
    lower = jnp.asarray(lapack)
    for rhs in (b, b[:, 0]):  # a matrix and a vector right-hand side
        x = np.asarray(solve_lower_unrolled(lower, jnp.asarray(rhs)))
        ref = np.asarray(solve_triangular(lower, rhs, lower=True))
        assert x.shape == rhs.shape
        np.testing.assert_allclose(x, ref, rtol=1e-4, atol=1e-5 * np.abs(ref).max())
        np.testing.assert_allclose(lapack.astype(np.float64) @ x, rhs, rtol=0, atol=1e-4)


@pytest.mark.fast
def test_unrolled_cholesky_is_nan_where_not_positive_definite_like_lapack():
    s = jnp.diag(jnp.array([1.0, -1.0, 2.0]))
    assert bool(jnp.any(jnp.isnan(cholesky_unrolled(s))))
    assert bool(jnp.any(jnp.isnan(jnp.linalg.cholesky(s))))


@pytest.mark.fast
def test_unrolled_solve_uses_no_linalg_primitive_under_vmap():
    s = jnp.asarray(np.stack([_spd(i, 13, 100.0) for i in range(4)]))
    b = jnp.ones((4, 13, 5))
    unrolled = _primitives(jax.vmap(lambda s, b: solve_lower_unrolled(cholesky_unrolled(s), b)), s, b)
    lapack = _primitives(jax.vmap(lambda s, b: solve_triangular(jnp.linalg.cholesky(s), b, lower=True)), s, b)
    assert {"cholesky", "triangular_solve"} <= lapack  # the check can see them
    assert not unrolled & {"cholesky", "triangular_solve", "dot_general"}
    l = jax.vmap(cholesky_unrolled)(s)
    np.testing.assert_allclose(l, jnp.linalg.cholesky(s), rtol=1e-4, atol=1e-6)


OBS13 = SMALL.replace(obs_dim=13)  # the paper's D


@pytest.mark.parametrize("implicit_steps", [1, 3])
def test_belief_log_sigmas_unrolled_equals_lapack_and_reference(implicit_steps):
    """Explicit head steps and implicit tail (depth up to 3) with D = 13 observations."""
    params = models.init_params(jax.random.key(20), OBS13)
    n1, horizon = OBS13.state_dim, 4
    belief = _random_belief(jax.random.key(21), n1)
    x0 = belief.mean + 0.1 * jax.random.normal(jax.random.key(22), (n1,))
    actions = 0.05 * jax.random.normal(jax.random.key(23), (horizon, 3))
    noise = sample_rollout_noise(jax.random.key(24), horizon, n1, OBS13.obs_dim, jnp.float32)
    fused = jax.jit(belief_log_sigmas, static_argnames=("implicit_steps", "small_solve"))
    got = {name: fused(params, belief, x0, actions, noise, implicit_steps=implicit_steps, small_solve=name)
           for name in ("lapack", "unrolled")}
    ref = jax.jit(belief_log_sigmas_reference)(params, belief, x0, actions, noise)
    assert np.ptp(np.asarray(ref)) > 1e-3  # not comparing constants
    np.testing.assert_allclose(got["unrolled"], got["lapack"], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got["unrolled"], ref, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="small_solve"):
        belief_log_sigmas(params, belief, x0, actions, noise, small_solve="qr")


def test_plan_config_small_solve_reaches_the_rollout(small_params):
    """RolloutConfig.small_solve="unrolled" removes the triangular solves from the traced plan (the
    belief's own state-sampling Cholesky stays) and gives the same costs."""
    belief = _random_belief(jax.random.key(25), SMALL.state_dim)
    key = jax.random.key(26)
    configs = {name: PlanConfig(num_candidates=8, horizon=3, rollout=RolloutConfig(implicit_steps=1, small_solve=name))
               for name in ("lapack", "unrolled")}
    prims = {name: _primitives(lambda b, k, c=c: plan(small_params, b, k, c), belief, key)
             for name, c in configs.items()}
    assert "triangular_solve" in prims["lapack"] and "triangular_solve" not in prims["unrolled"]
    costs = {name: jax.jit(plan, static_argnames="config")(small_params, belief, key, c)[1].costs
             for name, c in configs.items()}
    assert np.ptp(np.asarray(costs["lapack"])) > 1e-4
    np.testing.assert_allclose(costs["unrolled"], costs["lapack"], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("implicit_steps,implicit_jacobian", [(1, "dense"), (3, "dense"), (3, "factored"),
                                                              (6, "factored")])
def test_analytic_rollout_flops_match_xla_cost_analysis(implicit_steps, implicit_jacobian):
    """`rollout_flops` (the benchmark's GFLOP/s) agrees with XLA's own count of the compiled
    rollout within 5 % (latent 32, D 13, H 6; XLA counts a scan body once, hence the benchmark's split)."""
    from activetouch import filter as ekf
    from activetouch.belief_rollout import rollout_flops
    from activetouch.benchmarks.plan import _xla_flops_per_plan

    config = SMALL.replace(latent_dim=32, hidden_dim=32, obs_dim=13)
    params = models.init_params(jax.random.key(30), config)
    k, horizon = 4, 6
    xla = _xla_flops_per_plan(params, ekf.initial_belief(params), k, horizon, implicit_steps,
                              implicit_jacobian=implicit_jacobian)
    analytic = k * rollout_flops(config, horizon, implicit_steps, implicit_jacobian)["per_candidate"]
    assert xla is not None and abs(analytic / xla - 1) < 0.05, (analytic, xla)


def test_factored_all_implicit_rollout_forms_no_per_candidate_square_array(small_params):
    """With implicit_steps = H and implicit_jacobian="factored", the rollout vmapped over K
    candidates has no [K, n, n] value in its jaxpr (the dense form has them), and the same costs."""
    n, k, horizon = SMALL.latent_dim, 6, 4
    belief = _random_belief(jax.random.key(40), SMALL.state_dim)
    x0 = belief.mean
    candidates = 0.05 * jax.random.normal(jax.random.key(41), (k, horizon, 3))
    noise = sample_rollout_noise(jax.random.key(42), horizon, SMALL.state_dim, SMALL.obs_dim, jnp.float32)

    def costs(jacobian):
        def one(seq):
            return belief_log_sigmas(small_params, belief, x0, seq, noise, implicit_steps=horizon,
                                     implicit_jacobian=jacobian)
        return jax.vmap(one)

    def square_shapes(jacobian):
        jaxpr = jax.make_jaxpr(costs(jacobian))(candidates).jaxpr
        shapes = set()

        def walk(jp):
            for eqn in jp.eqns:
                shapes.update(tuple(v.aval.shape) for v in eqn.outvars if hasattr(v.aval, "shape"))
                for value in eqn.params.values():
                    for sub in value if isinstance(value, (tuple, list)) else (value,):
                        sub = getattr(sub, "jaxpr", sub)  # a ClosedJaxpr's Jaxpr
                        if hasattr(sub, "eqns"):
                            walk(sub)
        walk(jaxpr)
        return {s for s in shapes if len(s) >= 3 and s[0] == k and s[-2:] == (n, n)}

    assert square_shapes("dense") and not square_shapes("factored")
    np.testing.assert_allclose(jax.jit(costs("factored"))(candidates), jax.jit(costs("dense"))(candidates),
                               rtol=1e-5, atol=1e-5)


def test_shared_worlds_average_each_candidates_log_sigma_over_the_same_worlds(small_params):
    """PlanConfig.shared_worlds = M: every candidate's cost is the mean, over the same M sampled
    worlds, of its single-world cost; the worlds differ, so the average is not one of them."""
    from activetouch import mpc

    belief = _random_belief(jax.random.key(30), SMALL.state_dim)
    config = PlanConfig(num_candidates=6, horizon=3, shared_worlds=3)
    key = jax.random.key(31)
    _, info = jax.jit(plan, static_argnames="config")(small_params, belief, key, config)
    x0, noise = mpc._worlds(jax.random.split(key)[0], small_params, belief, config, 3)
    per_world = np.stack([
        jax.vmap(lambda seq, m=m: candidate_log_sigmas(small_params, belief, x0[m], seq,
                                                       jax.tree.map(lambda a: a[m], noise), config.rollout))(
            info.candidates).sum(-1) for m in range(3)])
    np.testing.assert_allclose(info.costs, per_world.mean(0), rtol=1e-5, atol=1e-5)
    assert np.ptp(per_world, axis=0).min() > 1e-4
    with pytest.raises(ValueError, match="shared_worlds"):
        PlanConfig(shared_worlds=2, common_random_numbers=False)
