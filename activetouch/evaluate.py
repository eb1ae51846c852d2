"""`activetouch eval DIR`: restore a run's checkpoint on the CPU and run the evaluation protocol.

The arrays are restored with an explicit CPU sharding (activetouch.checkpoint.cpu_sharding),
whatever device wrote them, and the controller, filter and (C-MuJoCo by default) physics run
jit-compiled on the CPU. Prints per-episode final estimate, truth and sigma, and the MAE.
"""

from __future__ import annotations

import dataclasses

import numpy as np


def evaluate_checkpoint(run_dir: str, step: int | None = None, backend: str | None = "c",
                        episodes: int | None = None) -> tuple[dict, dict]:
    """(metrics row, per-episode dict of estimate/sigma/truth/finite arrays) of a checkpoint.

    backend: physics used for the evaluation ("c" default: fast on a CPU; None = the run's own).
    episodes: evaluation episodes (default: the run's eval_episodes). The evaluation key is the
    run's key for its env-step count, so the episodes are those the run itself evaluated there."""
    import jax

    from activetouch.checkpoint import cpu_sharding, restore_run
    from activetouch.loop import Counters, Run

    with jax.default_device(jax.devices("cpu")[0]):
        config, state, buffer, meta = restore_run(f"{run_dir}/checkpoints", step=step, sharding=cpu_sharding(),
                                                  with_buffer=False)
        changes = {}
        if backend is not None:
            changes["backend"] = backend
        if episodes is not None:
            changes["eval_episodes"] = episodes
        config = dataclasses.replace(config, **changes)
        run = Run(config, run_dir, state, buffer, Counters(**meta["counters"]), np.asarray(meta["rest_obs"]))
        try:
            row, per_episode = run.evaluate(save_episodes=False)
        finally:
            run.close()
    row = dict(row, env_steps=run.counters.env_steps, task=config.task, method=config.method, seed=config.seed)
    return row, per_episode


def format_report(row: dict, per_episode: dict, unit: str = "") -> str:
    lines = [f"{'episode':>7} {'estimate':>10} {'truth':>10} {'sigma':>10} {'abs err':>10}"]
    for i, (m, t, s, ok) in enumerate(zip(per_episode["estimate"], per_episode["truth"], per_episode["sigma"],
                                          per_episode["finite"])):
        flag = "" if ok else "  (non-finite: excluded)"
        lines.append(f"{i:>7} {m:>10.4f} {t:>10.4f} {s:>10.4f} {abs(m - t):>10.4f}{flag}")
    mae = "n/a" if row["mae"] is None else f"{row['mae']:.4f} +- {row['mae_std']:.4f}{unit}"
    nll = "n/a" if row["nll"] is None else f"{row['nll']:.3f}"
    lines.append(f"task {row['task']}, method {row['method']}, seed {row['seed']}, after {row['env_steps']} env "
                 f"steps: MAE {mae}, NLL {nll}, non-finite episodes {row['eval_nan_episodes']}")
    return "\n".join(lines)
