"""Task `toppling`: an L-shaped object (an upright box on a foot plate, two boxes) whose property
is the minimum pushing height above which it topples instead of sliding.

The upright stands on the table with its back face towards the robot; the foot sticks out
forward (+x, away from the finger) along the table.  The ground truth is the quasi-static
threshold h* = d / mu of toppling_physics.py (d: horizontal distance from the centre of mass to
the foot's front bottom edge, mu: object-table friction), with a nearly frictionless
finger-object contact (0.01) so that the push is horizontal.  Each episode draws the object's
parameters independently, each uniform in its config range: the foot length L, the foot's share
r of the total mass, and the total mass M (which cancels in h* but varies the sliding force
mu M g, so that force says nothing about h*); the property h* = (W/2 + (1 - r/2) L) / mu is derived
from them (`sample_episode`; the parameters are kept in State.episode_params /
CBatchEnv.episode_params).  Defaults: L in [1, 6.5] cm, r in [0.2, 0.5], M in [0.8, 1.6] kg give
h* in [3.5, 13.7] cm (`property_range`, which must contain the derived range: validate checks it).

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
from envs_mjx.tasks.base import (FINGER_RADIUS_M, TABLE_GEOM, TABLE_TOP_Z, Task,
                                 TaskConfig, finger_pair, free_joint_tilt_rad, joint_qpos_slice,
                                 validate_finger_friction)

UPRIGHT_BODY, FOOT_BODY = "lobject", "lobject_foot_body"
UPRIGHT_GEOM, FOOT_GEOM = "lobject_upright", "lobject_foot"
FREE_JOINT = "lobject_free"
TIPPED_TILT_DEG = 20.0  # the object counts as tipped above this tilt (informative contact)


@dataclasses.dataclass(frozen=True)
class TopplingConfig(TaskConfig):
    """property_range: the range of the toppling height h* (m above the table); it must contain the
    h* the parameter ranges below can produce (h* rises with the foot length and falls with the
    foot's mass share; validate names the derived range).  h* is derived, hence not uniform.

    Object: upright_size_m = (thickness W along the push, depth B, total height H) in m; the foot
    plate under it has depth B, thickness `foot_thickness_m` and sticks out in front of the upright
    by the foot length L (toppling_physics.py has the layout).  Per episode, independently and
    uniformly: foot_length_range_m (L, m), foot_mass_fraction_range (r = foot plate mass / total),
    total_mass_range_kg (M; cancels in h*, so the sliding force mu M g carries no information about
    h*).  The canonical object of a given h* (`episode_params_for`, used when only a property is
    given) has the middle r and M and the L that gives that h*.  The object's back
    face is at x = object_back_x_m, centred on y = object_y_m.
    table_friction: object-table friction mu (h* = d / mu).  finger_friction: finger-object, small
    so that the push is horizontal: it raises the true threshold above h* by at most
    finger_friction * (W + L) (0.9 mm at the default 0.01).  It must be 0 (frictionless, condim 1:
    C MuJoCo either cone, MJX pyramidal cone only) or >= 0.01 (MJX's float32 solver returns NaN
    for pyramidal pairs with friction 1e-3).
    table_solref: MuJoCo solref (time constant s, damping ratio) of the object-table contacts.
    MuJoCo's contact stiffness is per unit mass, so a stiffer contact trades F/T chatter for less
    sinking under hard presses (measured with a 1 kg object, C backend, F/T sampled at the last
    physics step: 20 ms: sliding F/T x std 1.1 N, worst penetration in 200 random-action episodes 9.5 mm; 15 ms: 1.4 N, 5.9 mm; 10 ms: 2.0 N,
    2.2 mm).  The default keeps MuJoCo's 20 ms: the F/T is the learned filter's signal.

    Policy: staircase of taps from tap_start_height_m (fingertip centre above the table), each
    tap_forward_m forward over tap_push_steps env steps, then tap_rise_m up over tap_rise_steps;
    heights capped at tap_max_height_m.  The first tap starts tap_standoff_m behind the face.
    Episode: 160 env steps = 8 s: the staircase reaches the cap after 13 taps = 91 steps, and the
    highest-threshold objects (13.7 cm, lightest and heaviest) have fallen past 60 deg by the end
    (tests/test_task_toppling.py).
    The start tip position is behind the face at the first tap's height.
    """

    property_range: tuple[float, float] = (0.035, 0.137)
    episode_steps: int = 160
    start_tip_pos_m: tuple[float, float, float] = (0.42, 0.0, 0.03)
    upright_size_m: tuple[float, float, float] = (0.02, 0.08, 0.22)
    foot_thickness_m: float = 0.02
    foot_length_range_m: tuple[float, float] = (0.01, 0.065)
    foot_mass_fraction_range: tuple[float, float] = (0.2, 0.5)
    total_mass_range_kg: tuple[float, float] = (0.8, 1.6)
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
    # The safety box (TaskConfig): the table region around the object, up to above its top.
    workspace_low_m: tuple[float, float, float] | None = (0.35, -0.08, 0.0)
    workspace_high_m: tuple[float, float, float] | None = (0.65, 0.08, 0.25)

    def validate(self) -> None:
        super().validate()
        if len(self.upright_size_m) != 3 or not all(np.isfinite(x) and x > 0 for x in self.upright_size_m):
            raise ValueError(f"upright_size_m must be 3 positive sizes, got {self.upright_size_m}")
        for f, low_min, high_max in (("foot_length_range_m", 0.005, np.inf), ("foot_mass_fraction_range", 0.0, 1.0),
                                     ("total_mass_range_kg", 0.0, np.inf)):
            r = tuple(getattr(self, f))
            if not (len(r) == 2 and np.isfinite(r[0]) and np.isfinite(r[1]) and low_min < r[0] < r[1] < high_max):
                raise ValueError(f"{f} must be (low, high) with {low_min} < low < high < {high_max}, got {r}")
        lo, hi = self.property_range
        w, _, h = self.upright_size_m
        for f in ("foot_thickness_m", "table_friction",
                  "tap_rise_m", "tap_forward_m", "tap_standoff_m"):
            if not (np.isfinite(getattr(self, f)) and getattr(self, f) > 0):
                raise ValueError(f"{f} must be finite and > 0, got {getattr(self, f)}")
        if len(self.table_solref) != 2 or not all(np.isfinite(x) and x > 0 for x in self.table_solref):
            raise ValueError(f"table_solref must be (timeconst s, dampratio), both > 0, got {self.table_solref}")
        validate_finger_friction(self.finger_friction)
        if not self.foot_thickness_m < h:
            raise ValueError(f"foot_thickness_m must be below the upright's height {h}, got {self.foot_thickness_m}")
        if not lo >= FINGER_RADIUS_M + 0.015:
            raise ValueError(f"property_range low must be >= finger radius + 1.5 cm = {FINGER_RADIUS_M + 0.015} m "
                             f"(a push 1 cm below h* must clear the table), got {self.property_range}")
        if not hi + 0.01 + FINGER_RADIUS_M <= h:
            raise ValueError(f"property_range high + 1 cm + finger radius must fit on the upright (height {h} m), "
                             f"got {self.property_range}")
        d_lo, d_hi = self.derived_property_range()
        if not (lo <= d_lo + 1e-9 and d_hi <= hi + 1e-9):
            raise ValueError(f"property_range {self.property_range} must contain the toppling heights "
                             f"[{d_lo:.6g}, {d_hi:.6g}] m that foot_length_range_m, foot_mass_fraction_range, "
                             f"table_friction and the upright thickness {w} produce")
        feet = np.asarray(_canonical_params(self, np.linspace(lo, hi, 101))["foot_length_m"])
        if not feet.min() >= 0.005:
            raise ValueError(f"property_range {self.property_range}: its canonical objects (middle mass share and "
                             f"mass) need a foot shorter than 5 mm (min {feet.min():.4f} m)")
        for f in ("tap_push_steps", "tap_rise_steps"):
            if int(getattr(self, f)) != getattr(self, f) or getattr(self, f) < 1:
                raise ValueError(f"{f} must be a positive integer, got {getattr(self, f)}")
        if not FINGER_RADIUS_M < self.tap_start_height_m <= self.tap_max_height_m <= h - FINGER_RADIUS_M:
            raise ValueError(f"need finger radius < tap_start_height_m <= tap_max_height_m <= upright height - radius, "
                             f"got {self.tap_start_height_m}, {self.tap_max_height_m}")
        if not self.start_tip_pos_m[0] < self.object_back_x_m - FINGER_RADIUS_M:
            raise ValueError(f"start_tip_pos_m must start behind the object's back face (x < "
                             f"{self.object_back_x_m - FINGER_RADIUS_M}), got {self.start_tip_pos_m}")

    def derived_property_range(self) -> tuple[float, float]:
        """(lowest, highest) h* (m) the parameter ranges produce: the shortest foot with the heaviest
        foot plate, the longest foot with the lightest (h* is monotone in both; M cancels)."""
        w, mu = self.upright_size_m[0], self.table_friction
        (l_lo, l_hi), (r_lo, r_hi) = self.foot_length_range_m, self.foot_mass_fraction_range
        h = lambda length, r: float(tp.toppling_height_m(length, 1 - r, r, w, mu))  # noqa: E731
        return h(l_lo, r_hi), h(l_hi, r_lo)


def _shape_of(params: dict) -> tp.LShape:
    """The object of episode parameters {foot_length_m, foot_mass_fraction, total_mass_kg}."""
    r, m = params["foot_mass_fraction"], params["total_mass_kg"]
    return tp.LShape(params["foot_length_m"], (1 - r) * m, r * m)


def _canonical_params(c: TopplingConfig, toppling_height_m) -> dict:
    """Parameters of the canonical object of threshold `toppling_height_m` (m, numpy or JAX array):
    the middle foot mass share and total mass, and the foot length that gives that threshold."""
    xp = np if isinstance(toppling_height_m, (np.ndarray, np.generic, float, int)) else jnp
    h = xp.asarray(toppling_height_m)
    r = float(np.mean(c.foot_mass_fraction_range))
    return {"foot_length_m": tp.foot_length_for_threshold_m(h, r, c.upright_size_m[0], c.table_friction),
            "foot_mass_fraction": xp.full_like(h, r),
            "total_mass_kg": xp.full_like(h, float(np.mean(c.total_mass_range_kg)))}


class TopplingTask(Task):
    name = "toppling"
    property_name = "toppling_height_m"
    Config = TopplingConfig
    config: TopplingConfig

    def shape(self, toppling_height_m) -> tp.LShape:
        """The canonical L-object (foot_length_m, upright_mass_kg, foot_mass_kg) of a threshold (m)."""
        return _shape_of(_canonical_params(self.config, toppling_height_m))

    @staticmethod
    def shape_of(episode_params: dict) -> tp.LShape:
        """The L-object of episode parameters {foot_length_m, foot_mass_fraction, total_mass_kg}."""
        return _shape_of(episode_params)

    def threshold_of(self, episode_params: dict):
        """h* (m) of episode parameters: toppling_physics.toppling_height_m of their object."""
        s = _shape_of(episode_params)
        return tp.toppling_height_m(s.foot_length_m, s.upright_mass_kg, s.foot_mass_kg,
                                    self.config.upright_size_m[0], self.config.table_friction)

    def nominal_height_m(self) -> float:
        """The threshold of the object written in the MJCF (the middle of property_range)."""
        return float(np.mean(self.config.property_range))

    def nominal_episode_params(self) -> dict:
        """Parameters of the object written in the MJCF: the canonical object of nominal_height_m()."""
        return {k: float(v) for k, v in _canonical_params(self.config, float(self.nominal_height_m())).items()}

    # -- MJCF -----------------------------------------------------------------------------------
    def mjcf_worldbody(self) -> str:
        """The L-object of the nominal threshold (model_overrides reshapes it each episode)."""
        c = self.config
        w, b, h = c.upright_size_m
        t = c.foot_thickness_m
        s = self.shape_of(self.nominal_episode_params())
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
        table = (f'friction="{c.table_friction:.9g} {c.table_friction:.9g} 0.005 0.0001 0.0001" '
                 f'solref="{c.table_solref[0]:.9g} {c.table_solref[1]:.9g}"')
        return (finger_pair(UPRIGHT_GEOM, c.finger_friction) + finger_pair(FOOT_GEOM, c.finger_friction)
                + f'<pair geom1="{UPRIGHT_GEOM}" geom2="{TABLE_GEOM}" {table}/>'
                f'<pair geom1="{FOOT_GEOM}" geom2="{TABLE_GEOM}" {table}/>')

    # -- per-episode randomisation --------------------------------------------------------------
    @staticmethod
    @functools.lru_cache(maxsize=32)
    def _ids(model: mujoco.MjModel) -> tp.LObjectIds:
        return tp.lobject_ids(model, UPRIGHT_BODY, FOOT_BODY, FOOT_GEOM)

    def sample_episode(self, key: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
        """Foot length, foot mass share and total mass drawn independently, uniform in their config
        ranges.  Returns (h* f32[] m, derived from them; {foot_length_m, foot_mass_fraction,
        total_mass_kg}: f32[] each)."""
        c = self.config
        k_len, k_frac, k_mass = jax.random.split(key, 3)
        params = {
            "foot_length_m": jax.random.uniform(k_len, (), jnp.float32, *c.foot_length_range_m),
            "foot_mass_fraction": jax.random.uniform(k_frac, (), jnp.float32, *c.foot_mass_fraction_range),
            "total_mass_kg": jax.random.uniform(k_mass, (), jnp.float32, *c.total_mass_range_kg),
        }
        return jnp.asarray(self.threshold_of(params), jnp.float32), params

    def episode_params_for(self, prop: jax.Array) -> dict[str, jax.Array]:
        """The canonical object of threshold `prop` (m): middle mass share and mass, foot length solved."""
        return _canonical_params(self.config, prop)

    def model_overrides(self, model: mujoco.MjModel, prop: jax.Array,
                        episode_params: dict[str, jax.Array] | None = None) -> dict[str, jax.Array]:
        """Foot size/position, both boxes' mass and inertia, and the derived constants of the episode's
        object (`episode_params`; if None or empty, the canonical object of h* = prop)."""
        c = self.config
        params = episode_params if episode_params else self.episode_params_for(prop)
        return tp.lobject_model_fields(model, self._ids(model), self.shape_of(params), upright_size_m=c.upright_size_m,
                                       foot_thickness_m=c.foot_thickness_m)

    def place_objects(self, model, key, prop, qpos, mocap_pos, mocap_quat, episode_params=None):
        """The object upright on the table, back face at object_back_x_m (no random placement)."""
        c = self.config
        w, _, h = c.upright_size_m
        pose = jnp.asarray([c.object_back_x_m + w / 2, c.object_y_m, TABLE_TOP_Z + (h + c.foot_thickness_m) / 2,
                            1.0, 0.0, 0.0, 0.0], jnp.float32)
        return qpos.at[joint_qpos_slice(model, FREE_JOINT)].set(pose), mocap_pos, mocap_quat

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

    def informative_contact(self, model, tip, qpos, prop, episode_params):
        """The finger made the object tip (tilt above TIPPED_TILT_DEG), or pushed it (it moved over 1 mm
        in an env step) with the fingertip centre both below and above the threshold h* = prop
        (tip f[B, T+1, 3] m, qpos f[B, T+1, nq])."""
        tipped, moved, height = pushes(model, tip, qpos)
        h = np.asarray(prop)[:, None]
        below, above = (moved & (height < h)).any(axis=1), (moved & (height > h)).any(axis=1)
        return tipped | (below & above)


def pushes(model: mujoco.MjModel, tip, qpos) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the finger did to the object in each episode (tip f[B, T+1, 3] m, qpos f[B, T+1, nq]):
    tipped bool[B] (its tilt passed TIPPED_TILT_DEG), moved bool[B, T] (it moved over 1 mm in env
    step t -> t+1: a push) and height f[B, T] (the fingertip centre above the table at that step's
    end, m)."""
    q = np.asarray(qpos)
    tipped = (np.asarray(object_tilt_rad(model, q)) > np.radians(TIPPED_TILT_DEG)).any(axis=1)
    xy = q[..., joint_qpos_slice(model, FREE_JOINT)][..., :2]
    moved = np.linalg.norm(np.diff(xy, axis=1), axis=-1) > 1e-3
    height = np.asarray(tip)[:, 1:, 2] - TABLE_TOP_Z
    return tipped, moved, height


def object_tilt_rad(model: mujoco.MjModel, qpos) -> jax.Array:
    """f32[...]: angle between the object's up axis and the world's (rad); qpos f[..., nq]."""
    return free_joint_tilt_rad(model, qpos, FREE_JOINT)
