"""How much of the property a simple regressor reads from episodes of a given kind of motion.

For each task and kind of motion (the hand-engineered policy, the paper's random walk, random
waypoint motion at full or random speed, ...), collects episodes on the C backend (no training),
summarises each episode by its wrist force-torque readings (quantiles of |f| per channel, and the
tip position where the force peaks), and fits a linear least-squares regressor (with squares)
from those summaries to the property, 5-fold cross-validated. The printed MAE / range (0.25 =
always answering the middle of the range) is a lower bound on what the motion's data can teach
the estimator: if a linear read-out of the forces already finds the property, the information is
there; if it cannot, neither did the learned filter in our runs. A second read-out is made for
pushing (mass, friction): the median horizontal force over the steps where the finger pushes
and moves (`sliding_force`, from the observations alone), which a steady slide sets to mu m g
whatever the push's direction. A third read-out is an oracle: the same median over the steps where
the cube's centre truly moves more than 1 mm (from the simulator's state, which the estimator
never sees), a ceiling on what a push's forces hold when one knows when the cube slides.

    python experiments/property_information.py --tasks mass friction --episodes 400
    python experiments/property_information.py --tasks mass --motions hand --config env.push_delta_m=0.05
"""

from __future__ import annotations

import argparse

import numpy as np
from random_reach import collect_episodes  # experiments/random_reach.py (this folder)

from activetouch.features import OBS_SCALE
from activetouch.loop_config import apply_overrides
from activetouch.presets import CPU_TASKS, cpu_config
from envs_mjx.registry import make_task
from envs_mjx.robot import RobotConfig, build_model
from envs_mjx.tasks.base import joint_qpos_slice

MOTIONS = {
    "hand": ("hand", {}),
    "walk": ("random", dict(candidates="walk")),
    "waypoint": ("random", {}),
    "waypoint slow": ("random", dict(waypoint_min_speed_m=0.005)),
    "waypoint p 0.05": ("random", dict(waypoint_switch_prob=0.05)),
    "waypoint slow p 0.05": ("random", dict(waypoint_min_speed_m=0.005, waypoint_switch_prob=0.05)),
    "waypoint 1-2 cm": ("random", dict(waypoint_min_speed_m=0.01, action_limit_m=0.02)),
    "waypoint 1-2 cm p 0.05": ("random", dict(waypoint_min_speed_m=0.01, action_limit_m=0.02, waypoint_switch_prob=0.05)),
}


def wrist_readings(episodes) -> np.ndarray:
    """f64[B, T, 6]: the wrist force-torque readings minus the rest reading (N, N m), the
    collector's feature map (`activetouch.features.obs_features`) undone."""
    return np.sinh(episodes.obs[..., 7:].astype(np.float64)) * np.asarray(OBS_SCALE[7:], np.float64)


def summaries(episodes) -> np.ndarray:
    """f64[B, F]: per force-torque channel, the 50/90/100 % quantiles of |reading - rest| over the
    episode, the tip position (m) at the step of the largest force, and the squares of all of them."""
    ft = np.abs(wrist_readings(episodes))  # [B, T, 6]
    quantiles = np.quantile(ft, [0.5, 0.9, 1.0], axis=1).transpose(1, 0, 2).reshape(len(ft), -1)
    peak = np.linalg.norm(ft[..., :3], axis=-1).argmax(1)
    tip = episodes.tip[np.arange(len(ft)), peak + 1].astype(np.float64)
    x = np.concatenate([quantiles, tip], 1)
    return np.concatenate([x, x ** 2], 1)


def horizontal_force(episodes) -> np.ndarray:
    """f64[B, T]: the norm of the horizontal wrist force (N) after each action."""
    return np.linalg.norm(wrist_readings(episodes)[..., :2], axis=-1)


def median_over(values: np.ndarray, steps: np.ndarray, min_steps: int) -> np.ndarray:
    """f64[B, 3]: per row of values f[B, T], the median over the steps bool[B, T] (0 where fewer
    than `min_steps`), its square, and whether there were enough steps."""
    enough = steps.sum(1) >= min_steps
    median = np.array([np.median(v[s]) if ok else 0.0 for v, s, ok in zip(values, steps, enough)])
    return np.c_[median, median ** 2, enough]


