"""Figures (matplotlib, PNG): MAE (and the behaviour metrics: informative-contact rate, final
sigma) vs env steps with a band over seeds (paper Fig. 3) and evaluation episodes side by side:
the property belief, mean +- sigma over time against the truth (Figs. 4-5), and the fingertip's
path."""

from __future__ import annotations

import glob
import json
import os
from collections import defaultdict
from collections.abc import Sequence

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def read_metrics(run_dir: str) -> list[dict]:
    """Rows of run_dir/metrics.jsonl (see activetouch.metrics for the schema)."""
    path = os.path.join(run_dir, "metrics.jsonl")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no metrics.jsonl in {run_dir}")
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


METRIC_LABELS = {
    "mae": "MAE of the final estimate",
    "contact_rate": "informative-contact rate",
    "final_sigma": "mean final sigma",
    "coverage_2sigma": "fraction of final errors within 2 sigma",
}


def metric_bands(rows_per_run: list[list[dict]], metric: str = "mae") -> dict:
    """{(task, method): (env_steps f[S], mean f[S], low f[S], high f[S], n_seeds)}: per env step,
    mean and min-max over the runs (seeds) that evaluated there; rows whose `metric` is None or
    missing are skipped."""
    grouped = defaultdict(lambda: defaultdict(list))
    for rows in rows_per_run:
        for r in rows:
            if r.get(metric) is not None:
                grouped[(r["task"], r["method"])][r["env_steps"]].append(r[metric])
    out = {}
    for k, by_step in grouped.items():
        steps = np.array(sorted(by_step))
        vals = [np.asarray(by_step[s]) for s in steps]
        out[k] = (steps, np.array([v.mean() for v in vals]), np.array([v.min() for v in vals]),
                  np.array([v.max() for v in vals]), max(len(v) for v in vals))
    return out


def mae_bands(rows_per_run: list[list[dict]]) -> dict:
    """`metric_bands` of the MAE."""
    return metric_bands(rows_per_run, "mae")


def plot_mae_curves(run_dirs: list[str], out_png: str, metrics: tuple[str, ...] = ("mae",)) -> str:
    """One column per task, one row per metric (`METRIC_LABELS`; metrics no run reports are left
    out): the metric vs env steps, a line per method (mean over seeds) with a min-max band over
    seeds."""
    unknown = [m for m in metrics if m not in METRIC_LABELS]
    if unknown:
        raise ValueError(f"unknown metric(s) {unknown}; valid: {', '.join(METRIC_LABELS)}")
    plt = _pyplot()
    rows = [read_metrics(d) for d in run_dirs]
    if not mae_bands(rows):
        raise ValueError(f"no evaluations with a finite MAE in {run_dirs}")
    panels = [(m, metric_bands(rows, m)) for m in metrics]
    panels = [(m, b) for m, b in panels if b]
    tasks = sorted({t for _, bands in panels for t, _ in bands})
    fig, axes = plt.subplots(len(panels), len(tasks), figsize=(5 * len(tasks), 3.6 * len(panels)), squeeze=False)
    for row, (metric, bands) in zip(axes, panels):
        for ax, task in zip(row, tasks):
            for (t, method), (steps, mean, low, high, n) in sorted(bands.items()):
                if t != task:
                    continue
                line, = ax.plot(steps, mean, marker="o", ms=3, label=f"{method} ({n} seed{'s' if n > 1 else ''})")
                ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.2)
            ax.set_title(task)
            ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:g}k" if x else "0")
            ax.set_xlabel("env steps")
            ax.set_ylabel(METRIC_LABELS[metric])
            ax.grid(alpha=0.3)
            ax.legend()
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out_png)), exist_ok=True)
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    return out_png


def latest_episode_file(run_dir: str) -> str:
    """The newest evaluation's episodes file, run_dir/episodes/eval_*.npz."""
    files = sorted(glob.glob(os.path.join(run_dir, "episodes", "eval_*.npz")))
    if not files:
        raise FileNotFoundError(f"no evaluation episodes in {run_dir}/episodes")
    return files[-1]


def plot_episode_belief(npz_paths: str | Sequence[str], out_png: str, episode: int = 0,
                        labels: Sequence[str] | None = None) -> str:
    """One evaluation episode per file, side by side (one column each): the property belief's
    mean +- sigma (physical units) over the steps with the truth, and the fingertip's x, y, z (m)
    below it. `labels` name the columns (default: each file's run directory)."""
    paths = [npz_paths] if isinstance(npz_paths, str) else list(npz_paths)
    labels = list(labels) if labels is not None else [_run_name(p) for p in paths]
    if len(labels) != len(paths):
        raise ValueError(f"labels: {len(labels)} names for {len(paths)} episode files")
    plt = _pyplot()
    fig, axes = plt.subplots(2, len(paths), figsize=(6 * len(paths), 5), sharex="col", squeeze=False,
                             gridspec_kw={"height_ratios": [2, 1]})
    for col, (path, label) in enumerate(zip(paths, labels)):
        with np.load(path) as d:  # each array read once
            truths, task, env_steps = d["truth"], str(d["task"]), int(d["env_steps"])
            if not 0 <= episode < truths.shape[0]:
                raise ValueError(f"episode {episode}: {path} holds {truths.shape[0]} episodes")
            mean, std, tip = d["property_mean"][episode], d["property_std"][episode], d["tip"][episode]
        truth = float(truths[episode])
        t = np.arange(mean.shape[0])
        ax, ax2 = axes[0, col], axes[1, col]
        ax.plot(t, mean, color="C0", label="estimate (mean)")
        ax.fill_between(t, mean - std, mean + std, color="C0", alpha=0.25, label="+- sigma")
        ax.axhline(truth, color="k", ls="--", label=f"truth {truth:.4g}")
        ax.set_ylabel("property (physical units)")
        ax.set_title(f"{label}: {task}, episode {episode} at {env_steps} env steps", fontsize=9)
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
        for axis, name in enumerate("xyz"):
            ax2.plot(t, tip[:, axis], color=f"C{axis + 1}", label=f"tip {name}")
        ax2.set_ylabel("fingertip (m)")
        ax2.set_xlabel("env step")
        ax2.legend(loc="best", fontsize=8)
        ax2.grid(alpha=0.3)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out_png)), exist_ok=True)
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    return out_png


def _run_name(npz_path: str) -> str:
    """run_dir/episodes/eval_*.npz -> run_dir, as given."""
    return os.path.dirname(os.path.dirname(npz_path)) or "."
