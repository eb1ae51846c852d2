"""The full loop (activetouch/loop.py): collection stores the beliefs the controller acted on,
the NaN rule, the compiled MJX epoch, config overrides, and that a tiny run trains end to end."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from activetouch import filter as F
from activetouch.belief_rollout import RolloutConfig
from activetouch.config import ModelConfig, TrainConfig
from activetouch.collect import Collector, Episodes, rest_observation
from activetouch.data import empty_buffer, write_episodes
from activetouch.loop import Run
from activetouch.loop_config import LoopConfig, apply_overrides, config_from_dict, config_to_dict
from activetouch.metrics import evaluate_episodes
from activetouch.models import init_params
from activetouch.mpc import PlanConfig

# One tiny config shared by the tests of this file (and test_checkpoint / test_cli), so that the
# jitted pieces compile once per process.
TINY = LoopConfig(
    task="height", method="mpc", backend="c", steps=60, seed=3, batch=3, episode_steps=10, eval_every=30,
    eval_episodes=3, buffer_episodes=12, nthread=1,
    model=ModelConfig(latent_dim=8, hidden_dim=16, n_layers=2),
    train=TrainConfig(batch_size=4, seq_len=4, refresh_chunk=12, steps_per_epoch=4),
    plan=PlanConfig(num_candidates=8, horizon=3),
)


@pytest.fixture(scope="module")
def tiny():
    config = TINY.resolved()
    params = init_params(jax.random.key(0), config.model)
    return config, params, rest_observation(config)


def test_collected_beliefs_are_the_filter_run_on_the_collected_data(tiny):
    config, params, rest = tiny
    collector = Collector(config, 3, rest)
    ep = collector(params, jax.random.key(1))
    collector.close()
    T, n1 = config.horizon, config.model.state_dim
    assert ep.obs.shape == (3, T, 13) and ep.actions.shape == (3, T, 3)
    assert ep.mean.shape == (3, T + 1, n1) and ep.cov.shape == (3, T + 1, n1, n1)
    assert ep.finite.all()
    lo, hi = config.model.property_low, config.model.property_high
    assert np.all((ep.prop >= lo) & (ep.prop <= hi)) and np.unique(ep.prop).size == 3  # a property per episode
    # The planner's actions respect its box and limits.
    assert np.all(np.abs(ep.actions) <= config.plan.action_limit_m + 1e-6)
    for e in range(3):
        want = F.filter_sequence(params, F.initial_belief(params), jnp.asarray(ep.actions[e]), jnp.asarray(ep.obs[e]))
        np.testing.assert_allclose(ep.mean[e, 1:], want.mean, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(ep.mean[e, 0], F.initial_belief(params).mean)


def _fake_episodes(config, B=4, nan_at=None):
    T, n1 = config.horizon, config.model.state_dim
    rng = np.random.default_rng(0)
    mean = rng.uniform(0.2, 0.8, (B, T + 1, n1)).astype(np.float32)
    cov = np.broadcast_to(np.eye(n1, dtype=np.float32) * 0.01, (B, T + 1, n1, n1)).copy()
    obs = rng.normal(size=(B, T, 13)).astype(np.float32)
    if nan_at is not None:
        obs[nan_at, T // 2, 3] = np.nan
    return Episodes(obs=obs, actions=np.zeros((B, T, 3), np.float32), mean=mean, cov=cov,
                    prop=rng.uniform(0.01, 0.15, B).astype(np.float32), tip=np.zeros((B, T + 1, 3), np.float32),
                    qpos=np.zeros((B, T + 1, 9), np.float32))


def test_nan_episode_is_counted_excluded_from_training_and_never_averaged(tiny):
    config, params, _ = tiny
    ep = _fake_episodes(config, nan_at=1)
    assert ep.finite.tolist() == [True, False, True, True]
    buf, cursor, written = write_episodes(empty_buffer(config), ep, 0)
    assert (cursor, written) == (3, 3)
    np.testing.assert_array_equal(np.asarray(buf.property[:3]), ep.prop[[0, 2, 3]])
    assert np.isfinite(np.asarray(buf.obs)).all()
    # A NaN in the belief (not only the obs) also excludes the episode from the MAE.
    ep.mean[2, -1, -1] = np.nan
    ep.finite = ep.finite & np.isfinite(ep.mean).reshape(4, -1).all(1)
    row, per_episode, _ = evaluate_episodes(params, ep)
    assert row["eval_nan_episodes"] == 2
    est = config.model.property_low + config.model.property_range * ep.mean[[0, 3], -1, -1]
    np.testing.assert_allclose(row["mae"], np.abs(est - ep.prop[[0, 3]]).mean(), rtol=1e-5)
    assert np.isfinite(row["mae"]) and np.isfinite(row["nll"]) and len(row["mae_curve"]) == config.horizon + 1
    all_bad = dataclasses.replace(ep)
    all_bad.finite = np.zeros(4, bool)
    assert evaluate_episodes(params, all_bad)[0]["mae"] is None


def test_buffer_is_fifo_with_the_configured_capacity(tiny):
    config, _, _ = tiny
    buf = empty_buffer(config)
    for i in range(4):  # 4 x 4 episodes into 12 rows
        ep = _fake_episodes(config)
        ep.prop[:] = i
        buf, cursor, _ = write_episodes(buf, ep, 4 * i)
    assert cursor == 16
    np.testing.assert_array_equal(np.asarray(buf.property), [3] * 4 + [1] * 4 + [2] * 4)


def test_a_tiny_run_trains_evaluates_and_writes_metrics(tmp_path):
    run = Run.create(dataclasses.replace(TINY, method="random"), str(tmp_path / "run"))
    before = jax.tree.map(np.asarray, run.state.params.state)
    rows = run.train(progress=False)
    run.close()
    assert [r["env_steps"] for r in rows] == [0, 30, 60]
    for r in rows:
        assert {"env_steps", "mae", "mae_std", "wall_s", "task", "method", "seed", "nll", "mae_curve"} <= set(r)
        assert r["method"] == "random" and r["task"] == "height" and r["seed"] == 3
        assert r["collect_nan_episodes_total"] == 0
    assert rows[-1]["buffer_episodes"] == 6 and run.counters.iteration == 2
    after = jax.tree.map(np.asarray, run.state.params.state)
    changed = jax.tree.leaves(jax.tree.map(lambda a, b: not np.array_equal(a, b), before, after))
    assert any(changed) and int(run.state.step) == 8


def test_a_run_is_deterministic_on_one_machine(tmp_path):
    """The same config twice: identical metrics.jsonl (wall times aside), with this project's
    additions to the paper switched on (correlated walks, exploration steps, the open-loop loss)."""
    from activetouch.config import LossConfig
    from activetouch.metrics import comparable

    config = dataclasses.replace(TINY, explore_steps=30, plan=TINY.plan.replace(action_correlation=0.9),
                                 train=dataclasses.replace(TINY.train, loss=LossConfig(open_loop_weight=0.5)))
    rows = []
    for name in ("a", "b"):
        run = Run.create(config, str(tmp_path / name))
        run.train(progress=False)
        run.close()
        with open(tmp_path / name / "metrics.jsonl") as f:
            rows.append([comparable(json.loads(line)) for line in f])
    assert len(rows[0]) == 3 and rows[0] == rows[1]
    assert [r["collect_method"] for r in rows[0][1:]] == ["random", "mpc"]
    assert all(r["contact_rate"] is not None and r["final_sigma"] > 0 for r in rows[0])


@pytest.mark.slow  # ~40 s; a diagnostic option
def test_hand_exploration_collects_the_exploration_episodes_with_the_hand_policy(tmp_path):
    """explore_method="hand" (a diagnostic): the exploration steps and episodes are the hand
    policy's, the planner's the rest, and the rows say so."""
    config = dataclasses.replace(TINY, steps=60, explore_steps=30, explore_episodes=1, explore_method="hand")
    run = Run.create(config, str(tmp_path / "hand"))
    rows = run.train(progress=False)
    run.close()
    assert [r["collect_method"] for r in rows[1:]] == ["hand", "mpc+hand"]


@pytest.mark.slow  # ~55 s; the default suite runs the loop on the height task
@pytest.mark.parametrize("task", ["mass", "toppling"])
def test_the_loop_runs_on_the_other_tasks(task, tmp_path):
    """mass and toppling (L-object, h* in cm) through collect / train / refresh / evaluate, with
    the task's own property range and per-phase timings in the rows (short episodes)."""
    config = dataclasses.replace(TINY, task=task, steps=20, batch=2, episode_steps=10, eval_every=20,
                                 eval_episodes=2, buffer_episodes=4)
    run = Run.create(config, str(tmp_path / task))
    rows = run.train(progress=False)
    run.close()
    from envs_mjx.tasks.base import get_task_class

    low, high = get_task_class(task).default_config().property_range
    assert (run.config.model.property_low, run.config.model.property_high) == (low, high)
    assert [r["env_steps"] for r in rows] == [0, 20] and all(r["task"] == task for r in rows)
    assert all(r["mae"] is not None and np.isfinite(r["mae"]) and r["eval_nan_episodes"] == 0 for r in rows)
    assert {"collect_s", "train_s", "refresh_s", "eval_s"} <= set(rows[-1])


