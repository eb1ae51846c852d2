"""`make sweep`: every (task, method, seed) trained with the task's CPU config
(`activetouch.presets.cpu_config`), each final model evaluated on 100 fresh episodes whose
properties depend only on the seed (the same for every method of a seed).

    python -m activetouch.sweep --tasks height mass --methods mpc hand random --seeds 0 1 2

Writes, per combination, OUT/<task>/<method>/seed<k>/metrics.jsonl (the run's evaluation rows)
and final.json (mae, mae_se, mae_std, episodes, contact_rate, final_sigma, coverage_2sigma,
env_steps, wall_s, and `machine`: the CPU, XLA flags and versions, activetouch.machine.describe);
then OUT/summary.md (a table per task, the verdicts against random and the ratio to hand) and
OUT/<task>_curves.png (MAE and informative-contact rate vs env steps, a band over seeds).
Checkpoints and episodes go to RUNS/<task>/<method>/seed<k> (not committed). A combination with
a final.json is skipped; an interrupted one resumes from its last checkpoint. `--jobs N` runs N
combinations at once, each in its own (spawned) process, for machines with cores to spare; a
failed combination is reported, the others go on, and the command exits 1 after the summary.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import multiprocessing
import os
import shutil
import sys
import time

import numpy as np

from activetouch import machine
from activetouch.demo import gap_in_se, in_standard_errors, paired_gap
from envs_mjx.tasks.base import get_task_class

DEFAULT_OUT = os.path.join("experiments", "results", "cpu")
DEFAULT_RUNS = os.path.join("runs", "sweep")
FINAL_KEYS = ("mae", "mae_se", "mae_std", "episodes", "eval_nan_episodes", "contact_rate", "final_sigma",
              "coverage_2sigma", "truth", "estimate")  # the last two per episode, for demo.paired_gap


def combination_dir(root: str, task: str, method: str, seed: int) -> str:
    return os.path.join(root, task, method, f"seed{seed}")


def final_path(out: str, task: str, method: str, seed: int) -> str:
    """OUT/<task>/<method>/seed<k>/final.json: a combination is finished once this file exists."""
    return os.path.join(combination_dir(out, task, method, seed), "final.json")


def run_one(task: str, method: str, seed: int, out: str, runs: str, final_episodes: int = 100,
            steps: int | None = None, progress: bool = True) -> dict:
    """Trains (or resumes) one combination and writes its final.json; returns its contents."""
    from activetouch.demo import final_evaluation
    from activetouch.loop import Run
    from activetouch.presets import cpu_config

    result_dir, run_dir = combination_dir(out, task, method, seed), combination_dir(runs, task, method, seed)
    final_json = final_path(out, task, method, seed)
    if os.path.exists(final_json):
        with open(final_json) as f:
            return json.load(f)
    config = cpu_config(task, method, seed, steps=steps)
    t0 = time.perf_counter()
    run = Run.open(config, run_dir)
    try:
        run.train(progress=progress)
        t_final = time.perf_counter()
        final = final_evaluation(run, final_episodes)
        final_s = time.perf_counter() - t_final
        train_wall = run.counters.wall_s
    finally:
        run.close()
    if final["mae"] is None or not np.isfinite(final["mae"]):
        raise FloatingPointError(f"{task}/{method}/seed{seed}: final evaluation has no finite MAE "
                                 f"({final['eval_nan_episodes']} non-finite episodes)")
    os.makedirs(result_dir, exist_ok=True)
    shutil.copyfile(run.metrics_path, os.path.join(result_dir, "metrics.jsonl"))
    out_row = {"task": task, "method": method, "seed": seed, **{k: final[k] for k in FINAL_KEYS},
               "env_steps": run.counters.env_steps, "wall_s": round(train_wall + final_s, 1),
               "call_s": round(time.perf_counter() - t0, 1), "machine": machine.describe()}
    with open(final_json + ".tmp", "w") as f:
        json.dump(out_row, f, indent=1)
    os.replace(final_json + ".tmp", final_json)  # final.json appears only complete
    return out_row


def _load_finals(out: str) -> list[dict]:
    finals = []
    for root, _, files in os.walk(out):
        if "final.json" in files:
            with open(os.path.join(root, "final.json")) as f:
                finals.append(json.load(f))
    return finals


def summary_markdown(finals: list[dict]) -> str:
    """A table per task: per method the MAE over seeds (mean and per seed, +- its 100-episode
    standard error), the informative-contact rate, the non-finite episodes per seed (left out
    of that run's MAE) and wall time; per seed, MPC's gap to random
    in standard errors (and paired over the episodes, where both final.json hold them:
    demo.paired_gap) and its ratio to hand."""
    lines = []
    by_task: dict = {}
    for f in finals:
        by_task.setdefault(f["task"], {}).setdefault(f["method"], {})[f["seed"]] = f
    for task in sorted(by_task):
        methods = by_task[task]
        low, high = get_task_class(task).default_config().property_range
        span = high - low  # MAE / range: comparable across properties
        lines += [f"### {task}", "",
                  "| method | seeds | mean MAE | MAE / range | per seed: MAE +- SE | contact rate | non-finite episodes "
                  "| wall s per run |",
                  "|---|---|---|---|---|---|---|---|"]
        for method in sorted(methods):
            runs = [methods[method][s] for s in sorted(methods[method])]
            per_seed = ", ".join(f"{r['mae']:.4f} +- {r['mae_se']:.4f}" for r in runs)
            contact = [r["contact_rate"] for r in runs if r["contact_rate"] is not None]
            contact_txt = f"{np.mean(contact):.2f}" if contact else "-"
            mean_mae = np.mean([r["mae"] for r in runs])
            # episodes whose estimate was not finite: reported here, left out of their run's MAE
            nan_eps = [r.get("eval_nan_episodes", 0) for r in runs]
            nan_txt = ", ".join(map(str, nan_eps)) if any(nan_eps) else "0"
            lines.append(f"| {method} | {len(runs)} | {mean_mae:.4f} | {mean_mae / span:.3f} | {per_seed} | "
                         f"{contact_txt} | {nan_txt} | {np.median([r['wall_s'] for r in runs]):.0f} |")
        mpc = methods.get("mpc", {})
        verdicts = []
        for seed in sorted(mpc):
            parts = [f"seed {seed}:"]
            if seed in methods.get("random", {}):
                rnd = methods["random"][seed]
                paired = paired_gap(mpc[seed], rnd)  # None for final.json files without per-episode rows
                parts.append(f"mpc below random by {gap_in_se(mpc[seed], rnd):+.1f} SE"
                             + ("" if paired is None else f" (paired over the episodes: {in_standard_errors(*paired):+.1f} SE)"))
            if seed in methods.get("hand", {}):
                parts.append(f"mpc / hand = {mpc[seed]['mae'] / methods['hand'][seed]['mae']:.2f}")
            if len(parts) > 1:
                verdicts.append(parts[0] + " " + ", ".join(parts[1:]))
        if verdicts:
            lines += ["", "; ".join(verdicts)]
        lines.append("")
    return "\n".join(lines)


def write_summary(out: str) -> list[str]:
    """OUT/summary.md and OUT/<task>_curves.png from every final.json under OUT; returns the paths."""
    from activetouch import plots

    finals = _load_finals(out)
    written = []
    path = os.path.join(out, "summary.md")
    with open(path, "w") as f:
        episodes = sorted({r["episodes"] for r in finals})
        f.write(f"# CPU sweep: final evaluations ({'/'.join(map(str, episodes))} fresh episodes per run, the same "
                "properties for every method of a seed)\n\n"
                "Written by `make sweep` (activetouch/sweep.py) from the final.json files below this folder. "
                "MAE in the property's units (height, toppling, com: m; mass: kg; friction: none), and as a fraction of "
                "the property's range; SE = standard error of the mean "
                "over the episodes; contact rate = Task.informative_contact.\n\n")
        f.write(summary_markdown(finals))
    written.append(path)
    for task in sorted({f["task"] for f in finals}):
        dirs = sorted(combination_dir(out, f["task"], f["method"], f["seed"]) for f in finals if f["task"] == task)
        written.append(plots.plot_mae_curves(dirs, os.path.join(out, f"{task}_curves.png"), ("mae", "contact_rate")))
    return written


def _print_row(label: str, row: dict) -> None:
    print(f"{label}: MAE {row['mae']:.4f} +- {row['mae_se']:.4f} (property units, {row['episodes']} episodes), "
          f"contact rate {row['contact_rate']}, {row['wall_s']:.0f} s", flush=True)


def run_combinations(combos, out: str, runs: str, final_episodes: int = 100, steps: int | None = None,
                     jobs: int = 1, runner=None) -> list[str]:
    """Runs every (task, method, seed) of `combos` not yet finished (`run_one`), one at a time or
    in `jobs` worker processes; a failed combination is reported and the others go on. Returns the
    failed ones' labels. `runner` (default `run_one`, same arguments) is for the tests."""
    runner = run_one if runner is None else runner
    label = lambda c: f"{c[0]} {c[1]} seed {c[2]}"  # noqa: E731
    todo = []
    for i, combo in enumerate(combos, 1):
        done = os.path.exists(final_path(out, *combo))
        print(f"[{i}/{len(combos)}] {label(combo)}{' (done, skipped)' if done else ''}", flush=True)
        if not done:
            todo.append(combo)
    failed = []

    def report(combo, result):
        try:
            _print_row(f"    {label(combo)}", result())
        except Exception as e:  # noqa: BLE001  (reported; the other combinations go on)
            print(f"    {label(combo)} FAILED: {type(e).__name__}: {e}", flush=True)
            failed.append(label(combo))

    if jobs == 1:
        for combo in todo:
            report(combo, lambda: runner(*combo, out, runs, final_episodes, steps))
        return failed
    # spawn, not fork: a forked child would inherit the parent's XLA threads and locks
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        futures = {pool.submit(runner, *combo, out, runs, final_episodes, steps, False): combo for combo in todo}
        for future in concurrent.futures.as_completed(futures):
            report(futures[future], future.result)
    return failed


def main(argv=None) -> int:
    from activetouch.presets import METHODS, PAPER_TASKS, cpu_config

    p = argparse.ArgumentParser(prog="python -m activetouch.sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=list(PAPER_TASKS))
    p.add_argument("--methods", nargs="+", default=list(METHODS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=None, help="env steps per run (default: the preset's)")
    p.add_argument("--out", default=DEFAULT_OUT, help="results folder (default: %(default)s)")
    p.add_argument("--runs", default=DEFAULT_RUNS, help="checkpoints folder (default: %(default)s)")
    p.add_argument("--final-episodes", type=int, default=100)
    p.add_argument("--jobs", type=int, default=1,
                   help="combinations run at once, each in its own process (default: %(default)s)")
    args = p.parse_args(argv)
    if args.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
    for task in args.tasks:  # every config validated before anything compiles
        for method in args.methods:
            for seed in args.seeds:
                cpu_config(task, method, seed, steps=args.steps)
    combos = [(t, m, s) for t in args.tasks for s in args.seeds for m in args.methods]
    from activetouch import compile_cache

    compile_cache.enable()  # the seeds of one task and method compile the same programs (--jobs: inherited)
    failed = run_combinations(combos, args.out, args.runs, args.final_episodes, args.steps, args.jobs)
    for path in write_summary(args.out):
        print(f"wrote {path}")
    if failed:
        print(f"activetouch.sweep: {len(failed)} combination(s) failed: {', '.join(failed)}; "
              "run the same command again to resume them", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except ValueError as e:  # a bad task, method or config: one line, nothing compiled
        print(f"activetouch.sweep: error: {e}", file=sys.stderr)
        raise SystemExit(2)
