"""Task `mass`: a cube of fixed size and friction whose mass is uniform in [1, 2] kg.

Friction is chosen so that a steady push reveals the mass (robosuite_defaults.md, "Lessons"):
every contact is an explicit <pair> with its own friction, so nothing depends on MuJoCo's
max()/priority rule:
  * finger-cube 0.1: the finger slides vertically on the cube's face, so it cannot drag the cube
    into the table (with 1.0 everywhere robosuite's push jams and reads ~97 N for 1 and 2 kg);
  * cube-table 0.5: the sliding force mu m g = 4.9-9.8 N stays well below what the servo
    delivers for the policy's push (K * 0.012 m ~ 12.7 N; slower pushes chatter less), and pushing at 1.5 cm above the table
    (below the cube's half-height) cannot tip it (tipping needs F h > m g a, i.e. mu < a / h = 1.7).
The per-episode change is the cube's mass; its inertia scales with it (uniform density, fixed
size) and so do the derived constants MJX does not recompute (body_subtreemass,
body_invweight0, dof_invweight0); tests/test_task_mass.py checks them against mj_setConst.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.tasks.base import (FINGER_GEOM, FINGER_RADIUS_M, TABLE_GEOM, TABLE_TOP_Z, Task,
                                 TaskConfig, body_id, contact_pair, joint_qpos_slice)


@dataclasses.dataclass(frozen=True)
class MassConfig(TaskConfig):
    """property_range: cube mass (kg).  Cube: half size (m), centre xy (m), frictions (sliding).

    Policy: approach a point `push_standoff_m` behind the cube's face at `push_height_m` (tip
    centre above the table), then push forward with target delta `push_delta_m` per env step.
    Episode: 50 env steps = 2.5 s (approach ~0.6 s, then ~1.9 s of steady sliding)."""

    property_range: tuple[float, float] = (1.0, 2.0)
    episode_steps: int = 50
    start_tip_pos_m: tuple[float, float, float] = (0.45, 0.0, 0.10)
    cube_half_size_m: float = 0.025
    cube_xy_m: tuple[float, float] = (0.55, 0.0)
    finger_cube_friction: float = 0.1
    cube_table_friction: float = 0.5
    push_height_m: float = 0.015
    push_standoff_m: float = 0.01
    push_delta_m: float = 0.012
    approach_steps: int = 12
    # The safety box (TaskConfig): the table region around the cube, up to the start height.
    workspace_low_m: tuple[float, float, float] | None = (0.40, -0.08, 0.0)
    workspace_high_m: tuple[float, float, float] | None = (0.70, 0.08, 0.10)

    def validate(self) -> None:
        super().validate()
        if not self.property_range[0] > 0:
            raise ValueError(f"property_range (kg) must be positive, got {self.property_range}")
        for f in ("cube_half_size_m", "finger_cube_friction", "cube_table_friction", "push_delta_m"):
            if not getattr(self, f) > 0:
                raise ValueError(f"{f} must be > 0, got {getattr(self, f)}")
        if not FINGER_RADIUS_M < self.push_height_m < 2 * self.cube_half_size_m:
            raise ValueError(f"push_height_m must lie between the finger radius and the cube top, got {self.push_height_m}")


class MassTask(Task):
    name = "mass"
    property_name = "mass_kg"
    Config = MassConfig
    config: MassConfig

    NOMINAL_MASS_KG = 1.0  # mass written in the MJCF; overrides scale from it

    def mjcf_worldbody(self) -> str:
        c = self.config
        a = c.cube_half_size_m
        return (f'<body name="cube" pos="{c.cube_xy_m[0]} {c.cube_xy_m[1]} {TABLE_TOP_Z + a}">'
                f'<freejoint name="cube_joint"/>'
                f'<geom name="cube" type="box" size="{a} {a} {a}" mass="{self.NOMINAL_MASS_KG}" rgba="0.2 0.5 0.8 1"/>'
                f'</body>')

    def mjcf_contact(self) -> str:
        c = self.config
        return (contact_pair(FINGER_GEOM, "cube", c.finger_cube_friction)
                + contact_pair("cube", TABLE_GEOM, c.cube_table_friction))

    def model_overrides(self, model: mujoco.MjModel, prop: jax.Array,
                        episode_params: dict[str, jax.Array] | None = None) -> dict[str, jax.Array]:
        """Cube mass `prop` (kg): body_mass, body_inertia, body_subtreemass, *_invweight0."""
        b = body_id(model, "cube")
        dofs = np.arange(model.body_dofadr[b], model.body_dofadr[b] + model.body_dofnum[b])
        m0 = float(model.body_mass[b])
        scale = prop / m0
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        return {
            "body_mass": f32(model.body_mass).at[b].set(prop),
            "body_inertia": f32(model.body_inertia).at[b].multiply(scale),
            # the cube is a child of the world: its own subtree, and the world's total
            "body_subtreemass": f32(model.body_subtreemass).at[b].set(prop).at[0].add(prop - m0),
            "body_invweight0": f32(model.body_invweight0).at[b].divide(scale),
            "dof_invweight0": f32(model.dof_invweight0).at[dofs].divide(scale),
        }

    def policy(self, t: jax.Array, tip_pos: jax.Array, obs: jax.Array) -> jax.Array:
        """Approach low behind the cube, then push forward steadily along +x."""
        c = self.config
        behind = jnp.asarray([c.cube_xy_m[0] - c.cube_half_size_m - FINGER_RADIUS_M - c.push_standoff_m,
                              c.cube_xy_m[1], TABLE_TOP_Z + c.push_height_m], jnp.float32)
        # approach: go down first when far behind/above (never sweep through the cube)
        approach = behind - tip_pos
        push = jnp.asarray([c.push_delta_m, 0.0, 0.0], jnp.float32) + jnp.asarray([0.0, 1.0, 1.0], jnp.float32) * approach
        return jnp.where(t < c.approach_steps, approach, push).astype(jnp.float32)

    def informative_contact(self, model, tip, qpos, prop, episode_params):
        """The cube was pushed: its centre moved at least 2 cm on the table from where it started
        (qpos f[B, T+1, nq])."""
        xy = np.asarray(qpos)[..., joint_qpos_slice(model, "cube_joint")][..., :2]
        return (np.linalg.norm(xy - xy[:, :1], axis=-1) >= 0.02).any(axis=1)
