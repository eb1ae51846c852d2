"""`make demo`: the paper's method end to end on a 2-core CPU in minutes (height task).

Trains the learned EKF + information-gathering MPC from scratch (C-MuJoCo backend, a CPU-sized
config: `demo_config()`), and, in the same run, the random-policy + estimator baseline with the
same budget and the same evaluation episodes. Prints the MAE per evaluation of both, writes
metrics.jsonl per run, the MAE-vs-env-steps figure and the final episode's belief figure (and a
frame strip where an OpenGL backend is available) under `out_dir`.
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
        # The plan reuses its previous best sequence (shifted) as one candidate (beyond the paper):
        # with H = 12 steps (0.6 s, ~15 cm of travel) plans stay consistent long enough to reach the
        # object from the start pose.
        warm_start=True,
        model=ModelConfig(latent_dim=16, hidden_dim=32, n_layers=2),
        train=TrainConfig(batch_size=32, seq_len=10, refresh_chunk=320),
        plan=PlanConfig(num_candidates=64, horizon=12),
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


def main(seed: int = 0, out_dir: str = "runs/demo", **overrides) -> dict:
    from activetouch.loop import Run

    t_start = time.perf_counter()
    shutil.rmtree(out_dir, ignore_errors=True)
    results = {}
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
        run.close()
    print()
    print(_table(results))
    final = {m: rows[-1]["mae"] for m, rows in results.items()}
    verdict = "below" if final["mpc"] < final["random"] else "NOT below"
    print(f"final MAE: mpc {final['mpc']:.4f} m, random + estimator {final['random']:.4f} m -> mpc is {verdict} random")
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
    return {"final_mae": final, "rows": results}
