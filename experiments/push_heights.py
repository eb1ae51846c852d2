"""Where the toppling finger pushes, and where that makes a run's estimate better or worse.

Restores each RUN_DIR's newest checkpoint (toppling runs of `make sweep` or experiments/ablate.py),
runs the sweep's final evaluation (100 fresh episodes whose properties depend only on the seed:
`activetouch.demo.final_evaluation`), and reads per episode what the finger did to the object
(`envs_mjx.tasks.toppling.pushes`): whether it tipped, and the heights of its pushes (env steps
in which the object moved over 1 mm) below and above the true threshold h*. A push just below h*
(the object slides) and one just above (it tips) bracket h*; the closer both are, the more an
episode can tell. Prints, per run and per quartile of the true h* (the same episodes for runs of
one seed), the MAE, the tipped and pushed-below/-above shares, the median gaps h* - (highest push
below) and (lowest push above) - h* in mm, and the median count of push steps.

    python experiments/push_heights.py runs/ablate/toppling_mpc_seed0_sweep runs/ablate/toppling_random_seed0_sweep

With --out FILE, also writes one JSON line per run with each episode's truth, estimate, tipped,
highest push below and lowest push above (m; null where there was none) and push steps.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from activetouch.demo import final_evaluation
from activetouch.loop import Run


def episode_pushes(collected, model) -> dict[str, np.ndarray]:
    """Per episode: tipped bool[B], below / above f[B] (the highest push height under h*, the
    lowest over it, m; nan where none) and steps int[B] (push steps), from `collect.Episodes`."""
    from envs_mjx.tasks.toppling import pushes

    tipped, moved, height = pushes(model, collected.tip, collected.qpos)
    h = np.asarray(collected.prop, np.float64)[:, None]
    below = np.where(moved & (height < h), height, -np.inf).max(axis=1)
    above = np.where(moved & (height > h), height, np.inf).min(axis=1)
    return {"tipped": tipped, "below": np.where(np.isfinite(below), below, np.nan),
            "above": np.where(np.isfinite(above), above, np.nan), "steps": moved.sum(axis=1)}


def quartile_rows(name: str, truth, estimate, p: dict) -> list[str]:
    """Markdown rows, one per quartile of the true threshold `truth` f[B] (m)."""
    edges = np.quantile(truth, [0, 0.25, 0.5, 0.75, 1])
    which = np.clip(np.searchsorted(edges, truth, side="right") - 1, 0, 3)
    mm = lambda x: f"{np.nanmedian(x) * 1000:.0f}" if np.isfinite(x).any() else "-"  # noqa: E731
    rows = []
    for q in range(4):
        i = which == q
        rows.append(f"| {name} | {edges[q]:.3f}-{edges[q + 1]:.3f} | {np.nanmean(np.abs(estimate[i] - truth[i])):.4f} "
                    f"| {p['tipped'][i].mean():.0%} | {np.isfinite(p['below'][i]).mean():.0%} / "
                    f"{np.isfinite(p['above'][i]).mean():.0%} | {mm(truth[i] - p['below'][i])} "
                    f"| {mm(p['above'][i] - truth[i])} | {np.median(p['steps'][i]):.0f} |")
    return rows


def unusable(run_dirs: list[str]) -> str | None:
    """Why the first of `run_dirs` cannot be read (no checkpoints, or not a toppling run), from
    its newest checkpoint's config alone (nothing compiled); None when all can."""
    from activetouch.checkpoint import RunCheckpointer, holds_checkpoint

    for run_dir in run_dirs:
        if not holds_checkpoint(run_dir):
            return f"{run_dir} holds no checkpoints"
        ckpt = RunCheckpointer(os.path.join(run_dir, "checkpoints"))
        try:
            task = ckpt.restore_meta()["config"]["task"]
        finally:
            ckpt.close()
        if task != "toppling":
            return f"{run_dir} is a {task} run; push heights are the toppling task's"
    return None


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dirs", nargs="+")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--out", help="also write one JSON line per run with the per-episode pushes")
    args = p.parse_args(argv)
    if (reason := unusable(args.run_dirs)) is not None:  # every run checked before any is evaluated
        p.error(reason)
    import envs_mjx

    table = ["| run | true h* (m) | MAE (m) | tipped | pushed below / above h* | h* - highest below (mm) "
             "| lowest above - h* (mm) | push steps |", "|---|---|---|---|---|---|---|---|"]
    lines = []
    for run_dir in args.run_dirs:
        run = Run.resume(run_dir)
        try:
            summary, collected, per_episode = final_evaluation(run, args.episodes, return_episodes=True)
            env = envs_mjx.make("toppling", backend="c", batch=1, **run.config.env_overrides())
            try:
                pushed = episode_pushes(collected, env.world.model)
            finally:
                env.close()
        finally:
            run.close()
        truth = np.asarray(per_episode["truth"], np.float64)
        estimate = np.where(per_episode["finite"], per_episode["estimate"], np.nan)
        name = f"{run.config.method} seed {run.config.seed}"
        table += quartile_rows(name, truth, estimate, pushed)
        nan_to_none = lambda x: [None if np.isnan(v) else float(v) for v in x]  # noqa: E731
        lines.append({"run": run_dir, "method": run.config.method, "seed": run.config.seed, "mae": summary["mae"],
                      "truth": summary["truth"], "estimate": summary["estimate"],
                      "tipped": pushed["tipped"].tolist(), "below": nan_to_none(pushed["below"]),
                      "above": nan_to_none(pushed["above"]), "steps": pushed["steps"].tolist()})
    print("\n".join(table))
    if args.out:
        with open(args.out, "w") as f:
            f.writelines(json.dumps(line) + "\n" for line in lines)


if __name__ == "__main__":
    main()