@pytest.mark.fast
def test_overrides_parse_types_and_name_the_bad_field():
    c = apply_overrides(TINY, ["batch=5", "model.latent_dim=12", "plan.horizon=2", "train.loss.alpha=0.5",
                               "plan.workspace_low_m=0.3,-0.1,0.0", "plan.workspace_high_m=(0.7,0.1,0.2)",
                               "eval_at_start=false"])
    assert (c.batch, c.model.latent_dim, c.plan.horizon, c.train.loss.alpha) == (5, 12, 2, 0.5)
    assert c.plan.workspace_low_m == (0.3, -0.1, 0.0) and c.eval_at_start is False
    # an explicit plan workspace is kept by resolved(); unset, it becomes the task's safety box
    assert c.resolved().plan.workspace_high_m == (0.7, 0.1, 0.2)
    from envs_mjx.tasks.height import HeightConfig
    assert TINY.resolved().plan.workspace_low_m == HeightConfig().workspace_low_m
    for bad, field in [("batch", "malformed"), ("=3", "malformed"), ("bogus=1", "bogus"), ("model.nope=1", "model.nope"),
                       ("batch=x", "batch"), ("plan.horizon=0", "horizon"), ("plan.num_candidates=0", "num_candidates"),
                       ("steps=-1", "steps"), ("task=cube", "task"), ("model=3", "model"),
                       ("buffer_episodes=2", "buffer_episodes=2 must hold"),
                       ("eval_cem_iterations=-1", "eval_cem_iterations"), ("eval_cem_iterations=x", "eval_cem_iterations"),
                       ("explore_method=mpc", "explore_method"), ("model.filter=pf", "filter must be one of"),
                       ("model.filter=ukf", "needs plan.rollout.implementation=reference")]:
        with pytest.raises(ValueError, match=field):
            apply_overrides(TINY, [bad])
    ukf = apply_overrides(TINY, ["plan.rollout.implementation=reference", "model.filter=ukf"])
    assert (ukf.model.filter, ukf.plan.rollout.implementation) == ("ukf", "reference")
    assert apply_overrides(TINY, ["method=random", "model.filter=ukf"]).model.filter == "ukf"
    assert config_from_dict(LoopConfig, config_to_dict(c)) == c
    # a field that moved: refused by its old name, migrated in a checkpoint's config
    with pytest.raises(ValueError, match="now 'train.steps_per_epoch'"):
        apply_overrides(TINY, ["train_steps=4"])
    old = config_to_dict(c) | {"train_steps": 7}
    assert config_from_dict(LoopConfig, old) == dataclasses.replace(c, train=dataclasses.replace(c.train, steps_per_epoch=7))
    # the rollout's settings, once PlanConfig fields, now PlanConfig.rollout's
    with pytest.raises(ValueError, match="now 'plan.rollout.implicit_steps'"):
        apply_overrides(TINY, ["plan.implicit_steps=2"])
    old_plan = {k: v for k, v in config_to_dict(c)["plan"].items() if k != "rollout"}
    old = config_to_dict(c) | {"plan": old_plan | {"rollout": "reference", "implicit_steps": 2, "small_solve": "lapack"}}
    assert config_from_dict(LoopConfig, old).plan.rollout == RolloutConfig("reference", implicit_steps=2, small_solve="lapack")


