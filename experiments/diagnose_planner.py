"""Why a planner does (not) seek the informative contact: six measurements (reach and mixed on
the height task, rollout, onestep, own and exploit on RUN_DIR's task).

    python experiments/diagnose_planner.py reach [--horizon 20] [--episodes 192]
    python experiments/diagnose_planner.py rollout RUN_DIR
    python experiments/diagnose_planner.py own RUN_DIR
    python experiments/diagnose_planner.py onestep RUN_DIR
    python experiments/diagnose_planner.py mixed OUT_DIR [--config train.loss.alpha=0.01 ...]
    python experiments/diagnose_planner.py exploit RUN_DIR [--config plan.horizon=30 ...]

reach: candidate action sequences of the planner's distribution (PlanConfig.action_correlation
rho; the workspace clip on the predicted tip path) executed OPEN LOOP in the real simulator
from the start pose: the fraction that ever rests on the block's top (Task.informative_contact)
within the horizon, and the mean lowest tip height, per rho.

rollout: on hand-engineered episodes (the behaviour that reveals the property), does RUN_DIR's
learned model PREDICT the information in the planner's open-loop rollout? Prints, per episode,
the real filter's final sigma and the simulated rollout's (belief_log_sigmas: the same actions,
the world started at the prior latent mean with the TRUE property, no noise; the task's units),
and the peak |F/T z| and horizontal |F/T x, y| features of the real and the simulated
observations.
own: the same on RUN_DIR's newest evaluation episodes (the planner's own executed actions, the
real filter's stored sigma), averaged over the episodes with and without the informative contact:
does the model imagine the information of the contacts the planner makes?
onestep: on the hand-engineered episodes, the model's one-step predicted F/T features (from the
real filter's belief one step before) against the real ones over the contact steps: is the open-loop
blindness in the dynamics or in the observation model?
mixed: trains the demo's config before 2026-12-23 (presets.walk_demo_config) on hand-engineered
and random iterations alternately (16k env steps) into OUT_DIR, then prints its MAE on 10
hand-policy evaluation episodes: a model that has seen the informative contact in half its data
and the rest of the box in the other half.

exploit: RUN_DIR's model (e.g. trained on hand-engineered or random episodes) driven by the
planner on 20 fresh episodes: the MAE, the mean final sigma, the informative-contact rate and
where the fingertip went. A model that is accurate on its own data but whose plans end far from
the block with a confident, wrong estimate is being exploited by the planner.
One JSON line per row.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from activetouch import filter as F
from activetouch.belief_rollout import RolloutNoise, _world_step, belief_log_sigmas
from activetouch.presets import walk_demo_config
from activetouch.features import obs_features
from activetouch.loop import Run
from activetouch.mpc import sample_candidates
from envs_mjx.tasks.height import HeightConfig

FORCE_XY, FORCE_Z = slice(7, 9), 9  # feature indices of the F/T x, y and z forces
CONTACT_FEATURE = 0.5  # |F/T feature| above which a step counts as in contact (onestep)


def reach(horizon: int, episodes: int) -> None:
    env = envs_mjx.make("height", backend="c", batch=episodes, nthread=2)
    for rho in (0.0, 0.8, 0.9, 0.95):
        env.reset(jax.random.key(100))
        cfg = dataclasses.replace(walk_demo_config("mpc"), plan=walk_demo_config().plan.replace(
            horizon=horizon, action_correlation=rho)).resolved().plan
        keys = jax.random.split(jax.random.key(7), episodes)
        tip0 = jnp.asarray(env.tip_pos, jnp.float32)
        cands = np.asarray(jax.vmap(lambda k, t: sample_candidates(k, cfg, 3, t, num=1)[0])(keys, tip0))
        tips, qpos = [env.tip_pos.copy()], [env.state[:, 1:1 + env.world.model.nq].copy()]
        for t in range(horizon):
            env.step(cands[:, t])
            tips.append(env.tip_pos.copy())
            qpos.append(env.state[:, 1:1 + env.world.model.nq].copy())
        tips = np.stack(tips, 1)
        hit = env.task.informative_contact(env.world.model, tips, np.stack(qpos, 1), env.prop, env.episode_params)
        print(json.dumps({"rho": rho, "horizon": horizon, "candidates": episodes,
                          "reach_top_fraction": round(float(hit.mean()), 3),
                          "lowest_tip_z_mean_m": round(float(tips[..., 2].min(1).mean()), 3)}), flush=True)
    env.close()


def simulate(params, actions, prop):
    """The planner's open-loop view of executed `actions` f[E, T, 3] on objects of property `prop`
    f[E] (the task's units): the belief's property sigma f[E, T+1] (belief_log_sigmas, the world
    started at the prior latent mean with the TRUE property, no noise; the task's units) and the
    world model's observation features f[E, T, obs_dim]."""
    c = params.config
    n = c.latent_dim
    E, T = actions.shape[:2]
    zero = RolloutNoise(process=jnp.zeros((T, n + 1)), obs=jnp.zeros((T, c.obs_dim)))
    b0 = F.initial_belief(params)
    m = (jnp.asarray(prop, jnp.float32) - c.property_low) / c.property_range
    x0 = jnp.concatenate([jnp.broadcast_to(b0.mean[:n], (E, n)), m[:, None]], 1)

    def world(x, acts):
        def step(carry, a):
            s, mm, o = _world_step(params, c.property_eps, carry[0], carry[1], a, jnp.zeros(n + 1), jnp.zeros(c.obs_dim))
            return (s, mm), o
        return jax.lax.scan(step, (x[:n], x[n]), acts)[1]

    acts = jnp.asarray(actions, jnp.float32)
    sim_sigma = c.property_range * np.exp(np.asarray(jax.jit(jax.vmap(
        lambda x, a: belief_log_sigmas(params, b0, x, a, zero)))(x0, acts)))
    return sim_sigma, np.asarray(jax.jit(jax.vmap(world))(x0, acts))


def peak_forces(obs) -> tuple[float, float]:
    """The peak |F/T z| and horizontal |F/T x, y| features of one episode's observations f[T, obs_dim]."""
    return float(np.abs(obs[:, FORCE_Z]).max()), float(np.linalg.norm(obs[:, FORCE_XY], axis=-1).max())


def trained_model(run_dir: str):
    """RUN_DIR's newest parameters, its rest observation f32[obs_dim] (for `obs_features`) and task."""
    run = Run.resume(run_dir)
    params, rest, task = run.state.inference_params, jnp.asarray(run.rest_obs), run.config.task
    run.close()
    return params, rest, task


def hand_episodes(params, rest, task: str, episodes: int):
    """`episodes` hand-engineered episodes of `task` (reset key 5) filtered by `params`: the
    properties f[E], actions f[E, T, 3], observation features f[E, T, obs_dim] and the filter's
    beliefs before each step (T of them, batched over E) and after the last."""
    env = envs_mjx.make(task, backend="c", batch=episodes, nthread=1)
    env.reset(jax.random.key(5))
    filt = jax.jit(jax.vmap(F.filter_step, in_axes=(None, 0, 0, 0)))
    b = jax.tree.map(lambda x: jnp.broadcast_to(x, (episodes,) + x.shape), F.initial_belief(params))
    acts, feats, beliefs = [], [], []
    for _ in range(env.world.episode_steps):
        a = env.executed_action(env.policy()).astype(np.float32)
        f = obs_features(jnp.asarray(env.step(a), jnp.float32), rest)
        beliefs.append(b)
        b = filt(params, b, jnp.asarray(a), f)
        acts.append(a)
        feats.append(np.asarray(f))
    prop = np.asarray(env.prop)
    env.close()
    return prop, np.stack(acts, 1), np.stack(feats, 1), beliefs, b


def rollout(run_dir: str, episodes: int = 8) -> None:
    params, rest, task = trained_model(run_dir)
    prop, acts, feats, _, b = hand_episodes(params, rest, task, episodes)
    real_sigma = np.asarray(F.property_mean_std(params, b)[1])
    sim_sigma, sim_obs = simulate(params, acts, prop)
    for i in np.argsort(prop):
        (rz, rxy), (sz, sxy) = peak_forces(feats[i]), peak_forces(sim_obs[i])
        print(json.dumps({"task": task, "property": round(float(prop[i]), 3),
                          "real_filter_final_sigma": round(float(real_sigma[i]), 4),
                          "simulated_final_sigma": round(float(sim_sigma[i, -1]), 4),
                          "real_peak_force_z_feature": round(rz, 2), "simulated_peak_force_z_feature": round(sz, 2),
                          "real_peak_force_xy_feature": round(rxy, 2),
                          "simulated_peak_force_xy_feature": round(sxy, 2)}))


def onestep(run_dir: str, episodes: int = 8) -> None:
    """On hand-engineered episodes: the model's ONE-step observation prediction (emission of the
    predicted latent, from the real filter's belief one step before) against the real
    observation: the mean |F/T z| and horizontal |F/T x, y| features over the contact steps
    (either real feature above CONTACT_FEATURE), and the predicted x, y off contact. A
    one-step prediction that reaches the real force while the open-loop rollout's does not
    (`rollout`) points at the dynamics drifting off contact, not at the observation model."""
    params, rest, task = trained_model(run_dir)
    n = params.config.latent_dim
    prop, acts, real, beliefs, _ = hand_episodes(params, rest, task, episodes)
    predicted_obs = jax.jit(jax.vmap(lambda b, a: params.emission(F.predict(params, b, a).mean[:n])[0], in_axes=(0, 0)))
    pred = np.stack([np.asarray(predicted_obs(b, jnp.asarray(acts[:, t]))) for t, b in enumerate(beliefs)], 1)
    for i in np.argsort(prop):
        xy_real, xy_pred = (np.linalg.norm(o[i, :, FORCE_XY], axis=-1) for o in (real, pred))
        z_real, z_pred = np.abs(real[i, :, FORCE_Z]), np.abs(pred[i, :, FORCE_Z])
        contact = (xy_real > CONTACT_FEATURE) | (z_real > CONTACT_FEATURE)
        print(json.dumps({"task": task, "property": round(float(prop[i]), 3), "contact_steps": int(contact.sum()),
                          "first_contact_step": int(contact.argmax()) if contact.any() else None,
                          "real_mean_force_z_feature_in_contact": round(float(z_real[contact].mean()), 2),
                          "onestep_mean_force_z_feature_in_contact": round(float(z_pred[contact].mean()), 2),
                          "real_mean_force_xy_feature_in_contact": round(float(xy_real[contact].mean()), 2),
                          "onestep_mean_force_xy_feature_in_contact": round(float(xy_pred[contact].mean()), 2),
                          "onestep_mean_force_xy_feature_off_contact": round(float(xy_pred[~contact].mean()), 2)}))


def own(run_dir: str) -> None:
    """The rollout measurement on RUN_DIR's newest evaluation episodes (the planner's own executed
    actions, eval_*.npz) instead of the hand policy's: one row per group of episodes, with and
    without the informative contact."""
    from activetouch.plots import latest_episode_file
    from activetouch.render import EPISODE_PARAM_PREFIX

    params, _, task = trained_model(run_dir)
    path = latest_episode_file(run_dir)
    saved = np.load(path)
    drawn = {k[len(EPISODE_PARAM_PREFIX):]: saved[k] for k in saved.files if k.startswith(EPISODE_PARAM_PREFIX)}
    env = envs_mjx.make(task, backend="c", batch=1, nthread=1)
    hit = np.asarray(env.task.informative_contact(env.world.model, saved["tip"], saved["qpos"], saved["truth"], drawn))
    env.close()
    sim_sigma, sim_obs = simulate(params, saved["actions"], saved["truth"])
    real_sigma = saved["property_std"][:, -1]
    for name, rows in (("informative contact", hit), ("no informative contact", ~hit)):
        if not rows.any():
            continue
        peaks = np.array([peak_forces(o) for o in sim_obs[rows]])
        print(json.dumps({"task": task, "episodes_file": os.path.basename(path), "group": name,
                          "episodes": int(rows.sum()),
                          "real_filter_final_sigma": round(float(real_sigma[rows].mean()), 4),
                          "simulated_final_sigma": round(float(sim_sigma[rows, -1].mean()), 4),
                          "simulated_peak_force_z_feature": round(float(peaks[:, 0].mean()), 2),
                          "simulated_peak_force_xy_feature": round(float(peaks[:, 1].mean()), 2)}))


def mixed(out_dir: str, overrides: list[str]) -> None:
    from activetouch.collect import Collector
    from activetouch.loop_config import apply_overrides

    config = apply_overrides(walk_demo_config("hand", 0), overrides)
    run = Run.create(config, out_dir)
    hand = run.collector
    random = Collector(dataclasses.replace(run.config, method="random"), config.batch, run.rest_obs)
    while run.counters.iteration < config.iterations:
        run._collector = hand if run.counters.iteration % 2 == 0 else random
        run.step()
        run.save()
    run._collector = hand
    row, _ = run.evaluate()
    random.close()
    run.close()
    print(json.dumps({"run": out_dir, "overrides": overrides, "hand_episodes_mae_m": round(row["mae"], 4),
                      "final_sigma_m": round(row["final_sigma"], 4)}))


def exploit(run_dir: str, overrides: list[str], episodes: int = 20) -> None:
    from activetouch.collect import Collector
    from activetouch.metrics import evaluate_episodes
    from activetouch.loop_config import apply_overrides

    run = Run.resume(run_dir)
    config = apply_overrides(dataclasses.replace(run.config, method="mpc", twins=False), overrides).resolved()
    collector = Collector(config, episodes, run.rest_obs)
    collected = collector(run.state.inference_params, jax.random.key(123))
    row, _, _ = evaluate_episodes(run.state.inference_params, collected)
    collector.close()
    run.close()
    tip = collected.tip
    c = HeightConfig()
    (cx, cy), (hx, hy) = c.block_xy_m, c.block_half_xy_m
    above = (np.abs(tip[..., 0] - cx) < hx) & (np.abs(tip[..., 1] - cy) < hy)
    print(json.dumps({"run": run_dir, "trained_by": run.config.method, "overrides": overrides,
                      "mae_m": round(row["mae"], 4), "final_sigma_m": round(row["final_sigma"], 4),
                      "contact_rate": row["contact_rate"], "final_tip_mean_m": tip[:, -1].mean(0).round(3).tolist(),
                      "lowest_tip_z_mean_m": round(float(tip[..., 2].min(1).mean()), 3),
                      "steps_above_block_fraction": round(float(above.mean()), 3)}))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    r = sub.add_parser("reach")
    r.add_argument("--horizon", type=int, default=20)
    r.add_argument("--episodes", type=int, default=192)
    o = sub.add_parser("rollout")
    o.add_argument("run_dir")
    q = sub.add_parser("onestep")
    q.add_argument("run_dir")
    w = sub.add_parser("own")
    w.add_argument("run_dir")
    x = sub.add_parser("mixed")
    x.add_argument("out_dir")
    x.add_argument("--config", action="append", default=[], help="override of the demo config, key=value")
    e = sub.add_parser("exploit")
    e.add_argument("run_dir")
    e.add_argument("--config", action="append", default=[], help="override of the planner's config, key=value")
    args = parser.parse_args()
    if args.what == "reach":
        reach(args.horizon, args.episodes)
    elif args.what == "rollout":
        rollout(args.run_dir)
    elif args.what == "onestep":
        onestep(args.run_dir)
    elif args.what == "own":
        own(args.run_dir)
    elif args.what == "mixed":
        mixed(args.out_dir, args.config)
    else:
        exploit(args.run_dir, args.config)
