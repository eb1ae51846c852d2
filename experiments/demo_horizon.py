"""The demo's planning horizon: does the MPC learn to touch the block's top (height task, CPU)?

Trains the demo config (`activetouch.demo.demo_config`) with method mpc at each --horizons value, the
random + estimator baseline and (--hand) the hand-engineered policy + estimator, for each --seeds value, then evaluates each final run on the
demo's final evaluation (`demo.final_evaluation`: 100 fresh episodes, the same for every method).
Prints one JSON line per run: MAE +- standard error (m) and the fraction of episodes in which the
fingertip rested on the block's top (inside its footprint, within 1 cm of the true top) at least
once, with the mean number of such steps.

    .venv/bin/python experiments/demo_horizon.py --horizons 12 20 --seeds 0 [--out runs/demo_horizon]

About 4-5 min per mpc run and 1.5 min per random run on the 2-core project CPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import numpy as np


def top_contact(episodes, task_config) -> np.ndarray:
    """i32[B]: steps at which the fingertip is over the block's top footprint and within 1 cm of its
    true top (height task; tip positions are the fingertip centre, world frame)."""
    from envs_mjx.tasks.base import FINGER_RADIUS_M, TABLE_TOP_Z

    tip, top = episodes.tip, episodes.prop[:, None]
    (cx, cy), (hx, hy) = task_config.block_xy_m, task_config.block_half_xy_m
    inside = (np.abs(tip[..., 0] - cx) < hx) & (np.abs(tip[..., 1] - cy) < hy)
    on_top = tip[..., 2] - TABLE_TOP_Z - FINGER_RADIUS_M - top < 0.01
    return (inside & on_top).sum(axis=1)


def one_run(method: str, horizon: int, seed: int, out: str, final_episodes: int) -> dict:
    from activetouch.demo import demo_config, final_evaluation
    from activetouch.loop import Run
    from envs_mjx.tasks.height import HeightConfig

    config = demo_config(method, seed)
    config = dataclasses.replace(config, plan=config.plan.replace(horizon=horizon))
    name = f"{method}_h{horizon}_s{seed}" if method == "mpc" else f"{method}_s{seed}"
    t0 = time.perf_counter()
    run = Run.create(config, os.path.join(out, name))
    rows = run.train(progress=False)
    summary, episodes = final_evaluation(run, final_episodes, return_episodes=True)
    run.close()
    steps = top_contact(episodes, HeightConfig())
    return {"method": method, "horizon": horizon if method == "mpc" else None, "seed": seed,
            "env_steps": rows[-1]["env_steps"], "last_eval_mae_10_episodes": rows[-1]["mae"],
            "final_mae": summary["mae"], "final_mae_se": summary["mae_se"], "episodes": final_episodes,
            "top_contact_fraction": float((steps > 0).mean()), "top_contact_steps_mean": float(steps.mean()),
            "wall_s": round(time.perf_counter() - t0, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", type=int, nargs="*", default=[12, 20])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--final-episodes", type=int, default=100)
    parser.add_argument("--no-random", action="store_true", help="skip the random + estimator runs")
    parser.add_argument("--hand", action="store_true", help="also the hand-engineered policy + estimator")
    parser.add_argument("--out", default="runs/demo_horizon")
    args = parser.parse_args()
    if any(h < 1 for h in args.horizons) or args.final_episodes < 2:
        parser.error("horizons must be >= 1 and --final-episodes >= 2")
    for seed in args.seeds:
        jobs = ([] if args.no_random else [("random", 1)]) + ([("hand", 1)] if args.hand else [])
        jobs += [("mpc", h) for h in args.horizons]
        for method, horizon in jobs:
            print(json.dumps(one_run(method, horizon, seed, args.out, args.final_episodes)), flush=True)


if __name__ == "__main__":
    main()
