"""Does the estimator find the property without touching? Its sigma with a still finger.

    python experiments/free_space_sigma.py RUN_DIR [RUN_DIR ...] [--episodes 50] [--seed 77]

Each run's final model (its inference weights) filters `--episodes` fresh episodes of three
motions under the run's own config: a still finger (a zero action at every step: the servo holds
the start pose, which touches nothing), random waypoints and the hand-engineered policy. A
still finger tells nothing about the property, so a calibrated filter ends those episodes near
the prior's sigma; one whose sigma falls there draws information from its own model, and a
planner that minimises the sum of log sigma can lower its cost without touching. One Markdown row
per (run, motion): MAE +- SE and mean final sigma (the task's units), the final sigma over the
prior's, the 2-sigma coverage (0.954 calibrated) and the informative-contact rate; random
waypoints' episodes also split by whether they made the informative contact (when some did and
some did not), the same question without leaving the training data's motions; and the property
information the filter's updates draw per step (nats, 1/2 log of the property's variance before
over after the update), averaged over the steps whose wrist force is within the run's
`train.loss.free_space_force_n` of rest ("no force") and over the others ("force"): where a
still finger's or a free reach's sigma falls, and whether `train.loss.free_space_weight` stops it.
The last column is the share of the steps without force after which the model, at the filtered
mean, predicts a wrist force at least `model.property_gate_force_n` from rest (the free-space
threshold where the run has no gate): where the gate lets the property act although nothing was
touched.
"""

from __future__ import annotations

import argparse
import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np

from activetouch.checkpoint import holds_checkpoint
from activetouch.collect import Collector
from activetouch.controllers import Controller
from activetouch import models
from activetouch.features import is_free_space
from activetouch.loop import Run
from activetouch.metrics import evaluate_episodes, summarise

MOTIONS = ("still", "random", "hand")


def still_controller() -> Controller:
    """A zero action at every step; no memory."""
    return Controller(lambda batch: jnp.zeros((batch, 0), jnp.float32),
                      lambda params, belief, obs_input, carry, key: (jnp.zeros(3, jnp.float32), carry))


def update_information(cov, property_eps: float) -> np.ndarray:
    """f[B, T] nats per update: 1/2 log((P_t^mm + eps^2) / P_{t+1}^mm) from the episodes' beliefs
    cov f[B, T+1, n+1, n+1] (the belief before each action and after the last observation; the
    time update adds only property_eps^2 to the property's variance)."""
    p = np.asarray(cov[:, :, -1, -1], np.float64)
    return 0.5 * np.log((p[:, :-1] + property_eps**2) / p[:, 1:])


def information_split(info, free) -> dict:
    """{"nats_free", "nats_force"}: the mean of info f[B, T] over the steps where free bool[B, T]
    holds and over the others (NaN where there are none)."""
    info, free = np.asarray(info), np.asarray(free, bool)
    return {"nats_free": float(info[free].mean()) if free.any() else float("nan"),
            "nats_force": float(info[~free].mean()) if (~free).any() else float("nan")}


def predicted_force_where_none(params, mean, free, force_n: float) -> float:
    """The share of the steps without force (free bool[B, T]: step t's reading) after which the
    model predicts a wrist force change >= force_n (N) at the filtered mean (mean f[B, T+1, n+1],
    the beliefs of an episode, mean[:, t + 1] the one after step t's reading); NaN where no step
    was free."""
    n = params.config.latent_dim
    latent = jnp.asarray(mean[:, 1:, :n], jnp.float32)
    touching = np.asarray(jax.vmap(jax.vmap(lambda s: ~is_free_space(models.observe(params, s), force_n)))(latent))
    free = np.asarray(free, bool)
    return float(touching[free].mean()) if free.any() else float("nan")