@pytest.mark.fast
def test_env_overrides_set_the_task_config_and_name_the_bad_field():
    """`env.<field>=value` reaches the task's config (after `task=`), its property range the model's,
    and survives the JSON round trip of a checkpoint's config."""
    c = apply_overrides(TINY, ["env.cube_table_friction=0.6", "task=mass", "env.property_range=1.0,3.0"])
    assert c.env == (("cube_table_friction", 0.6), ("property_range", (1.0, 3.0)))
    assert c.task_config().cube_table_friction == 0.6 and c.env_overrides()["property_range"] == (1.0, 3.0)
    assert (c.resolved().model.property_low, c.resolved().model.property_high) == (1.0, 3.0)
    assert config_from_dict(LoopConfig, json.loads(json.dumps(config_to_dict(c)))) == c
    for bad, words in [("env.nope=1", "no field 'nope'"), ("env.cube_table_friction=x", "expects a number"),
                       ("env.cube_table_friction=-1", "cube_table_friction"), ("env.episode_steps=9", "episode_steps="),
                       ("env=1", "one field"), ("env.a.b=1", "one field")]:
        with pytest.raises(ValueError, match=words):
            apply_overrides(dataclasses.replace(TINY, task="mass"), [bad])


@pytest.mark.fast
def test_collectors_share_compiled_code_exactly_when_what_it_reads_is_equal(tiny):
    """The compiled pieces are keyed on CollectorKey: runs differing only in fields the collector
    does not read share them; a change to the plan, warm start, method or a task field does not."""
    from activetouch.collect import _compiled

    config = tiny[0]
    same = dataclasses.replace(config, steps=999, seed=7, eval_every=5, eval_episodes=9, buffer_episodes=99,
                               train=dataclasses.replace(config.train, steps_per_epoch=11), checkpoint_keep=5)
    assert _compiled(same, 3) is _compiled(config, 3)
    for other in (dataclasses.replace(config, plan=config.plan.replace(num_candidates=4)),
                  dataclasses.replace(config, warm_start=not config.warm_start),
                  dataclasses.replace(config, method="random"),
                  dataclasses.replace(config, env=(("friction", 0.9),))):
        assert _compiled(other, 3) is not _compiled(config, 3)
    assert _compiled(config, 2) is not _compiled(config, 3)


