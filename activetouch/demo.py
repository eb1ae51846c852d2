"""`make demo`: the paper's method end to end on a 2-core CPU in minutes (height task).

Trains the learned EKF + information-gathering MPC from scratch (C-MuJoCo backend, a CPU-sized
config: `demo_config()`), and, in the same run, the random-policy + estimator baseline with the
same budget and the same evaluation episodes. Prints the MAE per evaluation of both (10 episodes,
the paper's protocol), then a final evaluation of both on `final_episodes` (default 100) fresh
episodes, the same properties for both, with standard errors: the verdict "mpc below random"
uses it, because 10 episodes cannot separate MAEs a few millimetres apart. Writes metrics.jsonl
per run, the MAE-vs-env-steps figure and the final episode's belief figure (and a frame strip
where an OpenGL backend is available) under `out_dir`.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import time

from activetouch.config import ModelConfig, TrainConfig
from activetouch.loop import LoopConfig
from activetouch.mpc import PlanConfig


def demo_config(method: str = "mpc", seed: int = 0) -> LoopConfig:
    """The CPU-sized height-task config (every value here is a choice for speed, not the paper's)."""
    return LoopConfig(
        task="height",
        method=method,
        backend="c",
        steps=16_000,
        seed=seed,
        batch=16,
        eval_every=1_600,
        eval_episodes=10,
        train_steps=100,
        buffer_episodes=320,
        # A box centred on the block (block top x 0.51-0.59 m, y +-0.04 m; the tip starts at
        # x 0.45 m, z 0.20 m) keeps the random-walk candidates (and the random baseline) near the
        # object, so that early random motions touch something within the CPU budget. It says
        # neither where nor how to touch: the same box is used by the random baseline.
        workspace_low_m=(0.45, -0.08, 0.0),
        workspace_high_m=(0.65, 0.08, 0.20),
        # The plan reuses its previous best sequence (shifted) as one candidate (beyond the paper),
        # so that plans stay consistent long enough to reach the object from the start pose.
        warm_start=True,
        model=ModelConfig(latent_dim=16, hidden_dim=32, n_layers=2),
        train=TrainConfig(batch_size=32, seq_len=10, refresh_chunk=320),
        # H = 20 steps (1 s; the paper gives no horizon): with H = 12 the plans touched the block's
        # top less often than random motions did and did not beat random beyond noise
        # (`python experiments/demo_horizon.py`, README "The demo").
        plan=PlanConfig(num_candidates=64, horizon=20),
    )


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


def _final_line(finals: dict) -> str:
    m, r = finals["mpc"], finals["random"]
    gap = (r["mae"] - m["mae"]) / (m["mae_se"] ** 2 + r["mae_se"] ** 2) ** 0.5
    verdict = "below" if m["mae"] < r["mae"] else "NOT below"
    nan = sum(f["eval_nan_episodes"] for f in finals.values())
    return (f"final evaluation, {m['episodes']} fresh episodes each: mpc {m['mae']:.4f} +- {m['mae_se']:.4f} m, "
            f"random + estimator {r['mae']:.4f} +- {r['mae_se']:.4f} m (mean +- standard error) -> mpc is "
            f"{verdict} random ({gap:+.1f} standard errors){f'; {nan} non-finite episodes left out' if nan else ''}")


def final_evaluation(run, episodes: int, return_episodes: bool = False):
    """MAE (physical units) of `run`'s current estimator and controller on `episodes` episodes drawn
    from a key that depends only on the seed (the same properties for every method): a dict with
    mae, mae_std, mae_se (standard error of the mean), eval_nan_episodes, episodes; with
    return_episodes, also the collected `loop.Episodes`."""
    import jax

    from activetouch.loop import Collector, evaluate_episodes

    config = run.config
    collector = Collector(config, episodes, run.rest_obs)
    try:
        with jax.default_matmul_precision(config.matmul_precision):
            key = jax.random.fold_in(jax.random.key(config.seed + 2_000_003), 0)
            collected = collector(run.state.params, key)
            row, _, _ = evaluate_episodes(run.state.params, collected)
    finally:
        collector.close()
    ok = episodes - row["eval_nan_episodes"]
    se = row["mae_std"] / ok ** 0.5 if ok > 1 else float("nan")
    summary = {"mae": row["mae"], "mae_std": row["mae_std"], "mae_se": se,
               "eval_nan_episodes": row["eval_nan_episodes"], "episodes": episodes}
    return (summary, collected) if return_episodes else summary


def main(seed: int = 0, out_dir: str = "runs/demo", final_episodes: int = 100, **overrides) -> dict:
    from activetouch.loop import Run

    t_start = time.perf_counter()
    shutil.rmtree(out_dir, ignore_errors=True)
    results, finals = {}, {}
    print("activetouch demo: height task, learned EKF + information-gathering MPC vs random policy + estimator")
    for method in ("mpc", "random"):
        config = dataclasses.replace(demo_config(method, seed), **overrides)
        print(f"[{method}] training {config.steps} env steps ({config.iterations} iterations of {config.batch} "
              f"episodes x {config.horizon} steps), evaluating every {config.eval_every} env steps")
        run = Run.create(config, os.path.join(out_dir, method))

        def show(r, method=method):
            print(f"[{method}] env_steps {r['env_steps']:6d}  MAE {r['mae']:.4f} m +- {r['mae_std']:.4f}  "
                  f"NLL {r['nll']:.2f}  wall {r['wall_s']:.0f} s", flush=True)

        results[method] = run.train(progress=False, on_row=show)
        finals[method] = final_evaluation(run, final_episodes)
        run.close()
    print()
    print(_table(results))
    last = {m: rows[-1]["mae"] for m, rows in results.items()}
    print(f"last evaluation (10 episodes): mpc {last['mpc']:.4f} m, random + estimator {last['random']:.4f} m")
    print(_final_line(finals))
    from activetouch import plots

    fig_curve = os.path.join(out_dir, "mae_vs_env_steps.png")
    plots.plot_mae_curves([os.path.join(out_dir, m) for m in results], fig_curve)
    fig_episode = os.path.join(out_dir, "episode_belief.png")
    npz = plots.latest_episode_file(os.path.join(out_dir, "mpc"))
    plots.plot_episode_belief(npz, fig_episode)
    print(f"wrote {fig_curve} and {fig_episode}")
    from activetouch.render import render_episode_strip

    message = render_episode_strip(npz, os.path.join(out_dir, "episode_frames.png"))
    print(message)
    print(f"demo finished in {time.perf_counter() - t_start:.0f} s")
    return {"final": finals, "rows": results}
