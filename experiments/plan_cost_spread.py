"""Does the planner see a difference between its candidates? Their cost spread along its episodes.

    python experiments/plan_cost_spread.py RUN_DIR [--episodes 4] [--steps 0 10 20 40 80 120] [--seed 77]

RUN_DIR's final model and planner (its config, method mpc) collect `--episodes` fresh episodes;
at each listed step the planner is called again on the stored belief and fingertip (without the
warm start's previous plan among its candidates), and the costs of its K candidates (the sum
over the horizon of log sigma of the property, normalised units, in nats) are summarised: min,
median, max. One JSON line per (episode, step), with the true
property and the belief's mean and sigma (the task's units), the fingertip height (m) and, on
toppling, whether the object has tipped by then (the tilt of its informative contact, 20 deg).
Candidates whose costs lie within a small fraction of a nat are chosen among by the simulated
worlds' noise: the model predicts no motion to tell more than another.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np

from activetouch import filter as F
from activetouch.collect import Collector
from activetouch.loop import Run
from activetouch.mpc import plan


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--steps", type=int, nargs="+", default=[0, 10, 20, 40, 80, 120])
    p.add_argument("--seed", type=int, default=77, help="key of the collected episodes")
    args = p.parse_args()
    run = Run.resume(args.run_dir)
    config = dataclasses.replace(run.config, method="mpc", twins=False).resolved()
    if max(args.steps) >= config.horizon:
        p.error(f"--steps must be < the episode length {config.horizon}")
    params = run.state.inference_params
    collector = Collector(config, args.episodes, run.rest_obs)
    episodes = collector(params, jax.random.key(args.seed))
    model = collector.world.model
    collector.close()
    tipped_at = None
    if config.task == "toppling":
        from envs_mjx.tasks.toppling import TIPPED_TILT_DEG, object_tilt_rad

        tipped_at = np.asarray(object_tilt_rad(model, episodes.qpos)) > np.radians(TIPPED_TILT_DEG)  # [B, T+1]
    run.close()
    costs_of = jax.jit(lambda belief, key, tip: plan(params, belief, key, config.plan, tip_position=tip)[1].costs)
    for e in range(args.episodes):
        for t in args.steps:
            belief = F.Belief(jnp.asarray(episodes.mean[e, t]), jnp.asarray(episodes.cov[e, t]))
            costs = np.asarray(costs_of(belief, jax.random.key(t), jnp.asarray(episodes.tip[e, t])))
            finite = costs[np.isfinite(costs)]
            mean, sigma = F.property_mean_std(params, belief)
            tipped = {} if tipped_at is None else {"tipped": bool(tipped_at[e, t])}
            print(json.dumps({"episode": e, "step": t, "property": round(float(episodes.prop[e]), 4),
                              "belief_mean": round(float(mean), 4), "belief_sigma": round(float(sigma), 4),
                              "tip_z_m": round(float(episodes.tip[e, t, 2]), 3),
                              "cost_min": round(float(finite.min()), 3), "cost_median": round(float(np.median(finite)), 3),
                              "cost_max": round(float(finite.max()), 3),
                              "nonfinite_costs": int(costs.size - finite.size), **tipped}), flush=True)


if __name__ == "__main__":
    main()
