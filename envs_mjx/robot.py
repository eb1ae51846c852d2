"""The robot: our own MJCF of a Franka Panda with a single rigid finger under a wrist F/T body.

Written from ../shared/reference/franka_panda.md (Craig DH chain, published joint limits, link
masses and centres of mass; principal inertias of the published order, diagonal) and
robosuite_defaults.md (joint damping / armature / frictionloss, 20 Hz control, 2 ms physics).

The controller lives INSIDE the MJCF so that both backends run literally the same controller and
the C engine needs no Python call per physics step:
  * six `position` actuators with a site transmission on the fingertip site `tip` and the fixed
    world site `ref` (identity frame at the world origin, so a translational servo's length is
    simply the tip's world coordinate, and a rotational servo's length is the tip frame's
    rotation vector relative to the world frame);
  * 3 translational servos (stiffness `kp_pos_n_per_m`) track the fingertip target; 3 rotational
    servos (`kp_rot_nm_per_rad`, target 0) hold the finger pointing down;
  * `gravcomp="1"` on every robot body (gravity compensation; Coriolis terms are left to the
    servos' damping, which at these speeds is what robosuite's compensation buys);
  * a weak joint-space posture spring (joint stiffness, springref = the start posture) as the
    null-space term (robosuite: N^T M (10 (q0 - q) - ...)).
Every geom has contype = conaffinity = 0: contacts exist only as explicit <pair>s (finger-table
here; finger-object and object-table from the task), which keeps MJX's collision work minimal.
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np

from envs_mjx.tasks.base import FINGER_GEOM, FINGER_RADIUS_M, TABLE_GEOM, TABLE_TOP_Z, TIP_SITE, Task

JOINT_RANGES_RAD = (
    (-2.8973, 2.8973), (-1.7628, 1.7628), (-2.8973, 2.8973), (-3.0718, -0.0698),
    (-2.8973, 2.8973), (-0.0175, 3.7525), (-2.8973, 2.8973),
)
READY_QPOS_RAD = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)  # finger pointing down
# (mass kg, com m, diagonal principal inertia kg m^2); base = link 0.
LINK_INERTIALS = (
    (0.630, (-0.041, 0.000, 0.050), (0.0032, 0.0039, 0.0043)),
    (4.971, (0.0039, 0.0021, -0.0476), (0.70, 0.70, 0.0091)),
    (0.647, (-0.0031, -0.0287, 0.0035), (0.0080, 0.028, 0.026)),
    (3.229, (0.0275, 0.0393, -0.0665), (0.037, 0.036, 0.011)),
    (3.588, (-0.0532, 0.1044, 0.0275), (0.026, 0.020, 0.028)),
    (1.226, (-0.0120, 0.0411, -0.0384), (0.036, 0.029, 0.0086)),
    (1.667, (0.0601, -0.0141, -0.0105), (0.0020, 0.0044, 0.0054)),
    (0.736, (0.0105, -0.0043, 0.0616), (0.0125, 0.010, 0.0048)),
)
# (pos, quat) of link i (1..7) in its parent, from the DH table.
_RX_M90 = "0.70710678 -0.70710678 0 0"
_RX_P90 = "0.70710678 0.70710678 0 0"
LINK_FRAMES = (
    ("0 0 0.333", "1 0 0 0"),
    ("0 0 0", _RX_M90),
    ("0 -0.316 0", _RX_P90),
    ("0.0825 0 0", _RX_P90),
    ("-0.0825 0.384 0", _RX_M90),
    ("0 0 0", _RX_P90),
    ("0.088 0 0", _RX_P90),
)
FLANGE_OFFSET_M = 0.107  # along link 7's z
ARMATURE = (5.0, 2.5, 1.67, 1.25, 1.0, 0.83, 0.71)  # robosuite: 5 / i
DAMPING = (0.1, 0.1, 0.1, 0.1, 0.1, 0.01, 0.01)
FRICTIONLOSS = 0.1
FT_READINGS = ("mean", "last")  # RobotConfig.ft_reading choices


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """Robot, controller and simulation settings shared by all tasks.

    Controller mapping to robosuite's OSC_POSITION (kp = 150 1/s^2, damping ratio 1,
    F = Lambda (kp e - kd v)): its effective Cartesian stiffness is kp * Lambda, Lambda being the
    operational-space inertia at the fingertip.  MuJoCo's site servos are a plain per-axis
    spring-damper, so each servo i gets stiffness  K_i = osc_kp_per_s2 * Lambda_ii  and damping
    D_i = 2 * damp_ratio * sqrt(K_i * Lambda_ii), with Lambda_ii = 1 / (J M^-1 J^T)_ii (MuJoCo's
    own "reflected inertia", the quantity its `dampratio` uses) evaluated at the start posture,
    armature included.  That is robosuite's OSC restricted to the diagonal of Lambda, so the
    closed loop has robosuite's bandwidth (sqrt(150) = 12 rad/s) and speed (at most
    kp * max_delta / kd = 0.3 m/s).  With robosuite's armature Lambda_ii is 7-10 kg here, i.e.
    K ~ 1,000-1,500 N/m (the reference's "a few hundred N/m" is an estimate for a lighter
    Lambda); `servo_gains(model)` returns the values in use.  Rotation the same with
    osc_rot_kp_per_s2 and the rotational reflected inertia.  The orientation target is fixed
    finger-down (robosuite re-anchors it to the current orientation every env step).

    Timing: control_hz = 20 with physics_dt_s = 0.002 (robosuite's values; 25 physics steps per
    env step).  We keep 2 ms: the throughput targets count physics steps, so a larger step would
    not raise physics_steps_per_s, and it would stiffen the contact dynamics relative to dt.
    Integrator implicitfast (stable with the large armature/damping; MJX supports it).  Solver:
    Newton, 10 iterations / 10 line-search iterations, elliptic friction cone (robosuite's cone).
    Both measured on the mass push (C MuJoCo, 20 masses, mean F/T x-force over the push):
    4 iterations leave the finger-cube-table contact unconverged (the push chatters; correlation
    with mass 0.66), 10 give 0.996 at physics rate (20 or 50 no better); with a pyramidal cone
    the cube rocks on its corner contacts and the force chatters (coefficient of variation 0.35,
    env-rate correlation 0.95), elliptic halves that (0.16, 0.987) and the slope of force vs mass
    (4.6 N/kg) approaches mu g = 4.9.  No fluid forces (robosuite's air drag is negligible for
    these motions and costly in MJX).

    F/T read-out (`ft_reading`): "mean" (default) observes the force and torque AVERAGED over the
    env step's `substeps` physics steps, like a real F/T sensor whose anti-aliasing low-pass
    (or the driver's averaging of its ~1 kHz samples) precedes the 20 Hz read-out; "last" observes
    the sample of the env step's last physics step.  Measured (toppling push, sliding object):
    the last-step sample chatters with std ~1 N, the env-step mean ~0.2 N.  Joint angles and the
    tip position are always the last physics step's.  Both backends do the same (C: the mean of
    mujoco.rollout's per-step sensordata; MJX: a running sum inside the substep scan).

    Speed (C backend, height task, batch 64, measured side by side in one process on the shared
    2-core machine, physics steps per CPU second): default ~164k; joint_frictionloss_nm = 0
    ~222k (+35 %: without friction loss the arm has no constraint rows in free motion, so the
    solver is skipped; with it, 7 rows every step); pyramidal cone, 3-5 solver iterations,
    thread-pool chunk size or nthread 1/4: within +-3 % (the solver converges in a few
    iterations; contacts are rare in free motion).  The F/T sensors cost ~8 % (mj_rnePostConstraint
    each step); one mujoco.rollout call per env step costs ~9 % over one call for a whole horizon
    (cold solver warm start and dispatch), which the tip-relative action needs (the servo target
    depends on the tip position measured at each env step).  We keep robosuite's friction loss.
    """

    control_hz: float = 20.0
    physics_dt_s: float = 0.002
    osc_kp_per_s2: float = 150.0
    osc_rot_kp_per_s2: float = 150.0
    damp_ratio: float = 1.0
    posture_stiffness_nm_per_rad: float = 0.5
    max_delta_m: float = 0.05
    workspace_low_m: tuple[float, float, float] = (0.20, -0.40, TABLE_TOP_Z - 0.03)
    workspace_high_m: tuple[float, float, float] = (0.80, 0.40, 0.70)
    solver_iterations: int = 10
    cone: str = "elliptic"
    ls_iterations: int = 10
    ft_mass_kg: float = 0.05  # F/T sensor housing (between flange and finger)
    finger_mass_kg: float = 0.10
    finger_length_m: float = 0.10  # from the F/T body to the fingertip sphere's centre
    ft_reading: str = "mean"  # "mean": F/T averaged over the env step's physics steps; "last": last sample
    joint_frictionloss_nm: float = FRICTIONLOSS  # robosuite's Panda value; see the speed note above

    @property
    def substeps(self) -> int:
        """Physics steps per env step."""
        return int(round(1.0 / (self.control_hz * self.physics_dt_s)))

    def validate(self) -> None:
        n = 1.0 / (self.control_hz * self.physics_dt_s)
        if self.control_hz <= 0 or self.physics_dt_s <= 0 or abs(n - round(n)) > 1e-6:
            raise ValueError(f"1/(control_hz*physics_dt_s) must be a positive integer, got {n} "
                             f"(control_hz={self.control_hz}, physics_dt_s={self.physics_dt_s})")
        for f in ("osc_kp_per_s2", "osc_rot_kp_per_s2", "damp_ratio", "max_delta_m",
                  "ft_mass_kg", "finger_mass_kg", "finger_length_m"):
            if not getattr(self, f) > 0:
                raise ValueError(f"{f} must be > 0, got {getattr(self, f)}")
        if not (np.isfinite(self.joint_frictionloss_nm) and self.joint_frictionloss_nm >= 0):
            raise ValueError(f"joint_frictionloss_nm must be finite and >= 0, got {self.joint_frictionloss_nm}")
        if self.posture_stiffness_nm_per_rad < 0:
            raise ValueError(f"posture_stiffness_nm_per_rad must be >= 0, got {self.posture_stiffness_nm_per_rad}")
        if any(lo >= hi for lo, hi in zip(self.workspace_low_m, self.workspace_high_m)):
            raise ValueError(f"workspace_low_m must be below workspace_high_m, got "
                             f"{self.workspace_low_m} vs {self.workspace_high_m}")
        if self.ft_reading not in FT_READINGS:
            raise ValueError(f"ft_reading must be one of {FT_READINGS}, got {self.ft_reading!r}")
        if self.cone not in ("pyramidal", "elliptic"):
            raise ValueError(f"cone must be 'pyramidal' or 'elliptic', got {self.cone!r}")
        for f in ("solver_iterations", "ls_iterations"):
            if getattr(self, f) < 1:
                raise ValueError(f"{f} must be >= 1, got {getattr(self, f)}")


def _vec(v) -> str:
    return " ".join(f"{x:.9g}" for x in v)


def _segment(child_origin: str) -> str:
    """A visual capsule from a link's joint to its child's origin (none when they coincide), so
    that renders show a connected arm; massless and collision-free like every visual geom."""
    if all(float(x) == 0.0 for x in child_origin.split()):
        return ""
    return f'<geom class="visual" fromto="0 0 0 {child_origin}" size="0.035"/>'


def robot_mjcf(cfg: RobotConfig, task: Task, spring_ref: np.ndarray, tip_quat: np.ndarray,
               kp: np.ndarray, kv: np.ndarray) -> str:
    """Full MJCF (robot + table + the task's objects) as a string."""
    links = []
    child_origins = [pos for pos, _ in LINK_FRAMES[1:]] + [f"0 0 {FLANGE_OFFSET_M}"]
    for i in range(7):
        mass, com, inertia = LINK_INERTIALS[i + 1]
        pos, quat = LINK_FRAMES[i]
        lo, hi = JOINT_RANGES_RAD[i]
        links.append(
            f'<body name="link{i + 1}" pos="{pos}" quat="{quat}" gravcomp="1">'
            f'<inertial pos="{_vec(com)}" mass="{mass}" diaginertia="{_vec(inertia)}"/>'
            f'<joint name="joint{i + 1}" range="{lo} {hi}" armature="{ARMATURE[i]}" damping="{DAMPING[i]}" '
            f'frictionloss="{cfg.joint_frictionloss_nm:.9g}" stiffness="{cfg.posture_stiffness_nm_per_rad}" springref="{spring_ref[i]:.9g}"/>'
            f'<geom class="visual" fromto="0 0 -0.05 0 0 0.05" size="0.05"/>'
            + _segment(child_origins[i])
        )
    L = cfg.finger_length_m
    tool = (
        f'<body name="ft_sensor" pos="0 0 {FLANGE_OFFSET_M}" gravcomp="1">'
        f'<inertial pos="0 0 0.005" mass="{cfg.ft_mass_kg}" diaginertia="1e-5 1e-5 1e-5"/>'
        f'<geom class="visual" type="cylinder" pos="0 0 0.005" size="0.03 0.005"/>'
        f'<site name="ft_site" quat="{_vec(tip_quat)}" size="0.005"/>'
        f'<body name="finger" pos="0 0 0.01" gravcomp="1">'
        f'<inertial pos="0 0 {L / 2:.6g}" mass="{cfg.finger_mass_kg}" diaginertia="1e-4 1e-4 1e-6"/>'
        f'<geom class="visual" fromto="0 0 0 0 0 {L - FINGER_RADIUS_M:.6g}" size="0.008"/>'
        f'<geom name="{FINGER_GEOM}" type="sphere" pos="0 0 {L:.6g}" size="{FINGER_RADIUS_M}" '
        f'rgba="0.9 0.3 0.2 1" mass="0"/>'
        f'<site name="{TIP_SITE}" pos="0 0 {L:.6g}" quat="{_vec(tip_quat)}" size="0.004"/>'
        f'</body></body>'
    )
    arm = "".join(links) + tool + "</body>" * 7
    base_mass, base_com, base_inertia = LINK_INERTIALS[0]
    servos = "".join(
        f'<position name="servo_{n}" site="{TIP_SITE}" refsite="ref" gear="{g}" kp="{kp[i]:.9g}" kv="{kv[i]:.9g}"/>'
        for i, (n, g) in enumerate((("x", "1 0 0 0 0 0"), ("y", "0 1 0 0 0 0"), ("z", "0 0 1 0 0 0"),
                                    ("rx", "0 0 0 1 0 0"), ("ry", "0 0 0 0 1 0"), ("rz", "0 0 0 0 0 1")))
    )
    return f"""
<mujoco model="activetouch_panda_{task.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.physics_dt_s}" integrator="implicitfast" solver="Newton" cone="{cfg.cone}"
          iterations="{cfg.solver_iterations}" ls_iterations="{cfg.ls_iterations}"/>
  <default>
    <geom contype="0" conaffinity="0"/>
    <default class="visual"><geom type="capsule" group="1" rgba="0.9 0.9 0.9 1" mass="0"/></default>
  </default>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <site name="ref" pos="0 0 0" size="0.01"/>
    <geom name="{TABLE_GEOM}" type="plane" pos="0 0 {TABLE_TOP_Z}" size="1.5 1.5 0.05" rgba="0.6 0.5 0.4 1"/>
    <body name="link0" pos="0 0 {TABLE_TOP_Z}">
      <inertial pos="{_vec(base_com)}" mass="{base_mass}" diaginertia="{_vec(base_inertia)}"/>
      {_segment(LINK_FRAMES[0][0])}
      {arm}
    </body>
    {task.mjcf_worldbody()}
  </worldbody>
  <contact>
    <pair name="finger_table" geom1="{FINGER_GEOM}" geom2="{TABLE_GEOM}" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    {task.mjcf_contact()}
  </contact>
  <actuator>{servos}</actuator>
  <sensor>
    {"".join(f'<jointpos name="q{i + 1}" joint="joint{i + 1}"/>' for i in range(7))}
    <force name="ft_force" site="ft_site"/>
    <torque name="ft_torque" site="ft_site"/>
    <framepos name="tip_pos" objtype="site" objname="{TIP_SITE}"/>
  </sensor>
</mujoco>
"""


SENSOR_JOINTS = slice(0, 7)
SENSOR_FORCE = slice(7, 10)
SENSOR_TORQUE = slice(10, 13)
SENSOR_TIP = slice(13, 16)
SENSOR_FT = slice(7, 13)  # force and torque together (what ft_reading averages)
OBS_DIM = 13  # 7 joint angles (rad) + 3 force (N) + 3 torque (N m)


def _orientation_error(xmat: np.ndarray) -> np.ndarray:
    """Rotation (world frame, rad) that takes a frame with rotation matrix `xmat` to the world frame."""
    r = xmat.reshape(3, 3)
    return 0.5 * sum(np.cross(r[:, k], np.eye(3)[k]) for k in range(3))


def solve_start_posture(model: mujoco.MjModel, tip_target: np.ndarray, seed_q: np.ndarray,
                        iters: int = 300) -> np.ndarray:
    """Damped least-squares IK: arm qpos f64[7] putting the tip site at `tip_target` (world, m)
    with its frame aligned to the world frame (finger down), staying near `seed_q`."""
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, TIP_SITE)
    q = np.array(seed_q, dtype=np.float64)
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    lo, hi = np.array(JOINT_RANGES_RAD).T
    for _ in range(iters):
        data.qpos[:7] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        err = np.concatenate([tip_target - data.site_xpos[site], _orientation_error(data.site_xmat[site])])
        if np.linalg.norm(err) < 1e-9:
            break
        mujoco.mj_jacSite(model, data, jacp, jacr, site)
        J = np.vstack([jacp, jacr])[:, :7]
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), err)
        null = np.eye(7) - np.linalg.pinv(J) @ J
        q = np.clip(q + dq + 0.1 * null @ (np.asarray(seed_q) - q), lo + 1e-3, hi - 1e-3)
    if np.linalg.norm(err) > 1e-5:
        raise ValueError(f"start_tip_pos_m={tuple(tip_target)} is not reachable finger-down (IK error {np.linalg.norm(err):.3g})")
    return q