def motion_rows(run: Run, motion: str, episodes: int, seed: int) -> list[tuple[str, dict]]:
    """The final model of `run` filtering `episodes` fresh episodes of `motion` (one of MOTIONS;
    the same key for every motion, so the same properties): [(label, row)], the motion's row and,
    for random waypoints with and without the informative contact, one row for each part."""
    config = dataclasses.replace(run.config, method="random" if motion == "still" else motion, twins=False).resolved()
    collector = Collector(config, episodes, run.rest_obs, still_controller() if motion == "still" else None)
    try:
        params = run.state.inference_params
        collected = collector(params, jax.random.key(seed))
    finally:
        collector.close()
    row, per_episode, (mean, std) = evaluate_episodes(params, collected)
    bad = row["eval_nan_episodes"]
    if bad:
        raise FloatingPointError(f"{bad} of {episodes} {motion} episodes are NaN/inf")
    parts = [(motion, row, np.ones(episodes, bool))]
    if motion == "random":
        parts += contact_parts(mean, std, per_episode["truth"], collected.informative)
    prior = float(std[:, 0].mean())
    info = update_information(collected.cov, config.model.property_eps)
    free = np.asarray(is_free_space(collected.obs, config.train.loss.free_space_force_n))
    gate_n = config.model.property_gate_force_n
    gate_n = config.train.loss.free_space_force_n if gate_n is None else gate_n
    return [(label, part | information_split(info[rows], free[rows])
             | {"predicted_force_where_none": predicted_force_where_none(params, np.asarray(collected.mean)[rows],
                                                                         free[rows], gate_n)}
             | {"prior_sigma": prior, "episodes": int(rows.sum()), "truth": per_episode["truth"][rows].tolist()})
            for label, part, rows in parts]


def contact_parts(mean, std, truth, informative) -> list[tuple[str, dict, np.ndarray]]:
    """Random waypoints' episodes with and without the informative contact: [(label, row of
    metrics.summarise, rows bool[N])] for mean, std f[N, T+1], truth f[N], informative bool[N] or
    None; empty when every episode or none made the contact (or the task defines none)."""
    if informative is None or not 0 < np.sum(informative) < len(informative):
        return []
    informative = np.asarray(informative, bool)
    return [(label, summarise(mean[rows], std[rows], truth[rows], None, informative[rows])[0], rows)
            for label, rows in (("random, informative contact", informative),
                                ("random, no informative contact", ~informative))]


def markdown_row(name: str, motion: str, row: dict) -> str:
    """One table row of a motion_rows row: MAE +- SE and final sigma (the task's units), the final
    sigma over the prior's, the 2-sigma coverage, the informative-contact rate, the nats per
    update without and with force and the share of steps without force after which the model
    predicts one ("-" where no step had it)."""
    contact = "-" if row["contact_rate"] is None else f"{row['contact_rate']:.0%}"
    nats = [("-" if np.isnan(row[k]) else f"{row[k]:.4f}") for k in ("nats_free", "nats_force")]
    phantom = "-" if np.isnan(row["predicted_force_where_none"]) else f"{row['predicted_force_where_none']:.0%}"
    return (f"| {name} | {motion} | {row['mae']:.4f} +- {row['mae_std'] / np.sqrt(row['episodes']):.4f} "
            f"| {row['final_sigma']:.4f} | {row['final_sigma'] / row['prior_sigma']:.2f} "
            f"| {row['coverage_2sigma']:.2f} | {contact} | {nats[0]} | {nats[1]} | {phantom} |")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dirs", nargs="+")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=77, help="key of the collected episodes")
    args = p.parse_args(argv)
    for d in args.run_dirs:  # every directory checked before any run is evaluated
        if not holds_checkpoint(d):
            p.error(f"{d} holds no checkpoints (not a run directory)")
    if args.episodes < 2:
        p.error(f"--episodes must be >= 2, got {args.episodes}")
    print("| run | motion | MAE +- SE | final sigma | sigma / prior's | 2-sigma coverage | informative contact "
          "| nats per step, no force | nats per step, force | force predicted where none |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for d in args.run_dirs:
        run = Run.resume(d)
        try:
            for motion in MOTIONS:
                for label, row in motion_rows(run, motion, args.episodes, args.seed):
                    print(markdown_row(os.path.basename(os.path.normpath(d)), label, row), flush=True)
        finally:
            run.close()


if __name__ == "__main__":
    main()
