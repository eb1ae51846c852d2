"""The task contract: a new physical property is ONE file in envs_mjx/tasks/ plus one line in
`TASKS` below. Copy `_template.py` (a small, tested example) to start.

A task is a :class:`Task` subclass (abstract methods: `mjcf_worldbody`, `policy`; class attributes
`name`, `property_name`, `Config`) with a frozen :class:`TaskConfig` subclass whose defaults work
and whose `validate()` raises a one-line ValueError naming the bad field (`envs_mjx.make` calls it
before compiling). The robot, the table, the controller, the sensors and both backends (MJX and
C MuJoCo) are shared; a task supplies its objects' MJCF, how each episode changes them and a
hand-engineered policy. Each hook's docstring below states its contract; the ones with defaults
may be left out.

Contacts: robot geoms collide with nothing by default; a task lists every contact it needs as
explicit `<pair>` elements (`mjcf_contact`), each with its own friction (no max()/priority rule).
The robot provides the finger-table pair. Names a task may use: `FINGER_GEOM`, `TABLE_GEOM`,
`TIP_SITE`; the table top is at world z = `TABLE_TOP_Z`, the robot base at the origin, x forward.

Sensordata (robot.py): q1..q7 (0:7), F/T force (7:10), torque (10:13), tip position (13:16);
tasks add no sensors. The F/T frame is world-aligned when the finger points down; it reads the
wrench the flange exerts on the finger (+0.15 kg * g along z at rest).

    env = envs_mjx.make("mass", backend="c", batch=16)  # C MuJoCo, numpy
    obs = env.reset(jax.random.key(0)); obs = env.step(env.policy())
    menv = envs_mjx.make("mass", backend="mjx")           # pure JAX: vmap/jit reset and step
"""

from __future__ import annotations

import abc
import dataclasses
import importlib
from typing import ClassVar

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

# Names the robot model (envs_mjx/robot.py) defines and tasks may reference.
FINGER_GEOM = "finger_tip"  # the fingertip sphere: the only robot geom that collides
TABLE_GEOM = "table"  # the table top box (top face at TABLE_TOP_Z)
TIP_SITE = "tip"  # site at the fingertip sphere's centre (the servos' controlled point)
TABLE_TOP_Z = 0.0  # world z of the table surface, m
FINGER_RADIUS_M = 0.01  # fingertip sphere radius, m (the tip touches a surface at its centre - this)

# The registry: task name -> "module:Class" (imported on first use by `get_task_class`, so names
# can be listed and validated before anything heavy is imported) or the class itself.
TASKS: dict[str, "str | type[Task]"] = {
    "mass": "envs_mjx.tasks.mass:MassTask",
    "height": "envs_mjx.tasks.height:HeightTask",
    "height_real": "envs_mjx.tasks.height:HeightRealRobotTask",
    "toppling": "envs_mjx.tasks.toppling:TopplingTask",
    # beyond the paper's three properties
    "friction": "envs_mjx.tasks.friction:FrictionTask",
    "com": "envs_mjx.tasks.com:ComTask",
}


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """Fields every task config has (subclass it, add your own, keep working defaults).

    property_range: (low, high) of the property in physical units (uniform sampling by default).
    episode_steps: env steps per episode (20 Hz control: 50 steps = 2.5 s; the paper gives no T).
    start_tip_pos_m: where the fingertip starts each episode (world, m); the start arm posture is
        solved by inverse kinematics for it once per config, finger pointing down.
    joint_noise_std_rad / force_noise_std_n / torque_noise_std_nm: Gaussian observation noise.
    workspace_low_m / workspace_high_m: the task's safety box (world, m): every method's fingertip
        target is clipped into it (envs_mjx.world.executed_action), like a robot's safety limits;
        None = the robot's whole workspace (RobotConfig). It bounds where the robot may go, the
        same for every controller; it must say nothing about where or how to touch.
    """

    property_range: tuple[float, float] = (0.0, 1.0)
    episode_steps: int = 50
    start_tip_pos_m: tuple[float, float, float] = (0.45, 0.0, 0.20)
    joint_noise_std_rad: float = 0.0
    force_noise_std_n: float = 0.0
    torque_noise_std_nm: float = 0.0
    workspace_low_m: tuple[float, float, float] | None = None
    workspace_high_m: tuple[float, float, float] | None = None

    def validate(self) -> None:
        """Raise a one-line ValueError naming the bad field."""
        lo, hi = self.property_range
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"property_range must be finite with low < high, got {self.property_range}")
        if int(self.episode_steps) != self.episode_steps or self.episode_steps < 1:
            raise ValueError(f"episode_steps must be a positive integer, got {self.episode_steps}")
        if len(self.start_tip_pos_m) != 3:
            raise ValueError(f"start_tip_pos_m must have 3 entries, got {self.start_tip_pos_m}")
        for f in ("joint_noise_std_rad", "force_noise_std_n", "torque_noise_std_nm"):
            v = getattr(self, f)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{f} must be finite and >= 0, got {v}")
        low, high = self.workspace_low_m, self.workspace_high_m
        if (low is None) != (high is None):
            raise ValueError("workspace_low_m and workspace_high_m must be given together")
        if low is not None and not (len(low) == len(high) == 3 and all(lo < hi for lo, hi in zip(low, high))):
            raise ValueError(f"workspace_low_m {low} must be below workspace_high_m {high} on all 3 axes")
        if low is not None and not all(lo <= s <= hi for lo, s, hi in zip(low, self.start_tip_pos_m, high)):
            raise ValueError(f"start_tip_pos_m {self.start_tip_pos_m} must lie inside the workspace box {low}..{high}")