def test_mjx_epoch_is_one_compiled_scan(tiny):
    """The MJX collector is a single jitted function whose time loop is one lax.scan of length T
    (traced only here; the slow test below runs it)."""
    from activetouch.collect import _compiled

    config, params, rest = tiny
    config = dataclasses.replace(config, backend="mjx")
    mjx_fn = _compiled(config, 2).collect_mjx
    jaxpr = jax.make_jaxpr(mjx_fn)(params, jax.random.key(0), jax.random.key(1), jnp.asarray(rest))
    eqns = jaxpr.jaxpr.eqns
    assert len(eqns) == 1 and eqns[0].primitive.name in ("jit", "pjit")  # one compiled call
    inner = eqns[0].params["jaxpr"].jaxpr.eqns
    scans = [e for e in inner if e.primitive.name == "scan"]
    assert len(scans) == 1 and scans[0].params["length"] == config.horizon


@pytest.mark.slow
def test_mjx_collection_matches_the_filter_and_c_backend_properties(tiny):
    config, params, rest = tiny
    ep = Collector(dataclasses.replace(config, backend="mjx"), 3, rest)(params, jax.random.key(1))
    ep_c = Collector(config, 3, rest)(params, jax.random.key(1))
    assert ep.finite.all()
    np.testing.assert_allclose(ep.prop, ep_c.prop, rtol=1e-6)  # same key -> same properties
    want = F.filter_sequence(params, F.initial_belief(params), jnp.asarray(ep.actions[0]), jnp.asarray(ep.obs[0]))
    np.testing.assert_allclose(ep.mean[0, 1:], want.mean, rtol=1e-4, atol=1e-5)


@pytest.mark.slow
def test_demo_beats_the_random_policy_plus_estimator(tmp_path):
    """`make demo` itself (minutes): on the final evaluation (100 fresh episodes, the same for both),
    the method's MAE is below random + estimator."""
    from activetouch.demo import main

    result = main(out_dir=str(tmp_path / "demo"))
    final = result["final"]
    assert final["mpc"]["episodes"] == 100 and final["mpc"]["eval_nan_episodes"] == 0
    assert final["mpc"]["mae"] < final["random"]["mae"]
    assert (tmp_path / "demo" / "mae_vs_env_steps.png").exists() and (tmp_path / "demo" / "episode_belief.png").exists()


