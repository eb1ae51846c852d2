"""`envs_mjx.make(name, backend="mjx"|"c", **overrides)` and `make_task(name, **task_fields)`: validated
before anything compiles."""

from __future__ import annotations

import dataclasses

from envs_mjx.robot import RobotConfig
from envs_mjx.tasks.base import get_task_class, task_names

BACKENDS = ("mjx", "c")


def _tuples(overrides: dict) -> dict:
    """The overrides with lists (e.g. from JSON) as tuples, as the frozen configs hold them."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}


def make_task(name: str, **overrides):
    """The task `name` with these fields of its config overridden, validated before anything compiles.

    overrides: fields of the task's config only (lists become tuples); an unknown name or a bad value
    raises a one-line ValueError."""
    if name not in task_names():
        raise ValueError(f"unknown task {name!r}; valid choices: {', '.join(task_names())}")
    task_cls = get_task_class(name)
    base_cfg = task_cls.default_config()
    unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(base_cfg)})
    if unknown:
        raise ValueError(f"unknown task field(s) {unknown} for task {name!r}")
    try:
        return task_cls(dataclasses.replace(base_cfg, **_tuples(overrides)))  # the constructor validates
    except TypeError as e:  # e.g. wrong tuple length in a comparison
        raise ValueError(f"bad override for task {name!r}: {e}") from e


def make(name: str, backend: str = "mjx", *, batch: int = 1, nthread: int | None = None, **overrides):
    """Build a task env.

    name: one of envs_mjx.tasks.base.task_names() ("mass", "height", "height_real", "toppling").
    backend: "mjx" -> MjxEnv (pure reset/step, vmap it yourself; `batch` must be 1),
             "c" -> CBatchEnv of `batch` envs on `nthread` CPU threads (default min(2, batch)).
    overrides: fields of the task's config (e.g. property_range, episode_steps, force_noise_std_n)
               or of RobotConfig (e.g. physics_dt_s, osc_kp_per_s2); unknown names raise a
               ValueError listing the valid ones.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid choices: {', '.join(BACKENDS)}")
    if name not in task_names():
        raise ValueError(f"unknown task {name!r}; valid choices: {', '.join(task_names())}")
    task_fields = {f.name for f in dataclasses.fields(get_task_class(name).default_config())}
    robot_fields = {f.name for f in dataclasses.fields(RobotConfig)}
    unknown = sorted(set(overrides) - task_fields - robot_fields)
    if unknown:
        raise ValueError(f"unknown override(s) {unknown} for task {name!r}; valid: "
                         f"task {sorted(task_fields)}, robot {sorted(robot_fields)}")
    task = make_task(name, **{k: v for k, v in overrides.items() if k in task_fields})
    try:
        robot_cfg = RobotConfig(**_tuples({k: v for k, v in overrides.items() if k in robot_fields}))
        robot_cfg.validate()
    except TypeError as e:
        raise ValueError(f"bad override for task {name!r}: {e}") from e
    if backend == "mjx" and batch != 1:
        raise ValueError("batch applies to backend='c' only; batch the MJX env with jax.vmap")
    from envs_mjx.world import World  # compile only after validation

    world = World.build(task, robot_cfg)
    if backend == "mjx":
        from envs_mjx.mjx_env import MjxEnv

        return MjxEnv(world)
    from envs_mjx.c_env import CBatchEnv

    return CBatchEnv(world, batch=batch, nthread=nthread)
