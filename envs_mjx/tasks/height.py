"""Task `height`: a block whose top is uniform in [0.01, 0.15] m above the table.

The block has a FIXED size and is a static body (welded to the world) moved down into the table
at each reset (its top at the sampled height), not resized: the only per-episode model change is
its `body_pos` row, so collision shape, inertia, rbound and AABB all stay valid (a static body has
no inertia in the dynamics, and it only touches the finger).  A `body_pos` override rather than a
mocap body, because the C backend's batched rollout carries no per-env mocap state.
`height_real` is the preset of the paper's real-robot setup: a platform whose top is uniform in
[0.27, 0.34] m.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.tasks.base import (FINGER_GEOM, FINGER_RADIUS_M, TABLE_TOP_Z, Task, TaskConfig,
                                 body_id, contact_pair)


@dataclasses.dataclass(frozen=True)
class HeightConfig(TaskConfig):
    """property_range: block top height above the table (m).  Block half sizes in x, y (m), its
    centre xy (m); its half height is (max height + 2 cm) / 2 so it always reaches below the table.

    Policy: move above the block at the start height for `approach_steps`, then descend with
    target delta `descend_delta_m` per env step and keep pressing.  Episode: 50 env steps = 2.5 s
    (approach 0.4 s; descending from 0.20 m to 0.01 m at ~0.2 m/s takes about 1 s; then pressing)."""

    property_range: tuple[float, float] = (0.01, 0.15)
    episode_steps: int = 50
    start_tip_pos_m: tuple[float, float, float] = (0.45, 0.0, 0.20)
    block_half_xy_m: tuple[float, float] = (0.04, 0.04)
    block_xy_m: tuple[float, float] = (0.55, 0.0)
    descend_delta_m: float = 0.03
    approach_steps: int = 8
    friction: float = 0.5
    # The safety box (TaskConfig): around the block's region, from the start pose's height down to
    # the table; the same for every method (it bounds where, never how, the robot moves).
    workspace_low_m: tuple[float, float, float] | None = (0.45, -0.08, 0.0)
    workspace_high_m: tuple[float, float, float] | None = (0.65, 0.08, 0.20)

    @property
    def block_half_height_m(self) -> float:
        return 0.5 * (self.property_range[1] + 0.02)

    def validate(self) -> None:
        super().validate()
        if not self.property_range[0] > 0:
            raise ValueError(f"property_range (m above the table) must be positive, got {self.property_range}")
        if not self.start_tip_pos_m[2] > self.property_range[1] + FINGER_RADIUS_M + 0.02:
            raise ValueError(f"start_tip_pos_m z={self.start_tip_pos_m[2]} must be >= 2 cm above the tallest block "
                             f"({self.property_range[1]} m) plus the finger radius")
        if not self.descend_delta_m > 0:
            raise ValueError(f"descend_delta_m must be > 0, got {self.descend_delta_m}")


HEIGHT_REAL_ROBOT = HeightConfig(property_range=(0.27, 0.34), start_tip_pos_m=(0.45, 0.0, 0.40),
                                 block_half_xy_m=(0.06, 0.06), workspace_low_m=(0.45, -0.12, 0.0),
                                 workspace_high_m=(0.65, 0.12, 0.40))


class HeightTask(Task):
    name = "height"
    property_name = "height_m"
    Config = HeightConfig
    config: HeightConfig

    def mjcf_worldbody(self) -> str:
        c = self.config
        hz = c.block_half_height_m
        return (f'<body name="block" pos="{c.block_xy_m[0]} {c.block_xy_m[1]} {TABLE_TOP_Z - hz}">'
                f'<geom name="block" type="box" size="{c.block_half_xy_m[0]} {c.block_half_xy_m[1]} {hz}" rgba="0.3 0.7 0.3 1"/>'
                f'</body>')

    def mjcf_contact(self) -> str:
        return contact_pair(FINGER_GEOM, "block", self.config.friction)

    def model_overrides(self, model: mujoco.MjModel, prop: jax.Array,
                        episode_params: dict[str, jax.Array] | None = None) -> dict[str, jax.Array]:
        """Block top at `prop` m above the table: body_pos of the block = top - half height."""
        b = body_id(model, "block")
        z = TABLE_TOP_Z + prop - self.config.block_half_height_m
        return {"body_pos": jnp.asarray(model.body_pos, jnp.float32).at[b, 2].set(z)}

    def policy(self, t: jax.Array, tip_pos: jax.Array, obs: jax.Array) -> jax.Array:
        """Move above the block centre at the start height, then go straight down and press."""
        c = self.config
        above = jnp.asarray([c.block_xy_m[0], c.block_xy_m[1], c.start_tip_pos_m[2]], jnp.float32)
        approach = above - tip_pos
        descend = jnp.concatenate([approach[:2], jnp.asarray([-c.descend_delta_m], jnp.float32)])
        return jnp.where(t < c.approach_steps, approach, descend).astype(jnp.float32)


    def informative_contact(self, model, tip, qpos, prop, episode_params):
        """The fingertip rested on the block's top at least once: inside its footprint, the tip
        sphere's bottom within 1 cm of the top (tip f[B, T+1, 3], prop f[B] m)."""
        c = self.config
        (cx, cy), (hx, hy) = c.block_xy_m, c.block_half_xy_m
        inside = (np.abs(tip[..., 0] - cx) < hx) & (np.abs(tip[..., 1] - cy) < hy)
        on_top = tip[..., 2] - TABLE_TOP_Z - FINGER_RADIUS_M - np.asarray(prop)[:, None] < 0.01
        return (inside & on_top).any(axis=1)


class HeightRealRobotTask(HeightTask):
    """The paper's real-robot preset: platform top uniform in [0.27, 0.34] m."""

    name = "height_real"
    Config = HeightConfig

    @classmethod
    def default_config(cls) -> HeightConfig:
        return HEIGHT_REAL_ROBOT
