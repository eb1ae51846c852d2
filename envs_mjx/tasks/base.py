"""The task interface: a new physical property is ONE new file in envs_mjx/tasks/.

STATUS: READY (interface stable since 2026-12-12 02:20 UTC; later changes stay backward compatible;
03:10 UTC: per-episode parameters, `sample_episode` / `episode_params`, items 3-5).

How a task plugs in
-------------------
A task is a subclass of :class:`Task` plus a frozen config dataclass (a subclass of
:class:`TaskConfig`), registered with the :func:`register_task` decorator and listed by module in
``TASK_MODULES`` below (so ``envs_mjx.make(name)`` can import it lazily and list valid names
before anything compiles).  The robot, the table, the controller, the sensors and both backends
(MJX and C MuJoCo) are shared; a task only supplies:

1. ``Config``: a frozen dataclass subclassing :class:`TaskConfig` with working defaults: the
   property range (physical units), object geometry, friction, sensor noise, episode length,
   the fingertip start position.  ``validate()`` raises a one-line ``ValueError`` naming the bad
   field (called by ``envs_mjx.make`` before any model is compiled).
2. ``mjcf_worldbody()``: the MJCF of its object(s), inserted verbatim inside ``<worldbody>``.
   Geoms of the robot model do not collide by default (contype = conaffinity = 0 everywhere);
   a task states every contact it needs as explicit ``<pair>`` elements in ``mjcf_contact()``
   (inserted inside ``<contact>``), e.g.
   ``<pair geom1="finger_tip" geom2="cube" friction="0.1 0.1 0.005 0.0001 0.0001"/>``.
   A ``<pair>`` carries its own friction, so there is no max()/priority rule to reason about.
   The robot already provides the finger-table pair.  Robot names a task may refer to are the
   module constants below (``FINGER_GEOM``, ``TABLE_GEOM``, ``TIP_SITE``); the table top is at
   world z = ``TABLE_TOP_Z`` and the robot base at the world origin, x pointing forward.
3. ``sample_property(key) -> f32[]``: the property for ONE episode in physical units
   (default: uniform in ``config.property_range``).  The backends vmap it, so every reset of
   every batch element draws its own value.
   Tasks whose property is DERIVED from several physical parameters override
   ``sample_episode(key) -> (prop f32[], episode_params {name: f32[...]})`` instead: it draws the
   parameters (e.g. the toppling object's foot length and masses, each from its own config range)
   and returns the property computed from them; ``config.property_range`` must still bound the
   derived property (consumers normalise by it; TopplingConfig.validate checks it).
   Default: ``(sample_property(key), {})``.  The key
   set and shapes of ``episode_params`` must not depend on the key.  Both backends keep them next
   to the property (``State.episode_params`` dict of f32[...] per env; ``CBatchEnv.episode_params``
   dict of f64[B, ...]) for tests and diagnostics; like the property they are NOT observed.
   ``episode_params_for(prop) -> episode_params``: the parameters of the task's canonical episode
   with this property, used when a caller gives only a property (e.g. a test or a renderer
   forcing ``prop``); default ``{}``.
4. ``model_overrides(model, prop, episode_params=None) -> dict[str, f32[...]]``: the per-episode
   physical change as a pure JAX function of the property (and of the episode's parameters, for
   tasks that draw them; the env passes them only when ``sample_episode`` returned a non-empty
   dict, so a task that draws none may define ``model_overrides(self, model, prop)``).
   Keys are ``mujoco.MjModel`` / ``mjx.Model`` field names
   (e.g. ``body_mass``); values are the FULL field arrays (same shape as the field) for this
   episode.  The key set and shapes must not depend on ``prop``.  ``model`` is the compiled
   C ``mujoco.MjModel`` (host numpy) and only provides base values and ids at trace time.
   Include the derived constants MJX does NOT recompute when a primary field changes (mujoco
   issue #1607): changing ``body_mass`` / ``body_inertia`` stales ``body_subtreemass``,
   ``body_invweight0`` and ``dof_invweight0``; changing a ``geom_size`` stales ``geom_rbound``,
   ``geom_aabb`` and the body inertia.  Prefer changes that keep the model valid without
   recomputation (e.g. move a fixed-size body instead of resizing it, see ``height.py``).
   * MJX backend: the shared ``mjx.Model`` stays unbatched; inside the vmapped step the env does
     ``model.replace(**overrides)`` with this element's arrays (only these fields are batched).
   * C backend: the same arrays (as numpy) are written into that env's own ``MjModel`` copy.
   * A test must check the overrides equal what MuJoCo itself computes (``mj_setConst`` after
     writing the primary fields, or recompiling the MJCF with the new value); see
     ``tests/test_task_mass.py`` for the pattern.
   Default: ``{}`` (no model change).
5. ``place_objects(model, key, prop, qpos, mocap_pos, mocap_quat, episode_params=None)``: pure
   JAX; returns the reset ``(qpos f32[nq], mocap_pos f32[nmocap,3], mocap_quat f32[nmocap,4])``
   with the task's objects placed (free-joint qpos or mocap pose); ``episode_params`` is passed
   under the same rule as for ``model_overrides``.  The arm's qpos entries arrive already set;
   use ``joint_qpos_slice`` / ``mocap_index`` for addresses.  Default: unchanged.
   NOTE: the C backend (batched ``mujoco.rollout``) carries no per-env mocap state and raises if
   a task moves mocap bodies; to place a static object per episode use a ``body_pos`` override
   (see ``height.py``); movable objects use a free joint's qpos.
6. ``policy(t, tip_pos, obs) -> f32[3]``: the hand-engineered policy as a pure JAX function of
   the env step index ``t: i32[]``, the measured fingertip position ``tip_pos: f32[3]`` (m, world)
   and the observation ``obs: f32[13]``; returns the action (delta of the fingertip target, m;
   the env clips it to +-``max_delta_m`` per axis).  It must not read the property.
7. ``name`` (registry name, e.g. ``"mass"``), ``property_name`` (e.g. ``"mass_kg"``) class
   attributes.

A property derived from several drawn parameters (see ``toppling.py``)::

    def sample_episode(self, key):
        k1, k2 = jax.random.split(key)
        params = {"foot_length_m": jax.random.uniform(k1, (), jnp.float32, *self.config.foot_length_range_m),
                  "total_mass_kg": jax.random.uniform(k2, (), jnp.float32, *self.config.total_mass_range_kg)}
        return threshold_from(params), params
    def model_overrides(self, model, prop, episode_params=None): ...   # reads episode_params

Minimal example (a new file ``envs_mjx/tasks/friction.py``)::

    @dataclasses.dataclass(frozen=True)
    class FrictionConfig(TaskConfig):
        property_range: tuple[float, float] = (0.2, 0.8)

    @register_task
    class FrictionTask(Task):
        name = "friction"
        property_name = "friction_coefficient"
        Config = FrictionConfig
        def mjcf_worldbody(self): ...
        def mjcf_contact(self): ...
        def model_overrides(self, model, prop): ...   # e.g. {"pair_friction": ...}
        def policy(self, t, tip_pos, obs): ...

and add ``"friction": "envs_mjx.tasks.friction"`` to ``TASK_MODULES``.

Presets: a subclass with another ``name`` that overrides the classmethod ``default_config()``
(see ``HeightRealRobotTask`` in height.py).  ``envs_mjx.make(name, **overrides)`` starts from
``default_config()`` and replaces fields; unknown fields raise a ValueError listing valid ones.

Running and testing a task (both backends share the compiled model ``env.world.model``)::

    import envs_mjx.registry as registry
    env = registry.make("mass", backend="c", batch=16)   # C MuJoCo, numpy, fast on a CPU
    obs = env.reset(jax.random.key(0))                    # f64[16, 13]; env.prop f64[16],
                                                          # env.episode_params {name: f64[16, ...]}
    obs = env.step(env.policy())                          # hand-engineered actions f64[16, 3]
    env.models[i], env.state[i]                           # env i's MjModel (with overrides) and
                                                          # mjSTATE_FULLPHYSICS state (mj_setState)
    env.tip_pos, env.sensordata, env.time_s(), env.max_penetration_m()

    menv = registry.make("mass", backend="mjx")           # pure JAX; vmap/jit it yourself
    states = jax.jit(jax.vmap(menv.reset))(jax.random.split(key, 16))
    states = jax.jit(jax.vmap(menv.step))(states, actions)   # actions f32[16, 3]

Sensordata layout (robot.py): q1..q7 (0:7), F/T force (7:10), torque (10:13), tip position
(13:16); tasks must not add sensors.  The F/T frame is world-aligned when the finger points down;
it reads the wrench the flange exerts on the finger (+0.15 kg * g along z at rest).
"""

