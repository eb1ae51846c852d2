"""Task `com`: a box of fixed outer size and mass whose centre of mass is offset along x (away
from the finger) by d, uniform in [-3, 3] cm per episode (a property beyond the paper's three).

The box is a light shell (0.2 kg, uniform, 10 x 6 x 12 cm) holding a lead plate (0.8 kg, 1 cm
thick, spanning the shell's y-z cross-section) whose x position p sets d = p m_plate / M.
Moving a fixed body keeps every mass and inertia; the derived constants that change with p
(body_invweight0, dof_invweight0, dof_M0) are computed from the free body's mass matrix
(toppling_physics's rigid-body helpers) and checked against mj_setConst in tests/test_task_com.py.

What reveals d.  A frictionless finger pushing the back face along +x at height h tips the box
about its front bottom edge once F h > M g (a - d) (a = half length), before it slides if
F < mu M g. The peak push force before tipping is therefore
    F* = M g (a - d) / h,
1.96-7.85 N at the defaults (h = 10 cm, M = 1 kg). The table friction (1.0) is chosen so that
every box of the range tips rather than slides at that height: (a - d_min) / h = 0.8 < mu.
d = +-3 cm (not +-4) keeps that margin (20 %) with a box no taller than 12 cm and the plate
inside the shell; the finger's friction (0.01) keeps the push horizontal, as in the toppling task.

Policy: a waypoint behind the back face at the push height, advancing `push_speed_m` per env
step (4 cm/s): the impedance spring's force ramps up on contact until the box tips, so the F/T
x-force peaks at F*.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.tasks import toppling_physics as tp
from envs_mjx.tasks.base import (FINGER_RADIUS_M, TABLE_GEOM, TABLE_TOP_Z, Task, TaskConfig, body_id, contact_pair,
                                 finger_pair, free_joint_tilt_rad, validate_finger_friction)

BOX_BODY, PLATE_BODY, BOX_GEOM, FREE_JOINT = "com_box", "com_plate", "com_box", "com_box_joint"
TIPPED_DEG = 10.0  # tilt beyond which the box has tipped (informative_contact)


@dataclasses.dataclass(frozen=True)
class ComConfig(TaskConfig):
    """property_range: the centre of mass's offset d from the box's centre along +x (m, + = away
    from the finger). box_size_m: full outer sizes (m); the box's centre at box_xy_m. shell_mass_kg,
    plate_mass_kg, plate_thickness_m: the two parts (the plate spans the box's y-z section).
    table_friction, finger_friction: box-table and finger-box sliding friction.
    Policy: push at push_height_m (fingertip centre above the table), starting push_standoff_m
    behind the back face, advancing push_speed_m per env step. Episode: 50 env steps = 2.5 s."""

    property_range: tuple[float, float] = (-0.03, 0.03)
    start_tip_pos_m: tuple[float, float, float] = (0.43, 0.0, 0.10)
    box_size_m: tuple[float, float, float] = (0.10, 0.06, 0.12)
    box_xy_m: tuple[float, float] = (0.50, 0.0)
    shell_mass_kg: float = 0.2
    plate_mass_kg: float = 0.8
    plate_thickness_m: float = 0.01
    table_friction: float = 1.0
    finger_friction: float = 0.01
    push_height_m: float = 0.10
    push_standoff_m: float = 0.01
    push_speed_m: float = 0.002
    # The safety box (TaskConfig): the table region around the box, up to above its top; the
    # tipped box lies within it.
    workspace_low_m: tuple[float, float, float] | None = (0.38, -0.08, 0.0)
    workspace_high_m: tuple[float, float, float] | None = (0.68, 0.08, 0.16)

    def validate(self) -> None:
        super().validate()
        for f in ("shell_mass_kg", "plate_mass_kg", "plate_thickness_m", "table_friction", "push_speed_m",
                  "push_standoff_m"):
            if not (np.isfinite(getattr(self, f)) and getattr(self, f) > 0):
                raise ValueError(f"{f} must be finite and > 0, got {getattr(self, f)}")
        if len(self.box_size_m) != 3 or not all(np.isfinite(x) and x > 0 for x in self.box_size_m):
            raise ValueError(f"box_size_m must be 3 positive sizes, got {self.box_size_m}")
        a, height = self.box_size_m[0] / 2, self.box_size_m[2]
        plate_reach = max(abs(x) for x in self.property_range) * self.total_mass_kg / self.plate_mass_kg
        if not plate_reach + self.plate_thickness_m / 2 <= a:
            raise ValueError(f"property_range {self.property_range} needs the plate {plate_reach:.4f} m off "
                             f"centre, outside the box (half length {a} m)")
        if not FINGER_RADIUS_M < self.push_height_m < height - FINGER_RADIUS_M:
            raise ValueError(f"push_height_m must lie between the finger radius and the box top minus it, "
                             f"got {self.push_height_m}")
        lever = (a - self.property_range[0]) / self.push_height_m
        if not lever < self.table_friction:
            raise ValueError(f"table_friction {self.table_friction} must exceed (a - d_min) / push_height_m = "
                             f"{lever:.3f}, or the lowest-offset boxes slide instead of tipping")
        validate_finger_friction(self.finger_friction)
        if not self.start_tip_pos_m[0] < self.box_xy_m[0] - a - FINGER_RADIUS_M:
            raise ValueError(f"start_tip_pos_m must start behind the box's back face, got {self.start_tip_pos_m}")

    @property
    def total_mass_kg(self) -> float:
        return self.shell_mass_kg + self.plate_mass_kg

    def tip_force_n(self, offset_m):
        """F* = M g (a - d) / h (N): the push force at which a box of offset d tips (see the module)."""
        return self.total_mass_kg * 9.81 * (self.box_size_m[0] / 2 - offset_m) / self.push_height_m


class ComTask(Task):
    name = "com"
    property_name = "com_offset_m"
    Config = ComConfig
    config: ComConfig

    def plate_x_m(self, offset_m):
        """The plate's x (m) from the box's centre that puts the centre of mass at `offset_m`."""
        return offset_m * self.config.total_mass_kg / self.config.plate_mass_kg

    def _plate_inertia(self) -> jax.Array:
        """f32[3]: the plate's principal moments (kg m^2)."""
        c = self.config
        size = jnp.asarray((c.plate_thickness_m,) + tuple(c.box_size_m[1:]), jnp.float32)
        return tp.box_inertia_kgm2(jnp.float32(c.plate_mass_kg), size)

    # -- MJCF -----------------------------------------------------------------------------------
    def mjcf_worldbody(self) -> str:
        """The box with its plate at the middle of the range (reset moves the plate)."""
        c = self.config
        hx, hy, hz = (x / 2 for x in c.box_size_m)
        p = float(self.plate_x_m(np.mean(c.property_range)))
        ixx, iyy, izz = (float(x) for x in self._plate_inertia())
        return (f'<body name="{BOX_BODY}" pos="{c.box_xy_m[0]} {c.box_xy_m[1]} {TABLE_TOP_Z + hz}">'
                f'<freejoint name="{FREE_JOINT}"/>'
                f'<geom name="{BOX_GEOM}" type="box" size="{hx} {hy} {hz}" mass="{c.shell_mass_kg}" '
                f'rgba="0.3 0.6 0.4 1"/>'
                f'<body name="{PLATE_BODY}" pos="{p:.9g} 0 0">'
                f'<inertial pos="0 0 0" mass="{c.plate_mass_kg}" diaginertia="{ixx:.9g} {iyy:.9g} {izz:.9g}"/>'
                f'</body></body>')

    def mjcf_contact(self) -> str:
        c = self.config
        return finger_pair(BOX_GEOM, c.finger_friction) + contact_pair(BOX_GEOM, TABLE_GEOM, c.table_friction)

    # -- per-episode randomisation --------------------------------------------------------------
    @staticmethod
    @functools.lru_cache(maxsize=32)
    def _ids(model: mujoco.MjModel) -> tuple[int, int, int]:
        """(box body, plate body, first dof of the box's free joint), checking the layout."""
        box, plate = body_id(model, BOX_BODY), body_id(model, PLATE_BODY)
        if model.body_parentid[plate] != box or model.body_jntnum[plate] != 0:
            raise ValueError("the plate must be a joint-less child of the box")
        return box, plate, int(model.jnt_dofadr[model.body_jntadr[box]])

    def model_overrides(self, model: mujoco.MjModel, prop: jax.Array,
                        episode_params: dict[str, jax.Array] | None = None) -> dict[str, jax.Array]:
        """The plate's body_pos for offset `prop` (m), and the constants MuJoCo derives from it."""
        c = self.config
        f32 = jnp.float32
        box, plate, dof = self._ids(model)
        p = jnp.stack([jnp.asarray(self.plate_x_m(prop), f32), jnp.zeros((), f32), jnp.zeros((), f32)])
        masses = jnp.asarray([c.shell_mass_kg, c.plate_mass_kg], f32)
        coms = jnp.stack([jnp.zeros(3, f32), p])
        inertias = jnp.stack([tp.box_inertia_kgm2(jnp.float32(c.shell_mass_kg), jnp.asarray(c.box_size_m, f32)),
                              self._plate_inertia()])
        mass_matrix = tp.free_body_mass_matrix(masses, coms, inertias, jnp.asarray(model.dof_armature[dof:dof + 6], f32))
        body_iw, dof_iw, dof_m0 = tp.free_body_invweights(mass_matrix, coms)
        return {
            "body_pos": jnp.asarray(model.body_pos, f32).at[plate].set(p),
            "body_invweight0": jnp.asarray(model.body_invweight0, f32).at[box].set(body_iw[0]).at[plate].set(body_iw[1]),
            "dof_invweight0": jnp.asarray(model.dof_invweight0, f32).at[dof:dof + 6].set(dof_iw),
            "dof_M0": jnp.asarray(model.dof_M0, f32).at[dof:dof + 6].set(dof_m0),
        }

    # -- hand-engineered baseline ---------------------------------------------------------------
    def policy(self, t: jax.Array, tip_pos: jax.Array, obs: jax.Array) -> jax.Array:
        """Target = a waypoint advancing from behind the back face at the push height."""
        c = self.config
        x0 = c.box_xy_m[0] - c.box_size_m[0] / 2 - FINGER_RADIUS_M - c.push_standoff_m
        x = x0 + c.push_speed_m * (t + 1).astype(jnp.float32)
        waypoint = jnp.stack([x, jnp.float32(c.box_xy_m[1]), jnp.float32(TABLE_TOP_Z + c.push_height_m)])
        return (waypoint - tip_pos).astype(jnp.float32)

    # -- behaviour metric -----------------------------------------------------------------------
    def informative_contact(self, model, tip, qpos, prop, episode_params):
        """The box tipped past TIPPED_DEG (its peak push force then reveals d; qpos f[B, T+1, nq])."""
        return (np.asarray(free_joint_tilt_rad(model, qpos, FREE_JOINT)) > np.radians(TIPPED_DEG)).any(axis=1)
