"""A template task to copy: the distance to a wall (a new property is one file like this one).

To add a property: copy this file to `envs_mjx/tasks/<name>.py`, rename the classes and `name`,
change the object, its per-episode change and the policy, then add one line to
`envs_mjx.tasks.base.TASKS` (`"<name>": "envs_mjx.tasks.<name>:<Class>"`), or call
`envs_mjx.tasks.base.register_task` from your own package. `activetouch train --task <name>` then
runs the method on it. tests/test_task_template.py checks this file's physics and that a copy of
it trains with no other edit.

The wall is a fixed-size static box whose front face is at x = the property (m, world): the only
per-episode change is its `body_pos` row (the C backend carries no per-env mocap state, and moving
a fixed-size body keeps every derived model constant valid).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.tasks.base import (FINGER_GEOM, FINGER_RADIUS_M, TABLE_TOP_Z, Task, TaskConfig, body_id,
                                 contact_pair)


@dataclasses.dataclass(frozen=True)
class WallConfig(TaskConfig):
    """property_range: x of the wall's front face (m, world). The wall: half sizes (m), centre y.
    Policy: push forward at the start height by `push_delta_m` per env step (50 steps = 2.5 s)."""

    property_range: tuple[float, float] = (0.50, 0.60)
    start_tip_pos_m: tuple[float, float, float] = (0.45, 0.0, 0.06)
    wall_half_size_m: tuple[float, float, float] = (0.02, 0.08, 0.05)
    wall_y_m: float = 0.0
    push_delta_m: float = 0.02
    friction: float = 0.5
    # The safety box: the region in front of and around the wall.
    workspace_low_m: tuple[float, float, float] | None = (0.40, -0.08, 0.0)
    workspace_high_m: tuple[float, float, float] | None = (0.70, 0.08, 0.12)

    def validate(self) -> None:
        super().validate()
        if not self.start_tip_pos_m[0] + FINGER_RADIUS_M < self.property_range[0]:
            raise ValueError(f"start_tip_pos_m x={self.start_tip_pos_m[0]} must lie in front of the nearest wall "
                             f"({self.property_range[0]} m) by more than the finger radius")
        if not self.push_delta_m > 0:
            raise ValueError(f"push_delta_m must be > 0, got {self.push_delta_m}")


class WallTask(Task):
    name = "wall"
    property_name = "wall_x_m"
    Config = WallConfig
    config: WallConfig

    def mjcf_worldbody(self) -> str:
        c = self.config
        hx, hy, hz = c.wall_half_size_m
        return (f'<body name="wall" pos="{c.property_range[0] + hx} {c.wall_y_m} {TABLE_TOP_Z + hz}">'
                f'<geom name="wall" type="box" size="{hx} {hy} {hz}" rgba="0.7 0.5 0.3 1"/></body>')

    def mjcf_contact(self) -> str:
        return contact_pair(FINGER_GEOM, "wall", self.config.friction)

    def model_overrides(self, model: mujoco.MjModel, prop: jax.Array,
                        episode_params: dict[str, jax.Array] | None = None) -> dict[str, jax.Array]:
        """The wall's body_pos: front face at x = prop."""
        b = body_id(model, "wall")
        x = prop + self.config.wall_half_size_m[0]
        return {"body_pos": jnp.asarray(model.body_pos, jnp.float32).at[b, 0].set(x)}

    def policy(self, t: jax.Array, tip_pos: jax.Array, obs: jax.Array) -> jax.Array:
        """Straight forward at the start height (the wall stops the finger)."""
        return jnp.asarray([self.config.push_delta_m, 0.0, 0.0], jnp.float32)

    def informative_contact(self, model, tip, qpos, prop, episode_params):
        """The fingertip reached the wall's face (within 5 mm) below its top (tip f[B, T+1, 3] m)."""
        hz = 2 * self.config.wall_half_size_m[2]
        at_face = tip[..., 0] + FINGER_RADIUS_M > np.asarray(prop)[:, None] - 0.005
        below_top = tip[..., 2] < TABLE_TOP_Z + hz
        return (at_face & below_top).any(axis=1)
