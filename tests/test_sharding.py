"""activetouch/sharding.py: sharded (2 CPU devices) vs unsharded (this process, 1 device) give the
same plan, env-batch plan, train step and env step for fixed keys.

The pytest process has already imported jax with one CPU device, so the sharded half runs in a
subprocess started with XLA_FLAGS=--xla_force_host_platform_device_count=2: this same file, run
as a script (`python tests/test_sharding.py WHAT OUT.npz`), saves its results, and the tests here
compare them with `activetouch.mpc` / `activetouch.train` / `jax.vmap(env.step)` computed here.

Tolerances: costs and parameters to rtol 1e-5 / atol 1e-6 (float32; the rollouts of K/D
candidates are compiled separately from those of K, so they may round differently; measured
differences are ~1e-7); best indices exactly (the test problems have no near ties).
"""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from activetouch import data, filter as ekf, models, mpc, sharding, train
from activetouch.config import ModelConfig, TrainConfig

RTOL, ATOL = 1e-5, 1e-6
SMALL = ModelConfig(latent_dim=8, obs_dim=5, action_dim=3, hidden_dim=16, n_layers=2)
PLAN = mpc.PlanConfig(num_candidates=32, horizon=3)
PLAN_CEM = mpc.PlanConfig(num_candidates=32, horizon=3, cem_iterations=1, common_random_numbers=False,
                          workspace_low_m=(-0.1, -0.1, 0.0), workspace_high_m=(0.1, 0.1, 0.1))
PLAN_BATCH = mpc.PlanConfig(num_candidates=16, horizon=3)
TRAIN = TrainConfig(batch_size=4, seq_len=3, learning_rate=1e-2)
NUM_ENVS = 4


def _problem():
    """Deterministic tiny inputs shared by both halves."""
    params = models.init_params(jax.random.key(0), SMALL)
    k1, k2, k3, k4 = jax.random.split(jax.random.key(1), 4)
    a = 0.1 * jax.random.normal(k1, (SMALL.state_dim, SMALL.state_dim))
    belief = ekf.Belief(mean=0.3 * jax.random.normal(k2, (SMALL.state_dim,)),
                        cov=a @ a.T / SMALL.state_dim + 1e-3 * jnp.eye(SMALL.state_dim))
    beliefs = jax.tree.map(lambda x: jnp.broadcast_to(x, (NUM_ENVS,) + x.shape), belief)
    batch = data.Batch(
        obs=jax.random.normal(k3, (TRAIN.batch_size, TRAIN.seq_len, SMALL.obs_dim)),
        actions=0.02 * jax.random.normal(k4, (TRAIN.batch_size, TRAIN.seq_len, SMALL.action_dim)),
        property=jnp.linspace(0.1, 0.9, TRAIN.batch_size),
        belief0=jax.tree.map(lambda x: jnp.broadcast_to(x, (TRAIN.batch_size,) + x.shape), belief),
    )
    tip = jnp.array([0.08, -0.05, 0.02])
    warm = jnp.full((PLAN_CEM.horizon, SMALL.action_dim), 0.03)
    return params, belief, beliefs, batch, tip, warm


def _plan_out(action, info) -> dict:
    return {"action": action, "best_index": info.best_index, "costs": info.costs, "best_cost": info.best_cost,
            "best_sequence": info.best_sequence, "best_log_sigma": info.best_log_sigma}


# ------------------------------------------------------------------ the sharded half (subprocess)


def _sharded_core(mesh) -> dict:
    params, belief, beliefs, batch, _, _ = _problem()
    out = {"num_devices": np.int32(mesh.devices.size)}
    action, info = sharding.plan_sharded_jit(params, belief, jax.random.key(5), PLAN, mesh)
    out.update({f"plan/{k}": v for k, v in _plan_out(action, info).items()})
    out["plan/costs_shard_rows"] = np.int32(info.costs.sharding.shard_shape(info.costs.shape)[0])
    keys = jax.random.split(jax.random.key(6), NUM_ENVS)
    actions, binfo = sharding.plan_batch_sharded(params, beliefs, keys, PLAN_BATCH, mesh)
    out.update({"batch/actions": actions, "batch/costs": binfo.costs})
    out["batch/shard_rows"] = np.int32(actions.sharding.shard_shape(actions.shape)[0])
    state = train.init_train_state(params, TRAIN)
    step = sharding.sharded_train_step(mesh)
    new_state, metrics = step(state, sharding.shard_batch(batch, mesh), jax.random.key(7))
    out["train/params"] = np.concatenate([np.ravel(x) for x in jax.tree.leaves(new_state.params)])
    out["train/loss"] = metrics["loss"]
    hlo = step.jitted.lower(state, batch, jax.random.key(7)).compile().as_text()
    out["train/num_all_reduce"] = np.int32(hlo.count("all-reduce("))
    errors = []
    for fn in (lambda: sharding.plan_sharded_jit(params, belief, jax.random.key(5), PLAN.replace(num_candidates=33), mesh),
               lambda: sharding.plan_batch_sharded(params, jax.tree.map(lambda x: x[:3], beliefs), keys[:3], PLAN_BATCH, mesh),
               lambda: step(state, jax.tree.map(lambda x: x[:3], batch), jax.random.key(7))):
        try:
            fn()
            errors.append("")
        except ValueError as e:
            errors.append(str(e))
    out["errors"] = np.array(errors)
    return out


