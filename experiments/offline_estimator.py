"""How well the learned estimator reads the property from a fixed set of episodes of one motion.

Collects `--train` episodes of a motion (no planner: the hand-engineered policy or random
waypoints) under the task's CPU config and `--test` fresh ones, then trains the estimator on the
first set alone, one epoch at a time (`steps_per_epoch` train steps, then a belief refresh: the
loop's inner step without collecting), and after each epoch prints the filter's final-step MAE as
a fraction of the property's range (0.25 = always answering the middle) on the held-out episodes
(with its bias, the mean signed error, and the correlation of estimate and truth) and on the
training ones, and the mean final sigma (a fraction of the range; the prior's is 0.3), over all
held-out episodes and split by the task's informative contact (does sigma follow contact?). It
separates "the data hold no property" (`property_information.py`) from "the estimator does not
learn it" and from "it memorises the training episodes" (in-sample MAE falls, held-out does not).
With `--hand-episodes N`, N of the training episodes are the hand-engineered policy's instead
(the held-out ones stay the motion's), and 100 held-out hand episodes are measured too: does a
little informative data teach the estimator to read the motion's pushes, and does the motion's
data let it learn the hand's?

    python experiments/offline_estimator.py --task mass --motion random --epochs 10
    python experiments/offline_estimator.py --task mass --motion random --config train.seq_len=49
    python experiments/offline_estimator.py --task mass --motion random --hand-episodes 96
    python experiments/offline_estimator.py --task mass --motion random --config twins=true

With `--config twins=true` the training set is twin pairs (LoopConfig.twins: half the motions,
each replayed with a fresh property); the held-out episodes are never twins.

With `--tip-feature` (a diagnostic, not in the loop) the estimator also sees the fingertip's
position, `(tip - start tip) / TIP_FEATURE_SCALE_M` appended to the features (obs_dim 16): the
forward kinematics of the joint angles it already sees (exact where the joint readings are
noiseless, the tasks' default; refused otherwise), so that it need not learn them to read a
height or where a push was.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np
from random_reach import collect_episodes  # experiments/random_reach.py (this folder)

from activetouch.collect import Episodes
from activetouch.data import make_dataset, replay_beliefs
from activetouch.filter import property_mean_std
from activetouch.loop_config import apply_overrides
from activetouch.models import init_params
from activetouch.presets import CPU_TASKS, cpu_config
from activetouch.train import fit, init_train_state


TIP_FEATURE_SCALE_M = 0.02  # m per feature unit of the fingertip position (--tip-feature): linear, a 1 mm step is 0.05


def with_tip_features(episodes: Episodes, start_tip_m) -> Episodes:
    """`episodes` whose features f32[B, T, D] gain the fingertip position after each step,
    (tip[:, 1:] - start_tip_m) / TIP_FEATURE_SCALE_M (f32[B, T, 3]), as the last three columns."""
    tip = ((episodes.tip[:, 1:] - np.asarray(start_tip_m, np.float32)) / TIP_FEATURE_SCALE_M).astype(np.float32)
    return dataclasses.replace(episodes, obs=np.concatenate([episodes.obs, tip], axis=-1))


def final_estimates(params, beliefs) -> tuple[np.ndarray, np.ndarray]:
    """The final property mean (physical units) f64[B] and sigma (normalised) f64[B] of `beliefs`
    (Belief with leading [B, S]: the filter with `params` over B episodes)."""
    mean, std = property_mean_std(params, jax.tree.map(lambda x: x[:, -1], beliefs))
    return np.asarray(mean, np.float64), np.asarray(std, np.float64) / params.config.property_range


def held_out_estimates(params, episodes) -> tuple[np.ndarray, np.ndarray]:
    """final_estimates of the filter with `params` replayed over `episodes` (collect.Episodes) from the prior."""
    return final_estimates(params, replay_beliefs(params, episodes.obs, episodes.actions))


def error_summary(estimate, truth, width: float) -> dict:
    """MAE, its SE and the bias (mean signed error), as fractions of the range `width`, and the
    correlation of estimate and truth, over B episodes (f64[B] each). Raises FloatingPointError
    on a non-finite estimate rather than averaging it."""
    bad = int(np.size(estimate) - np.count_nonzero(np.isfinite(estimate)))
    if bad:
        raise FloatingPointError(f"{bad} of {np.size(estimate)} estimates are NaN/inf")
    error = (estimate - truth) / width
    return {"mae": np.abs(error).mean(), "se": np.abs(error).std() / np.sqrt(len(error)),
            "bias": error.mean(), "corr": np.corrcoef(estimate, truth)[0, 1]}


def refuse_non_finite(sets: dict) -> None:
    """SystemExit naming the first of `sets` ({name: collect.Episodes}) that holds a NaN/inf
    episode, and how many: no estimator is trained or measured on them."""
    for name, ep in sets.items():
        if not ep.finite.all():
            raise SystemExit(f"{(~ep.finite).sum()} {name} episodes hold NaN/inf; not training on them")


def split_means(values, mask) -> str:
    """'a / b': the mean of f64[B] `values` where bool[B] `mask` holds and where not ('-' for none)."""
    mean = lambda v: f"{v.mean():.3f}" if v.size else "-"  # noqa: E731
    return f"{mean(values[mask])} / {mean(values[~mask])}"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="mass", choices=CPU_TASKS)
    p.add_argument("--motion", default="random", choices=("random", "hand"))
    p.add_argument("--train", type=int, default=960, help="training episodes (960 = the sweep's 48,000 env steps)")
    p.add_argument("--test", type=int, default=200, help="held-out episodes")
    p.add_argument("--hand-episodes", type=int, default=0, help="of the training episodes, the hand policy's")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tip-feature", action="store_true",
                   help="the estimator also sees the fingertip position (a diagnostic; module doc)")
    p.add_argument("--config", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field of the config, e.g. train.seq_len=49 (repeatable)")
    args = p.parse_args(argv)
    if min(args.train, args.test, args.epochs) < 1:
        raise SystemExit("--train, --test and --epochs must be >= 1")
    if not 0 <= args.hand_episodes < args.train:
        raise SystemExit(f"--hand-episodes must lie in [0, --train), got {args.hand_episodes}")
    config = apply_overrides(cpu_config(args.task, args.motion, args.seed), args.config).resolved()
    task_config = config.task_config()
    if args.tip_feature and task_config.joint_noise_std_rad > 0:
        raise SystemExit(f"--tip-feature: the tip position is the noiseless joints' kinematics, but the {args.task} task's "
                         f"joint readings are noisy (env.joint_noise_std_rad={task_config.joint_noise_std_rad})")
    low, high = task_config.property_range
    train = collect_episodes(args.task, args.motion, {}, args.train - args.hand_episodes, args.seed, args.config)
    untwinned = args.config + ["twins=false"]  # held-out episodes are never twins (LoopConfig.twins)
    test = collect_episodes(args.task, args.motion, {}, args.test, args.seed + 1000, untwinned)
    sets = {"training": train, "held-out": test}
    if args.hand_episodes:
        hand = collect_episodes(args.task, "hand", {}, args.hand_episodes, args.seed + 2000, args.config)
        train = sets["training"] = Episodes.concatenate([train, hand])
        sets["held-out hand"] = collect_episodes(args.task, "hand", {}, 100, args.seed + 3000, untwinned)
    refuse_non_finite(sets)
    if args.tip_feature:
        sets = {name: with_tip_features(ep, task_config.start_tip_pos_m) for name, ep in sets.items()}
        train, test = sets["training"], sets["held-out"]
        config = dataclasses.replace(config, model=config.model.replace(obs_dim=train.obs.shape[-1]))
    params = init_params(jax.random.key(args.seed), config.model)
    dataset = make_dataset(params, train.obs, train.actions, train.prop)
    state = init_train_state(params, config.train)
    key = jax.random.key(args.seed + 1)
    mixed = f" ({args.hand_episodes} of them the hand policy's)" if args.hand_episodes else ""
    print(f"{args.task}, {args.motion}: {args.train} training episodes{mixed} and {args.test} held-out ones; "
          f"{config.train.steps_per_epoch} train steps per epoch; MAE / range")
    hand_column = " held-out hand MAE |" if args.hand_episodes else ""
    print(f"| epoch | held-out MAE | +- SE | bias | corr | training MAE | mean final sigma | sigma touched / "
          f"untouched |{hand_column} loss | s |")
    print("|---|---|---|---|---|---|---|---|" + "---|" * (3 if args.hand_episodes else 2))
    touched = test.informative if test.informative is not None else np.zeros(args.test, bool)
    width = high - low
    start = time.time()
    for epoch in range(1, args.epochs + 1):
        key, k = jax.random.split(key)
        state, dataset, history = fit(state, dataset, k, 1)  # ends with the training beliefs refreshed
        params = state.inference_params  # the moving average where train.ema_decay > 0
        estimate, sigma = held_out_estimates(params, test)
        try:
            held_out = error_summary(estimate, test.prop, width)
            in_sample_estimate = (final_estimates(params, dataset.beliefs)[0] if state.average is None
                                  else held_out_estimates(params, train)[0])
            in_sample = error_summary(in_sample_estimate, train.prop, width)
            hand_mae = ""
            if args.hand_episodes:
                hand_test = sets["held-out hand"]
                hand_estimate = held_out_estimates(params, hand_test)[0]
                hand_mae = f" {error_summary(hand_estimate, hand_test.prop, width)['mae']:.3f} |"
        except FloatingPointError as err:
            raise SystemExit(f"epoch {epoch}: {err}") from None
        print(f"| {epoch} | {held_out['mae']:.3f} | {held_out['se']:.3f} | {held_out['bias']:+.3f} | {held_out['corr']:+.2f} "
              f"| {in_sample['mae']:.3f} | {sigma.mean():.3f} | {split_means(sigma, touched)} |{hand_mae} "
              f"{history[-1]['loss']:.2f} "
              f"| {time.time() - start:.0f} |", flush=True)


if __name__ == "__main__":
    main()
