"""`make demo`: the paper's method end to end on a 2-core CPU in minutes (height task).

Trains the learned EKF + information-gathering MPC from scratch (C-MuJoCo backend, a CPU-sized
config: `activetouch.presets.demo_config()`), and, side by side in a second process, the
random-policy + estimator baseline (random waypoints: the planner's candidate distribution
without the planner) with the same budget and the same evaluation episodes. Prints the MAE per
evaluation of both (10 episodes, the paper's protocol), then a final evaluation of both on
`final_episodes` (default 100) fresh episodes, the same properties for both, with standard
errors: the verdict "mpc below random" uses it, because 10 episodes cannot separate MAEs a few
millimetres apart. Writes metrics.jsonl and final.json per run, the MAE-vs-env-steps figure and
the final episode's belief figure (and a frame strip where an OpenGL backend is available) under
`out_dir`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
import shutil
import signal
import sys
import threading
import time

import numpy as np

from activetouch.presets import demo_config  # noqa: F401  (the demo's config, re-exported)


def _table(rows_by_method: dict) -> str:
    methods = list(rows_by_method)
    steps = sorted({r["env_steps"] for rows in rows_by_method.values() for r in rows})
    head = f"{'env steps':>10} " + " ".join(f"{m + ' MAE (m)':>18}" for m in methods)
    lines = [head]
    for s in steps:
        cells = []
        for m in methods:
            r = next((r for r in rows_by_method[m] if r["env_steps"] == s), None)
            cells.append(f"{r['mae']:.4f} +- {r['mae_std']:.4f}" if r and r["mae"] is not None else "-")
        lines.append(f"{s:>10} " + " ".join(f"{c:>18}" for c in cells))
    return "\n".join(lines)


def in_standard_errors(diff: float, se: float) -> float:
    """diff / se; where se is 0 (no spread at all), 0 for diff 0, else +-inf (an exact gap)."""
    if se > 0:
        return diff / se
    return 0.0 if diff == 0 else math.copysign(math.inf, diff)


def gap_in_se(a: dict, b: dict) -> float:
    """(b.mae - a.mae) / sqrt(a.mae_se^2 + b.mae_se^2): how far a lies below b, in standard errors."""
    return in_standard_errors(b["mae"] - a["mae"], (a["mae_se"] ** 2 + b["mae_se"] ** 2) ** 0.5)


def paired_gap(a: dict, b: dict) -> tuple[float, float] | None:
    """Mean and standard error over the episodes of |error of b| - |error of a| (physical units;
    > 0: a is below b), from two final evaluations' per-episode `truth` and `estimate` lists
    (final_evaluation), over the episodes finite in both; None when either lacks them. The same
    properties make the errors of one episode correlated, so this SE is the paired design's,
    usually below sqrt(a.mae_se^2 + b.mae_se^2). Raises ValueError when the truths differ (not
    the same episodes)."""
    if "estimate" not in a or "estimate" not in b:
        return None
    truth = np.asarray(a["truth"], np.float64)
    if truth.shape != np.shape(b["truth"]) or not np.allclose(truth, b["truth"], rtol=0, atol=1e-6):
        raise ValueError("paired_gap: the two evaluations' episodes have different properties")
    err = [np.abs(np.asarray([np.nan if e is None else e for e in r["estimate"]], np.float64) - truth) for r in (a, b)]
    d = (err[1] - err[0])[np.isfinite(err[0]) & np.isfinite(err[1])]
    if d.size < 2:
        raise ValueError(f"paired_gap: {d.size} episodes finite in both evaluations")
    return float(d.mean()), float(d.std(ddof=1) / np.sqrt(d.size))


def _final_line(finals: dict) -> str:
    m, r = finals["mpc"], finals["random"]
    gap = gap_in_se(m, r)
    paired, paired_se = paired_gap(m, r)
    verdict = "below" if m["mae"] < r["mae"] else "NOT below"
    nan = sum(f["eval_nan_episodes"] for f in finals.values())
    return (f"final evaluation, {m['episodes']} fresh episodes each: mpc {m['mae']:.4f} +- {m['mae_se']:.4f} m, "
            f"random + estimator {r['mae']:.4f} +- {r['mae_se']:.4f} m (mean +- standard error) -> mpc is "
            f"{verdict} random ({gap:+.1f} standard errors; paired over the episodes: {in_standard_errors(paired, paired_se):+.1f})"
            f"{f'; {nan} non-finite episodes left out' if nan else ''}; "
            f"episodes resting on the block's top: mpc {m['contact_rate']:.0%}, random {r['contact_rate']:.0%}")


def final_evaluation(run, episodes: int, return_episodes: bool = False):
    """MAE (physical units) of `run`'s current estimator and its evaluations' controller
    (LoopConfig.evaluation_config) on `episodes` episodes drawn
    from a key that depends only on the seed (the same properties for every method): a dict with
    mae, mae_std, mae_se (standard error of the mean), contact_rate, final_sigma, coverage_2sigma,
    eval_nan_episodes, episodes, and per episode the truth and the final estimate (lists, physical
    units; None for a non-finite episode), for paired_gap; with return_episodes, (summary, the
    collected `collect.Episodes`, the per-episode dict of `metrics.evaluate_episodes`: estimate,
    truth, finite, ...)."""
    import jax

    from activetouch.collect import Collector
    from activetouch.metrics import evaluate_episodes

    config = run.config
    collector = Collector(config.evaluation_config(), episodes, run.rest_obs)
    try:
        with jax.default_matmul_precision(config.matmul_precision):
            key = jax.random.fold_in(jax.random.key(config.seed + 2_000_003), 0)
            collected = collector(run.state.inference_params, key)
            row, per_episode, _ = evaluate_episodes(run.state.inference_params, collected)
    finally:
        collector.close()
    ok = episodes - row["eval_nan_episodes"]
    se = row["mae_std"] / ok ** 0.5 if ok > 1 else float("nan")
    estimate = [float(e) if f else None for e, f in zip(per_episode["estimate"], per_episode["finite"])]
    summary = {"mae": row["mae"], "mae_std": row["mae_std"], "mae_se": se, "contact_rate": row["contact_rate"],
               "final_sigma": row["final_sigma"], "coverage_2sigma": row["coverage_2sigma"],
               "eval_nan_episodes": row["eval_nan_episodes"], "episodes": episodes,
               "truth": [float(t) for t in per_episode["truth"]], "estimate": estimate}
    return (summary, collected, per_episode) if return_episodes else summary


def _train_and_evaluate(method: str, config, out_dir: str, final_episodes: int) -> None:
    """Trains `method`'s run from scratch into out_dir/method (its metrics.jsonl), printing each
    evaluation row, then evaluates it on `final_episodes` fresh episodes into
    out_dir/method/final.json (with the task, method, seed, env steps and machine, as the sweep's)."""
    from activetouch import compile_cache, machine
    from activetouch.loop import Run

    compile_cache.enable()  # this run loads what the other method's process, or an earlier demo, compiled
    print(f"[{method}] training {config.steps} env steps ({config.iterations} iterations of {config.batch} "
          f"episodes x {config.horizon} steps), evaluating every {config.eval_every} env steps", flush=True)
    run = Run.create(config, os.path.join(out_dir, method))

    def show(r):
        print(f"[{method}] env_steps {r['env_steps']:6d}  MAE {r['mae']:.4f} m +- {r['mae_std']:.4f}  "
              f"NLL {r['nll']:.2f}  top contact {r['contact_rate']:.0%}  wall {r['wall_s']:.0f} s", flush=True)

    try:
        run.train(progress=False, on_row=show)
        final = {"task": config.task, "method": method, "seed": config.seed, **final_evaluation(run, final_episodes),
                 "env_steps": run.counters.env_steps, "machine": machine.describe()}
    finally:
        run.close()
    path = os.path.join(out_dir, method, "final.json")
    with open(path + ".tmp", "w") as f:
        json.dump(final, f)
    os.replace(path + ".tmp", path)


def train_side_by_side(configs: dict, out_dir: str, final_episodes: int) -> tuple[dict, dict]:
    """Runs `_train_and_evaluate` for each method of `configs` ({method: LoopConfig}) at once, each
    in its own spawned process (one run keeps about 1.7 of 2 cores busy; two Orbax checkpointers in
    one process collide). If one fails, stops the others and raises; Ctrl-C or a SIGTERM to this
    process stops them too. Returns ({method: evaluation rows}, {method: final evaluation}), read
    back from out_dir/<method>/."""
    from multiprocessing.connection import wait

    from activetouch.plots import read_metrics

    context = multiprocessing.get_context("spawn")  # a forked child would inherit XLA's threads and locks
    procs = {m: context.Process(target=_train_and_evaluate, args=(m, c, out_dir, final_episodes), name=f"demo-{m}")
             for m, c in configs.items()}
    in_main_thread = threading.current_thread() is threading.main_thread()
    if in_main_thread:  # a SIGTERM to this process stops the children too (below), as Ctrl-C does
        previous = signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    try:
        for proc in procs.values():
            proc.start()
        pending = dict(procs)
        while pending:
            wait([proc.sentinel for proc in pending.values()])
            for method, proc in list(pending.items()):
                if proc.exitcode is None:
                    continue
                del pending[method]
                if proc.exitcode != 0:
                    raise RuntimeError(f"demo: the {method} run failed (exit code {proc.exitcode}; its error is above)")
    finally:
        for proc in procs.values():
            if proc.is_alive():
                proc.terminate()
            if proc.pid is not None:
                proc.join()
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous)

    def final(method):
        with open(os.path.join(out_dir, method, "final.json")) as f:
            return json.load(f)

    return {m: read_metrics(os.path.join(out_dir, m)) for m in configs}, {m: final(m) for m in configs}