# demo_config shrunk to TINY's sizes (the demo's waypoint candidates, exploration and average kept)
TINY_DEMO = ["steps=60", "batch=4", "episode_steps=10", "eval_every=30", "eval_episodes=3", "buffer_episodes=12",
             "nthread=1", "explore_steps=20", "explore_episodes=2", "model.latent_dim=8", "model.hidden_dim=16",
             "train.batch_size=4", "train.seq_len=4", "train.refresh_chunk=12", "train.steps_per_epoch=4",
             "plan.num_candidates=8", "plan.horizon=3"]


@pytest.mark.slow  # ~2 min: four runs, two of them in spawned processes
def test_the_demo_trains_both_methods_side_by_side_as_each_alone(tmp_path):
    """demo.main trains mpc and random in two spawned processes: each run's metrics.jsonl (wall
    times aside) and final.json equal the same method's run trained alone in this process."""
    from activetouch.demo import _train_and_evaluate, demo_config, main
    from activetouch.metrics import comparable

    def read(out, method):
        with open(out / method / "metrics.jsonl") as f:
            rows = [comparable(json.loads(line)) for line in f]
        with open(out / method / "final.json") as f:
            return rows, json.load(f)

    result = main(out_dir=str(tmp_path / "both"), final_episodes=3, config_overrides=tuple(TINY_DEMO))
    for method in ("mpc", "random"):
        _train_and_evaluate(method, apply_overrides(demo_config(method), TINY_DEMO), str(tmp_path / "alone"), 3)
        both, alone = read(tmp_path / "both", method), read(tmp_path / "alone", method)
        assert len(both[0]) == 3 and both == alone
        assert both[1]["mae"] == result["final"][method]["mae"] and both[1]["episodes"] == 3
        assert (both[1]["task"], both[1]["method"], both[1]["seed"]) == ("height", method, 0)
    assert result["final"]["mpc"]["truth"] == result["final"]["random"]["truth"]


@pytest.mark.slow  # ~20 s: two spawned processes
def test_the_demo_stops_the_other_run_when_one_fails(tmp_path):
    import multiprocessing

    from activetouch.demo import demo_config, train_side_by_side

    (tmp_path / "random").write_text("a file where the random run's directory would go")
    configs = {m: apply_overrides(demo_config(m), TINY_DEMO) for m in ("mpc", "random")}
    with pytest.raises(RuntimeError, match="the random run failed"):
        train_side_by_side(configs, str(tmp_path), 3)
    assert not multiprocessing.active_children() and not (tmp_path / "mpc" / "final.json").exists()


def test_random_controller_accepts_a_cem_plan_config():
    """The random baseline shares the run's PlanConfig; a CEM config must not break its one-step draw."""
    from activetouch.controllers import ObsInput, make_controller

    config = dataclasses.replace(TINY, method="random", plan=PlanConfig(num_candidates=8, horizon=3, cem_iterations=2))
    controller = make_controller(config.resolved(), task=None)
    carry = controller.init(1)[0]  # the controller's state (the walk's last value)
    seen = ObsInput(jnp.array([0.5, 0.0, 0.1]), 0, None)
    action, _ = controller.act(None, None, seen, carry, jax.random.key(0))
    assert action.shape == (3,) and bool(jnp.all(jnp.abs(action) <= config.plan.action_limit_m + 1e-6))


def test_eval_cem_iterations_set_the_planners_evaluation_config_only():
    """LoopConfig.eval_cem_iterations: the evaluations' config plans with that many CEM rounds,
    the training config keeps plan.cem_iterations, the baselines' configs are untouched."""
    config = apply_overrides(TINY, ["eval_cem_iterations=2"])
    assert config.eval_cem_iterations == 2 and config.evaluation_config().plan.cem_iterations == 2
    assert config.plan.cem_iterations == 0
    assert dataclasses.replace(config, method="random").evaluation_config().plan.cem_iterations == 0
    assert TINY.evaluation_config() is TINY


@pytest.mark.slow  # ~95 s on 2 cores, compiling four planners; the test above checks the configs
def test_eval_cem_iterations_change_the_evaluations_planner_only(tmp_path):
    """LoopConfig.eval_cem_iterations: the evaluations (periodic and final) plan with that many
    CEM rounds, the training episodes with plan.cem_iterations."""
    from activetouch.demo import final_evaluation

    config = apply_overrides(TINY, ["eval_cem_iterations=2"])
    run = Run.create(config, str(tmp_path / "cem"))
    assert run.collector.config.plan.cem_iterations == 0 and run.eval_collector.config.plan.cem_iterations == 2
    cem, ep_cem, _ = final_evaluation(run, 3, return_episodes=True)
    run.config = TINY.resolved()  # the same model, evaluated with the training planner
    _, ep_shooting, _ = final_evaluation(run, 3, return_episodes=True)
    run.close()
    np.testing.assert_array_equal(ep_cem.prop, ep_shooting.prop)
    assert cem["eval_nan_episodes"] == 0 and not np.allclose(ep_cem.actions, ep_shooting.actions)


