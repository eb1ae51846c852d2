"""The training run's configuration: `LoopConfig` (frozen, nested ModelConfig / TrainConfig /
PlanConfig) and validated `key=value` overrides. Kept free of the filter's imports so that a bad
command line fails fast (before distrax, MuJoCo or anything compiles).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass

from activetouch.config import ModelConfig, TrainConfig
from activetouch.controllers import CONTROLLERS
from activetouch.mpc import PlanConfig

BACKENDS = ("c", "mjx")
MATMUL_PRECISIONS = ("default", "high", "highest")


def methods() -> tuple[str, ...]:
    """The loop's controllers (activetouch.controllers.CONTROLLERS), and TD3 (activetouch.baselines.td3)."""
    return (*CONTROLLERS, "td3")


@dataclass(frozen=True)
class LoopConfig:
    """One training run. Counts in env steps; `episode_steps=None` keeps the task's default.

    model.property_low/high are the task's property range, filled in by `resolved` (a different
    explicit setting is refused: the range is the task's); the planner's workspace box is the task's safety box (TaskConfig.workspace_low_m/high_m, else the
    robot's workspace) unless plan.workspace_low_m/high_m are set.
    """

    task: str = "height"
    method: str = "mpc"
    backend: str = "c"
    steps: int = 100_000  # total env steps of training
    seed: int = 0
    batch: int = 16  # episodes collected per iteration
    episode_steps: int | None = None
    eval_every: int = 10_000  # env steps between evaluations
    eval_episodes: int = 10
    eval_at_start: bool = True  # also evaluate the untrained system at env step 0
    refresh_every: int = 1  # iterations between belief refreshes
    buffer_episodes: int = 1024  # replay capacity (FIFO); covariances dominate its memory
    nthread: int = 2  # C backend threads
    checkpoint_keep: int = 2
    warm_start: bool = False  # mpc: seed one candidate with the previous plan, shifted (beyond the paper)
    # mpc: the first `explore_steps` env steps are collected by the random controller (random
    # motion from the planner's candidate distribution, plan.candidates) instead of the planner, whose untrained model's plans are
    # arbitrary anyway (beyond the paper; 0 = the paper). Evaluations always use the planner.
    explore_steps: int = 0
    # mpc: after explore_steps, this many of each iteration's `batch` training episodes are
    # collected by the random controller, the rest by the planner, so that the model keeps seeing
    # states the planner avoids and learns where its information claims are wrong (beyond the
    # paper; 0 = the paper). Evaluations always use the planner alone.
    explore_episodes: int = 0
    # Who collects those exploration episodes: "random" (the method), or "hand", a DIAGNOSTIC that
    # is not a method: the hand-engineered policy codes the informative behaviour, so a run with it
    # asks only whether the model and planner learn to seek that behaviour once the data hold it.
    explore_method: str = "random"
    # Twin episodes (beyond the paper; False = the paper): the second half of every collected batch
    # of training episodes replays the first half's commanded actions, episode for episode, with the
    # objects placed as there and the property (and the parameters drawn with it) drawn afresh.
    # Where the finger touches nothing a pair's observations agree and their properties do not, so
    # an estimator whose sigma falls without contact pays for it in the property NLL; where the
    # finger pushes, the pair shows what the property changes. Env steps per iteration are the
    # same (half as many motions); evaluations are never twinned.
    twins: bool = False
    # mpc with twins: whether the planner's training episodes are twinned too (True), or only the
    # exploring controller's (False: explore_steps and explore_episodes), which keeps every planned
    # episode the planner's own.
    twin_planner_episodes: bool = True
    # mpc: CEM rounds (PlanConfig.cem_iterations) of the planner in the evaluations, periodic and
    # final, while the training episodes keep plan.cem_iterations (beyond the paper, whose planner
    # is the same everywhere; None = the paper). CEM re-evaluating a trained model helped it, while
    # toppling trained with CEM from scratch ended worse (experiments/FINDINGS.md, "Toppling").
    eval_cem_iterations: int | None = None
    # jax.default_matmul_precision for everything the run compiles. "highest" = true float32
    # products: on a GPU "default" means TF32 (10-bit mantissa), with which the paper-size EKF's
    # training produced non-finite losses (38 of its first 200 steps on an H100); CPUs are float32 either way.
    matmul_precision: str = "highest"
    # Fields of the task's config (envs_mjx.tasks.<task>, e.g. MassConfig.cube_table_friction) as
    # (name, value) pairs sorted by name, set with `--config env.<field>=value`; the env, the hand
    # policy, the property range and the safety box all read them through `task_config()`.
    env: tuple[tuple[str, object], ...] = ()
    model: ModelConfig = ModelConfig()
    train: TrainConfig = TrainConfig()
    plan: PlanConfig = PlanConfig()

    def __post_init__(self):
        from envs_mjx.tasks.base import task_names

        if self.task not in task_names():
            raise ValueError(f"LoopConfig.task: unknown task {self.task!r}; valid: {', '.join(task_names())}")
        self.task_config()  # unknown or invalid env fields fail here, before anything compiles
        if not (isinstance(self.explore_steps, int) and self.explore_steps >= 0):
            raise ValueError(f"LoopConfig.explore_steps must be an int >= 0, got {self.explore_steps!r}")
        if not (isinstance(self.explore_episodes, int) and 0 <= self.explore_episodes < self.batch):
            raise ValueError(f"LoopConfig.explore_episodes must be an int in [0, batch={self.batch}), "
                             f"got {self.explore_episodes!r}")
        if self.explore_method not in ("random", "hand"):
            raise ValueError(f"LoopConfig.explore_method must be 'random' or 'hand', got {self.explore_method!r}")
        for name in ("twins", "twin_planner_episodes"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"LoopConfig.{name} must be true or false, got {getattr(self, name)!r}")
        if self.twins and (self.batch % 2 or self.explore_episodes % 2):
            raise ValueError(f"LoopConfig.twins pairs episodes: batch ({self.batch}) and explore_episodes "
                             f"({self.explore_episodes}) must be even")
        if self.eval_cem_iterations is not None and not (
                isinstance(self.eval_cem_iterations, int) and not isinstance(self.eval_cem_iterations, bool)
                and self.eval_cem_iterations >= 0):
            raise ValueError(f"LoopConfig.eval_cem_iterations must be None or an int >= 0, "
                             f"got {self.eval_cem_iterations!r}")
        if self.method not in methods():
            raise ValueError(f"LoopConfig.method: unknown method {self.method!r}; valid: {', '.join(methods())}")
        if self.method == "mpc" and self.model.filter != "ekf" and self.plan.rollout.implementation == "fused":
            raise ValueError(f"model.filter={self.model.filter!r} with the planner needs plan.rollout.implementation="
                             f"reference: the fused belief rollout is the EKF's")
        if self.backend not in BACKENDS:
            raise ValueError(f"LoopConfig.backend: unknown backend {self.backend!r}; valid: {', '.join(BACKENDS)}")
        for name in ("steps", "seed", "eval_every", "eval_episodes", "batch", "refresh_every",
                     "buffer_episodes", "nthread", "checkpoint_keep"):
            value = getattr(self, name)
            low = 0 if name in ("steps", "seed") else 1
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
                raise ValueError(f"LoopConfig.{name} must be an int >= {low}, got {value!r}")
        if self.buffer_episodes < self.batch:
            raise ValueError(f"LoopConfig.buffer_episodes={self.buffer_episodes} must hold one iteration's "
                             f"batch={self.batch} episodes")
        if self.matmul_precision not in MATMUL_PRECISIONS:
            raise ValueError(f"LoopConfig.matmul_precision: unknown {self.matmul_precision!r}; "
                             f"valid: {', '.join(MATMUL_PRECISIONS)}")
        if self.episode_steps is not None and not (isinstance(self.episode_steps, int) and self.episode_steps >= 2):
            raise ValueError(f"LoopConfig.episode_steps must be None or an int >= 2, got {self.episode_steps!r}")
        if self.train.seq_len >= self.horizon:
            raise ValueError(f"TrainConfig.seq_len={self.train.seq_len} must be < the episode length {self.horizon}")

    @property
    def horizon(self) -> int:
        """T: env steps per episode."""
        return self.episode_steps if self.episode_steps is not None else _task_default_steps(self.task)

    @property
    def steps_per_iteration(self) -> int:
        return self.batch * self.horizon

    @property
    def iterations(self) -> int:
        return math.ceil(self.steps / self.steps_per_iteration)

    def evaluation_config(self) -> "LoopConfig":
        """The config of the evaluations' collector: this one without twins, with plan.cem_iterations
        set to eval_cem_iterations when that is set and the method is the planner."""
        config = dataclasses.replace(self, twins=False) if self.twins else self
        if self.eval_cem_iterations is None or self.method != "mpc":
            return config
        return dataclasses.replace(config, plan=self.plan.replace(cem_iterations=self.eval_cem_iterations))

    def env_overrides(self) -> dict:
        """The task-config fields this run changes: `env`, and episode_steps when set."""
        return dict(self.env) | ({} if self.episode_steps is None else {"episode_steps": self.episode_steps})

    def task_config(self):
        """The task's default config with env_overrides() applied and validated (one-line ValueError)."""
        from envs_mjx.registry import make_task
        from envs_mjx.tasks.base import get_task_class

        default = get_task_class(self.task).default_config()
        names = {f.name for f in dataclasses.fields(default)}
        for name, _ in self.env:
            if name == "episode_steps":
                raise ValueError("set the episode length with episode_steps=..., not env.episode_steps")
            if name not in names:
                raise ValueError(f"LoopConfig.env: the {self.task} task's config has no field {name!r} "
                                 f"(it has: {', '.join(sorted(names - {'episode_steps'}))})")
        try:
            return make_task(self.task, **self.env_overrides()).config
        except ValueError as e:  # e.g. a tuple of the wrong length
            raise ValueError(f"LoopConfig.env: {e}") from e

    def resolved(self) -> "LoopConfig":
        """model.property_low/high set to the task's range (from ModelConfig's defaults 0 and 1; any
        other value must already be that range, else a one-line ValueError); the plan's workspace
        box, if unset, to the box the robot's targets are clipped into (the task's safety box)."""
        from envs_mjx.robot import RobotConfig
        from envs_mjx.world import workspace_box

        task_config = self.task_config()
        lo, hi = float(task_config.property_range[0]), float(task_config.property_range[1])
        given = (self.model.property_low, self.model.property_high)
        default = (ModelConfig.property_low, ModelConfig.property_high)
        if given not in (default, (lo, hi)):
            raise ValueError(f"model.property_low/high {given} differ from the {self.task} task's property range "
                             f"{(lo, hi)}, which they are set from; leave them unset")
        plan = self.plan
        if plan.workspace_low_m is None:
            low, high = workspace_box(task_config, RobotConfig())
            plan = plan.replace(workspace_low_m=low, workspace_high_m=high)
        return dataclasses.replace(self, model=self.model.replace(property_low=lo, property_high=hi), plan=plan)