def _sharded_extra(mesh) -> dict:
    params, belief, _, _, tip, warm = _problem()
    action, info = sharding.plan_sharded_jit(params, belief, jax.random.key(8), PLAN_CEM, mesh,
                                             tip_position=tip, warm_start=warm)
    out = {f"cem/{k}": v for k, v in _plan_out(action, info).items()}
    state, dataset = _epoch_problem()
    state, metrics = sharding.sharded_train_epoch(mesh)(state, dataset, jax.random.key(11), EPOCH_STEPS)
    out["epoch/params"] = np.concatenate([np.ravel(x) for x in jax.tree.leaves(state.params)])
    out["epoch/loss"] = metrics["loss"]
    return out


EPOCH_STEPS = 3


def _epoch_problem():
    from activetouch.synthetic import PushedBlock

    block = PushedBlock()
    params = models.init_params(jax.random.key(0), block.model_config(latent_dim=6, hidden_dim=16, n_layers=2))
    obs, actions, mass = block.sample_episodes(jax.random.key(1), 6)
    dataset = data.make_dataset(params, obs, actions, mass)
    return train.init_train_state(params, TrainConfig(batch_size=4, seq_len=8, learning_rate=3e-3)), dataset


ENV_B, ENV_T = 2, 3


def _env():
    import envs_mjx

    return envs_mjx.make("height", backend="mjx")


def _env_actions():
    return 0.01 * jax.random.normal(jax.random.key(9), (ENV_B, ENV_T, 3))


def _sharded_env(mesh) -> dict:
    reset, step, rollout = sharding.sharded_env(_env(), mesh)
    states = reset(jax.random.split(jax.random.key(10), ENV_B))
    actions = _env_actions()
    stepped = step(states, actions[:, 0])
    final, obs = rollout(states, actions)
    return {"env/reset_obs": states.obs, "env/step_obs": stepped.obs, "env/step_qpos": stepped.data.qpos,
            "env/rollout_obs": obs, "env/final_qpos": final.data.qpos,
            "env/shard_rows": np.int32(obs.sharding.shard_shape(obs.shape)[0])}


WORKERS = {"core": _sharded_core, "extra": _sharded_extra, "env": _sharded_env}


def _run_sharded(what: str, tmp_path, timeout_s: int = 600) -> dict:
    out = tmp_path / f"{what}.npz"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, __file__, what, str(out)], env=env, capture_output=True, text=True,
                          timeout=timeout_s)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with np.load(out) as f:
        return dict(f)


# ------------------------------------------------------------------------ tests (this process)


def _assert_plan_equal(got: dict, prefix: str, action, info):
    want = _plan_out(action, info)
    assert int(got[f"{prefix}/best_index"]) == int(want["best_index"])
    for k in ("action", "costs", "best_cost", "best_sequence", "best_log_sigma"):
        np.testing.assert_allclose(got[f"{prefix}/{k}"], want[k], rtol=RTOL, atol=ATOL, err_msg=k)


@pytest.fixture(scope="module")
def core(tmp_path_factory):
    return _run_sharded("core", tmp_path_factory.mktemp("sharded"))


def test_candidate_sharded_plan_equals_mpc_plan(core):
    """One env, K = 32 candidates split 16 + 16: same action, argmin and costs as mpc.plan."""
    params, belief, *_ = _problem()
    assert int(core["num_devices"]) == 2 and int(core["plan/costs_shard_rows"]) == 16
    _assert_plan_equal(core, "plan", *mpc.plan_jit(params, belief, jax.random.key(5), PLAN))


