"""The schema of DIR/metrics.jsonl: one JSON object per evaluation, appended in order.

Required keys (checked on every write):
  env_steps int       env steps of training collected before this evaluation
  mae float|None      mean |final property estimate - truth| over the finite evaluation episodes
                      (physical units: kg, m); None when every episode was non-finite
  mae_std float|None  std of that absolute error over the episodes
  wall_s float        wall time of the run so far (s), summed over the processes that resumed it
  task, method str; seed int
Other keys written by activetouch.loop: iteration, evaluation (0-based index), mae_curve
(MAE at every step of the episode, f[T+1]), nll (mean -log N(truth | final mean, sigma),
physical units), eval_nan_episodes, collect_nan_episodes (this iteration),
collect_nan_episodes_total, train_loss (mean over the iteration's steps), train_skipped (total
non-finite train steps skipped), buffer_episodes, backend, and the wall seconds of the
iteration's phases: collect_s, train_s, refresh_s, eval_s (this evaluation).
Behaviour metrics: contact_rate (fraction of the evaluation episodes with the task's informative
contact, `Task.informative_contact`; None where the task defines none), final_sigma (mean final
property sigma, physical units), coverage_2sigma (calibration: the fraction of episodes whose
final |estimate - truth| <= 2 final sigma; 0.954 for a calibrated Gaussian, lower when the
filter is overconfident), collect_contact_rate (the same rate over this iteration's
training episodes; None on the row before training) and collect_method (the controller that
collected them: the run's method, LoopConfig.explore_method ("random" by default) during
LoopConfig.explore_steps, "mpc+random" (or "mpc+hand") with LoopConfig.explore_episodes).
NaN rule: episodes with a NaN/inf anywhere are counted in *_nan_episodes and excluded from
mae/mae_std/mae_curve/nll and from training.
"""

from __future__ import annotations

import math

import numpy as np

REQUIRED = {"env_steps": int, "mae": (float, type(None)), "mae_std": (float, type(None)), "wall_s": (float, int),
            "task": str, "method": str, "seed": int}
# Compared between an interrupted-and-resumed run and an uninterrupted one (all but timing).
NONDETERMINISTIC = ("wall_s", "collect_s", "train_s", "refresh_s", "eval_s")


def validate_row(row: dict) -> dict:
    """Raises ValueError naming the first missing or mistyped required key; returns row."""
    for key, kind in REQUIRED.items():
        if key not in row:
            raise ValueError(f"metrics row lacks {key!r}")
        if not isinstance(row[key], kind) or isinstance(row[key], bool):
            raise ValueError(f"metrics row {key!r} has type {type(row[key]).__name__}")
    for key in ("mae", "mae_std"):
        if row[key] is not None and not math.isfinite(row[key]):
            raise ValueError(f"metrics row {key!r} is {row[key]} (non-finite values must be None and counted)")
    return row


def comparable(row: dict) -> dict:
    """The row without its timing fields (for exact-resume comparisons)."""
    return {k: v for k, v in row.items() if k not in NONDETERMINISTIC}


def contact_rate(episodes, rows=None) -> float | None:
    """Fraction of episodes (of `rows`, default all) with the informative contact; None if the
    task defines none or no row is given."""
    return informative_fraction(episodes.informative, rows)


def informative_fraction(informative, rows=None) -> float | None:
    """Mean of informative bool[N] (over `rows`, default all); None if it is None or no row is given."""
    if informative is None:
        return None
    hits = np.asarray(informative) if rows is None else np.asarray(informative)[rows]
    return float(np.mean(hits)) if hits.size else None


def summarise(estimate, sigma, truth, finite=None, informative=None) -> tuple[dict, dict]:
    """The evaluation metrics of every method (the loop's controllers and TD3), NaN episodes
    counted, never averaged.

    estimate, sigma f[N, T+1]: the property's mean and std (physical units) after each step's
    observation, t = 0..T; the last column is the estimate after the episode's final observation.
    truth f[N]; finite bool[N] (default all): the episode's own finiteness (env, filter), to which
    finite, positive estimates and sigmas are added; informative bool[N] or None (Task.informative_contact).
    Row: mae, mae_std (|last estimate - truth|), mae_curve f[T+1], nll (-log N(truth | last
    estimate, last sigma)), final_sigma, coverage_2sigma (fraction with |last error| <= 2 last
    sigma), contact_rate (over the finite episodes; None without
    `informative`), eval_nan_episodes. Per episode: estimate, sigma (the last), truth, finite."""
    mean, std = np.asarray(estimate, np.float64), np.asarray(sigma, np.float64)
    truth = np.asarray(truth, np.float64)
    ok = np.ones(truth.shape, bool) if finite is None else np.asarray(finite, bool)
    ok = ok & np.isfinite(truth) & np.isfinite(mean).all(1) & np.isfinite(std).all(1) & (std > 0).all(1)
    err = np.abs(mean - truth[:, None])
    with np.errstate(invalid="ignore", divide="ignore"):
        nll = 0.5 * ((mean[:, -1] - truth) / std[:, -1]) ** 2 + np.log(std[:, -1]) + 0.5 * math.log(2 * math.pi)
    g = ok.nonzero()[0]
    row = {
        "mae": float(err[g, -1].mean()) if g.size else None,
        "mae_std": float(err[g, -1].std()) if g.size else None,
        "mae_curve": err[g].mean(0).round(6).tolist() if g.size else None,
        "nll": float(nll[g].mean()) if g.size else None,
        "final_sigma": float(std[g, -1].mean()) if g.size else None,
        "coverage_2sigma": float((err[g, -1] <= 2 * std[g, -1]).mean()) if g.size else None,
        "contact_rate": informative_fraction(informative, g),
        "eval_nan_episodes": int((~ok).sum()),
    }
    return row, {"estimate": mean[:, -1], "sigma": std[:, -1], "truth": truth, "finite": ok}


def evaluate_episodes(params, episodes) -> tuple[dict, dict, tuple]:
    """`summarise` of the loop's evaluation episodes (activetouch.collect.Episodes) under the
    filter's beliefs; also returns the property's (mean, std) f[N, T+1] (physical units)."""
    import jax.numpy as jnp

    from activetouch import filter as F

    mean, std = F.property_mean_std(params, F.Belief(jnp.asarray(episodes.mean), jnp.asarray(episodes.cov)))
    mean, std = np.asarray(mean, np.float64), np.asarray(std, np.float64)
    row, per_episode = summarise(mean, std, episodes.prop, episodes.finite, episodes.informative)
    return row, per_episode, (mean, std)