def _task_default_steps(task: str) -> int:
    from envs_mjx.tasks.base import get_task_class

    return int(get_task_class(task).default_config().episode_steps)


# ------------------------------------------------------------------------------------------------
# Config <-> dict and `key=value` overrides (validated before anything compiles)


def config_to_dict(config) -> dict:
    return dataclasses.asdict(config)


# Fields that moved: old dotted path -> new dotted path (checkpoints written before are migrated;
# the old path on the command line is refused with the new one).
RENAMED = {
    "train_steps": "train.steps_per_epoch",
    "plan.rollout": "plan.rollout.implementation",  # the rollout's settings became PlanConfig.rollout
    **{f"plan.{name}": f"plan.rollout.{name}" for name in ("implicit_steps", "scan_unroll", "small_solve",
                                                           "implicit_jacobian")},
}


def _migrated(d: dict) -> dict:
    """A LoopConfig dict with every value found at an old RENAMED path (a value, not a group)
    moved to its new path."""
    d = copy.deepcopy(d)
    for old, new in RENAMED.items():
        *parents, leaf = old.split(".")
        node = d
        for name in parents:
            node = node.get(name) if isinstance(node, dict) else None
        if not isinstance(node, dict) or leaf not in node or isinstance(node[leaf], dict):
            continue
        value = node.pop(leaf)
        *parents, leaf = new.split(".")
        node = d
        for name in parents:
            node = node.setdefault(name, {})
        node[leaf] = value
    return d