def test_demo_final_evaluation_uses_the_same_episodes_for_every_method(tmp_path):
    """demo.final_evaluation: the requested episode count, the same true properties for two
    methods (a key of the seed only), and mae_se = mae_std / sqrt(episodes)."""
    from activetouch.demo import final_evaluation, paired_gap

    out = {}
    for method in ("hand", "random"):
        run = Run.create(dataclasses.replace(TINY, method=method), str(tmp_path / method))
        out[method] = final_evaluation(run, 5, return_episodes=True)
        run.close()
    (s_hand, ep_hand, per_hand), (s_rnd, ep_rnd, _) = out["hand"], out["random"]
    assert ep_hand.prop.shape == (5,) and s_hand["episodes"] == 5 and s_hand["eval_nan_episodes"] == 0
    np.testing.assert_array_equal(ep_hand.prop, ep_rnd.prop)
    assert not np.allclose(ep_hand.actions, ep_rnd.actions)  # different controllers did run
    np.testing.assert_allclose(s_rnd["mae_se"], s_rnd["mae_std"] / np.sqrt(5))
    np.testing.assert_array_equal(per_hand["truth"], ep_hand.prop)  # the per-episode rows of these episodes
    np.testing.assert_allclose(np.mean(np.abs(per_hand["estimate"] - per_hand["truth"])), s_hand["mae"], rtol=1e-6)
    # the summary carries them too (JSON lists, for paired_gap): the same truths for both methods
    assert s_hand["truth"] == s_rnd["truth"] == [float(t) for t in ep_hand.prop]
    np.testing.assert_allclose(np.mean(np.abs(np.subtract(s_hand["estimate"], s_hand["truth"]))), s_hand["mae"], rtol=1e-6)
    gap, se = paired_gap(s_hand, s_rnd)
    np.testing.assert_allclose(gap, s_rnd["mae"] - s_hand["mae"], rtol=1e-5)
    assert se > 0


def test_toppling_episodes_keep_the_drawn_object_and_the_render_uses_it(tmp_path):
    """The collector keeps the task's drawn parameters (toppling: the L-object's shape, which the
    property h* does not determine), the evaluation saves them, and the render's model fields come
    from them rather than from the canonical object of h*."""
    from activetouch.render import episode_model_overrides
    from envs_mjx.tasks.toppling import TopplingTask

    config = dataclasses.replace(TINY, task="toppling", method="random", batch=2, episode_steps=5).resolved()
    params = init_params(jax.random.key(0), config.model)
    collector = Collector(config, 2, rest_observation(config))
    ep = collector(params, jax.random.key(4))
    model = collector.env.world.model
    collector.close()
    task = TopplingTask()
    assert set(ep.episode_params) == {"foot_length_m", "foot_mass_fraction", "total_mass_kg"}
    rows = [{k: jnp.asarray(v[e]) for k, v in ep.episode_params.items()} for e in range(2)]
    np.testing.assert_allclose([float(task.threshold_of(r)) for r in rows], ep.prop, rtol=1e-5)
    saved_path = tmp_path / "eval.npz"
    np.savez(saved_path, truth=ep.prop, **{"episode_param_" + k: v for k, v in ep.episode_params.items()})
    saved = np.load(saved_path)
    got = episode_model_overrides(task, model, saved, 1)
    want = task.model_overrides(model, jnp.float32(ep.prop[1]), rows[1])
    canonical = task.model_overrides(model, jnp.float32(ep.prop[1]))
    for field in want:
        np.testing.assert_allclose(got[field], want[field])
    assert any(not np.allclose(want[f], canonical[f]) for f in want)  # the drawn object is not the canonical one
    # a task without drawn parameters saves none and renders from the property alone
    height = Collector(TINY.resolved(), 3, rest_observation(TINY.resolved()))
    assert height(init_params(jax.random.key(0), TINY.resolved().model), jax.random.key(1)).episode_params == {}
    height.close()