def sliding_force(episodes, min_force_n: float = 2.0, min_speed_m: float = 0.001, min_steps: int = 3) -> np.ndarray:
    """f64[B, 3]: per episode, the median horizontal wrist force (N) over the steps where it
    exceeds `min_force_n` while the tip moves more than `min_speed_m` per step horizontally (0
    where fewer than `min_steps` such steps), its square, and whether there were enough steps."""
    force = horizontal_force(episodes)
    speed = np.linalg.norm(np.diff(episodes.tip[..., :2].astype(np.float64), axis=1), axis=-1)  # [B, T]
    return median_over(force, (force > min_force_n) & (speed > min_speed_m), min_steps)


def true_sliding_force(episodes, cube: slice, min_move_m: float = 0.001, min_steps: int = 3) -> np.ndarray:
    """f64[B, 3]: the oracle of `sliding_force`: the median horizontal wrist force (N) over the
    steps where the cube's centre (qpos[..., cube][..., :2], m) moves more than `min_move_m`
    horizontally, its square, and whether there were at least `min_steps` such steps."""
    xy = episodes.qpos[..., cube][..., :2].astype(np.float64)  # [B, T+1, 2]
    return median_over(horizontal_force(episodes), np.linalg.norm(np.diff(xy, axis=1), axis=-1) > min_move_m,
                       min_steps)


def cube_qpos(config) -> slice | None:
    """qpos slice of the free cube (`cube_joint`; mass, friction) of `config`'s task (a
    LoopConfig, its env overrides applied), None where the task has none."""
    model, _ = build_model(make_task(config.task, **config.env_overrides()), RobotConfig())
    try:
        return joint_qpos_slice(model, "cube_joint")
    except ValueError:
        return None


def cross_validated_mae(x: np.ndarray, y: np.ndarray, low: float, high: float, folds: int = 5) -> float:
    """Mean |prediction - y| of a linear least-squares fit, each fold predicted by the others,
    predictions clipped to [low, high]."""
    x = (x - x.mean(0)) / (x.std(0) + 1e-12)
    errors = []
    for k in range(folds):
        test = np.arange(len(y)) % folds == k
        a = np.c_[x[~test], np.ones((~test).sum())]
        w = np.linalg.lstsq(a, y[~test], rcond=1e-6)[0]
        errors.append(np.abs(np.clip(np.c_[x[test], np.ones(test.sum())] @ w, low, high) - y[test]))
    return float(np.concatenate(errors).mean())


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=list(CPU_TASKS), choices=CPU_TASKS)
    p.add_argument("--motions", nargs="+", default=list(MOTIONS), choices=list(MOTIONS))
    p.add_argument("--episodes", type=int, default=400)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field of every config, e.g. env.push_delta_m=0.05 (repeatable)")
    args = p.parse_args(argv)
    # bad overrides fail here, before anything is collected
    configs = {task: apply_overrides(cpu_config(task, "hand", args.seed), args.config) for task in args.tasks}
    print("| task | motion | informative contact | MAE / range, all episodes | MAE / range, informative ones "
          "| sliding-force read-out (episodes with a push) | oracle sliding force: all episodes, those the cube slid in (their fraction) |")
    print("|---|---|---|---|---|---|---|")
    for task, config in configs.items():
        cube = cube_qpos(config)
        low, high = config.task_config().property_range
        width = high - low
        for motion in args.motions:
            method, plan_changes = MOTIONS[motion]
            ep = collect_episodes(task, method, plan_changes, args.episodes, args.seed, args.config)
            ok = ep.finite
            x, y = summaries(ep)[ok], ep.prop[ok].astype(np.float64)
            hit = None if ep.informative is None else ep.informative[ok]
            rate = "-" if hit is None else f"{hit.mean():.2f}"
            inside = "-" if hit is None or hit.sum() < 20 else \
                f"{cross_validated_mae(x[hit], y[hit], low, high) / width:.3f} ({hit.sum()})"
            slide = sliding_force(ep)[ok]
            pushed = slide[:, 2] > 0
            sliding = f"{cross_validated_mae(slide, y, low, high) / width:.3f} ({pushed.mean():.2f})"
            oracle = "-"
            if cube is not None:
                true_slide = true_sliding_force(ep, cube)[ok]
                slid = true_slide[:, 2] > 0
                oracle = f"{cross_validated_mae(true_slide, y, low, high) / width:.3f}"
                if slid.sum() >= 20:
                    oracle += f", {cross_validated_mae(true_slide[slid], y[slid], low, high) / width:.3f} ({slid.mean():.2f})"
            print(f"| {task} | {motion} | {rate} | {cross_validated_mae(x, y, low, high) / width:.3f} | {inside} "
                  f"| {sliding} | {oracle} |", flush=True)


if __name__ == "__main__":
    main()