def config_from_dict(cls, d: dict):
    """Rebuilds a (nested) frozen dataclass from config_to_dict output (lists -> tuples, at any
    depth); a LoopConfig's RENAMED fields are moved to their new place."""
    if cls is LoopConfig:
        d = _migrated(d)
    kwargs = {}
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name, value in d.items():
        if name not in fields:
            raise ValueError(f"unknown config field {cls.__name__}.{name}")
        default = fields[name].default
        if dataclasses.is_dataclass(default):
            kwargs[name] = config_from_dict(type(default), value)
        else:
            kwargs[name] = _as_tuples(value)
    return cls(**kwargs)


def _as_tuples(value):
    """JSON lists back to the tuples they were written from, nested ones too (e.g. LoopConfig.env)."""
    return tuple(_as_tuples(v) for v in value) if isinstance(value, list) else value


def _parse_value(path: str, text: str, current):
    """Parses `text` for a field whose current value is `current` (its type decides)."""
    import ast

    low = text.strip().lower()
    if low in ("none", "null"):
        return None
    if isinstance(current, bool):
        if low in ("true", "1", "yes"):
            return True
        if low in ("false", "0", "no"):
            return False
        raise ValueError(f"config field {path} expects true/false, got {text!r}")
    if isinstance(current, str):
        return text
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        value = text
    if isinstance(current, int) and not (isinstance(value, int) and not isinstance(value, bool)):
        raise ValueError(f"config field {path} expects an int, got {text!r}")
    if isinstance(current, float):
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ValueError(f"config field {path} expects a number, got {text!r}")
        value = float(value)
    if isinstance(current, tuple) or (current is None and isinstance(value, (list, tuple))):
        if isinstance(value, (int, float)):
            value = (value,)
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"config field {path} expects a comma-separated tuple, got {text!r}")
        value = tuple(value)
    if current is None and isinstance(value, str):
        # None-valued fields: numbers or tuples only (e.g. episode_steps, workspace_low_m)
        raise ValueError(f"config field {path} expects a number or tuple, got {text!r}")
    return value


