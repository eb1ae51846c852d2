"""Task `toppling`: an L-shaped object (an upright box on a foot plate, two boxes) whose property
is the minimum pushing height above which it topples instead of sliding.

The upright stands on the table with its back face towards the robot; the foot sticks out
forward (+x, away from the finger) along the table.  The ground truth is the quasi-static
threshold h* = d / mu of toppling_physics.py (d: horizontal distance from the centre of mass to
the foot's front bottom edge, mu: object-table friction), with a nearly frictionless
finger-object contact (0.01) so that the push is horizontal.  Each episode draws h*
uniformly in `property_range`; the object with that threshold is the one-parameter family of
toppling_physics.shape_for_threshold: the foot's share of the fixed total mass falls linearly
from `foot_mass_fraction_range[0]` to `[1]` across the range and the foot length follows
(defaults, 1 kg in all: a foot sticking out 1.3 cm with 0.5 kg in the foot plate at h* = 4 cm,
to 6.7 cm with 0.2 kg at h* = 14 cm).

Every contact is an explicit <pair>: finger-upright and finger-foot (friction 0.01),
upright-table and foot-table (friction `table_friction`).  The per-episode model change resizes
the foot and moves mass between the boxes; `model_overrides` returns every field MuJoCo derives
from those (tests/test_task_toppling.py compares them with a recompiled model).

Hand-engineered policy ("tap forward at rising heights", as a staircase that keeps contact):
from `tap_start_height_m`, push the target forward `tap_forward_m` at that height, then rise
`tap_rise_m` while holding x, and repeat up to `tap_max_height_m`, after which it only pushes
forward.  While the finger is below h* each forward tap slides the object by about
`tap_forward_m`; the first tap above h* starts it tipping, and because the finger keeps going
forward and up it pushes it over.  (Retreating between taps would let a tipping object fall
back upright: it only topples once the finger has pushed it past its balance angle, several cm
of travel.)
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.tasks import toppling_physics as tp
from envs_mjx.tasks.base import (FINGER_GEOM, FINGER_RADIUS_M, TABLE_GEOM, TABLE_TOP_Z, Task,
                                 TaskConfig, register_task)

UPRIGHT_BODY, FOOT_BODY = "lobject", "lobject_foot_body"
UPRIGHT_GEOM, FOOT_GEOM = "lobject_upright", "lobject_foot"
FREE_JOINT = "lobject_free"


@dataclasses.dataclass(frozen=True)
class TopplingConfig(TaskConfig):
    """property_range: toppling height h* (m above the table; uniform).

    Object: upright_size_m = (thickness W along the push, depth B, total height H) in m; the foot
    plate under it has depth B, thickness `foot_thickness_m` and sticks out in front of the upright
    by a length set by h* (toppling_physics.py has the layout).  total_mass_kg is
    the same for every object (so the sliding force mu M g carries no information about h*);
    foot_mass_fraction_range: the foot's share of it at the lowest / highest h*.  The object's back
    face is at x = object_back_x_m, centred on y = object_y_m.
    table_friction: object-table friction mu (h* = d / mu).  finger_friction: finger-object, small
    so that the push is horizontal: it raises the true threshold above h* by at most
    finger_friction * (W + L) (0.9 mm at the default 0.01).  It must be 0 (frictionless, condim 1:
    C MuJoCo either cone, MJX pyramidal cone only) or >= 0.01 (MJX's float32 solver returns NaN
    for pyramidal pairs with friction 1e-3).
    table_solref: MuJoCo solref (time constant s, damping ratio) of the object-table contacts.
    MuJoCo's contact stiffness is per unit mass, so a stiffer contact trades F/T chatter for less
    sinking under hard presses (measured, C backend: 20 ms: sliding F/T x sample std 1.1 N, worst
    penetration in 200 random-action episodes 9.5 mm; 15 ms: 1.4 N, 5.9 mm; 10 ms: 2.0 N,
    2.2 mm).  The default keeps MuJoCo's 20 ms: the F/T is the learned filter's signal.

    Policy: staircase of taps from tap_start_height_m (fingertip centre above the table), each
    tap_forward_m forward over tap_push_steps env steps, then tap_rise_m up over tap_rise_steps;
    heights capped at tap_max_height_m.  The first tap starts tap_standoff_m behind the face.
    Episode: 160 env steps = 8 s: the staircase reaches the cap after 13 taps = 91 steps, and the
    highest-threshold object (14 cm) has fallen past 60 deg by step ~141.
    The start tip position is behind the face at the first tap's height.
    """

    property_range: tuple[float, float] = (0.04, 0.14)
    episode_steps: int = 160
    start_tip_pos_m: tuple[float, float, float] = (0.42, 0.0, 0.03)
    upright_size_m: tuple[float, float, float] = (0.02, 0.08, 0.22)
    foot_thickness_m: float = 0.02
    total_mass_kg: float = 1.0
    foot_mass_fraction_range: tuple[float, float] = (0.5, 0.2)
    table_friction: float = 0.5
    table_solref: tuple[float, float] = (0.02, 1.0)
    finger_friction: float = 0.01
    object_back_x_m: float = 0.45
    object_y_m: float = 0.0
    tap_start_height_m: float = 0.03
    tap_rise_m: float = 0.01
    tap_forward_m: float = 0.01
    tap_max_height_m: float = 0.16
    tap_standoff_m: float = 0.01
    tap_push_steps: int = 5
    tap_rise_steps: int = 2

    def validate(self) -> None:
        super().validate()
        if len(self.upright_size_m) != 3 or not all(np.isfinite(x) and x > 0 for x in self.upright_size_m):
            raise ValueError(f"upright_size_m must be 3 positive sizes, got {self.upright_size_m}")
        if len(self.foot_mass_fraction_range) != 2 or not all(0 < r < 1 for r in self.foot_mass_fraction_range):
            raise ValueError(f"foot_mass_fraction_range must be 2 values in (0, 1), got {self.foot_mass_fraction_range}")
        lo, hi = self.property_range
        w, _, h = self.upright_size_m
        for f in ("foot_thickness_m", "total_mass_kg", "table_friction",
                  "tap_rise_m", "tap_forward_m", "tap_standoff_m"):
            if not (np.isfinite(getattr(self, f)) and getattr(self, f) > 0):
                raise ValueError(f"{f} must be finite and > 0, got {getattr(self, f)}")
        if len(self.table_solref) != 2 or not all(np.isfinite(x) and x > 0 for x in self.table_solref):
            raise ValueError(f"table_solref must be (timeconst s, dampratio), both > 0, got {self.table_solref}")
        if not (self.finger_friction == 0 or 0.01 <= self.finger_friction < 10):
            raise ValueError(f"finger_friction must be 0 (frictionless) or in [0.01, 10), got {self.finger_friction}")
        if not self.foot_thickness_m < h:
            raise ValueError(f"foot_thickness_m must be below the upright's height {h}, got {self.foot_thickness_m}")
        if not lo >= FINGER_RADIUS_M + 0.015:
            raise ValueError(f"property_range low must be >= finger radius + 1.5 cm = {FINGER_RADIUS_M + 0.015} m "
                             f"(a push 1 cm below h* must clear the table), got {self.property_range}")
        if not hi + 0.01 + FINGER_RADIUS_M <= h:
            raise ValueError(f"property_range high + 1 cm + finger radius must fit on the upright (height {h} m), "
                             f"got {self.property_range}")
        grid = np.linspace(lo, hi, 101)
        feet = np.asarray(_shape(self, grid).foot_length_m)
        if not feet.min() >= 0.005:
            raise ValueError(f"property_range {self.property_range} with foot_mass_fraction_range "
                             f"{self.foot_mass_fraction_range}, table_friction {self.table_friction} and upright "
                             f"thickness {w} needs a foot shorter than 5 mm (min {feet.min():.4f} m)")
        for f in ("tap_push_steps", "tap_rise_steps"):
            if int(getattr(self, f)) != getattr(self, f) or getattr(self, f) < 1:
                raise ValueError(f"{f} must be a positive integer, got {getattr(self, f)}")
        if not FINGER_RADIUS_M < self.tap_start_height_m <= self.tap_max_height_m <= h - FINGER_RADIUS_M:
            raise ValueError(f"need finger radius < tap_start_height_m <= tap_max_height_m <= upright height - radius, "
                             f"got {self.tap_start_height_m}, {self.tap_max_height_m}")
        if not self.start_tip_pos_m[0] < self.object_back_x_m - FINGER_RADIUS_M:
            raise ValueError(f"start_tip_pos_m must start behind the object's back face (x < "
                             f"{self.object_back_x_m - FINGER_RADIUS_M}), got {self.start_tip_pos_m}")


def _shape(c: TopplingConfig, toppling_height_m) -> tp.LShape:
    """The object (foot length, masses) whose threshold is `toppling_height_m`."""
    return tp.shape_for_threshold(
        toppling_height_m, threshold_range_m=c.property_range,
        foot_mass_fraction_range=c.foot_mass_fraction_range, total_mass_kg=c.total_mass_kg,
        upright_thickness_m=c.upright_size_m[0], table_friction=c.table_friction)


@register_task
class TopplingTask(Task):
    name = "toppling"
    property_name = "toppling_height_m"
    Config = TopplingConfig
    config: TopplingConfig

    def shape(self, toppling_height_m) -> tp.LShape:
        """The L-object (foot_length_m, upright_mass_kg, foot_mass_kg) for a threshold (m)."""
        return _shape(self.config, toppling_height_m)

    def nominal_height_m(self) -> float:
        """The threshold of the object written in the MJCF (the middle of property_range)."""
        return float(np.mean(self.config.property_range))

    # -- MJCF -----------------------------------------------------------------------------------
    def mjcf_worldbody(self) -> str:
        """The L-object of the nominal threshold (model_overrides reshapes it each episode)."""
        c = self.config
        w, b, h = c.upright_size_m
        t = c.foot_thickness_m
        s = self.shape(self.nominal_height_m())
        foot_len, m_u, m_f = float(s.foot_length_m), float(s.upright_mass_kg), float(s.foot_mass_kg)
        return (
            f'<body name="{UPRIGHT_BODY}" pos="{c.object_back_x_m + w / 2:.9g} {c.object_y_m:.9g} {TABLE_TOP_Z + (h + t) / 2:.9g}">'
            f'<freejoint name="{FREE_JOINT}"/>'
            f'<geom name="{UPRIGHT_GEOM}" type="box" size="{w / 2:.9g} {b / 2:.9g} {(h - t) / 2:.9g}" mass="{m_u:.9g}" '
            f'rgba="0.2 0.5 0.8 1"/>'
            f'<body name="{FOOT_BODY}" pos="{foot_len / 2:.9g} 0 {-h / 2:.9g}">'
            f'<geom name="{FOOT_GEOM}" type="box" size="{(w + foot_len) / 2:.9g} {b / 2:.9g} {t / 2:.9g}" '
            f'mass="{m_f:.9g}" rgba="0.8 0.5 0.2 1"/>'
            f'</body></body>')

    def mjcf_contact(self) -> str:
        """Finger-object: finger_friction (0: frictionless, condim 1); object-table: table_friction."""
        c = self.config
        mu_f = c.finger_friction
        finger = (f'condim="3" friction="{mu_f:.9g} {mu_f:.9g} 0.0001 0.0001 0.0001"' if mu_f > 0
                  else 'condim="1"')
        table = (f'friction="{c.table_friction:.9g} {c.table_friction:.9g} 0.005 0.0001 0.0001" '
                 f'solref="{c.table_solref[0]:.9g} {c.table_solref[1]:.9g}"')
        return (f'<pair geom1="{FINGER_GEOM}" geom2="{UPRIGHT_GEOM}" {finger}/>'
                f'<pair geom1="{FINGER_GEOM}" geom2="{FOOT_GEOM}" {finger}/>'
                f'<pair geom1="{UPRIGHT_GEOM}" geom2="{TABLE_GEOM}" {table}/>'
                f'<pair geom1="{FOOT_GEOM}" geom2="{TABLE_GEOM}" {table}/>')

    # -- per-episode randomisation --------------------------------------------------------------
    @staticmethod
    @functools.lru_cache(maxsize=32)
    def _ids(model: mujoco.MjModel) -> tp.LObjectIds:
        return tp.lobject_ids(model, UPRIGHT_BODY, FOOT_BODY, FOOT_GEOM)

    def model_overrides(self, model: mujoco.MjModel, prop: jax.Array) -> dict[str, jax.Array]:
        """Foot size/position, both boxes' mass and inertia, and the derived constants for h* = prop (m)."""
        c = self.config
        return tp.lobject_model_fields(model, self._ids(model), self.shape(prop), upright_size_m=c.upright_size_m,
                                       foot_thickness_m=c.foot_thickness_m)

    def place_objects(self, model, key, prop, qpos, mocap_pos, mocap_quat):
        """The object upright on the table, back face at object_back_x_m (no random placement)."""
        c = self.config
        w, _, h = c.upright_size_m
        pose = jnp.asarray([c.object_back_x_m + w / 2, c.object_y_m, TABLE_TOP_Z + (h + c.foot_thickness_m) / 2,
                            1.0, 0.0, 0.0, 0.0], jnp.float32)
        return qpos.at[free_joint_qpos_slice(model)].set(pose), mocap_pos, mocap_quat

    # -- hand-engineered baseline ---------------------------------------------------------------
    def tap_waypoint(self, t: jax.Array) -> jax.Array:
        """f32[3]: where the policy wants the fingertip (world, m) after env step t (i32[]).

        Taps k = 0, 1, ...: `tap_push_steps` steps pushing forward at height h_k, then
        `tap_rise_steps` steps rising to h_{k+1}; once h_k reaches `tap_max_height_m` it pushes
        forward every step (no more rise pauses)."""
        c = self.config
        n_push, n_rise = int(c.tap_push_steps), int(c.tap_rise_steps)
        period = n_push + n_rise
        n_taps = int(np.ceil((c.tap_max_height_m - c.tap_start_height_m) / c.tap_rise_m - 1e-9))  # taps below the cap
        t_cap = n_taps * period  # first step at the capped height
        k = jnp.minimum(t // period, n_taps)
        phase = jnp.where(t < t_cap, t % period, 0)
        pushed = jnp.where(t < t_cap, k * n_push + jnp.minimum(phase + 1, n_push),
                           n_taps * n_push + (t - t_cap + 1)).astype(jnp.float32)  # push steps done after step t
        x0 = c.object_back_x_m - FINGER_RADIUS_M - c.tap_standoff_m
        # the first tap also covers the standoff; every tap then advances tap_forward_m
        x = x0 + c.tap_standoff_m * jnp.minimum(pushed, n_push) / n_push + c.tap_forward_m * pushed / n_push
        rise = jnp.clip((phase - n_push + 1).astype(jnp.float32) / n_rise, 0.0, 1.0)
        z = jnp.minimum(c.tap_start_height_m + c.tap_rise_m * (k.astype(jnp.float32) + rise), c.tap_max_height_m)
        return jnp.stack([x, jnp.asarray(c.object_y_m, jnp.float32), TABLE_TOP_Z + z]).astype(jnp.float32)

    def policy(self, t: jax.Array, tip_pos: jax.Array, obs: jax.Array) -> jax.Array:
        """Tap forward at rising heights (see the module docstring): target = the staircase waypoint."""
        return (self.tap_waypoint(t) - tip_pos).astype(jnp.float32)


def free_joint_qpos_slice(model: mujoco.MjModel) -> slice:
    """qpos slice (7 entries: position m, quaternion wxyz) of the object's free joint."""
    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, FREE_JOINT)
    if j < 0 or int(model.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_FREE):
        raise ValueError(f"model has no free joint named {FREE_JOINT!r}")
    adr = int(model.jnt_qposadr[j])
    return slice(adr, adr + 7)


def object_tilt_rad(model: mujoco.MjModel, qpos) -> jax.Array:
    """f32[...]: angle between the object's up axis and the world's (rad); qpos f[..., nq]."""
    q = jnp.asarray(qpos)[..., free_joint_qpos_slice(model)][..., 3:7]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    up_z = 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2)
    return jnp.arccos(jnp.clip(up_z, -1.0, 1.0))
