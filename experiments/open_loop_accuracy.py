"""Does an open-loop loss term teach the learned model to FORESEE the informative contact? Offline,
on one fixed data set, one model per weight of the term.

The planner scores a candidate by the belief it simulates open loop (`belief_rollout`): it can
prefer the informative motion only if the simulated sigma after that motion is lower than after
a random one. This script collects one training set (`--train` random-waypoint episodes, of which
`--hand-episodes` are the hand-engineered policy's, so that the informative contact is in the
data) and held-out sets of both motions under the task's CPU config, trains the estimator on the
training set from the same initial weights once per `--weights` value of the `--term`
(`observations`: train.loss.open_loop_weight, L_ol; `latent`: train.loss.latent_overshoot_weight,
L_lat), and after every `--every` epochs prints one JSON line per
motion of the held-out set: the real filter's MAE and mean final sigma, the simulated final sigma
of `diagnose_planner.simulate` (the same actions, the world started at the prior latent with the
true property; the task's units), and the mean peak F/T z and horizontal features, real and
simulated, and how far the simulated joint angles stray from the real. The planner's signal
is the simulated sigma's gap between the two motions; the real filter's gap is what it should
foresee.

    python experiments/open_loop_accuracy.py --task mass --weights 0 0.01 0.1 1 \
        --config train.seq_len=49 --config train.loss.alpha=0.001 --config train.steps_per_epoch=200
    python experiments/open_loop_accuracy.py --task mass --term latent --weights 1 10 --config ...
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np
from diagnose_planner import peak_forces, simulate  # experiments/ (this folder)
from offline_estimator import held_out_estimates, refuse_non_finite
from random_reach import collect_episodes

from activetouch.collect import Episodes
from activetouch.data import make_dataset
from activetouch.loop_config import apply_overrides
from activetouch.models import init_params
from activetouch.presets import CPU_TASKS, cpu_config
from activetouch.train import fit, init_train_state


TERMS = {"observations": "train.loss.open_loop_weight",  # L_ol (activetouch.losses)
         "latent": "train.loss.latent_overshoot_weight"}  # L_lat
JOINTS = slice(0, 7)  # feature indices of the 7 joint angles (features.OBS_SCALE)


def motion_row(params, episodes: Episodes) -> dict:
    """The real filter's and the simulated open-loop view of `episodes` (collect.Episodes): MAE,
    mean final sigma (real, simulated; the task's units), mean peak F/T features, and the RMS
    error of the simulated joint-angle features (does the open-loop latent follow the arm?)
    beside the real features' spread over time (std over episodes and steps, mean over joints)."""
    estimate, real_sigma = held_out_estimates(params, episodes)
    sim_sigma, sim_obs = simulate(params, episodes.actions, episodes.prop)
    if not (np.isfinite(estimate).all() and np.isfinite(sim_sigma).all()):
        raise FloatingPointError("a held-out estimate or simulated sigma is NaN/inf")
    real_peaks = np.array([peak_forces(o) for o in episodes.obs])
    sim_peaks = np.array([peak_forces(o) for o in np.asarray(sim_obs)])
    joints_real, joints_sim = episodes.obs[..., JOINTS], np.asarray(sim_obs)[..., JOINTS]
    r = lambda x: round(float(x), 4)
    return {"mae": r(np.abs(estimate - episodes.prop).mean()), "real_final_sigma": r(real_sigma.mean()),
            "simulated_final_sigma": r(sim_sigma[:, -1].mean()),
            "real_peak_force_z_feature": r(real_peaks[:, 0].mean()),
            "simulated_peak_force_z_feature": r(sim_peaks[:, 0].mean()),
            "real_peak_force_xy_feature": r(real_peaks[:, 1].mean()),
            "simulated_peak_force_xy_feature": r(sim_peaks[:, 1].mean()),
            "simulated_joint_feature_rmse": r(np.sqrt(((joints_sim - joints_real) ** 2).mean())),
            "real_joint_feature_std": r(joints_real.std(axis=(0, 1)).mean())}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="mass", choices=CPU_TASKS)
    p.add_argument("--term", choices=tuple(TERMS), default="observations",
                   help="the open-loop term whose weight varies: " + ", ".join(f"{k} ({v})" for k, v in TERMS.items()))
    p.add_argument("--weights", nargs="+", type=float, default=[0.0, 0.01, 0.1, 1.0])
    p.add_argument("--train", type=int, default=960, help="training episodes")
    p.add_argument("--hand-episodes", type=int, default=96, help="of the training episodes, the hand policy's")
    p.add_argument("--test", type=int, default=32, help="held-out episodes per motion")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--every", type=int, default=5, help="evaluate after every this many epochs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", action="append", default=[], metavar="KEY=VALUE",
                   help="override of the task's CPU config, e.g. train.seq_len=49 (repeatable)")
    args = p.parse_args(argv)
    if min(args.train, args.test, args.epochs, args.every) < 1:
        raise SystemExit("--train, --test, --epochs and --every must be >= 1")
    if not 0 <= args.hand_episodes < args.train:
        raise SystemExit(f"--hand-episodes must lie in [0, --train), got {args.hand_episodes}")
    if min(args.weights) < 0:
        raise SystemExit(f"--weights must be >= 0, got {args.weights}")
    configs = {w: apply_overrides(cpu_config(args.task, "mpc", args.seed),
                                  args.config + [f"{TERMS[args.term]}={w}"]).resolved()
               for w in args.weights}  # validates every override before any collection
    parts = [collect_episodes(args.task, "random", {}, args.train - args.hand_episodes, args.seed, args.config)]
    if args.hand_episodes:
        parts.append(collect_episodes(args.task, "hand", {}, args.hand_episodes, args.seed + 2000, args.config))
    train = Episodes.concatenate(parts)
    held_out = {m: collect_episodes(args.task, m, {}, args.test, args.seed + 1000, args.config)
                for m in ("hand", "random")}
    refuse_non_finite({"training": train, **held_out})
    # The weights change only the loss: every model starts from the same weights and stored beliefs.
    params = init_params(jax.random.key(args.seed), configs[args.weights[0]].model)
    initial_dataset = make_dataset(params, train.obs, train.actions, train.prop)
    for weight, config in configs.items():
        dataset = initial_dataset
        state, key, start = init_train_state(params, config.train), jax.random.key(args.seed + 1), time.time()
        for epoch in range(1, args.epochs + 1):
            key, k = jax.random.split(key)
            state, dataset, _ = fit(state, dataset, k, 1)
            if epoch % args.every and epoch != args.epochs:
                continue
            for motion, ep in held_out.items():
                try:
                    row = motion_row(state.inference_params, ep)
                except FloatingPointError as err:
                    raise SystemExit(f"{TERMS[args.term]}={weight}, epoch {epoch}: {err}") from None
                print(json.dumps({"task": args.task, TERMS[args.term].rsplit(".", 1)[1]: weight, "epoch": epoch,
                                  "held_out_motion": motion, "episodes": args.test, **row,
                                  "train_s": round(time.time() - start)}), flush=True)


if __name__ == "__main__":
    main()