def apply_overrides(config, overrides: list[str]):
    """`["batch=8", "model.latent_dim=16", "plan.horizon=3", "train.loss.alpha=0.1"]` applied to a
    nested frozen dataclass, all at once (so the order of related fields does not matter).
    `env.<field>=value` (a LoopConfig) sets a field of the task's config (after `task=`, if given).
    Raises a one-line ValueError naming the bad field or text."""
    changes: dict = {}
    env_items = []
    for item in overrides:
        if "=" not in item or not item.split("=", 1)[0].strip():
            raise ValueError(f"malformed --config override {item!r} (expected key=value, e.g. model.latent_dim=16)")
        key, text = (s.strip() for s in item.split("=", 1))
        if isinstance(config, LoopConfig) and key.split(".")[0] == "env":
            if key.count(".") != 1:
                raise ValueError(f"config field {key!r}: set one field of the task's config, e.g. env.property_range=1,2")
            env_items.append((key, text))
            continue
        if isinstance(config, LoopConfig) and key in RENAMED:
            raise ValueError(f"config field {key!r} is now {RENAMED[key]!r}")
        obj, node, parts = config, changes, key.split(".")
        for depth, name in enumerate(parts):
            names = {f.name for f in dataclasses.fields(obj)}
            if name not in names:
                raise ValueError(f"unknown config field {key!r} ({type(obj).__name__} has: {', '.join(sorted(names))})")
            current = getattr(obj, name)
            if depth < len(parts) - 1:
                if not dataclasses.is_dataclass(current):
                    raise ValueError(f"config field {'.'.join(parts[:depth + 1])!r} has no sub-fields")
                obj, node = current, node.setdefault(name, {})
            elif dataclasses.is_dataclass(current):
                raise ValueError(f"config field {key!r} is a group; set one of its fields, e.g. {key}.<field>=...")
            else:
                node[name] = _parse_value(key, text, current)
    config = _replace_nested(config, changes)
    return _with_env(config, env_items) if env_items else config


def _with_env(config: "LoopConfig", items: list[tuple[str, str]]) -> "LoopConfig":
    """config with `env.<field>` overrides [(key, text)] parsed against the task config's fields."""
    from envs_mjx.tasks.base import get_task_class

    default = get_task_class(config.task).default_config()
    env = dict(config.env)
    for key, text in items:
        name = key.split(".", 1)[1]
        # an unknown name keeps its text: LoopConfig.task_config() then names the valid fields
        env[name] = _parse_value(key, text, getattr(default, name)) if hasattr(default, name) else text
    return dataclasses.replace(config, env=tuple(sorted(env.items())))


def _replace_nested(obj, changes: dict):
    resolved = {k: _replace_nested(getattr(obj, k), v) if isinstance(v, dict) else v for k, v in changes.items()}
    return dataclasses.replace(obj, **resolved) if resolved else obj
