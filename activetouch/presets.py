"""CPU-sized run configs: one per task, the same for every method of a task (`make demo` and
`make sweep` use them). Every value is a choice for a 2-core CPU, not the paper's, except where
a comment says so.

    cpu_config(task, method, seed, steps=None) -> LoopConfig
    demo_config(method, seed) -> LoopConfig       (`make demo`)
    walk_demo_config(method, seed) -> LoopConfig  (the demo before 2026-12-23)
"""

from __future__ import annotations

import dataclasses

from activetouch.config import LossConfig, ModelConfig, TrainConfig
from activetouch.controllers import CONTROLLERS
from activetouch.loop_config import LoopConfig
from activetouch.mpc import PlanConfig

PAPER_TASKS = ("height", "mass", "toppling")  # the paper's three properties: the sweep's default
CPU_TASKS = PAPER_TASKS + ("friction", "com")  # and two beyond the paper (envs_mjx/tasks/friction.py, com.py)
METHODS = tuple(CONTROLLERS)
CPU_STEPS = 48_000  # env steps per sweep run: 60 iterations of 16 episodes x 50 steps (the issue allows <= 50k)
# Truncated-BPTT window (TrainConfig.seq_len) per task; 10 env steps elsewhere, a fifth of a
# 50-step episode. Toppling's episodes are 160 steps and the object tips long before the end:
# with 10, the hand policy's estimator found h* there and drifted back towards the range's middle
# by the last step (0.0190 m on the 100 final episodes, seed 0); with 40, 0.0018 m (experiments/FINDINGS.md, "Toppling").
SEQ_LEN = {"toppling": 40}
DEMO_STEPS = 19_200  # env steps per demo run (24 iterations), so that mpc and random fit in 10 minutes
DEMO_OBS_STD_FLOOR = 0.2  # the demo's floor of the observation std (feature units; the sweep's is 0.05)
WALK_DEMO_STEPS = 16_000  # env steps per run of the demo before 2026-12-23 (walk_demo_config)


def cpu_config(task: str = "height", method: str = "mpc", seed: int = 0, steps: int | None = None) -> LoopConfig:
    """The CPU config of `task` for `method` ("mpc", "hand", "random"; "td3" trains through
    activetouch.baselines.td3). Raises a one-line ValueError for an unknown task or method."""
    if task not in CPU_TASKS:
        raise ValueError(f"no CPU config for task {task!r}; valid: {', '.join(CPU_TASKS)}")
    if method not in METHODS + ("td3",):
        raise ValueError(f"unknown method {method!r}; valid: {', '.join(METHODS + ('td3',))}")
    steps_ = CPU_STEPS if steps is None else steps
    config = LoopConfig(
        task=task,
        method=method,
        backend="c",
        steps=steps_,
        seed=seed,
        batch=16,
        eval_every=steps_ // 10,
        eval_episodes=10,
        buffer_episodes=320,
        # The plan reuses its previous best walk (shifted) as one candidate (beyond the paper), so
        # that plans stay consistent long enough to reach the object.
        warm_start=True,
        # Exploration (beyond the paper; LoopConfig explains both, mpc only): the first 4,800 env
        # steps are random motions, then 8 of each iteration's 16 training episodes stay random, so
        # the model keeps seeing states the planner would not visit.
        explore_steps=4_800,
        explore_episodes=8,
        # zero_property_input and obs_std_floor (beyond the paper; ModelConfig explains both): on
        # the height task they took the hand policy's estimator from 0.0069 to 0.0025 m (seed 0,
        # 100 final episodes; experiments/FINDINGS.md, "With the paper's random-walk candidates").
        model=ModelConfig(latent_dim=16, hidden_dim=32, n_layers=2, zero_property_input=True, obs_std_floor=0.05),
        # 400 gradient steps per iteration (the paper gives no number): at 16k env steps they took
        # the planner from 0.0367 to 0.0317 m on height seed 0 (experiments/FINDINGS.md, "With the
        # paper's random-walk candidates").
        train=TrainConfig(batch_size=32, seq_len=SEQ_LEN.get(task, 10), refresh_chunk=320, steps_per_epoch=400,
                          # alpha 0.01 (the paper gives no value): the observation term weighs less
                          # against the property NLL; every variant that beat the default used it
                          # (experiments/FINDINGS.md, the variants table of its last section).
                          loss=LossConfig(alpha=0.01)),
        # H = 20 steps (1 s; the paper gives no horizon). Waypoint candidates (beyond the paper;
        # PlanConfig.candidates): every candidate reaches for a target uniform in the task's safety
        # box, so that the K candidates cover it within the horizon, and the random controller (the
        # baseline and the exploration episodes) moves between such targets. On height they took
        # the planner from 0.0236 to 0.0094 m (seed 0, 100 final episodes; experiments/FINDINGS.md,
        # "Waypoint candidates, task by task").
        plan=PlanConfig(num_candidates=64, horizon=20, candidates="waypoint"),
    )
    return config


def demo_config(method: str = "mpc", seed: int = 0) -> LoopConfig:
    """`make demo`'s config: the height task's CPU config at DEMO_STEPS env steps, evaluated every
    3,200 (the evaluations do not change the training: with evaluations every 1,600 and every
    4,800 its MAE at 4,800, 9,600, 14,400 and 19,200 env steps agreed to the last bit), acting,
    planning and evaluating with a moving average of the weights (`TrainConfig.ema_decay=0.999`,
    beyond the paper), and with an observation-noise floor of DEMO_OBS_STD_FLOOR instead of the
    sweep's 0.05 (`ModelConfig.obs_std_floor`). Neither is the sweep's preset: on height the average
    took the planner below random waypoints by 5.0-8.7 standard errors in all six 48k-step draws,
    on toppling it made the planner worse than random waypoints; the floor took the demo's planner
    from -0.8 to +3.0 standard errors below random waypoints, pooled over seeds 0-2, and made
    toppling's planner worse (experiments/FINDINGS.md, "A moving average of the weights" and "A
    higher observation-noise floor")."""
    config = cpu_config("height", method, seed, steps=DEMO_STEPS)
    return dataclasses.replace(config, eval_every=3_200,
                               model=dataclasses.replace(config.model, obs_std_floor=DEMO_OBS_STD_FLOOR),
                               train=dataclasses.replace(config.train, ema_decay=0.999))


def walk_demo_config(method: str = "mpc", seed: int = 0) -> LoopConfig:
    """The demo's config before 2026-12-23 (the issue's diagnosis and experiments/FINDINGS.md,
    "With the paper's random-walk candidates" used it): the height task's CPU config at
    WALK_DEMO_STEPS env steps, with 100 train steps per iteration, the default loss weight (alpha
    0.1), no exploration and the paper's random-walk candidates."""
    config = cpu_config("height", method, seed, steps=WALK_DEMO_STEPS)
    return dataclasses.replace(config, explore_steps=0, explore_episodes=0,
                               train=dataclasses.replace(config.train, steps_per_epoch=100, loss=LossConfig()),
                               plan=config.plan.replace(candidates="walk"))
