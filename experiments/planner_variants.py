"""A trained run's final evaluation again, with the planner changed: is the search or the model
what limits the learned planner?

Restores RUN_DIR's newest checkpoint (a run of `activetouch train`, `make sweep` or
experiments/ablate.py), then runs the sweep's final evaluation (100 fresh episodes whose
properties depend only on the seed: `activetouch.demo.final_evaluation`) once with the run's own
config and once per --variant, a comma-separated list of `key=value` overrides of it (e.g. more
candidates, a longer horizon). The model is the same in every row, and so are the episodes'
properties, so each variant's gain is a paired difference: mean and standard error over the
episodes of |error of the run's config| - |error of the variant|. With --trained-weights, a run
that keeps a moving average of its weights (train.ema_decay > 0, which acts and is evaluated with
the average) gets one more row: its own config acting and estimating with the trained weights.

    python experiments/planner_variants.py runs/sweep/height/mpc/seed0 \
        --variant plan.num_candidates=256 --variant plan.horizon=30
    python experiments/planner_variants.py RUN_DIR --trained-weights

Prints one JSON line per row: the task, the seed, the overrides, the weights ("inference":
TrainState.inference_params; "trained": the trained params), mae, mae_se, contact_rate, the
MAE of the episodes with and without the informative contact (Task.informative_contact),
final_sigma, the paired gain (physical units; > 0: the variant's estimates are better) and its
standard error, wall s, each episode's truth and estimate, and the machine (CPU, XLA flags,
versions: activetouch.machine). `experiments/compare_finals.py FILE@N` compares row N with other
runs (paired over the episodes where both rows hold them).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from activetouch import machine
from activetouch.demo import final_evaluation, paired_gap
from activetouch.loop import Run
from activetouch.loop_config import apply_overrides


def evaluate(run: Run, overrides: list[str], episodes: int, weights: str = "inference") -> dict:
    """final_evaluation of `run` with `overrides` applied to its config and, for weights="trained",
    the trained params in place of the moving average; the run is left as it was."""
    base, state = run.config, run.state
    run.config = apply_overrides(base, overrides)
    if weights == "trained":
        run.state = state.replace(average=None)
    try:
        t0 = time.perf_counter()
        summary, collected, per_episode = final_evaluation(run, episodes, return_episodes=True)
        wall = time.perf_counter() - t0
    finally:
        run.config, run.state = base, state
    err = np.where(per_episode["finite"], np.abs(per_episode["estimate"] - per_episode["truth"]), np.nan)
    hit = None if collected.informative is None else np.asarray(collected.informative, bool)
    split = {f"mae_{name}": float(np.nanmean(err[mask])) if mask is not None and mask.any() else None
             for name, mask in (("contact", hit), ("no_contact", None if hit is None else ~hit))}
    return {**summary, **split, "wall_s": round(wall, 1)}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir")
    p.add_argument("--variant", action="append", default=[], metavar="K=V[,K=V...]",
                   help="planner (or any config) overrides of the run's config; repeatable, one row each")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--trained-weights", action="store_true",
                   help="one more row: the run's config with the trained weights instead of their moving average")
    args = p.parse_args(argv)
    run = Run.resume(args.run_dir)
    if args.trained_weights and run.state.average is None:
        run.close()
        p.error(f"--trained-weights: {args.run_dir} keeps no moving average of its weights (train.ema_decay is 0)")
    variants = [[o for o in v.split(",") if o] for v in args.variant]
    for overrides in variants:  # bad overrides fail here, before anything is collected
        try:
            apply_overrides(run.config, overrides)
        except ValueError as e:
            run.close()
            p.error(str(e))
    try:
        reference, measured_on = None, machine.describe()
        rows = ([([], "inference")] + [(v, "inference") for v in variants]
                + ([([], "trained")] if args.trained_weights else []))
        for overrides, weights in rows:
            row = evaluate(run, overrides, args.episodes, weights)
            reference = reference or row
            gain, gain_se = paired_gap(row, reference)  # ValueError if under 2 episodes are finite in both
            print(json.dumps({"run": args.run_dir, "task": run.config.task, "seed": run.config.seed,
                              "overrides": overrides, "weights": weights,
                              **{k: row[k] for k in ("mae", "mae_se", "contact_rate", "mae_contact", "mae_no_contact",
                                                     "final_sigma", "eval_nan_episodes", "episodes", "wall_s", "truth", "estimate")},
                              "paired_gain": gain, "paired_gain_se": gain_se, "machine": measured_on}),
                  flush=True)
    finally:
        run.close()


if __name__ == "__main__":
    main()
