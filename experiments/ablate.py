"""One CPU run with config overrides, judged like the sweep: train the task's CPU config
(`activetouch.presets.cpu_config`) with `--config key=value` changes, then evaluate the final
model on 100 fresh episodes (the same properties for every method of a seed).

    python experiments/ablate.py --task height --method mpc --seed 0 \
        --config train.loss.open_loop_weight=0.1 --config plan.action_correlation=0.9

--base demo starts from `make demo`'s config instead (`presets.demo_config`), --base walk-demo
from the demo's config before 2026-12-23 (`presets.walk_demo_config`: 16,000 env steps, random-walk
candidates; the CPU preset of the 16k variants table in experiments/FINDINGS.md); both height only.

Prints one JSON line: the overrides, the final mae, mae_se, contact_rate, final_sigma,
coverage_2sigma (the fraction of final errors within 2 sigma), eval_nan_episodes (final episodes
with a NaN/inf, left out of every statistic and counted here), each final episode's truth and
estimate (lists, for a paired comparison: compare_finals.py), the wall seconds (training,
summed over resumes, and the final evaluation), the per-evaluation (env_steps, mae,
contact_rate) of the run, and the machine (CPU, XLA flags, versions: activetouch.machine). Run
directories go to --runs (default runs/ablate/<name>); the same command resumes an interrupted
run from its last checkpoint.
"""

from __future__ import annotations

import argparse
import json
import os
import time

from activetouch import compile_cache, machine
from activetouch.demo import final_evaluation
from activetouch.loop import Run
from activetouch.loop_config import apply_overrides
from activetouch.plots import read_metrics
from activetouch.presets import cpu_config, demo_config, walk_demo_config


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="height")
    p.add_argument("--method", default="mpc")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", action="append", default=[], help="key=value override (repeatable)")
    p.add_argument("--final-episodes", type=int, default=100)
    p.add_argument("--runs", default=os.path.join("runs", "ablate"))
    p.add_argument("--base", choices=("sweep", "demo", "walk-demo"), default="sweep",
                   help="the config the overrides change: the sweep's CPU preset, the demo's or the demo's before (height)")
    args = p.parse_args()
    if args.base != "sweep" and args.task != "height":
        p.error(f"--base {args.base} is a height config; use --task height")
    bases = {"sweep": lambda: cpu_config(args.task, args.method, args.seed),
             "demo": lambda: demo_config(args.method, args.seed),
             "walk-demo": lambda: walk_demo_config(args.method, args.seed)}
    base = bases[args.base]()
    config = apply_overrides(base, args.config)
    name = "_".join([args.task, args.method, f"seed{args.seed}", args.base] + [o.replace("=", "-") for o in args.config])
    compile_cache.enable()
    run = Run.open(config, os.path.join(args.runs, name[:200]))  # resumes an interrupted run
    run.train(progress=False)
    t_final = time.perf_counter()
    final = final_evaluation(run, args.final_episodes)
    wall_s = run.counters.wall_s + time.perf_counter() - t_final  # training over every resume + final evaluation
    run.close()
    print(json.dumps({"task": args.task, "method": args.method, "seed": args.seed, "overrides": args.config,
                      **{k: final[k] for k in ("mae", "mae_se", "contact_rate", "final_sigma",
                                                    "coverage_2sigma", "eval_nan_episodes", "episodes", "truth", "estimate")},
                      "wall_s": round(wall_s, 1),
                      "curve": [(r["env_steps"], r["mae"], r["contact_rate"]) for r in read_metrics(run.out_dir)],
                      "machine": machine.describe()}))


if __name__ == "__main__":
    main()