from __future__ import annotations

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

# name -> module that defines (and registers) the task; imported lazily by `get_task_class`.
TASK_MODULES: dict[str, str] = {
    "mass": "envs_mjx.tasks.mass",
    "height": "envs_mjx.tasks.height",
    "height_real": "envs_mjx.tasks.height",
    "toppling": "envs_mjx.tasks.toppling",
}

_REGISTRY: dict[str, type["Task"]] = {}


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


class Task:
    """Base class of a task; see the module docstring for the contract."""

    name: ClassVar[str]
    property_name: ClassVar[str]
    Config: ClassVar[type[TaskConfig]] = TaskConfig

    @classmethod
    def default_config(cls) -> TaskConfig:
        """The config `envs_mjx.make(name)` starts from (overrides replace its fields)."""
        return cls.Config()

    def __init__(self, config: TaskConfig | None = None):
        config = self.default_config() if config is None else config
        if not isinstance(config, self.Config):
            raise TypeError(f"{type(self).__name__} needs a {self.Config.__name__}, got {type(config).__name__}")
        config.validate()
        self.config = config

    # -- MJCF -----------------------------------------------------------------------------------
    def mjcf_worldbody(self) -> str:
        """MJCF of the task's bodies, inserted inside <worldbody>."""
        raise NotImplementedError

    def mjcf_contact(self) -> str:
        """Explicit <pair> elements for the task's contacts, inserted inside <contact>."""
        return ""

    # -- per-episode randomisation --------------------------------------------------------------
    def sample_property(self, key: jax.Array) -> jax.Array:
        """f32[]: the property of one episode, physical units; uniform in config.property_range."""
        lo, hi = self.config.property_range
        return jax.random.uniform(key, (), jnp.float32, lo, hi)

    def sample_episode(self, key: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
        """(prop f32[], episode_params {name: f32[...]}) of one episode.  Default: the property
        from `sample_property` and no further parameters."""
        return self.sample_property(key), {}

    def episode_params_for(self, prop: jax.Array) -> dict[str, jax.Array]:
        """Parameters of the canonical episode whose property is `prop`.  Default: none."""
        return {}

    def model_overrides(self, model: mujoco.MjModel, prop: jax.Array,
                        episode_params: dict[str, jax.Array] | None = None) -> dict[str, jax.Array]:
        """Full per-episode model field arrays (see module docstring). Default: none."""
        return {}

    def place_objects(self, model: mujoco.MjModel, key: jax.Array, prop: jax.Array,
                      qpos: jax.Array, mocap_pos: jax.Array, mocap_quat: jax.Array,
                      episode_params: dict[str, jax.Array] | None = None
                      ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Reset pose of the task's objects: (qpos f32[nq], mocap_pos f32[nmocap,3], mocap_quat f32[nmocap,4])."""
        return qpos, mocap_pos, mocap_quat

    # -- hand-engineered baseline ---------------------------------------------------------------
    def policy(self, t: jax.Array, tip_pos: jax.Array, obs: jax.Array) -> jax.Array:
        """f32[3]: hand-engineered action (fingertip target delta, m) at env step t."""
        raise NotImplementedError

    # -- behaviour metric -----------------------------------------------------------------------
    def informative_contact(self, model: mujoco.MjModel, tip: np.ndarray, qpos: np.ndarray, prop: np.ndarray,
                            episode_params: dict[str, np.ndarray]) -> np.ndarray | None:
        """bool[B]: did each episode contain the touch that reveals the property (host numpy)?
        tip f[B, T+1, 3] (m, world), qpos f[B, T+1, nq], prop f[B] (physical units), the episodes'
        drawn parameters. A measurement of behaviour only (never used by any controller).
        Default None: the task defines no such event (the metric is then reported as None)."""
        return None


def register_task(cls: type[Task]) -> type[Task]:
    """Class decorator: make the task available to envs_mjx.make(cls.name)."""
    if not getattr(cls, "name", None) or not getattr(cls, "property_name", None):
        raise TypeError(f"{cls.__name__} must set class attributes `name` and `property_name`")
    _REGISTRY[cls.name] = cls
    return cls


def task_names() -> tuple[str, ...]:
    """Names envs_mjx.make accepts (whether or not their module is importable yet)."""
    return tuple(TASK_MODULES)


def get_task_class(name: str) -> type[Task]:
    """Import (once) and return the task class registered as `name`; clear error otherwise."""
    if name not in TASK_MODULES:
        raise ValueError(f"unknown task {name!r}; valid choices: {', '.join(TASK_MODULES)}")
    if name not in _REGISTRY:
        try:
            importlib.import_module(TASK_MODULES[name])
        except ModuleNotFoundError as e:
            if e.name == TASK_MODULES[name]:
                raise ValueError(f"task {name!r} is listed but its module {TASK_MODULES[name]} does not exist yet") from e
            raise
        if name not in _REGISTRY:
            raise ValueError(f"module {TASK_MODULES[name]} did not register a task named {name!r}")
    return _REGISTRY[name]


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


def mocap_index(model: mujoco.MjModel, body_name: str) -> int:
    """Row of mocap_pos / mocap_quat that moves body `body_name`."""
    i = int(model.body_mocapid[body_id(model, body_name)])
    if i < 0:
        raise ValueError(f"body {body_name!r} is not a mocap body")
    return i


def _task_eq(self: Task, other: object) -> bool:
    return type(self) is type(other) and self.config == other.config  # type: ignore[attr-defined]


def _task_hash(self: Task) -> int:
    return hash((type(self), self.config))


# Tasks compare and hash by (class, config) so compiled models can be cached per configuration.
Task.__eq__ = _task_eq  # type: ignore[method-assign]
Task.__hash__ = _task_hash  # type: ignore[method-assign]