def main(seed: int = 0, out_dir: str = "runs/demo", final_episodes: int = 100,
         config_overrides: tuple[str, ...] = (), **overrides) -> dict:
    """The demo; `config_overrides`: `key=value` overrides of demo_config (the CLI's --config),
    `overrides`: LoopConfig fields; both apply to both methods, which train side by side
    (train_side_by_side), each as deterministic as alone."""
    from activetouch.loop_config import apply_overrides

    t_start = time.perf_counter()
    shutil.rmtree(out_dir, ignore_errors=True)
    configs = {m: dataclasses.replace(apply_overrides(demo_config(m, seed), list(config_overrides)), **overrides)
               for m in ("mpc", "random")}  # a bad override fails here, before anything compiles
    print("activetouch demo: height task, learned EKF + information-gathering MPC vs random policy + estimator, "
          "trained side by side")
    results, finals = train_side_by_side(configs, out_dir, final_episodes)
    print()
    print(_table(results))
    last = {m: rows[-1]["mae"] for m, rows in results.items()}
    print(f"last evaluation (10 episodes): mpc {last['mpc']:.4f} m, random + estimator {last['random']:.4f} m")
    print(_final_line(finals))
    from activetouch import plots

    fig_curve = os.path.join(out_dir, "mae_vs_env_steps.png")
    plots.plot_mae_curves([os.path.join(out_dir, m) for m in results], fig_curve, ("mae", "contact_rate"))
    fig_episode = os.path.join(out_dir, "episode_belief.png")
    npz = plots.latest_episode_file(os.path.join(out_dir, "mpc"))
    plots.plot_episode_belief([npz, plots.latest_episode_file(os.path.join(out_dir, "random"))], fig_episode,
                              labels=["mpc", "random + estimator"])
    print(f"wrote {fig_curve} and {fig_episode}")
    from activetouch.render import render_episode_strip

    message = render_episode_strip(npz, os.path.join(out_dir, "episode_frames.png"))
    print(message)
    print(f"demo finished in {time.perf_counter() - t_start:.0f} s")
    return {"final": finals, "rows": results}