class Task(abc.ABC):
    """Base class of a task. Tasks compare and hash by (class, config), so compiled models can
    be cached per configuration."""

    name: ClassVar[str]  # registry name, e.g. "mass"
    property_name: ClassVar[str]  # with its unit, e.g. "mass_kg"
    Config: ClassVar[type[TaskConfig]] = TaskConfig

    @classmethod
    def default_config(cls) -> TaskConfig:
        """The config `envs_mjx.make(name)` starts from (overrides replace its fields). A preset is
        a subclass with another `name` that overrides this (see `HeightRealRobotTask`)."""
        return cls.Config()

    def __init__(self, config: TaskConfig | None = None):
        if not (getattr(self, "name", None) and getattr(self, "property_name", None)):
            raise TypeError(f"{type(self).__name__} must set class attributes `name` and `property_name`")
        config = self.default_config() if config is None else config
        if not isinstance(config, self.Config):
            raise TypeError(f"{type(self).__name__} needs a {self.Config.__name__}, got {type(config).__name__}")
        config.validate()
        self.config = config

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other) and self.config == other.config  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash((type(self), self.config))

    # -- MJCF -----------------------------------------------------------------------------------
    @abc.abstractmethod
    def mjcf_worldbody(self) -> str:
        """MJCF of the task's bodies, inserted verbatim inside <worldbody>."""

    def mjcf_contact(self) -> str:
        """Explicit <pair> elements for the task's contacts, inserted inside <contact>, e.g.
        `<pair geom1="finger_tip" geom2="cube" friction="0.1 0.1 0.005 0.0001 0.0001"/>`."""
        return ""

    # -- per-episode randomisation (pure JAX; both backends vmap these over the batch) ----------
    def sample_property(self, key: jax.Array) -> jax.Array:
        """f32[]: the property of one episode, physical units; uniform in config.property_range."""
        lo, hi = self.config.property_range
        return jax.random.uniform(key, (), jnp.float32, lo, hi)

    def sample_episode(self, key: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
        """(prop f32[], episode_params {name: f32[...]}) of one episode. Default: `sample_property`
        and no further parameters. A property DERIVED from several drawn parameters overrides
        this (toppling.py); config.property_range must still bound it. The key set and shapes of
        episode_params must not depend on the key; like the property they are not observed."""
        return self.sample_property(key), {}

    def episode_params_for(self, prop: jax.Array) -> dict[str, jax.Array]:
        """Parameters of the canonical episode whose property is `prop` (for callers that give
        only a property: tests, renderers). Default: none."""
        return {}

    def model_overrides(self, model: mujoco.MjModel, prop: jax.Array,
                        episode_params: dict[str, jax.Array] | None = None) -> dict[str, jax.Array]:
        """{MjModel field name: the FULL field array for this episode}: the per-episode physical
        change as a pure JAX function of the property and the episode's drawn parameters (None or
        {}: the canonical episode of `prop`). `model` is the compiled C MjModel (base values and
        ids at trace time). The key set and shapes must not depend on `prop`. Include the derived
        constants MJX does not recompute (mujoco#1607: body_mass/body_inertia stale
        body_subtreemass, body_invweight0, dof_invweight0; geom_size stales geom_rbound,
        geom_aabb); prefer changes that need none (move a fixed-size body, as height.py does).
        A test must check them against MuJoCo (mj_setConst; tests/test_task_mass.py). Default: {}."""
        return {}

    def place_objects(self, model: mujoco.MjModel, key: jax.Array, prop: jax.Array,
                      qpos: jax.Array, mocap_pos: jax.Array, mocap_quat: jax.Array,
                      episode_params: dict[str, jax.Array] | None = None
                      ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Reset pose of the task's objects: (qpos f32[nq], mocap_pos f32[nmocap,3], mocap_quat
        f32[nmocap,4]); the arm's qpos entries arrive set (use `joint_qpos_slice`). The C backend
        carries no per-env mocap state: place a static object with a body_pos override, a movable
        one through its free joint's qpos. Default: unchanged."""
        return qpos, mocap_pos, mocap_quat

    # -- hand-engineered baseline ---------------------------------------------------------------
    @abc.abstractmethod
    def policy(self, t: jax.Array, tip_pos: jax.Array, obs: jax.Array) -> jax.Array:
        """f32[3]: the hand-engineered action (fingertip target delta, m; the robot clips it) at
        env step t: i32[], from the measured tip f32[3] (m, world) and obs f32[13]. Pure JAX; it
        must not read the property."""

    # -- behaviour metric -----------------------------------------------------------------------
    def informative_contact(self, model: mujoco.MjModel, tip: np.ndarray, qpos: np.ndarray, prop: np.ndarray,
                            episode_params: dict[str, np.ndarray]) -> np.ndarray | None:
        """bool[B]: did each episode contain the touch that reveals the property (host numpy)?
        tip f[B, T+1, 3] (m, world), qpos f[B, T+1, nq], prop f[B] (physical units), the episodes'
        drawn parameters. A measurement of behaviour only (never used by any controller).
        Default None: the task defines no such event (the metric is then reported as None)."""
        return None


def register_task(name: str, task: "str | type[Task]") -> None:
    """Make `envs_mjx.make(name)` build `task`: a Task subclass or "module:Class" (imported on
    first use). For tasks outside this package; the package's own are listed in `TASKS`."""
    if not isinstance(task, str) and not (isinstance(task, type) and issubclass(task, Task)):
        raise TypeError(f"register_task({name!r}, ...) needs a Task subclass or 'module:Class', got {task!r}")
    TASKS[name] = task


def task_names() -> tuple[str, ...]:
    """Names envs_mjx.make accepts."""
    return tuple(TASKS)


def get_task_class(name: str) -> type[Task]:
    """The task class registered as `name` (its module imported on first use); one-line error otherwise."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid choices: {', '.join(TASKS)}")
    entry = TASKS[name]
    if isinstance(entry, str):
        module, _, attr = entry.partition(":")
        try:
            cls = getattr(importlib.import_module(module), attr)
        except (ModuleNotFoundError, AttributeError) as e:
            if isinstance(e, ModuleNotFoundError) and e.name != module:
                raise
            raise ValueError(f"task {name!r} is registered as {entry!r}, which does not exist") from e
        if not (isinstance(cls, type) and issubclass(cls, Task)):
            raise ValueError(f"task {name!r} is registered as {entry!r}, which is not a Task subclass")
        TASKS[name] = entry = cls
    return entry


def contact_pair(geom1: str, geom2: str, friction: float) -> str:
    """A `<pair>` element with sliding friction `friction` both ways and the tasks' common
    torsional (0.005) and rolling (0.0001) friction."""
    return f'<pair geom1="{geom1}" geom2="{geom2}" friction="{friction} {friction} 0.005 0.0001 0.0001"/>'


def finger_pair(geom: str, friction: float) -> str:
    """A `<pair>` between the fingertip and `geom` for a nearly frictionless push: friction 0 gives
    condim 1 (no tangential force); otherwise condim 3 with `friction` sliding both ways and
    0.0001 torsional and rolling friction. Check the value with `validate_finger_friction`."""
    attrs = (f'condim="3" friction="{friction:.9g} {friction:.9g} 0.0001 0.0001 0.0001"' if friction > 0
             else 'condim="1"')
    return f'<pair geom1="{FINGER_GEOM}" geom2="{geom}" {attrs}/>'


def validate_finger_friction(friction: float) -> None:
    """`finger_pair`'s friction must be 0 or in [0.01, 10): MJX's float32 solver returns NaN for
    pyramidal pairs with friction 1e-3. One-line ValueError naming `finger_friction` otherwise."""
    if not (friction == 0 or 0.01 <= friction < 10):
        raise ValueError(f"finger_friction must be 0 (frictionless) or in [0.01, 10), got {friction}")


# -- small helpers tasks use to address the compiled model (host-side, static ints) --------------
def body_id(model: mujoco.MjModel, name: str) -> int:
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if i < 0:
        raise ValueError(f"no body named {name!r} in the model")
    return i


def geom_id(model: mujoco.MjModel, name: str) -> int:
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
    if i < 0:
        raise ValueError(f"no geom named {name!r} in the model")
    return i


def joint_qpos_slice(model: mujoco.MjModel, joint_name: str) -> slice:
    """qpos slice of a joint (7 entries for a free joint: pos xyz, quat wxyz)."""
    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint_name)
    if j < 0:
        raise ValueError(f"no joint named {joint_name!r} in the model")
    width = {mujoco.mjtJoint.mjJNT_FREE: 7, mujoco.mjtJoint.mjJNT_BALL: 4}.get(int(model.jnt_type[j]), 1)
    adr = int(model.jnt_qposadr[j])
    return slice(adr, adr + width)


def free_joint_tilt_rad(model: mujoco.MjModel, qpos, joint_name: str) -> jax.Array:
    """f32[...]: angle between the up axis of free joint `joint_name`'s body and the world's (rad);
    qpos f[..., nq]."""
    q = jnp.asarray(qpos)[..., joint_qpos_slice(model, joint_name)][..., 3:7]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    up_z = 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2)
    return jnp.arccos(jnp.clip(up_z, -1.0, 1.0))


def mocap_index(model: mujoco.MjModel, body_name: str) -> int:
    """Row of mocap_pos / mocap_quat that moves body `body_name`."""
    i = int(model.body_mocapid[body_id(model, body_name)])
    if i < 0:
        raise ValueError(f"body {body_name!r} is not a mocap body")
    return i