def reflected_inertia(model: mujoco.MjModel, qpos_arm: np.ndarray) -> np.ndarray:
    """f64[6]: 1 / (J M^-1 J^T)_ii of the tip site (3 translational kg, 3 rotational kg m^2)."""
    data = mujoco.MjData(model)
    data.qpos[:7] = qpos_arm
    mujoco.mj_forward(model, data)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M)  # mujoco >= 3.4 signature (m, d, dst)
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, TIP_SITE))
    J = np.vstack([jacp, jacr])
    return 1.0 / np.diag(J @ np.linalg.solve(M, J.T))


def servo_gains(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(stiffness f64[6], damping f64[6]) of the six tip servos (N/m, N s/m; N m/rad, N m s/rad)."""
    return model.actuator_gainprm[:6, 0].copy(), -model.actuator_biasprm[:6, 2].copy()


@functools.lru_cache(maxsize=16)
def build_model(task: Task, cfg: RobotConfig) -> tuple[mujoco.MjModel, np.ndarray]:
    """Compile the task's model; returns (MjModel, start arm qpos f64[7]).

    Passes: (1) the flange orientation at the ready posture (finger down) defines the tip / F-T
    site frames as world-aligned there; (2) IK for the start posture of
    task.config.start_tip_pos_m and the reflected inertia there set the posture springs' reference
    and the servo gains (see RobotConfig); (3) the final model.  (qpos0 stays zero: MuJoCo measures
    hinge angles relative to qpos0; episodes start at the returned posture.)
    Cached per (task, cfg)."""
    cfg.validate()
    ready = np.array(READY_QPOS_RAD)
    ones = np.ones(6)
    m0 = mujoco.MjModel.from_xml_string(robot_mjcf(cfg, task, ready, np.array([1.0, 0, 0, 0]), ones, ones))
    d0 = mujoco.MjData(m0)
    d0.qpos[:7] = ready
    mujoco.mj_kinematics(m0, d0)
    flange_quat = np.zeros(4)
    mujoco.mju_mat2Quat(flange_quat, d0.xmat[mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_BODY, "finger")])
    tip_quat = np.zeros(4)
    mujoco.mju_negQuat(tip_quat, flange_quat)  # site frame = world frame at the ready posture
    m1 = mujoco.MjModel.from_xml_string(robot_mjcf(cfg, task, ready, tip_quat, ones, ones))
    start_q = solve_start_posture(m1, np.array(task.config.start_tip_pos_m, dtype=np.float64), ready)
    lam = reflected_inertia(m1, start_q)
    kp = np.concatenate([np.full(3, cfg.osc_kp_per_s2), np.full(3, cfg.osc_rot_kp_per_s2)]) * lam
    kv = 2.0 * cfg.damp_ratio * np.sqrt(kp * lam)
    model = mujoco.MjModel.from_xml_string(robot_mjcf(cfg, task, start_q, tip_quat, kp, kv))
    return model, start_q
