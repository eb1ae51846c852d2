"""The `train`, `eval` and `plot` subcommands of `activetouch` (wired in activetouch/cli.py).

Every argument and `--config key=value` override is validated into a LoopConfig before anything
is compiled; a bad one exits with status 2 and one line naming the field.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys


def add_train_parser(sub) -> None:
    from activetouch.loop_config import BACKENDS, LoopConfig, methods
    from envs_mjx.tasks.base import task_names

    d = LoopConfig()
    p = sub.add_parser("train", help="train the method (collect, train, refresh, evaluate, checkpoint)",
                       description="Train on a task; writes OUT/metrics.jsonl, OUT/checkpoints, OUT/episodes.")
    p.add_argument("--task", default=None, help=f"{' | '.join(task_names())}; default {d.task}")
    p.add_argument("--method", default=None, help=f"{' | '.join(methods())}; default {d.method}")
    p.add_argument("--steps", type=int, default=None, help=f"env steps of training (default {d.steps})")
    p.add_argument("--seed", type=int, default=None, help=f"random seed (default {d.seed})")
    p.add_argument("--out", default=None, help="run directory (required unless --dry-run)")
    p.add_argument("--backend", default=None, help=f"{' | '.join(BACKENDS)} (c: C MuJoCo on the CPU, a host loop; "
                   f"mjx: one compiled scan per epoch); default {d.backend}")
    p.add_argument("--config", action="append", default=[], metavar="KEY=VALUE",
                   help="override a LoopConfig field, e.g. batch=64 model.latent_dim=32 plan.horizon=5 "
                        "train.seq_len=8, or a field of the task's config, e.g. env.cube_table_friction=0.6 "
                        "(repeatable; for td3: TD3Config fields)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its newest checkpoint "
                   "(its config is kept; --steps may extend it)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--dry-run", action="store_true", help="validate, print the fully resolved config as JSON "
                   "and exit without compiling anything")


def add_eval_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a run's checkpoint on the CPU",
                       description="Restore DIR's newest (or --step) checkpoint with a CPU sharding and run the "
                                   "evaluation protocol; prints per-episode estimate, truth, sigma and the MAE.")
    p.add_argument("dir", help="run directory (written by `activetouch train`)")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (iteration); default newest")
    p.add_argument("--episodes", type=int, default=None, help="evaluation episodes (default: the run's)")
    p.add_argument("--backend", default="c", help="physics for the evaluation: c (default) | mjx | run (the run's)")


def add_plot_parser(sub) -> None:
    p = sub.add_parser("plot", help="figures from run directories",
                       description="MAE vs env steps per task with a band over seeds (OUT), and the newest "
                                   "evaluation episode of the first DIR (of every DIR, side by side, with "
                                   "--compare-episodes): belief over time and fingertip path (OUT stem + "
                                   "_episode.png), and the first DIR's MuJoCo frames (+ _frames.png/.gif) where "
                                   "OpenGL is available.")
    p.add_argument("dirs", nargs="+", help="run directories")
    p.add_argument("--out", required=True, help="output PNG of the MAE curves")
    p.add_argument("--metrics", default="mae,contact_rate,final_sigma",
                   help="comma-separated rows of the curves figure (default: %(default)s; those no run "
                        "reports are left out)")
    p.add_argument("--no-render", action="store_true", help="skip the MuJoCo frames")
    p.add_argument("--compare-episodes", action="store_true",
                   help="the episode figure shows the newest evaluation episode of every DIR, side by side")
    p.add_argument("--episode", type=int, default=0, help="which episode of those files (default 0)")


def _fail(message: str) -> int:
    print(f"activetouch: error: {message}", file=sys.stderr)
    return 2


def train_config(args):
    """LoopConfig from the parsed `train` arguments (ValueError naming the bad field)."""
    from activetouch.loop_config import LoopConfig, apply_overrides

    config = LoopConfig()
    flags = {k: getattr(args, k) for k in ("task", "method", "steps", "seed", "backend")}
    given = [f"{k}={v}" for k, v in flags.items() if v is not None]
    # Flags and --config overrides are applied together; the dataclasses validate the result.
    return apply_overrides(config, given + list(args.config))


def _train(args) -> int:
    if args.dry_run:
        return _dry_run(args)
    if args.out is None:
        return _fail("train: --out is required (the run directory)")
    if args.method == "td3":
        return _train_td3(args)
    if args.resume:
        if args.config or any(getattr(args, k) is not None for k in ("task", "method", "seed", "backend")):
            return _fail("--resume keeps the run's config: pass only --out (and --steps to extend)")
        if not os.path.isdir(os.path.join(args.out, "checkpoints")):
            return _fail(f"--resume: no checkpoints in {args.out}")
        from activetouch.loop import Run

        run = Run.resume(args.out)
        if args.steps is not None:
            run.config = dataclasses.replace(run.config, steps=args.steps)
    else:
        try:
            config = train_config(args)
            config.resolved()  # the task-derived fields are checked too, before anything is built
        except (ValueError, TypeError) as e:
            return _fail(str(e))
        if os.path.isdir(os.path.join(args.out, "checkpoints")):
            return _fail(f"{args.out} already holds a run; use --resume or another --out")
        from activetouch.loop import Run

        run = Run.create(config, args.out)
    def show(r):
        from tqdm import tqdm

        mae = "n/a" if r["mae"] is None else f"{r['mae']:.4f} +- {r['mae_std']:.4f}"
        phases = " ".join(f"{k[:-2]} {r[k]:.1f} s" for k in ("collect_s", "train_s", "refresh_s", "eval_s") if k in r)
        tqdm.write(f"env_steps {r['env_steps']:7d}  MAE {mae}  wall {r['wall_s']:.0f} s  ({phases})")

    try:
        rows = run.train(progress=not args.no_progress, on_row=show)
    finally:
        run.close()
    if rows:
        last = rows[-1]
        print(f"{last['task']} {last['method']} seed {last['seed']}: MAE {last['mae']} after {last['env_steps']} "
              f"env steps, {last['wall_s']:.0f} s; metrics in {run.metrics_path}")
    return 0


def _dry_run(args) -> int:
    """The config `train` would run, resolved (the task's property range and safety box filled
    in), as JSON on stdout; nothing is compiled."""
    import json

    from activetouch.loop_config import config_to_dict

    if args.method == "td3" or args.resume:
        return _fail("--dry-run applies to a new run of mpc, hand or random")
    try:
        config = train_config(args).resolved()
    except (ValueError, TypeError) as e:
        return _fail(str(e))
    print(json.dumps(config_to_dict(config), indent=1))
    return 0


def _train_td3(args) -> int:
    from activetouch.baselines.td3 import TD3Config, check_run_args, run_td3
    from activetouch.loop_config import apply_overrides

    task = args.task or "height"
    steps = 100_000 if args.steps is None else args.steps
    backend = args.backend or "mjx"
    try:
        check_run_args(task, steps, backend)
        config = apply_overrides(TD3Config(), list(args.config))
        config.validate()
    except (ValueError, TypeError) as e:
        return _fail(str(e))
    if args.resume:
        return _fail("--resume is not supported for td3 (its run is one compiled function per chunk)")
    run_td3(task, steps, args.seed or 0, args.out, config, backend=backend, progress=not args.no_progress)
    return 0


def _eval(args) -> int:
    from activetouch.evaluate import evaluate_checkpoint, format_report

    if not os.path.isdir(os.path.join(args.dir, "checkpoints")):
        return _fail(f"no checkpoints in {args.dir}")
    if args.backend not in ("c", "mjx", "run"):
        return _fail(f"--backend must be c, mjx or run, got {args.backend!r}")
    if args.episodes is not None and args.episodes < 1:
        return _fail(f"--episodes must be >= 1, got {args.episodes}")
    row, per_episode = evaluate_checkpoint(args.dir, step=args.step, episodes=args.episodes,
                                           backend=None if args.backend == "run" else args.backend)
    print(format_report(row, per_episode))
    return 0


def _plot(args) -> int:
    from activetouch import plots

    for d in args.dirs:
        if not os.path.exists(os.path.join(d, "metrics.jsonl")):
            return _fail(f"no metrics.jsonl in {d}")
    metrics = tuple(m.strip() for m in args.metrics.split(",") if m.strip())
    unknown = [m for m in metrics if m not in plots.METRIC_LABELS]
    if unknown or not metrics:
        return _fail(f"--metrics {args.metrics!r}: valid names are {', '.join(plots.METRIC_LABELS)}")
    if args.episode < 0:
        return _fail(f"--episode must be >= 0, got {args.episode}")
    print(f"wrote {plots.plot_mae_curves(args.dirs, args.out, metrics)}")
    stem = os.path.splitext(args.out)[0]
    try:
        npzs = [plots.latest_episode_file(d) for d in (args.dirs if args.compare_episodes else args.dirs[:1])]
    except FileNotFoundError as e:
        print(f"no episode figure: {e}")
        return 0
    try:
        print(f"wrote {plots.plot_episode_belief(npzs, stem + '_episode.png', episode=args.episode)}")
    except ValueError as e:
        return _fail(str(e))
    if not args.no_render:
        from activetouch.render import render_episode_strip

        print(render_episode_strip(npzs[0], stem + "_frames.png", episode=args.episode))
    return 0


def run_command(args: argparse.Namespace) -> int:
    return {"train": _train, "eval": _eval, "plot": _plot}[args.command](args)