def test_env_batch_sharded_plan_equals_plan_batch(core):
    """4 envs split 2 + 2 over devices, each env's 16 candidates local: same as mpc.plan_batch."""
    params, _, beliefs, *_ = _problem()
    keys = jax.random.split(jax.random.key(6), NUM_ENVS)
    actions, info = jax.jit(mpc.plan_batch, static_argnames="config")(params, beliefs, keys, PLAN_BATCH)
    assert int(core["batch/shard_rows"]) == 2
    np.testing.assert_allclose(core["batch/actions"], actions, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(core["batch/costs"], info.costs, rtol=RTOL, atol=ATOL)


def test_sharded_train_step_averages_gradients_over_devices(core):
    """Batch 4 split 2 + 2: the parameters after one Adam step equal the single-device step on
    the whole batch, and the compiled sharded step all-reduces (the gradient average)."""
    params, _, _, batch, _, _ = _problem()
    new_state, metrics = train.train_step_jit(train.init_train_state(params, TRAIN), batch, jax.random.key(7))
    want = np.concatenate([np.ravel(x) for x in jax.tree.leaves(new_state.params)])
    assert np.abs(want - np.concatenate([np.ravel(x) for x in jax.tree.leaves(params)])).max() > 1e-4  # it moved
    np.testing.assert_allclose(core["train/params"], want, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(core["train/loss"], metrics["loss"], rtol=RTOL)
    assert int(core["train/num_all_reduce"]) >= 1


def test_sizes_that_do_not_divide_over_devices_raise_before_compiling(core):
    k_error, b_error, t_error = (str(e) for e in core["errors"])
    assert "PlanConfig.num_candidates=33" in k_error and "divisible" in k_error
    assert "env batch size" in b_error and "=3" in b_error
    assert "batch size" in t_error and "=3" in t_error


def test_same_code_on_one_device_equals_mpc_plan():
    """The sharded functions on a 1-device mesh (this process) compute what mpc.plan computes."""
    params, belief, *_ = _problem()
    mesh = sharding.make_mesh()
    assert mesh.devices.size == 1
    _assert_plan_equal(
        {f"plan/{k}": v for k, v in _plan_out(*sharding.plan_sharded_jit(params, belief, jax.random.key(5), PLAN, mesh)).items()},
        "plan", *mpc.plan_jit(params, belief, jax.random.key(5), PLAN))


@pytest.fixture(scope="module")
def extra(tmp_path_factory):
    return _run_sharded("extra", tmp_path_factory.mktemp("sharded_extra"))


@pytest.mark.slow
def test_candidate_sharded_cem_without_crn_with_workspace_and_warm_start(extra):
    """CEM rounds (16 + 16 candidates), one world per candidate, workspace clip and warm start."""
    params, belief, _, _, tip, warm = _problem()
    _assert_plan_equal(extra, "cem", *mpc.plan_jit(params, belief, jax.random.key(8), PLAN_CEM,
                                                  tip_position=tip, warm_start=warm))


@pytest.mark.slow
def test_sharded_train_epoch_equals_train_epoch(extra):
    """3 steps on batches of 4 sampled from a replicated dataset, split 2 + 2: same parameters
    and per-step losses as train.train_epoch."""
    state, dataset = _epoch_problem()
    new_state, metrics = train.train_epoch(state, dataset, jax.random.key(11), EPOCH_STEPS)
    np.testing.assert_allclose(extra["epoch/params"], np.concatenate([np.ravel(x) for x in jax.tree.leaves(new_state.params)]),
                               rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(extra["epoch/loss"], metrics["loss"], rtol=RTOL)


@pytest.mark.slow
def test_sharded_env_reset_step_rollout_equal_vmap(tmp_path):
    """2 MJX envs split 1 + 1: reset, step and a 3-step rollout equal jax.vmap of the env's own
    functions (float32 physics: atol 1e-5)."""
    got = _run_sharded("env", tmp_path)
    env = _env()
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(10), ENV_B))
    actions = _env_actions()
    stepped = jax.jit(jax.vmap(env.step))(states, actions[:, 0])
    final, obs = jax.jit(jax.vmap(env.rollout))(states, actions)
    assert int(got["env/shard_rows"]) == 1
    for name, want in (("reset_obs", states.obs), ("step_obs", stepped.obs), ("step_qpos", stepped.data.qpos),
                       ("rollout_obs", obs), ("final_qpos", final.data.qpos)):
        np.testing.assert_allclose(got[f"env/{name}"], want, rtol=1e-5, atol=1e-5, err_msg=name)


if __name__ == "__main__":  # the sharded half: python tests/test_sharding.py WHAT OUT.npz
    jax.config.update("jax_numpy_rank_promotion", "raise")
    what, out_path = sys.argv[1], sys.argv[2]
    mesh = sharding.make_mesh()
    if mesh.devices.size != 2:
        raise SystemExit(f"expected 2 devices (XLA_FLAGS), got {mesh.devices.size}")
    results = WORKERS[what](mesh)
    np.savez(out_path, **{k: np.asarray(v) for k, v in results.items()})
