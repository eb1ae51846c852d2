"""Task `friction`: the mass task's 1 kg cube, whose sliding friction coefficient with the table
is uniform in [0.2, 0.8] per episode (a property beyond the paper's three).

Everything but the property is the mass task's (mass.py): the cube, its place, the finger-cube
friction 0.1, the hand-engineered policy (approach low behind the cube, then push steadily along
+x) and the informative contact (the cube was pushed at least 2 cm). A steady push then reads
the sliding force mu m g = 2.0-7.8 N. Why this range and mass:
  * the push's servo force (K * push_delta_m ~ 12.7 N, mass.py) stays above the largest sliding
    force, so the cube slides for every coefficient (a 1.5 kg cube at mu = 0.8 needs 11.8 N,
    too close to it: the push stalls and chatters);
  * the push at 1.5 cm above the table cannot tip the cube for mu < a / h = 1.7;
  * 0.2-0.8 spans dry contacts from smooth plastic to rubber on wood.
The per-episode change is one row of `pair_friction` (the cube-table <pair>): no derived model
constant depends on friction, in MuJoCo or MJX.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.tasks.base import FINGER_GEOM, TABLE_GEOM, contact_pair
from envs_mjx.tasks.mass import MassConfig, MassTask

CUBE_GEOM = "cube"


@dataclasses.dataclass(frozen=True)
class FrictionConfig(MassConfig):
    """property_range: the cube-table sliding friction coefficient (dimensionless). The cube's mass
    is the mass task's nominal 1 kg; `cube_table_friction` is unused (the property replaces it)."""

    property_range: tuple[float, float] = (0.2, 0.8)


def pair_id(model: mujoco.MjModel, geom1: str, geom2: str) -> int:
    """Index of the explicit <pair> between two named geoms (either order); ValueError if none."""
    g1, g2 = (mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in (geom1, geom2))
    for i in range(model.npair):
        if {int(model.pair_geom1[i]), int(model.pair_geom2[i])} == {g1, g2}:
            return i
    raise ValueError(f"the model has no <pair> between {geom1!r} and {geom2!r}")


class FrictionTask(MassTask):
    name = "friction"
    property_name = "friction_coefficient"
    Config = FrictionConfig
    config: FrictionConfig

    def mjcf_contact(self) -> str:
        """The mass task's pairs, the cube-table one at the middle of the range (reset overrides it)."""
        c = self.config
        return (contact_pair(FINGER_GEOM, CUBE_GEOM, c.finger_cube_friction)
                + contact_pair(CUBE_GEOM, TABLE_GEOM, float(np.mean(c.property_range))))

    def model_overrides(self, model: mujoco.MjModel, prop: jax.Array,
                        episode_params: dict[str, jax.Array] | None = None) -> dict[str, jax.Array]:
        """pair_friction f32[npair, 5]: both sliding coefficients of the cube-table pair = prop."""
        row = pair_id(model, CUBE_GEOM, TABLE_GEOM)
        friction = jnp.asarray(model.pair_friction, jnp.float32)
        return {"pair_friction": friction.at[row, :2].set(prop)}
