"""How often random motions make the informative contact, per task and kind of random motion.

The random-policy baseline draws from the planner's candidate distribution (activetouch.mpc):
a random walk with correlation rho (`PlanConfig.action_correlation`), or random waypoint motion
with target switch probability p (`candidates="waypoint"`, `waypoint_switch_prob`). This counts,
for each task's CPU config, the fraction of random-motion episodes with the task's informative
contact (Task.informative_contact), i.e. how much of the self-collected data can teach the model
anything. No training; C backend.

    python experiments/random_reach.py --tasks height mass --rhos 0 0.5 0.8 --switch-probs 0.05 0.2 --episodes 160
"""

from __future__ import annotations

import argparse
import dataclasses

import jax

from activetouch.collect import Collector, rest_observation
from activetouch.loop_config import apply_overrides
from activetouch.metrics import contact_rate as informative_fraction
from activetouch.models import init_params
from activetouch.presets import CPU_TASKS, cpu_config


def collect_episodes(task: str, method: str, plan_changes: dict, episodes: int, seed: int, overrides=()):
    """`episodes` episodes of `method` under the task's CPU config with `overrides` (`key=value`)
    and `plan_changes`, an untrained estimator (the motion does not depend on it): collect.Episodes."""
    config = apply_overrides(cpu_config(task, method, seed), list(overrides))
    config = dataclasses.replace(config, plan=config.plan.replace(**plan_changes)).resolved()
    collector = Collector(config, episodes, rest_observation(config))
    try:
        return collector(init_params(jax.random.key(seed), config.model), jax.random.key(seed + 1))
    finally:
        collector.close()


def contact_rate(task: str, plan_changes: dict, episodes: int, seed: int) -> float:
    """Fraction of `episodes` random-motion episodes (the CPU config's plan with `plan_changes`)
    with the informative contact."""
    return informative_fraction(collect_episodes(task, "random", plan_changes, episodes, seed))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=list(CPU_TASKS), choices=CPU_TASKS)
    p.add_argument("--rhos", nargs="*", type=float, default=[0.0, 0.5, 0.8, 0.95])
    p.add_argument("--switch-probs", nargs="*", type=float, default=[0.05, 0.2, 0.4])
    p.add_argument("--episodes", type=int, default=160)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    variants = {f"walk rho {r:g}": dict(candidates="walk", action_correlation=r) for r in args.rhos}
    variants |= {f"waypoint p {p:g}": dict(candidates="waypoint", waypoint_switch_prob=p) for p in args.switch_probs}
    print("| task | " + " | ".join(variants) + " |")
    print("|---|" + "---|" * len(variants))
    for task in args.tasks:
        rates = [contact_rate(task, changes, args.episodes, args.seed) for changes in variants.values()]
        print(f"| {task} | " + " | ".join(f"{r:.2f}" for r in rates) + " |", flush=True)


if __name__ == "__main__":
    main()
